"""``horizon.move_response = "rollout"``: each continuous input's move takes its effect along the
predicted trajectory, the tangent of the free rollout, in the compiled step as in the staged
one."""

import dataclasses

import numpy as np
import pytest

from mpc.controller import SLMPCController
from mpc.layout import CLUTCH, SETPOINT
from mpc.parameters import MPCConfig
from mpc.qp import discretize
from mpc.rollout import clutch_switch_effect, move_effects, rollout, rollout_start
from plant.configuration import ConfigError, from_mapping
from study.config import ResolvedConfig, load_config


def baseline_measurements(seconds=120, preset="external"):
    from plant.baseline import BaselineController
    from plant.vehicle import VehiclePlant
    from study.analyses.prediction_errors import Recorder
    from study.loop.closed_loop import closed_loop
    cfg = ResolvedConfig() if preset == "external" else load_config(None, preset=preset)
    plant = cfg.plants[preset]
    recorder = Recorder(BaselineController(plant.baseline))
    closed_loop(VehiclePlant(plant), recorder, cfg.cycle, seconds)
    return cfg, plant, recorder.measurements


def rolled(mpc: MPCConfig, **horizon) -> MPCConfig:
    return dataclasses.replace(mpc, horizon=dataclasses.replace(mpc.horizon, move_response="rollout", **horizon))


@pytest.mark.parametrize("start_s", [120, 190])
def test_each_moves_effect_is_the_models_sensitivity_along_the_rollout(start_s):
    """Each move's effect (the sensitivity along the free rollout, backward-Euler sub-steps)
    against the continuous model's: finite differences (1e-3) of rollouts at 0.02-s sub-steps,
    across SC03's stops and drive-offs previewed (external). Within 10 % of the effect's largest
    value (measured: 2-5 %, where the 0.2-s rollouts' own finite difference is 3-12 % off), 0
    before the move."""
    from mpc.structured_model import StructuredModel
    cfg, plant, measurements = baseline_measurements(200)
    model = StructuredModel(cfg.mpc_for("external"), plant.refrigerant.fluid, 277.15)
    speeds = cfg.cycle.per_second(400)
    m, u_op = measurements[start_s], np.array([1.0, 0.4, 0.6, 0.3])
    start = rollout_start(model, m, 0.5, u_op, True)
    start.speeds = speeds[start_s:start_s + 60]
    start.flow_scales = model.flow_scales(start.speeds, m.vehicle_speed_mps)
    held = np.tile(u_op, (60, 1))
    inputs, times = np.array([1, 2, 3, 3]), np.array([0, 4, 0, 15])
    effects = move_effects(start, held, 1.0, inputs, times)
    fine = rollout(start, held, 1.0, substep_s=0.02)
    for (states, outputs), k, t in zip(effects, inputs, times):
        raised = held.copy()
        raised[t:, k] += 1e-3
        moved = rollout(start, raised, 1.0, substep_s=0.02)
        reference = (moved[1] - fine[1]) / 1e-3
        scale = np.abs(reference).max(axis=0)
        assert (np.abs(outputs - reference).max(axis=0) <= 0.1 * scale + 1e-9).all(), (k, t)
        assert not states[:t].any() and not outputs[:t].any()
        assert np.abs(outputs).max() > 0.0


def test_the_sensitivity_stays_bounded_where_the_rollout_chatters():
    """On mechanical (suction-pressure displacement control) at 170 s of SC03 the 0.2-s Euler
    rollout chatters between the stroke's clamps. There forward-Euler sensitivities grew to
    2.6e12 W per unit set-point, and a 0.01 finite difference of the rollouts gives 1e6-7e6 W per
    unit input, 400-3400 times the continuous model's (0.02-s rollouts: 1.9-2.7 kW). The
    backward-Euler sensitivity stays finite and under 1e5 W per unit input; it is still 2.5-22
    times the continuous model's there (docs/controllers.md 'Move response')."""
    from mpc.structured_model import StructuredModel
    cfg, plant, measurements = baseline_measurements(200, "mechanical")
    model = StructuredModel(cfg.mpc_for("mechanical"), plant.refrigerant.fluid, 277.15)
    m, u_op = measurements[170], np.array([1.0, 0.4, 0.6, 0.3])
    start = rollout_start(model, m, 0.5, u_op, True)
    effects = move_effects(start, np.tile(u_op, (60, 1)), 1.0, np.array([1, 2, 3]), np.array([0, 0, 0]))
    for _, outputs in effects:
        assert np.isfinite(outputs).all() and np.abs(outputs[:, 1]).max() < 1e5


@pytest.mark.parametrize("scenario, preview", [("full", False), ("full-setpoint", False), ("full-setpoint", True)])
def test_the_compiled_step_with_move_rollouts_is_the_staged_one(scenario, preview):
    """QPBuilder.build_rollout with the moves' rollouts gives, bit for bit, the QP of the staged
    path (rollout_start, the free, switched-clutch and moved rollouts, build()); each continuous
    input's move columns are its rollout's effect, 0 before the move's step, and the clutch's
    columns are the switched rollout's as before."""
    cfg, plant, measurements = baseline_measurements()
    mpc = rolled(cfg.mpc_for("external"), speed_preview=preview)
    speeds = cfg.cycle.per_second(400)
    ctl = SLMPCController(mpc, scenario=scenario, clutch="relaxed", reference_c=4.0,
                          refrigerant=plant.refrigerant.fluid, baseline_logic=plant.baseline,
                          preview_speeds_mps=speeds if preview else None)
    b, lay, h = ctl.builder, ctl.layout, mpc.horizon
    continuous = [k for k in lay.inputs if k != CLUTCH]
    assert len(b.move_columns) == len(continuous) * len(lay.move_times)
    rng = np.random.default_rng(11)
    for m in measurements[::20]:
        u_op = np.array([float(rng.integers(0, 2)), rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(0, 1)])
        integrator = rng.uniform(0.05, 1.0)
        ahead = ctl.previewed_speeds(m)
        scales = None if ahead is None else ctl.model.flow_scales(ahead, m.vehicle_speed_mps)
        one, x_one = b.build_rollout(ctl.model, np.array(m, dtype=float), integrator, u_op, ctl.reference_k,
                                     True, True, ahead, scales)
        start = rollout_start(ctl.model, m, integrator, u_op, False)
        lin = start.evaluate(start.x0, u_op)
        bias = (m.evaporator_air_out_k - lin.g[0], m.total_power_w - lin.g[1])
        a_d, b_d, d = discretize(lin, h.sample_time_s, h.discretization)
        start.output_bias = np.asarray(bias)
        if ahead is not None:
            start.speeds, start.flow_scales = ahead, scales
        held = np.tile(u_op, (lay.prediction_steps, 1))
        free = rollout(start, held, h.sample_time_s)
        effects = move_effects(start, held, h.sample_time_s, b.move_inputs, b.move_times)
        other = b.build(lin, start.x0, u_op, ctl.reference_k, a_d, b_d, d, bias, None, free,
                        clutch_switch_effect(start, held, free, h.sample_time_s), effects)
        np.testing.assert_array_equal(x_one, start.x0)
        for name in ("P", "q", "A", "l", "u"):
            np.testing.assert_array_equal(getattr(one, name), getattr(other, name))
        for (states, outputs), t in zip(effects, b.move_times):
            assert not states[:t].any() and not outputs[:t].any()   # nothing before the move
        j = list(zip(b.move_inputs, b.move_times)).index((1, 0))
        assert np.abs(effects[j][1][:, 1]).max() > 0.0   # the fan's first move: at least its own power


def test_the_set_point_moves_effect_follows_the_trajectory_not_step_k():
    """At a stop before a drive-off, with the speeds previewed, a set-point raise saves more
    power once the car moves than the linearization at the stop says: the compressor turns
    faster then (the map's flow per unit stroke), and its stroke is what the raise takes away."""
    from mpc.structured_model import StructuredModel
    cfg, plant, measurements = baseline_measurements(200)
    speeds = cfg.cycle.per_second(400)
    stop = next(k for k in range(150, 190) if speeds[k] == 0.0 and speeds[k + 30] > 8.0)
    model = StructuredModel(cfg.mpc_for("external"), plant.refrigerant.fluid, 277.15)
    m, u_op = measurements[stop], np.array([1.0, 0.5, 0.5, 0.2])
    start = rollout_start(model, m, 0.5, u_op, True)
    start.speeds = speeds[stop:stop + 60]
    start.flow_scales = model.flow_scales(start.speeds, m.vehicle_speed_mps)
    held = np.tile(u_op, (60, 1))
    _, effect = move_effects(start, held, 1.0, np.array([SETPOINT]), np.array([0]))[0]
    lin = start.evaluate(start.x0, u_op)
    a_d, b_d, _ = discretize(lin, 1.0, "zoh")
    dx, linear = np.zeros(len(start.x0)), []
    for _ in range(60):
        dx = a_d @ dx + b_d[:, SETPOINT]
        linear.append(lin.C[1] @ dx + lin.D[1, SETPOINT])
    assert effect[45, 1] < 1.3 * linear[45] < 0.0, (effect[45, 1], linear[45])   # measured: 1.44x


def test_move_response_rollout_needs_the_nonlinear_free_response():
    with pytest.raises(ConfigError, match="move_response"):
        from_mapping(MPCConfig, {"horizon": {"move_response": "rollout", "free_response": "linear",
                                             "clutch_response": "linear"}}, file="mpc.toml")


def test_the_preview_configuration_previews_along_the_trajectory(tmp_path):
    """configs/preview: the speeds previewed and every move's effect from its own rollout; a
    short full-setpoint run on it solves every QP and records the configuration it ran with."""
    import json
    from pathlib import Path
    from typer.testing import CliRunner
    from study.cli import app
    folder = Path(__file__).resolve().parents[1] / "configs" / "preview"
    horizon = load_config(folder).mpc.horizon
    assert horizon.speed_preview and horizon.move_response == "rollout"
    (tmp_path / "plant.toml").write_text("[simulation]\nrun_length_s = 90.0\n")
    for name in ("mpc.toml",):
        (tmp_path / name).write_text((folder / name).read_text())
    result = CliRunner().invoke(app, ["simulate", "--controller", "full-setpoint", "--config", str(tmp_path), "--json"])
    assert result.exit_code == 0, result.output
    metrics = json.loads(result.output[result.output.index("{"):])
    assert metrics["qp_failures"] == 0 and metrics["run_length_s"] == 90.0
    assert metrics["configuration"]["mpc"]["horizon"]["move_response"] == "rollout"


def test_the_paper_model_refuses_the_move_response():
    """The moves' effect along the rollout is the structured model's sensitivity: the paper's
    2-state model with move_response = "rollout" is refused when its controller is built."""
    cfg, plant, _ = baseline_measurements(1)
    mpc = rolled(cfg.mpc)
    mpc = dataclasses.replace(mpc, model=dataclasses.replace(mpc.model, structure="paper", identified=False))
    with pytest.raises(ValueError, match="structure = 'plant'"):
        SLMPCController(mpc, scenario="full", clutch="relaxed", reference_c=4.0,
                        refrigerant=plant.refrigerant.fluid, baseline_logic=plant.baseline)
