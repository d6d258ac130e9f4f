"""SLMPC configuration: horizons, weights (eq. 33), scaling, bounds (30)-(32), solver, and the
prediction model's own parameters (deliberately a simpler, nominal description of the vehicle).

Signal scaling (chosen so the paper's weight ranges mean what they meant, Section 4.1): inside
the QP a temperature deviation is counted in units of 5 K, power in units of 2 kW and pressure
in MPa; inputs and their moves are fractions. With K in K and W in kW (the first choice tried)
the tracking terms outweighed the clutch move ~100:1 and K_dpic had no effect below ~3000; with
10 K and 10 kW the compressor never declutched even at K_W = 50. The measured sweeps that back
5 K / 2 kW are in docs/controllers.md ("Weight scaling").
"""

from __future__ import annotations

import dataclasses

from mpc.layout import SCENARIO_INPUTS, SETPOINT, Layout
from plant.configuration import configuration, param, section


@configuration
class Horizon:
    prediction_steps: int = param(60, "steps", lo=1, hi=300, source="60 s: the condenser and cabin respond over tens of seconds; with the paper's n_p = 10 a fan/AGS cut pays within the horizon and the compressor pays it back after it; paper 3.4.2: 10")
    control_steps: int = param(2, "steps", lo=1, hi=10, source="paper 3.4.2: control horizon 2")
    sample_time_s: float = param(1.0, "s", lo=0.1, hi=10, source="paper 3.4.2: T_s = 1 s")
    discretization: str = param("zoh", "-", choices=("euler", "zoh"), source="exact ZOH (eq. A9): the structured model's refrigerant-side pressure is too fast for 1-s Euler steps; 'euler': the paper's eqs. 3-5 (configs/paper)")
    output_bias_correction: bool = param(True, "-", source="offset-free feedback: measured minus modelled y held over the horizon; false = the paper's literal model outputs")
    move_blocks: tuple[int, ...] = param((1, 2, 4, 8, 15, 30), "steps", lo=1, hi=1000, source="move blocking: 1-s moves first, doubling blocks after, six moves over 60 s (the QP stays 6 moves per input); empty = control_steps single-step moves (the paper's)")
    pressure_check_every_steps: int = param(5, "steps", lo=1, hi=100, source="soft pressure bounds (31) on every 5th predicted step (and the first 5 and the last): the pressures move over tens of seconds; 1 = every step (the paper's)")
    speed_preview: bool = param(False, "-", source="predict with the drive cycle's future speeds (a navigation-style forecast): with the structured model's nonlinear free response each predicted step's speed (condenser air flow, fan, drag) and its flow per unit stroke from model.compressor_speed_map_* enter the rollouts; otherwise the linearization's speed effect; off: the measured speed held, as the paper (docs/controllers.md 'Speed preview')")
    free_response: str = param("nonlinear", "-", choices=("linear", "nonlinear"), source="'nonlinear': the inputs-held response from a nonlinear rollout of the model (mpc/rollout.py), the moves' effect from the linearization (with clutch_response 'rollout', the clutch's from a second rollout); 'linear': the whole prediction from the linearization at step k (successive linearization, the paper's: worse than persistence beyond 30 steps, acstudy identify)")
    clutch_response: str = param("rollout", "-", choices=("linear", "rollout"), source="the clutch moves' effect: 'rollout' (with free_response = 'nonlinear'): a second rollout of the model with the clutch switched over the whole horizon, less the free response, shifted to each clutch move's time: a switch of the clutch is no small deviation, and its linear effect is what made the prediction worse than persistence beyond 30 steps; 'linear': from the linearization at step k (the paper's; docs/controllers.md 'Free response')")
    move_response: str = param("linear", "-", choices=("linear", "rollout"), source="the continuous inputs' moves' effect (fan, AGS, set-point): 'linear': from the linearization at step k (the paper's); 'rollout' (with free_response = 'nonlinear' and the structured model): each move's effect along the free rollout, the model's sensitivity integrated beside it (the Jacobians at every sub-step, backward-Euler steps; mpc/sensitivity.py), where the compressor's speed, the pressures and the displacement law's saturation differ from step k's (docs/controllers.md 'Move response')")
    reference_horizon_steps: int = param(10, "steps", lo=1, hi=1000, source="stage weights count per this many steps (the paper's n_p = 10), so a weight keeps its meaning against the per-move weights at any horizon")

    def __post_init__(self):
        if self.move_blocks:
            if sum(self.move_blocks[:-1]) >= self.prediction_steps:
                raise ValueError("key 'horizon.move_blocks': the blocks before the last must end inside "
                                 f"the prediction horizon ({self.prediction_steps} steps)")
        elif self.control_steps > self.prediction_steps:
            raise ValueError("key 'horizon.control_steps' must not exceed 'horizon.prediction_steps'")
        if self.move_response == "rollout" and self.free_response != "nonlinear":
            raise ValueError("key 'horizon.move_response' = 'rollout' needs 'horizon.free_response' = 'nonlinear' "
                             "(each move's rollout is taken against the nonlinear free response)")
        if self.clutch_response == "rollout" and self.free_response != "nonlinear":
            raise ValueError("key 'horizon.clutch_response' = 'rollout' needs 'horizon.free_response' = 'nonlinear' "
                             "(the switched rollout is taken against the nonlinear free response)")

    def layout(self, inputs):
        """The QP layout (move times, pressure checks) of this horizon for ``inputs``."""
        blocks = self.move_blocks or (1,) * self.control_steps
        return Layout.blocked(inputs, self.prediction_steps, blocks, self.pressure_check_every_steps)


@configuration
class Weights:
    """Eq. (33). K_Tair, K_W and K_dpic are the study's three; the rest are 1 as in the paper."""
    k_tair: float = param(10.0, "-", lo=0, hi=1e6, source="K_Tair on ((T_air,out,e - T_ref) / temperature_scale)^2; default inside eq. 37")
    k_w: float = param(10.0, "-", lo=0, hi=1e6, source="K_W on (W_total / power_scale)^2 (reference 0)")
    k_dpic: float = param(1e6, "-", lo=0, hi=1e7, source="K_dpi_c on the clutch move; the default is the smallest of 100, 316, 1000, ..., 1e6 (half decades) at which, at the default weights, full and full-setpoint keep the fan within 4 and the AGS within 1 direction changes a minute after pull-down on SC03 and full uses no more energy than the baseline within its settled RMSE + 0.2 K on SC03, UDDS, HWFET, US06 and SC03 at 25 and 43 degC (docs/controllers.md 'Default weights'); with the paper's rounding 100 (inside eq. 37, configs/paper)")
    k_pc: float = param(0.0, "1/MPa^2", lo=0, hi=1e6, source="0: the state reference is the linearization point, so the term only resists any change; the pressure bounds (31) stay as soft constraints (paper: 1; docs/controllers.md 'Cost terms')")
    k_pe: float = param(0.0, "1/MPa^2", lo=0, hi=1e6, source="0, as k_pc (paper: 1)")
    k_pic: float = param(0.0, "-", lo=0, hi=1e6, source="0: with reference 0 it pulls the clutch open; the energy term already prices an engaged compressor (paper: 1)")
    k_fan: float = param(0.0, "-", lo=0, hi=1e6, source="0: with reference 0 it pulls the fan off; its power is already in W_total (paper: 1)")
    k_ags: float = param(0.0, "-", lo=0, hi=1e6, source="0: with reference 0 it pulls the AGS shut; its drag is already in W_total (paper: 1)")
    k_dfan: float = param(2000.0, "-", lo=0, hi=1e6, source="fan move weight: the smallest of 30, 100, 300, 1000, 2000 that keeps the fan within 4 direction changes a minute after pull-down on SC03 (docs/controllers.md 'Cost terms'; paper: 1)")
    k_dags: float = param(2000.0, "-", lo=0, hi=1e6, source="AGS move weight, as k_dfan (paper: 1)")
    k_tair_with_setpoint: float = param(300.0, "-", lo=0, hi=1e6, source="K_Tair of a scenario that commands the displacement set-point (full-setpoint) where no K_Tair is given (simulate, sweep, bench; a study samples it; [weights] k_tair does not reach it): the smallest of 10, 30, 100, 300, 1000 that keeps its settled RMSE within the baseline's + 0.2 K on SC03, UDDS, HWFET, US06 and SC03 at 25 and 43 C (docs/controllers.md 'Default weights'); at k_tair the free set-point is 0.8-2.1 K warmer settled")
    k_dsetpoint: float = param(2000.0, "-", lo=0, hi=1e8, source="full-setpoint scenario: move weight on the set-point offset fraction s, as k_dfan per full range (beyond the paper); no magnitude term, as for fan and AGS. Up to 1e8: counted per K_Tair, the 4.1 assessment at eq. 37's centres (K_Tair 7.07) sees the set-point reverse until about 3e6 (SC03, external)")
    energy_cost: str = param("quadratic", "-", choices=("quadratic", "linear"), source="K_W on (W/s_W)^2 with reference 0 (the paper's) or K_W on W/s_W (economic: energy is the integral of power)")
    move_weight_reference_k_w: float = param(10.0, "-", lo=0, hi=1e6, source="k_dfan and k_dags (and k_dsetpoint while setpoint_move_weight_reference_k_tair is 0) count per this K_W (they scale with K_W / this): what a fan or AGS move is worth is the energy it saves, so a weight sample trades energy, comfort and clutch wear, not actuator smoothness; 10 = the default K_W the move weights were chosen at; 0 = fixed move weights (configs/paper)")
    setpoint_move_weight_reference_k_tair: float = param(300.0, "-", lo=0, hi=1e6, source="k_dsetpoint counts per this K_Tair (it scales with K_Tair / this) where above 0; 0 = per K_W, as k_dfan (move_weight_reference_k_w). The set-point is the reference of the vehicle's outlet-air control, so its move weight against the comfort term sets how fast it acts on the predicted air: per K_W, full-setpoint's energy goes both ways along K_Tair and along K_W; per K_Tair each sweep moves energy and both RMSEs one way over its whole range (docs/controllers.md 'The set-point's move weight'). 300 = k_tair_with_setpoint, so the default run is the one per K_W gives")

    def move_weight_scales(self, k_tair: float, k_w: float) -> tuple[float, float]:
        """The factors on (k_dfan and k_dags, k_dsetpoint) at these K_Tair and K_W: K_W /
        move_weight_reference_k_w and K_Tair / setpoint_move_weight_reference_k_tair (1 where a
        reference is 0; the set-point's follows the fan's where its own reference is 0)."""
        per_k_w = k_w / self.move_weight_reference_k_w if self.move_weight_reference_k_w > 0 else 1.0
        reference = self.setpoint_move_weight_reference_k_tair
        return per_k_w, (k_tair / reference if reference > 0 else per_k_w)

    def for_scenario(self, scenario: str) -> Weights:
        """The weights ``scenario`` runs with where none is given: K_Tair is
        ``k_tair_with_setpoint`` for a scenario that commands the displacement set-point."""
        if SETPOINT in SCENARIO_INPUTS.get(scenario, ()):
            return dataclasses.replace(self, k_tair=self.k_tair_with_setpoint)
        return self


@configuration
class Scaling:
    power_scale_w: float = param(2000.0, "W", lo=1, hi=1e6, source="W_total in units of 2 kW inside the QP (measured sweep, docs/controllers.md 'Weight scaling')")
    pressure_scale_kpa: float = param(1000.0, "kPa", lo=1, hi=1e5, source="pressure in MPa inside the QP")
    temperature_scale_k: float = param(5.0, "K", lo=0.01, hi=100, source="T_air deviation in units of 5 K inside the QP (measured sweep, docs/controllers.md 'Weight scaling')")


@configuration
class Constraints:
    evaporator_pressure_min_kpa: float = param(100.0, "kPa", lo=0, hi=5000, source="eq. 31")
    evaporator_pressure_max_kpa: float = param(1300.0, "kPa", lo=0, hi=5000, source="eq. 31")
    condenser_pressure_min_kpa: float = param(700.0, "kPa", lo=0, hi=5000, source="eq. 31")
    condenser_pressure_max_kpa: float = param(3000.0, "kPa", lo=0, hi=5000, source="eq. 31")
    slack_weight_quadratic: float = param(1e4, "1/MPa^2", lo=0, hi=1e12, source="heavy penalty: soft bounds bind only when the plant forces it")
    slack_weight_linear: float = param(1e3, "1/MPa", lo=0, hi=1e12, source="exact-penalty term: slack stays 0 while the bound can be met")
    setpoint_offset_max_k: float = param(9.0, "K", lo=0.1, hi=20, source="full-setpoint scenario: the largest displacement set-point offset, s = 1 (T_ref 4 degC up to 13 degC: the evaporator-target span of climate controls with externally controlled compressors, max-A/C to economy; the set-point peer's grid spans the same)")

    def __post_init__(self):
        if self.evaporator_pressure_min_kpa >= self.evaporator_pressure_max_kpa:
            raise ValueError("key 'constraints.evaporator_pressure_min_kpa' must be below 'constraints.evaporator_pressure_max_kpa'")
        if self.condenser_pressure_min_kpa >= self.condenser_pressure_max_kpa:
            raise ValueError("key 'constraints.condenser_pressure_min_kpa' must be below 'constraints.condenser_pressure_max_kpa'")


@configuration
class Solver:
    backend: str = param("daqp", "-", choices=("osqp", "daqp"), source="QP solver: DAQP (dense dual active set, the default: exact active-set solutions, ~4x faster controller steps on these small dense QPs, docs/speed.md) or OSQP (operator splitting with polishing, the checked alternative; the same solutions to OSQP's 1e-6 tolerance in the closed-loop metrics, tests/test_mpc_qp.py)")
    eps_abs: float = param(1e-6, "-", lo=1e-12, hi=1e-1, source="OSQP absolute tolerance (polishing refines active solutions further)")
    eps_rel: float = param(1e-6, "-", lo=1e-12, hi=1e-1, source="OSQP relative tolerance")
    max_iter: int = param(4000, "-", lo=10, hi=1000000, source="OSQP iteration cap")
    polishing: bool = param(True, "-", source="OSQP solution polishing (active-set refinement)")
    rounding_threshold: float = param(0.5, "-", lo=0, hi=1, source="paper 2.3 / Appendix B: round the relaxed clutch at 0.5")
    clutch_rounding: str = param("sum-up", "-", choices=("threshold", "sum-up"), source="how the relaxed clutch becomes on/off: 'threshold' rounds each step's first move at rounding_threshold (paper 2.3 / Appendix B, configs/paper); 'sum-up' (the default) rounds it with memory, carrying what rounding gave or took into the next step (sum-up rounding, Sager, Bock and Diehl, Math. Program. 133, 2012), so the clutch's on-time follows the relaxed clutch's within half a step")


@configuration
class PredictionModel:
    """Nominal parameters of the 2-state model of eqs. (6)-(9); not the plant's values."""
    condenser_volume_l: float = param(1.0, "L", lo=0.05, hi=10, source="nominal condenser internal volume")
    evaporator_volume_l: float = param(1.2, "L", lo=0.05, hi=10, source="nominal evaporator internal volume")
    condenser_void_fraction: float = param(0.7, "-", lo=0, hi=1, source="mean void fraction gamma_bar (fixed, as in eq. 6)")
    evaporator_void_fraction: float = param(0.8, "-", lo=0, hi=1, source="mean void fraction gamma_bar (fixed, as in eq. 6)")
    condenser_wall_heat_capacity_j_per_k: float = param(3600.0, "J/K", lo=0, hi=1e6, source="m_H c_H of eq. 6 (aluminium core)")
    evaporator_wall_heat_capacity_j_per_k: float = param(2250.0, "J/K", lo=0, hi=1e6, source="m_H c_H of eq. 6")
    condenser_air_ua_w_per_k: float = param(900.0, "W/K", lo=1, hi=1e5, source="air-side UA at the reference flow (NTU of eq. 6)")
    condenser_air_reference_flow_m3_per_s: float = param(0.4, "m3/s", lo=0.01, hi=10, source="flow for condenser_air_ua")
    evaporator_air_ua_w_per_k: float = param(400.0, "W/K", lo=1, hi=1e5, source="air-side UA at the reference flow")
    evaporator_air_reference_flow_m3_per_s: float = param(0.11, "m3/s", lo=0.01, hi=10, source="flow for evaporator_air_ua")
    air_side_flow_exponent: float = param(0.8, "-", lo=0, hi=1, source="K_ca Nusselt scaling")
    compressor_efficiency: float = param(0.7, "-", lo=0.1, hi=1, source="eta_comp of eq. 9")
    compressor_parasitic_power_w: float = param(350.0, "W", lo=0, hi=3000, source="the paper model's (structure = 'paper') engaged-compressor drag at minimum stroke + clutch coil, nominal at ~2000 rpm (beyond eq. 9: why declutching saves energy); the structured model takes the speed-dependent map of the four compressor_* data-sheet values below instead")
    compressor_displacement_cm3: float = param(135.0, "cm3/rev", lo=10, hi=500, source="the compressor's data sheet (the bundled plant's max_displacement_cm3; acstudy identify copies the preset's)")
    compressor_volumetric_efficiency: float = param(0.8075, "-", lo=0.1, hi=1, source="at the pressure ratio 5.5 the settled SC03 baseline runs at (p_c 1331-1873 kPa over p_e 249-296 kPa): the bundled plant's 0.92 - 0.025 (5.5 - 1); identify copies the preset's")
    compressor_drag_torque_n_m: float = param(1.5, "N m", lo=0, hi=20, source="friction torque of an engaged compressor at minimum stroke (the data sheet; the bundled plant's; identify copies the preset's)")
    clutch_coil_power_w: float = param(40.0, "W", lo=0, hi=500, source="electromagnetic clutch coil (the data sheet; the bundled plant's; identify copies the preset's)")
    fan_max_total_pressure_pa: float = param(400.0, "Pa", lo=1, hi=5000, source="Delta p_t at full fan speed (fan laws ~ N^2)")
    fan_efficiency: float = param(0.35, "-", lo=0.05, hi=1, source="eta_fan of eq. 9")
    frontal_area_m2: float = param(2.2, "m2", lo=0.5, hi=5, source="A_fr of eq. 9")
    momentum_loss_fraction: float = param(1.0, "-", lo=0, hi=1, source="share of extra cooling-flow ram momentum lost (Delta C_d)")
    air_density_kg_per_m3: float = param(1.15, "kg/m3", lo=0.5, hi=1.5, source="rho_a at 35 degC")
    air_specific_heat_j_per_kg_k: float = param(1006.0, "J/(kg K)", lo=900, hi=1100, source="c_p,air")
    identified: bool = param(True, "-", source="true (with structure 'plant'): each preset's controller replaces this table's values with that preset's identified [model] table (identified/<preset>.toml in the configuration directory, else the shipped mpc/identified/<preset>.toml), as `acstudy identify` writes it; `acstudy config --section mpc` lists them; false: these values")
    structure: str = param("plant", "-", choices=("paper", "plant"), source="'plant': five states with the vehicle's displacement control, coil wall and sensor lag (mpc/structured.py), identified per preset; 'paper': the 2-state eqs. (6)-(9) (configs/paper)")
    evaporator_refrigerant_ua_w_per_k: float = param(1800.0, "W/K", lo=1, hi=1e5, source="'plant' structure: wall-to-refrigerant UA of a boiling evaporator, typical")
    sensor_time_constant_s: float = param(1.0, "s", lo=0.01, hi=30, source="'plant' structure: outlet-air thermistor lag, typical")
    displacement_regulated: str = param("outlet_air", "-", choices=("outlet_air", "suction_pressure"), source="'plant' structure: what the vehicle's displacement control holds (external: outlet air; mechanical valve: suction pressure)")
    displacement_min_fraction: float = param(0.05, "-", lo=0, hi=0.5, source="'plant' structure: minimum stroke of a variable compressor (~5 %)")
    displacement_proportional_gain_per_k: float = param(0.10, "1/K", lo=0, hi=5, source="'plant' structure: the vehicle's outlet-air control calibration (known to the A/C designer)")
    displacement_integral_gain_per_k_s: float = param(0.02, "1/(K s)", lo=0, hi=5, source="'plant' structure: the vehicle's outlet-air control calibration")
    displacement_suction_setpoint_kpa: float = param(300.0, "kPa", lo=100, hi=800, source="'plant' structure, suction control: V5-type valve set-point ~29 psig")
    displacement_suction_proportional_gain_per_kpa: float = param(0.02, "1/kPa", lo=0, hi=1, source="'plant' structure, suction control: full stroke over ~50 kPa")
    displacement_suction_integral_gain_per_kpa_s: float = param(0.002, "1/(kPa s)", lo=0, hi=1, source="'plant' structure, suction control: ~10 s integral time")
    compressor_speed_map_vehicle_speeds_mps: tuple[float, ...] = param((), "m/s", lo=0, hi=100, source="'plant' structure with horizon.speed_preview: the vehicle speeds of the compressor-speed map (increasing), identified by acstudy identify from the measured flow per unit stroke (the engine drives the compressor, and idles at standstill); empty: the flow per unit stroke held over the horizon")
    compressor_speed_map_rpm: tuple[float, ...] = param((), "rpm", lo=1, hi=20000, source="the compressor speeds of the map at those vehicle speeds (the median of the speed the controller infers, 2 pi mu / (rho_g V_swept), over each speed bin of the identification run); a previewed step's flow per unit stroke is the measured one times map(v_{k+i}) / map(v_k)")

    def __post_init__(self):
        # The structured model divides by both (mpc/structured.py: the state estimate's flow per
        # unit stroke, the coil wall's rate); compiled with IEEE division, a zero would not raise
        # but fill every prediction with inf and nan.
        speeds, rpm = self.compressor_speed_map_vehicle_speeds_mps, self.compressor_speed_map_rpm
        if len(speeds) != len(rpm):
            raise ValueError("keys 'model.compressor_speed_map_vehicle_speeds_mps' and 'model.compressor_speed_map_rpm' "
                             f"must have the same length; got {len(speeds)} and {len(rpm)}")
        if any(b <= a for a, b in zip(speeds, speeds[1:])):
            raise ValueError("key 'model.compressor_speed_map_vehicle_speeds_mps' must increase; got "
                             f"{list(speeds)}")
        if self.structure == "plant":
            for key in ("displacement_min_fraction", "evaporator_wall_heat_capacity_j_per_k"):
                if getattr(self, key) <= 0.0:
                    raise ValueError(f"key 'model.{key}' must be above 0 with model.structure = 'plant' "
                                     f"(the structured model divides by it); got {getattr(self, key)}")


#: How the SLMPC decides the clutch: the relaxed QP rounded (solver.clutch_rounding: with memory by
#: default, at 0.5 each step as the paper does), the exact
#: enumeration of its patterns over the moves, or patterns priced by nonlinear rollouts
#: (mpc.clutch_patterns). The controller, the study's settings and the CLI read this.
CLUTCH_TREATMENTS = ("relaxed", "exact", "patterns")


@configuration
class ClutchPatterns:
    """The clutch treatment ``patterns`` (beyond the paper): each step the clutch follows the
    cheapest of a few patterns over the horizon, each priced by a nonlinear rollout of the model
    under the QP's own cost (mpc/clutch_patterns.py)."""
    off_durations_s: tuple[float, ...] = param((5.0, 15.0, 40.0), "s", lo=1, hi=300, source="patterns besides 'switch now and hold': switch now and back after each of these; measured on the plant at SC03's settled state, 5 s off saves nothing over 60 s, 15 s saves 11.6 % and 40 s 32 % (docs/controllers.md 'Clutch patterns')")
    dwell_s: float = param(10.0, "s", lo=0, hi=600, source="no clutch change within this of the last: at most 6 changes a minute, below the 10.7 of the thermostat at the baseline's comfort")


@configuration
class MPCConfig:
    horizon: Horizon = section(Horizon)
    weights: Weights = section(Weights)
    scaling: Scaling = section(Scaling)
    constraints: Constraints = section(Constraints)
    solver: Solver = section(Solver)
    model: PredictionModel = section(PredictionModel)
    clutch_patterns: ClutchPatterns = section(ClutchPatterns)
