"""The speed preview of the structured model (``horizon.speed_preview``): the previewed speeds
and the compressor-speed map enter the rollouts step by step, the compiled step is the staged
one, the map is identified from what a controller measures and is checked when it loads."""

import dataclasses

import numpy as np
import pytest

from mpc.parameters import MPCConfig
from mpc.rollout import RolloutStart, clutch_switch_effect, move_effects, rollout, rollout_start
from mpc.structured_model import StructuredModel
from plant.configuration import ConfigError, from_mapping
from study.config import ResolvedConfig, load_config

#: A compressor-speed map [m/s -> rpm]: idle at standstill, first gear, then a taller one.
MAP = {"compressor_speed_map_vehicle_speeds_mps": (0.0, 3.0, 8.0, 20.0),
       "compressor_speed_map_rpm": (975.0, 2000.0, 1800.0, 2400.0)}


def structured(regulated="outlet_air", **model):
    cfg = MPCConfig()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, structure="plant",
                                                              displacement_regulated=regulated, **model))


def a_start(model, rng):
    """A rollout start at a random state of the structured model, theta and mu at random."""
    theta = np.array([rng.uniform(0.02, 0.06), rng.uniform(0.05, 0.15), rng.uniform(300, 320),
                      rng.uniform(290, 320), rng.uniform(4.1e5, 4.6e5), rng.uniform(0.0, 2.0),
                      rng.uniform(3.95e5, 4.2e5)])
    p_meas, wall = rng.uniform(250, 350), rng.uniform(275, 290)
    x0 = np.array([rng.uniform(1000, 1800), p_meas, wall, wall + rng.uniform(-1, 1), rng.uniform(0.1, 0.9)])
    mu = rng.uniform(0.02, 0.1)
    return RolloutStart(x0, None, rng.normal(size=2), (model.parameters, model.fit_table, theta, mu, p_meas))


@pytest.mark.parametrize("regulated", ["outlet_air", "suction_pressure"])
def test_a_previewed_rollout_is_euler_over_evaluate_with_each_steps_speed_and_flow(regulated):
    """Step i of a previewed rollout integrates f at theta with v = speeds[i] and the flow per
    unit stroke mu x flow_scales[i] (the parasitic follows, at that speed): the compiled rollout
    is the interpreted Euler loop over evaluate with those, to the bit, across a drive-off."""
    model = StructuredModel(structured(regulated, **MAP), "R134a", 277.15)
    rng = np.random.default_rng(4)
    for _ in range(4):
        start = a_start(model, rng)
        _p, _fits, theta, mu, p_meas = start.compiled
        n = 40
        commands = np.tile([1.0, rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(0, 1)], (n, 1))
        commands[25:, 0] = 0.0
        start.speeds = np.concatenate([np.zeros(5), np.linspace(0.5, 15.0, 20), np.full(15, 15.0)])
        start.flow_scales = model.flow_scales(start.speeds, 0.0)
        states, outputs = rollout(start, commands, 1.0)
        x = start.x0.copy()
        for i in range(n):
            at = theta.copy()
            at[5] = start.speeds[i]
            for _ in range(5):   # 0.2-s sub-steps of a 1-s step
                x = x + 0.2 * model.evaluate(x, commands[i], at, mu * start.flow_scales[i], p_meas).f
            np.testing.assert_array_equal(states[i], x)
            np.testing.assert_array_equal(
                outputs[i], model.evaluate(x, commands[i], at, mu * start.flow_scales[i], p_meas).g + start.output_bias)
        held = rollout(dataclasses.replace(start, speeds=np.zeros(0), flow_scales=np.zeros(0)), commands, 1.0)
        assert np.max(np.abs(held[1][:25, 1] - outputs[:25, 1])) > 100.0   # the drive-off moves the power


def test_previewing_the_measured_speed_is_the_held_rollout():
    model = StructuredModel(structured(**MAP), "R134a", 277.15)
    start = a_start(model, np.random.default_rng(8))
    commands = np.tile([1.0, 0.5, 0.5, 0.0], (30, 1))
    commands[10:, 0] = 0.0
    held = rollout(start, commands, 1.0)
    v = start.compiled[2][5]
    previewed = rollout(dataclasses.replace(start, speeds=np.full(30, v),
                                            flow_scales=model.flow_scales(np.full(30, v), v)), commands, 1.0)
    np.testing.assert_array_equal(held[0], previewed[0])
    np.testing.assert_array_equal(held[1], previewed[1])
    short = dataclasses.replace(start, speeds=np.full(10, v), flow_scales=np.ones(10))
    with pytest.raises(ValueError, match="needs 30 speeds"):
        rollout(short, commands, 1.0)
    with pytest.raises(ValueError, match="needs 30 speeds"):   # the moves' effects read the same preview
        move_effects(short, commands, 1.0, np.array([1]), np.array([0]))


def test_flow_scales_are_the_map_at_each_speed_over_the_map_at_the_measured_one():
    model = StructuredModel(structured(**MAP), "R134a", 277.15)
    np.testing.assert_allclose(model.flow_scales(np.array([0.0, 3.0, 5.5, 30.0]), 0.0),
                               [1.0, 2000 / 975, 1900 / 975, 2400 / 975], rtol=1e-12)
    assert model.flow_scales(np.array([8.0]), 8.0)[0] == 1.0
    empty = StructuredModel(structured(), "R134a", 277.15)
    np.testing.assert_array_equal(empty.flow_scales(np.array([0.0, 20.0]), 0.0), [1.0, 1.0])


@pytest.mark.parametrize("table, message", [
    ({"compressor_speed_map_vehicle_speeds_mps": [0.0, 5.0], "compressor_speed_map_rpm": [900.0]},
     "must have the same length"),
    ({"compressor_speed_map_vehicle_speeds_mps": [0.0, 5.0, 5.0], "compressor_speed_map_rpm": [900.0, 1.0e3, 2.0e3]},
     "must increase"),
    ({"compressor_speed_map_vehicle_speeds_mps": [0.0], "compressor_speed_map_rpm": [0.0]}, "compressor_speed_map_rpm"),
])
def test_a_bad_compressor_speed_map_is_refused_naming_its_key(table, message):
    with pytest.raises(ConfigError, match=message):
        from_mapping(MPCConfig, {"model": table}, file="mpc.toml")


def test_the_compiled_previewed_step_is_the_staged_one():
    """QPBuilder.build_rollout with the previewed speeds and flow scales (the controller's one
    compiled call) gives, bit for bit, the QP of the staged path: rollout_start, the previewed
    free and switched-clutch rollouts, then build() with no linear speed term; and the controller
    previews the cycle's speeds from its measured time."""
    from mpc.controller import SLMPCController
    from mpc.qp import discretize
    from plant.baseline import BaselineController
    from plant.vehicle import VehiclePlant
    from study.analyses.prediction_errors import Recorder
    from study.loop.closed_loop import closed_loop
    cfg = ResolvedConfig()
    plant = cfg.plants["external"]
    recorder = Recorder(BaselineController(plant.baseline))
    closed_loop(VehiclePlant(plant), recorder, cfg.cycle, 120)
    mpc = cfg.mpc_for("external")
    mpc = dataclasses.replace(mpc, horizon=dataclasses.replace(mpc.horizon, speed_preview=True))
    assert mpc.model.compressor_speed_map_rpm   # the shipped identified model has a map
    speeds = cfg.cycle.per_second(400)
    ctl = SLMPCController(mpc, scenario="full-setpoint", clutch="relaxed", reference_c=4.0,
                          refrigerant=plant.refrigerant.fluid, baseline_logic=plant.baseline,
                          preview_speeds_mps=speeds)
    rng = np.random.default_rng(6)
    h, n_p = mpc.horizon, ctl.layout.prediction_steps
    for m in recorder.measurements[::15]:
        u_op = np.array([float(rng.integers(0, 2)), rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(0, 1)])
        integrator = rng.uniform(0.05, 1.0)
        ahead = ctl.previewed_speeds(m)
        k = int(round(m.time_s))
        np.testing.assert_array_equal(ahead, speeds[k:k + n_p])
        np.testing.assert_allclose(ctl.speed_deviation(m), ahead - m.vehicle_speed_mps, rtol=0, atol=0)
        scales = ctl.model.flow_scales(ahead, m.vehicle_speed_mps)
        one, x_one = ctl.builder.build_rollout(ctl.model, np.array(m, dtype=float), integrator, u_op,
                                               ctl.reference_k, True, True, ahead, scales)
        start = rollout_start(ctl.model, m, integrator, u_op, False)
        lin = start.evaluate(start.x0, u_op)
        bias = (m.evaporator_air_out_k - lin.g[0], m.total_power_w - lin.g[1])
        a_d, b_d, d = discretize(lin, h.sample_time_s, h.discretization)
        start.output_bias, start.speeds, start.flow_scales = np.asarray(bias), ahead, scales
        held = np.tile(u_op, (n_p, 1))
        free = rollout(start, held, h.sample_time_s)
        effect = clutch_switch_effect(start, held, free, h.sample_time_s)
        other = ctl.builder.build(lin, start.x0, u_op, ctl.reference_k, a_d, b_d, d, bias, None, free, effect)
        np.testing.assert_array_equal(x_one, start.x0)
        for name in ("P", "q", "A", "l", "u"):
            np.testing.assert_array_equal(getattr(one, name), getattr(other, name))


def test_the_map_enters_a_studys_identity_only_with_a_preview(tmp_path):
    """Without a speed preview nothing reads the compressor-speed map, so it is left out of the
    hash (study folders keep theirs); with one, a different map is a different study."""
    plain = load_config(None)
    assert plain.mpc_for("external").model.compressor_speed_map_rpm   # loaded all the same
    stripped = {p: {k: v for k, v in t.items() if not k.startswith("compressor_speed_map")}
                for p, t in plain.identified_models.items()}
    assert dataclasses.replace(plain, identified_models=stripped).hash() == plain.hash()
    (tmp_path / "mpc.toml").write_text("[horizon]\nspeed_preview = true\n")
    previewed = load_config(tmp_path)
    assert previewed.hash() != dataclasses.replace(previewed, identified_models=stripped).hash()
    assert plain.mpc_for("external").model.compressor_speed_map_rpm   # hashing left the tables whole
