"""The equal-comfort bound: the least-energy schedule at a comfort level, on the plant."""

import dataclasses

import numpy as np
import pytest

from plant.vehicle import VehiclePlant
from study.analyses.bound import GRADIENT_STEP, ScheduleController, _Evaluator, equal_comfort_bound
from study.config import ResolvedConfig
from study.loop.build import run_one, score
from study.loop.closed_loop import closed_loop
from tests.cli_helpers import refused, runner
from study.cli import app


def short(seconds):
    cfg = ResolvedConfig()
    plant = dataclasses.replace(cfg.plant, simulation=dataclasses.replace(cfg.plant.simulation, run_length_s=seconds))
    return dataclasses.replace(cfg, plants={"external": plant})


def scheduled_run(cfg, inputs, schedule, block_s):
    controller = ScheduleController(cfg.plant.baseline, inputs, schedule, block_s,
                                    cfg.mpc.constraints.setpoint_offset_max_k)
    return score(cfg, closed_loop(VehiclePlant(cfg.plant), controller, cfg.cycle, cfg.run_length_s()))


def test_the_evaluator_and_its_restarted_blocks_give_the_closed_loops_metrics():
    """The search's values (a run restarted from a block's saved state included) are the study's
    metrics of the same schedule run as a closed loop."""
    cfg = short(150)
    inputs = ("setpoint", "fan", "ags")
    evaluator = _Evaluator(cfg, "external", inputs, 30)
    x = np.tile([0.2, -0.2, -0.3], evaluator.n_blocks)   # inside every input's range
    power, error, starts = evaluator._run(x, 0, evaluator.start)
    m = scheduled_run(cfg, inputs, x.reshape(-1, 3), 30)
    values = evaluator.values(power, error)
    assert values[0] == pytest.approx(m["energy_total_kj"], rel=1e-12)
    assert np.sqrt(values[1:]) == pytest.approx([m["rmse_c"], m["rmse_settled_c"]], rel=1e-12)
    # a perturbation of block 3 run from that block's saved state = the whole perturbed run
    xp = x.copy()
    xp[9] += 0.2
    pj, ej, _ = evaluator._run(xp, 90, starts[3])
    whole = evaluator.values(*evaluator._run(xp, 0, evaluator.start)[:2])
    restarted = evaluator.values(np.concatenate([power[:90], pj]), np.concatenate([error[:90], ej]))
    np.testing.assert_allclose(restarted, whole, rtol=1e-12)
    # its gradient: each column the forward difference of whole runs, though run from the block
    _, grad = evaluator(x)
    for j in (0, 4, 8, 13):
        xp = x.copy()
        xp[j] += GRADIENT_STEP
        np.testing.assert_allclose(grad[j], (evaluator.evaluate(xp) - values) / GRADIENT_STEP, rtol=1e-9, atol=1e-12)


def test_the_bound_meets_the_comfort_level_and_beats_every_constant_shift_that_does():
    """At the baseline's comfort the schedule found uses no more energy than the baseline, nor
    than any constant set-point shift (a schedule the search could have returned) at that comfort."""
    cfg = short(150)
    result = equal_comfort_bound(cfg, ("setpoint",), 30, outer_iterations=4)
    assert result.feasible
    assert result.metrics["energy_total_kj"] <= result.baseline["energy_total_kj"]
    assert result.saving > 0.005   # the cold dip after the first drive-off is there to take
    constant = []
    for offset in np.linspace(0.0, 0.3, 7):
        m = scheduled_run(cfg, ("setpoint",), np.full((5, 1), offset), 30)
        if m["rmse_c"] <= result.limits_c[0] and m["rmse_settled_c"] <= result.limits_c[1]:
            constant.append(m["energy_total_kj"])
    assert constant   # offset 0 is the baseline
    assert result.metrics["energy_total_kj"] <= min(constant)
    # a budget loosens the comfort level and the bound uses less
    looser = equal_comfort_bound(cfg, ("setpoint",), 30, budget_k=0.25, outer_iterations=4)
    assert looser.limits_c == pytest.approx(np.array(result.limits_c) + 0.25)
    assert looser.feasible and looser.metrics["energy_total_kj"] < result.metrics["energy_total_kj"]


def test_acstudy_bound_prints_the_bound_and_refuses_bad_input(tmp_path):
    out = tmp_path / "bound.csv"
    result = runner.invoke(app, ["bound", "--run-length", "100", "--block-s", "50", "--iterations", "2",
                                 "--output", str(out)])
    assert result.exit_code == 0, result.output
    assert "saving" in result.stdout and "iteration 1/2" in result.stderr
    assert out.read_text().startswith("time_s,")
    refused(["bound", "--inputs", "clutch"], "--inputs 'clutch'", "setpoint, fan, ags")
    refused(["bound", "--inputs", "fan,fan"], "--inputs 'fan,fan'")
    refused(["bound", "--plant", "fmu:x.fmu"], "bound")
    refused(["bound", "--run-length", "100", "--block-s", "200"], "block length 200 s", "run length (100 s)")
    refused(["bound", "--run-length", "60", "--inputs", "fan"], "the run ends at 60 s", "study.settled_from_s = 60 s",
            "--run-length")
