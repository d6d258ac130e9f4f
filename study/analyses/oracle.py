"""The oracle bound (``acstudy oracle``): the SLMPC's own cost with the plant itself as the
prediction model. An analysis, not a controller a vehicle could run: it reads the plant's
internal state, which no controller sees.

Each step the oracle copies the plant's state and rolls the plant forward over the horizon with
the cycle's true speeds (a perfect preview): once holding the last applied input, and once per
move variable with that move perturbed (the clutch flipped; fan, AGS and, for full-setpoint, the
set-point fraction by ``ORACLE_STEP``). The differences give the prediction as affine maps of the moves, exactly the
form the SLMPC's linearized model gives, and the same :class:`mpc.qp.QPBuilder` turns it into
the same QP, solved and rounded the same way. The gap between the SLMPC and the oracle on the
same weights is what a better prediction model could still win on this plant.
"""

from __future__ import annotations

import time

import numpy as np

from mpc.controller import CLUTCH, SLMPCController
from plant.interface import Commands, Measurements, StepStatus
from plant.vehicle import T_SENSOR, VehiclePlant
from study import families
from study.config import ResolvedConfig
from study.loop.build import make_controller
from study.loop.closed_loop import Trajectory, closed_loop

#: Perturbation of a fan, AGS or set-point move in the finite-difference rollouts (fraction of travel).
ORACLE_STEP = 0.1


class OracleController:
    """SLMPC whose prediction comes from rolling the plant forward (see the module docstring).

    It is given the closed loop's own plant object to copy its state; after the rollouts it
    restores that state, so the loop then advances the real plant from where it was.
    """

    def __init__(self, slmpc: SLMPCController, plant: VehiclePlant, speeds: list[float]):
        self.slmpc = slmpc
        self.name = f"oracle {slmpc.name}"
        self.plant = plant
        self.speeds = speeds

    def reset(self) -> None:
        self.slmpc.reset()
        self.k = 0

    def _rollout(self, start_state, start_time, inputs: np.ndarray) -> np.ndarray:
        """Plant outputs over the horizon for an input sequence (n_p, 4: clutch, fan, AGS and
        set-point fraction): rows [T_sensed K, W_total W, p_c kPa, p_e kPa] at steps 1..n_p."""
        plant = self.plant
        setpoint_k = self.slmpc.config.constraints.setpoint_offset_max_k
        plant.state = list(start_state)
        plant.time_s = start_time
        n = len(inputs)
        out = np.empty((n, 4))
        last = len(self.speeds) - 1
        for i in range(n):
            u = inputs[i]
            rec = plant.advance(Commands(int(u[0] >= 0.5), float(u[1]), float(u[2]), float(u[3]) * setpoint_k),
                                self.speeds[min(self.k + i, last)])
            s = plant.state
            out[i] = (s[T_SENSOR], rec.compressor_power_w + rec.fan_power_w + rec.drag_power_w,
                      s[0], s[3])
        return out

    def step(self, m: Measurements) -> tuple[Commands, StepStatus]:
        started = time.perf_counter()
        qp, u_op = self.plan(m)
        commands, status = self.slmpc.apply(qp, u_op, started)
        patterns = self.slmpc._patterns
        if patterns is not None:   # the clutch priced by the plant's own rollouts
            saved, saved_time = list(self.plant.state), self.plant.time_s
            clutch = patterns.choose(lambda inputs: self._rollout(saved, saved_time, inputs)[:, :2],
                                     self.slmpc.last_applied, int(round(u_op[CLUTCH])))
            self.plant.state, self.plant.time_s = saved, saved_time
            self.slmpc.last_applied[CLUTCH] = float(clutch)
            commands = commands._replace(clutch_command=clutch)
        self.k += 1
        return commands, status

    def plan(self, m: Measurements):
        """This step's QP with the prediction from plant rollouts, and the operating input."""
        ctl = self.slmpc
        layout = ctl.layout
        u_op = ctl.operating_point(m)
        x_op = np.array([m.condenser_pressure_kpa, m.evaporator_pressure_kpa])
        n_p, nz = layout.prediction_steps, layout.n_z
        moves = ctl.moves                                    # (n_p, 3, n_z)
        saved, saved_time = list(self.plant.state), self.plant.time_s
        held = np.repeat(u_op[None, :], n_p, axis=0)
        nominal = self._rollout(saved, saved_time, held)
        # Outputs y_i are read at the end of step i-1's input, the states at the end of step i:
        # the same indexing as the linear prediction (y_i = g + C dx_i + D du_{i-1}).
        X = np.zeros((n_p, 2, nz + 1))
        Y = np.zeros((n_p, 2, nz + 1))
        X[:, :, nz] = nominal[:, 2:] - x_op
        Y[:, :, nz] = nominal[:, :2]
        for j in range(layout.n_moves):
            k_input = layout.inputs[j % len(layout.inputs)]
            step = (1.0 - 2.0 * round(u_op[k_input]) if k_input == CLUTCH
                    else (ORACLE_STEP if u_op[k_input] + ORACLE_STEP <= 1.0 else -ORACLE_STEP))
            inputs = held + moves[:, :, j] * step
            rolled = self._rollout(saved, saved_time, inputs)
            X[:, :, j] = (rolled[:, 2:] - nominal[:, 2:]) / step
            Y[:, :, j] = (rolled[:, :2] - nominal[:, :2]) / step
        self.plant.state, self.plant.time_s = saved, saved_time
        return ctl.builder.build_from_prediction(X, Y, x_op, u_op, ctl.reference_k), u_op


def oracle_run(config: ResolvedConfig, scenario: str, parameters: dict | None = None,
               preset: str | None = None, clutch: str = "relaxed") -> Trajectory:
    """Closed loop of the oracle for one SLMPC scenario, weight set and clutch treatment
    (``relaxed`` or ``patterns``, each pattern priced by a rollout of the plant)."""
    if not families.family(scenario).is_mpc:
        raise ValueError(f"the oracle replaces an SLMPC's prediction; {scenario!r} is not an SLMPC scenario "
                         f"({', '.join(families.mpc_names())})")
    preset = preset or config.preset
    plant = VehiclePlant(config.plants[preset])
    if clutch not in ("relaxed", "patterns"):
        raise ValueError(f"the oracle takes clutch 'relaxed' or 'patterns', not {clutch!r}")
    slmpc = make_controller(config, scenario, clutch, parameters, preset)
    n = int(round(config.run_length_s(preset)))
    oracle = OracleController(slmpc, plant, config.cycle.per_second(n))
    return closed_loop(plant, oracle, config.cycle, config.run_length_s(preset))


def realized_cost(config: ResolvedConfig, trajectory: Trajectory, parameters: dict | None = None,
                  scenario: str = "full") -> float:
    """The SLMPC's stage cost summed over the run on what actually happened: K_Tair on the
    sensed outlet air's deviation, K_W on power (quadratic or linear as configured), K_dpi_c,
    K_dN, K_dX and K_ds on the applied moves (the last three per unit of K_W, as the QP counts
    them); the same scaling and per-10-step stage weight. Weights not in ``parameters`` are
    ``scenario``'s defaults (mpc.parameters.Weights.for_scenario)."""
    w = config.mpc.weights.for_scenario(scenario)
    k = {**{"k_tair": w.k_tair, "k_w": w.k_w, "k_dpic": w.k_dpic, "k_dsetpoint": w.k_dsetpoint}, **(parameters or {})}
    sc, h = config.mpc.scaling, config.mpc.horizon
    stage = h.reference_horizon_steps / h.prediction_steps
    s = trajectory.signals
    err = (s["evaporator_air_sensed_c"] - trajectory.reference_c) / sc.temperature_scale_k
    power = s["total_power_w"] / sc.power_scale_w
    energy = power if w.energy_cost == "linear" else power ** 2
    # The continuous inputs' move weights count per unit of K_W, as in the QP (mpc/qp.py); the
    # set-point moves as a fraction of its range.
    per_k_w = k["k_w"] / w.move_weight_reference_k_w if w.move_weight_reference_k_w > 0 else 1.0
    setpoint_fraction = s["setpoint_offset_command_k"] / config.mpc.constraints.setpoint_offset_max_k
    moves = (k["k_dpic"] * np.diff(s["clutch_command"]) ** 2
             + per_k_w * (w.k_dfan * np.diff(s["fan_speed_command"]) ** 2 + w.k_dags * np.diff(s["ags_command"]) ** 2
                          + k["k_dsetpoint"] * np.diff(setpoint_fraction) ** 2))
    return float(stage * np.sum(k["k_tair"] * err ** 2 + k["k_w"] * energy) + np.sum(moves))

