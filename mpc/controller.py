"""SLMPC controllers behind the common interface (paper Sections 2.1-3.4, Appendix A).

Each step: linearize the prediction model at the measured state and the last applied input
(eq. 10), discretize (Euler eqs. 3-5, or exact ZOH eq. A9), build the condensed Delta-u QP
(eqs. 12-26), solve it with DAQP (the default) or OSQP ([solver] backend), apply the first move.

Scenarios (3.4.5): ``clutch-only`` commands pi_c while fan and AGS follow the vehicle's baseline
logic (held over the horizon as known inputs); ``full`` commands all three.
Clutch: ``relaxed`` solves with pi_c in [0, 1] and rounds its first move (``solver.clutch_rounding``:
with memory by default, the carry of what each rounding gave or took entering the next step;
``"threshold"`` rounds each step at 0.5 alone, 2.3, Appendix B) - the applied, rounded value is
the next step's u_{k-1}; ``exact`` enumerates the 2^Nc clutch
patterns over the control horizon, each a convex QP in the continuous inputs, and keeps the
cheapest.

A failed or inaccurate solve holds the last applied input, is counted and recorded, and never
stops the run. u_{-1} = clutch engaged, fan and AGS at the baseline logic: the A/C is switched
on at max at t = 0 (SC03), and the MPC takes over from there.
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np

from mpc.clutch_patterns import ClutchPatterns
from mpc.model import PredictionModel
from mpc.structured_model import DisplacementEstimate, StructuredModel
from mpc.parameters import CLUTCH_TREATMENTS, MPCConfig
from mpc.rollout import clutch_switch_effect, move_effects, rollout, rollout_start
from mpc import kernels
from mpc.layout import CLUTCH, SCENARIO_INPUTS, SETPOINT
from mpc.qp import QPBuilder, discretize, minimal_slack, objective
from mpc.solver import DAQPAdapter, OSQPAdapter
from plant.baseline import baseline_fan_speed
from plant.interface import Commands, Measurements, StepStatus
from plant.parameters import BaselineLogic

KELVIN = 273.15
#: Phases of a controller step that ``phase_times`` records: model evaluation (state estimate,
#: Jacobians), discretization with prediction and QP assembly, solver update and solve (exact:
#: every pattern). On the compiled paths (no preview; the structured model, or the linear free response) the model
#: evaluation is inside the QP build's one compiled call; linearize is then the operating point.
PHASES = ("linearize", "qp_build", "solve")


class SLMPCController:
    """Successive-linearization MPC for one scenario and clutch treatment."""

    def __init__(self, config: MPCConfig, *, scenario: str, clutch: str, reference_c: float,
                 refrigerant: str, baseline_logic: BaselineLogic,
                 preview_speeds_mps: np.ndarray | None = None):
        if scenario not in SCENARIO_INPUTS:
            raise ValueError(f"unknown scenario {scenario!r}; expected one of {', '.join(SCENARIO_INPUTS)}")
        if clutch not in CLUTCH_TREATMENTS:
            raise ValueError(f"unknown clutch treatment {clutch!r}; expected one of {', '.join(CLUTCH_TREATMENTS)}")
        self.config = config
        self.scenario = scenario
        self.clutch = clutch
        self.name = f"{scenario}/{clutch}"
        self.reference_k = reference_c + KELVIN
        self.baseline_logic = baseline_logic
        if config.horizon.speed_preview and preview_speeds_mps is None:
            raise ValueError("key 'horizon.speed_preview' needs the drive cycle's speeds")
        self.preview = (np.asarray(preview_speeds_mps, dtype=float)
                        if config.horizon.speed_preview else None)
        self.structured = config.model.structure == "plant"
        if SETPOINT in SCENARIO_INPUTS[scenario] and not self.structured:
            raise ValueError(f"scenario {scenario!r} commands the displacement set-point, which only the "
                             "structured model predicts: set model.structure = 'plant' (or "
                             "model.identified = true) and horizon.discretization = 'zoh'")
        if config.horizon.move_response == "rollout" and not self.structured:
            raise ValueError("key 'horizon.move_response' = 'rollout' takes the moves' effects along the "
                             "structured model's rollout: set model.structure = 'plant'")
        if self.structured:
            self.model = StructuredModel(config, refrigerant, self.reference_k)
            if config.horizon.discretization != "zoh":
                raise ValueError("key 'horizon.discretization' must be 'zoh' with model.structure = "
                                 "'plant' (its refrigerant-side pressure is too fast for 1-s Euler steps)")
        else:
            self.model = PredictionModel(config, refrigerant)
        h = config.horizon
        self.layout = h.layout(SCENARIO_INPUTS[scenario])
        self.builder = QPBuilder(config, self.layout)
        self.moves = self.builder.moves
        self.patterns = list(itertools.product((0.0, 1.0), repeat=self.layout.control_steps))
        #: (input, its first move's index in z) per commanded input, and the slacks' indices
        self._first_moves = [(k, self.layout.move_index(0, k)) for k in self.layout.inputs]
        self._slack_columns = [c for pair in self.layout.slack for c in pair]
        self._clutch_moves = [self.layout.move_index(j, CLUTCH) for j in range(self.layout.control_steps)]
        # What the exact clutch-only enumeration reads: the patterns' clutch levels, the clutch
        # moves' and the slacks' indices in z.
        self._pattern_levels = np.array(self.patterns, dtype=float).reshape(len(self.patterns), -1)
        self._clutch_move_array = np.array(self._clutch_moves, dtype=np.int64)
        self._slack_pairs = np.array(self.layout.slack, dtype=np.int64)
        self._patterns = ClutchPatterns(config, self.reference_k) if clutch == "patterns" else None
        self.reset()

    def reset(self) -> None:
        adapter = DAQPAdapter if self.config.solver.backend == "daqp" else OSQPAdapter
        self.solver = adapter(self.layout, self.config.solver)
        self.last_applied = None
        self.last_qp = None
        self.last_solution = None
        self.displacement = DisplacementEstimate(self.model) if self.structured else None
        self._x_op = None   # the structured state of the step being built, until it is applied
        #: sum-up rounding's carry: the relaxed clutch's on-time not yet applied (steps)
        self._rounding_carry = 0.0
        if self._patterns is not None:
            self._patterns.reset()
        #: seconds per step of each phase (``acstudy bench`` reports their medians)
        self.phase_times: dict[str, list[float]] = {phase: [] for phase in PHASES}

    # --- one step ----------------------------------------------------------------------------

    def operating_point(self, m: Measurements) -> np.ndarray:
        """u_op: last applied for commanded inputs, this step's baseline logic otherwise."""
        fan = baseline_fan_speed(self.baseline_logic, m.condenser_pressure_kpa, m.vehicle_speed_mps)
        u_op = [1.0, fan, self.baseline_logic.ags_open_fraction, 0.0]
        if self.last_applied is None:
            self.last_applied = np.array(u_op)
        last = self.last_applied.tolist()
        for k in self.layout.inputs:
            u_op[k] = last[k]
        return np.array(u_op)

    def build(self, m: Measurements):
        """Linearize, discretize and build this step's QP (no solve)."""
        started = time.perf_counter()
        u_op = self.operating_point(m)
        h = self.config.horizon
        nonlinear = self.structured and h.free_response == "nonlinear"
        if nonlinear or (self.preview is None and h.free_response == "linear"):
            # The state estimate, Jacobians, (with the nonlinear free response) the rollouts and
            # the QP in one compiled call (its time is the qp_build phase; linearize is the
            # operating point and the measurement array). A speed preview enters the rollouts
            # themselves: each predicted step's speed in theta and its flow per unit stroke.
            measured = np.array(m, dtype=float)
            linearized = time.perf_counter()
            integrator = self.displacement.integrator if self.structured else 0.0
            if nonlinear:
                speeds, flow_scales = self.previewed_speeds(m), None
                if speeds is not None:
                    flow_scales = self.model.flow_scales(speeds, m.vehicle_speed_mps)
                qp, x_op = self.builder.build_rollout(self.model, measured, integrator, u_op, self.reference_k,
                                                      h.output_bias_correction, h.clutch_response == "rollout",
                                                      speeds, flow_scales)
            else:
                qp, x_op = self.builder.build_measured(self.model, measured, integrator, u_op, self.reference_k,
                                                       h.output_bias_correction)
            if self.structured:
                self._x_op = x_op   # the estimate integrates this step's error once the set-point is chosen
            self.phase_times["linearize"].append(linearized - started)
            self.phase_times["qp_build"].append(time.perf_counter() - linearized)
            return qp, u_op
        # The paper's model with a nonlinear free response, or a linear free response with a
        # speed preview (added through the linearization's speed partials): the model at the
        # measured state, theta held (the structured model's wall and displacement integrator
        # estimated), as a rollout starts from it, then the staged build.
        start = rollout_start(self.model, m, self.displacement.integrator if self.structured else None,
                              u_op, False)
        x_op = start.x0
        lin = start.evaluate(x_op, u_op)
        if self.structured:
            self._x_op = x_op   # the estimate integrates this step's error once the set-point is chosen
        linearized = time.perf_counter()
        bias = (0.0, 0.0)
        if h.output_bias_correction:
            bias = (m.evaporator_air_out_k - lin.g[0], m.total_power_w - lin.g[1])
        a_d, b_d, drift = discretize(lin, h.sample_time_s, h.discretization)
        free = clutch_effect = effects = None
        if h.free_response == "nonlinear":
            start.output_bias = np.asarray(bias, dtype=float)
            held = np.tile(u_op, (self.layout.prediction_steps, 1))
            free = rollout(start, held, h.sample_time_s)
            if h.clutch_response == "rollout" and CLUTCH in self.layout.inputs:
                clutch_effect = clutch_switch_effect(start, held, free, h.sample_time_s)
            if len(self.builder.move_inputs):
                effects = move_effects(start, held, h.sample_time_s, self.builder.move_inputs, self.builder.move_times)
        qp = self.builder.build(lin, x_op, u_op, self.reference_k, a_d, b_d, drift, bias,
                                self.speed_deviation(m), free, clutch_effect, effects)
        self.phase_times["linearize"].append(linearized - started)
        self.phase_times["qp_build"].append(time.perf_counter() - linearized)
        return qp, u_op

    def previewed_speeds(self, m: Measurements) -> np.ndarray | None:
        """Previewed v_{k+i}, i = 0..n_p-1 [m/s] (the cycle's last speed held past its end)."""
        if self.preview is None:
            return None
        k = int(round(m.time_s))
        return self.preview[np.minimum(np.arange(k, k + self.layout.prediction_steps), len(self.preview) - 1)]

    def speed_deviation(self, m: Measurements) -> np.ndarray | None:
        """Previewed v_{k+i} - v_k over the horizon."""
        speeds = self.previewed_speeds(m)
        return None if speeds is None else speeds - m.vehicle_speed_mps

    def step(self, m: Measurements) -> tuple[Commands, StepStatus]:
        started = time.perf_counter()
        if self._patterns is not None:
            return self._step_patterns(m, started)
        qp, u_op = self.build(m)
        return self.apply(qp, u_op, started)

    def _step_patterns(self, m: Measurements, started: float) -> tuple[Commands, StepStatus]:
        """The relaxed QP for the other inputs, then the clutch by :class:`ClutchPatterns`
        (its time counts in the solve phase)."""
        integrator = self.displacement.integrator if self.structured else None
        qp, u_op = self.build(m)
        previous = u_op.copy()   # the inputs applied last (baseline logic where not commanded)
        commands, status = self.apply(qp, u_op, started)
        deciding = time.perf_counter()
        state = int(round(previous[CLUTCH]))
        clutch = self._patterns.decide(self.model, m, integrator, previous, self.last_applied, state)
        self.last_applied[CLUTCH] = float(clutch)
        self.phase_times["solve"][-1] += time.perf_counter() - deciding
        elapsed = time.perf_counter() - started
        return commands._replace(clutch_command=clutch), status._replace(controller_time_s=elapsed)

    def apply(self, qp, u_op: np.ndarray, started: float) -> tuple[Commands, StepStatus]:
        """Solve this step's QP, round the clutch and return the first move (or hold the last
        input if the solve failed); ``started`` is when the step began (for its timing)."""
        self.last_qp = qp
        solving = time.perf_counter()
        if self.clutch == "relaxed":
            self.solver.load(qp)
            sol = self.solver.solve()
            ok, status, z = sol.ok, sol.status, sol.z
        else:
            ok, status, z = self._solve_exact(qp, u_op)
        self.phase_times["solve"].append(time.perf_counter() - solving)
        relaxed = float("nan")
        self.last_solution = z if ok else None
        u = u_op.tolist()
        if ok:
            moves = z.tolist()
            for k, first_move in self._first_moves:
                u[k] = min(max(u[k] + moves[first_move], 0.0), 1.0)
            relaxed = u[CLUTCH]
            level = relaxed + self._rounding_carry
            u[CLUTCH] = 1.0 if level >= self.config.solver.rounding_threshold else 0.0
            if self.config.solver.clutch_rounding == "sum-up":
                self._rounding_carry = level - u[CLUTCH]   # in [t - 1, t): bounded
            slack = max(0.0, *(moves[c] for c in self._slack_columns)) * self.config.scaling.pressure_scale_kpa
        else:  # hold the last applied commanded inputs; baseline logic keeps the others
            slack = 0.0
        self.last_applied = np.array(u)
        if self._x_op is not None:
            # The vehicle's controller integrates this step's error with the set-point just
            # applied: keep in step with it (once per built step; an oracle's QP has none).
            self.displacement.update(self._x_op, self.config.horizon.sample_time_s, u[SETPOINT])
            self._x_op = None
        elapsed = time.perf_counter() - started
        return self.commands(u), StepStatus(status, not ok, slack, elapsed, relaxed)

    def commands(self, u: list[float]) -> Commands:
        """The commands of input levels u (clutch, fan, AGS, set-point fraction of its range)."""
        return Commands(int(u[0]), u[1], u[2], u[SETPOINT] * self.config.constraints.setpoint_offset_max_k)

    def _solve_exact(self, qp, u_op):
        """Enumerate clutch patterns over the control horizon; keep the cheapest feasible.

        With the clutch the only commanded input, a fixed pattern leaves only the slacks free,
        and their optimum is the least feasible slack: each pattern is evaluated in closed form.
        """
        if self.layout.inputs == (CLUTCH,):
            return self._solve_exact_clutch_only(qp, u_op)   # closed form: no QP solver
        self.solver.load(qp)
        best = None
        statuses = []
        for pattern in self.patterns:
            lo, hi = qp.l.copy(), qp.u.copy()
            for j, value in enumerate(pattern):
                r = self.layout.move_index(j, CLUTCH)
                lo[r] = hi[r] = value - u_op[CLUTCH]
            self.solver.update_bounds(lo, hi)
            sol = self.solver.solve()
            statuses.append(sol.status)
            if sol.ok and (best is None or sol.objective < best.objective):
                best = sol
        if best is None:
            return False, "|".join(sorted(set(statuses))), None
        return True, "solved", best.z

    def _solve_exact_clutch_only(self, qp, u_op):
        """Every clutch pattern in closed form, in one compiled call
        (:func:`mpc.kernels.cheapest_clutch_pattern`; the clutch's moves are all of z's moves
        here). Non-finite QP data (no finite cost, a NaN pressure bound) is a failed solve."""
        z, cost = kernels.cheapest_clutch_pattern(qp.P, qp.q, qp.constant, qp.A, qp.l, qp.u,
                                                  self.builder.pressure_rows, self._slack_pairs,
                                                  self._clutch_move_array, float(u_op[CLUTCH]), self._pattern_levels)
        if not math.isfinite(cost):
            return False, "non-finite QP data", None
        return True, "solved", z

    # --- analysis helpers (tests, reports) -------------------------------------------------

    def rounded_objective(self, qp, z) -> float:
        """Cost of the relaxed solution with its clutch moves rounded each at the threshold, the
        paper's rounding without a carry (slack re-minimised)."""
        zr = z.copy()
        u_op = -qp.l[self.layout.move_index(0, CLUTCH)]  # that row's lower bound is -u_op
        relaxed_level = rounded_prev = u_op
        for j in range(self.layout.control_steps):
            idx = self.layout.move_index(j, CLUTCH)
            relaxed_level += z[idx]
            rounded = 1.0 if relaxed_level >= self.config.solver.rounding_threshold else 0.0
            zr[idx] = rounded - rounded_prev
            rounded_prev = rounded
        zr = minimal_slack(qp, self.layout, zr)
        return objective(qp, zr)
