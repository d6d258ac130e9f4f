"""Physics of the plant: conservation, bounds, actuator effects, equilibrium, plausibility."""

import dataclasses
import math

import numpy as np
import pytest

from plant.configuration import ConfigError, from_mapping
from plant.drive_cycle import DriveCycle, sc03
from plant.interface import Commands
from plant.parameters import PlantConfig
from plant.vehicle import (AGS, DISP, FAN, FROST_CUTOUT, KELVIN, P_E, STATE_NAMES, TW_E, VehiclePlant,
                           condenser_air_flow_m3_per_s)
from study.analyses.plant_map import HoldCommands as Hold
from study.loop.closed_loop import closed_loop, metrics


def constant_cycle(speed_mps, seconds=200):
    t = np.arange(seconds + 1, dtype=float)
    return DriveCycle("constant", t, np.full_like(t, speed_mps))


def assert_energy_closes(traj, m):
    """The condenser's heat equals the evaporator's plus the compressor's work, less the change
    of stored energy, within 2 %."""
    s = traj.signals
    q_cond = s["condenser_heat_w"].sum()
    balance = s["evaporator_heat_w"].sum() + s["refrigerant_work_w"].sum() \
        - (traj.stored_energy_end_j - traj.stored_energy_start_j)
    assert abs(q_cond - balance) <= 0.02 * q_cond
    assert abs(m["energy_closure_error"]) < 0.02


def test_energy_closes_over_sc03(baseline_run):
    assert_energy_closes(*baseline_run)


def test_refrigerant_mass_is_conserved():
    plant = VehiclePlant(PlantConfig())
    plant.reset()
    for _ in range(120):
        plant.advance(Commands(1, 0.5, 1.0), 10.0)
    # Only the condenser mass is a state; the evaporator holds the rest of the charge, which
    # must stay a physical two-phase inventory.
    diag = plant.diagnostics(10.0)
    assert 0.0 < diag["condenser_void_fraction"] < 1.0
    assert 0.0 < diag["evaporator_void_fraction"] < 1.0


def test_compressor_power_is_zero_with_clutch_open():
    cfg = PlantConfig()
    traj = closed_loop(VehiclePlant(cfg), Hold(0, 0.5, 1.0), sc03(), 120)
    assert np.all(traj.signals["compressor_power_w"] == 0.0)
    assert np.all(traj.signals["compressor_flow_kg_per_s"] == 0.0)
    # theta's m_dot_ref still tells the controller what an engaged compressor would deliver.
    assert np.all(traj.signals["refrigerant_flow_if_engaged_kg_per_s"] > 0.0)


def run_steady(fan, ags, speed=20.0, seconds=150):
    traj = closed_loop(VehiclePlant(PlantConfig()), Hold(1, fan, ags), constant_cycle(speed, seconds), seconds)
    s = traj.to_frame().iloc[-20:]
    return s.mean(numeric_only=True)


def test_opening_ags_raises_flow_lowers_high_side_and_raises_drag():
    closed, opened = run_steady(0.3, 0.0), run_steady(0.3, 1.0)
    assert condenser_air_flow_m3_per_s(0.3, 1.0, 20.0) > condenser_air_flow_m3_per_s(0.3, 0.0, 20.0)
    assert opened.condenser_pressure_kpa < closed.condenser_pressure_kpa - 10.0
    assert opened.drag_power_w > closed.drag_power_w


def test_faster_fan_raises_flow_lowers_high_side_and_costs_fan_power():
    slow, fast = run_steady(0.2, 1.0, speed=5.0), run_steady(1.0, 1.0, speed=5.0)
    assert condenser_air_flow_m3_per_s(1.0, 1.0, 5.0) > condenser_air_flow_m3_per_s(0.2, 1.0, 5.0)
    assert fast.condenser_pressure_kpa < slow.condenser_pressure_kpa - 10.0
    assert fast.fan_power_w > slow.fan_power_w
    assert fast.drag_power_w >= slow.drag_power_w


def test_equilibrium_is_kept():
    cfg = from_mapping(PlantConfig, {
        "ambient": {"solar_irradiance_w_per_m2": 0.0},
        "cabin": {"occupants": 0},
        "soak": {"presoak_cabin_temperature_c": 35.0, "refrigerant_temperature_c": 35.0},
        "condenser": {"underhood_recirculation_rise_k": 0.0}})
    plant = VehiclePlant(cfg)
    plant.reset()
    start = list(plant.state)
    for _ in range(100):
        plant.advance(Commands(0, 0.0, 0.0), 0.0)
    # Physical states stay put; the displacement controller (always active, cf. paper 4.2)
    # still strokes the idle compressor towards full displacement, which moves no energy.
    physical = [i for i, name in enumerate(STATE_NAMES)
                if name not in ("displacement_integrator", "displacement_fraction")]
    for i in physical:
        assert plant.state[i] == pytest.approx(start[i], rel=1e-9, abs=1e-9), STATE_NAMES[i]


def test_substeps_converge(default_config):
    cfg = default_config.plant
    fine = dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation, substeps_per_second=40))
    a = metrics(closed_loop(VehiclePlant(cfg), Hold(1, 0.6, 1.0), sc03(), 300))
    b = metrics(closed_loop(VehiclePlant(fine), Hold(1, 0.6, 1.0), sc03(), 300))
    assert a["rmse_c"] == pytest.approx(b["rmse_c"], abs=0.1)
    assert a["energy_total_kj"] == pytest.approx(b["energy_total_kj"], rel=0.01)


def test_baseline_sc03_is_plausible(baseline_run):
    traj, m = baseline_run
    df = traj.to_frame()
    late = df[df.time_s >= 60]  # "once pulled down"
    assert 1000 <= late.condenser_pressure_kpa.min() and late.condenser_pressure_kpa.max() <= 2200
    assert 200 <= late.evaporator_pressure_kpa.min() and late.evaporator_pressure_kpa.max() <= 450
    assert 500 <= late.compressor_power_w.min() and late.compressor_power_w.max() <= 4000
    assert df.fan_power_w.max() < 800
    assert m["pulldown_time_s"] < 150
    assert m["clutch_changes"] == 0
    assert 600 <= m["energy_total_kj"] <= 2000
    assert m["energy_compressor_kj"] > m["energy_fan_kj"] > m["energy_drag_kj"] > 0


def test_baseline_is_deterministic(default_config, baseline_run):
    from study.loop.build import run_one
    again = run_one(default_config, "baseline")
    for key, values in baseline_run[0].signals.items():
        if key == "solver_status":
            assert list(values) == list(again.signals[key])
        elif key != "controller_time_s":
            assert np.array_equal(values, again.signals[key], equal_nan=True), key


@pytest.mark.parametrize("override", [{"expansion_valve": {"kind": "orifice"}},
                                      {"refrigerant": {"fluid": "R1234yf"}}])
def test_variants_run_sc03_in_band(override):
    cfg = from_mapping(PlantConfig, override)
    from plant.baseline import BaselineController
    traj = closed_loop(VehiclePlant(cfg), BaselineController(cfg.baseline), sc03(), 596)
    m = metrics(traj)
    assert 600 <= m["energy_total_kj"] <= 2000
    assert m["pulldown_time_s"] < 150
    assert abs(m["energy_closure_error"]) < 0.02


def test_soak_heats_the_cabin():
    plant = VehiclePlant(PlantConfig())
    t_air, t_int = plant.soaked_cabin()
    assert t_int > t_air > plant.t_amb + 5.0


def stepped(overlay, commands, speed=15.0, seconds=300):
    """Hold ``commands`` at constant speed; per second: state at step end and the step record."""
    plant = VehiclePlant(from_mapping(PlantConfig, overlay))
    plant.reset()
    states, records = [], []
    for _ in range(seconds):
        plant.measure(speed)
        records.append(plant.advance(commands, speed))
        states.append(list(plant.state))
    return np.array(states), records


MECHANICAL = {"displacement_control": {"regulated": "suction_pressure"}}


def test_mechanical_compressor_holds_its_suction_setpoint():
    setpoint = PlantConfig().displacement_control.suction_pressure_setpoint_kpa
    d_min = PlantConfig().compressor.min_displacement_fraction
    for speed in (5.0, 15.0):
        states, _ = stepped(MECHANICAL, Commands(1, 0.5, 1.0), speed)
        late = states[120:]  # after pull-down
        stroking = late[(late[:, DISP] > d_min + 0.01) & (late[:, DISP] < 0.99)]
        assert len(stroking) > 0.9 * len(late)
        assert stroking[:, P_E].mean() == pytest.approx(setpoint, abs=3.0)


def test_frost_protection_cycles_the_clutch_and_keeps_the_coil_above_release():
    # Low-load stand-in: a suction set-point of 200 kPa (T_sat ~ -10 degC) would frost the coil.
    overlay = {"displacement_control": {"regulated": "suction_pressure",
                                        "suction_pressure_setpoint_kpa": 200.0},
               "frost_protection": {"enabled": True}}
    frost = from_mapping(PlantConfig, overlay).frost_protection
    states, records = stepped(overlay, Commands(1, 0.5, 1.0), seconds=300)
    applied = np.array([r.clutch_applied for r in records])
    assert np.count_nonzero(np.diff(applied)) >= 10  # it cycles, and clutch_applied shows it
    assert set(applied) == {0.0, 1.0}
    assert (states[:, TW_E] - KELVIN).min() > frost.release_below_c - 0.5
    assert np.all(applied[states[:, FROST_CUTOUT] == 1.0] == 0.0)
    # Without the switch the same plant runs the coil below freezing.
    states_off, _ = stepped({"displacement_control": overlay["displacement_control"]},
                            Commands(1, 0.5, 1.0), seconds=300)
    assert (states_off[:, TW_E] - KELVIN).min() < 0.0


def settled(overlay, offset_k):
    states, records = stepped(overlay, Commands(1, 0.5, 1.0, offset_k))
    tail = slice(200, None)
    return (np.mean([r.evaporator_air_out_k for r in records[tail]]),
            states[tail, P_E].mean(), np.mean([r.compressor_power_w for r in records[tail]]))


@pytest.mark.parametrize("overlay", [{}, MECHANICAL], ids=["outlet_air", "suction_pressure"])
def test_setpoint_offset_warms_the_air_raises_suction_and_saves_energy(overlay):
    air0, p_e0, w0 = settled(overlay, 0.0)
    air3, p_e3, w3 = settled(overlay, 3.0)
    assert air3 > air0 + 1.0
    assert p_e3 > p_e0 + 10.0
    assert w3 < w0
    if not overlay:  # outlet-air control holds T_ref + offset
        assert air3 - air0 == pytest.approx(3.0, abs=0.3)


def test_frost_thresholds_must_leave_hysteresis():
    with pytest.raises(ConfigError, match="frost_protection.engage_above_c"):
        from_mapping(PlantConfig, {"frost_protection": {"release_below_c": 3.0, "engage_above_c": 2.0}})


def test_commands_keep_their_positional_fields_and_default_to_no_shift():
    u = Commands(1, 0.4, 0.7)
    assert (u.clutch_command, u.fan_speed_command, u.ags_command) == (1, 0.4, 0.7)
    assert u.displacement_setpoint_offset_k == 0.0


def test_compiled_evaluation_names_every_signal_and_joins_the_components():
    """plant.kernel.evaluate writes every signal it names, and its balances are the components':
    the condenser's mass rate is compressor flow minus valve flow, the fan power is the front
    end's at the present fan speed and AGS opening."""
    from plant.front_end import front_end_flow
    from plant.kernel import SIGNAL_FIELDS
    plant = VehiclePlant(from_mapping(PlantConfig, MECHANICAL))
    plant.reset()
    for _ in range(30):
        plant.advance(Commands(1, 0.5, 1.0), 10.0)
    signals = plant.signals(10.0)
    assert set(signals) == set(SIGNAL_FIELDS) - {"status_value"}
    assert all(math.isfinite(v) for v in signals.values())
    assert signals["condenser_mass_rate_kg_per_s"] == pytest.approx(
        signals["refrigerant_flow_kg_per_s"] - signals["valve_flow_kg_per_s"], rel=1e-12)
    at = plant.conditions(10.0)
    q_c, fan_w, drag_w = front_end_flow(plant.front_end.parameters, plant.state[FAN], plant.state[AGS],
                                        10.0, at.closed_off_flow_m3_per_s, at.drag_power_per_cd_w)
    assert (signals["condenser_air_flow_m3_per_s"], signals["fan_power_w"], signals["drag_power_w"]) == (q_c, fan_w, drag_w)


def test_frost_releases_are_counted_apart_from_high_pressure_cutouts():
    from study.analyses.plant_map import HoldCommands
    overlay = {"displacement_control": {"regulated": "suction_pressure",
                                        "suction_pressure_setpoint_kpa": 200.0},
               "frost_protection": {"enabled": True}}
    traj = closed_loop(VehiclePlant(from_mapping(PlantConfig, overlay)), HoldCommands(1, 0.5, 1.0),
                       constant_cycle(10.0, 300), 300)
    m = metrics(traj)
    assert m["frost_cutouts"] >= 5 and m["high_pressure_cutouts"] == 0
    assert m["clutch_changes"] >= 2 * m["frost_cutouts"] - 1


def test_step_conditions_follow_the_gear_schedule_and_the_front_end_physics():
    """plant.kernel.conditions: the engine turns at idle when stopped and never below it, the
    compressor at the pulley ratio; each upshift speed drops the engine speed; the engaged
    compressor's drag is friction torque x speed plus the coil; the condenser face air cools
    toward ambient with speed; the drag power per unit Delta C_d is 1/2 rho_a A_fr v^3."""
    config = from_mapping(PlantConfig, {})
    plant = VehiclePlant(config)
    pt, cm = config.powertrain, config.compressor
    stopped = plant.conditions(0.0)
    assert stopped.compressor_speed_rpm == pytest.approx(pt.idle_speed_rpm * pt.compressor_pulley_ratio)
    assert stopped.drag_power_per_cd_w == 0.0
    for shift in pt.shift_speeds_mps:
        below, above = plant.conditions(shift - 1e-6), plant.conditions(shift)
        assert above.compressor_speed_rpm < below.compressor_speed_rpm   # the next gear is taller
    speeds = np.linspace(0.0, 35.0, 141)
    at = [plant.conditions(v) for v in speeds]
    assert min(c.compressor_speed_rpm for c in at) >= pt.idle_speed_rpm * pt.compressor_pulley_ratio - 1e-9
    for v, c in zip(speeds, at):
        assert c.speed_mps == v
        assert c.compressor_parasitic_w == pytest.approx(
            cm.min_stroke_drag_torque_n_m * c.compressor_speed_rpm * 2 * math.pi / 60 + cm.clutch_coil_power_w)
        assert c.drag_power_per_cd_w == pytest.approx(
            0.5 * plant.front_end.ambient_density_kg_per_m3 * plant.front_end.frontal_area_m2 * v ** 3, rel=1e-12)
    faces = [c.condenser_air_in_k for c in at]
    assert all(b < a for a, b in zip(faces, faces[1:])) and faces[-1] > plant.t_amb
    assert plant.conditions(0.0).condenser_air_in_k == pytest.approx(
        plant.t_amb + config.condenser.underhood_recirculation_rise_k)


def test_kernel_records_are_the_interface_records_field_for_field():
    """plant.kernel.measure and advance write Measurements and StepRecord in their field order
    (VehiclePlant builds both straight from the arrays)."""
    from plant import kernel
    from plant.interface import Measurements, StepRecord
    assert kernel.MEASUREMENT_FIELDS == Measurements._fields
    assert kernel.RECORD_FIELDS == StepRecord._fields
