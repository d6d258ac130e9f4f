"""The oracle bound: the SLMPC's cost with plant rollouts as the prediction."""

import dataclasses

import numpy as np
import pytest

from mpc.qp import objective
from plant.vehicle import VehiclePlant
from study.config import ResolvedConfig
from study.analyses.oracle import OracleController, oracle_run, realized_cost
from study.loop.build import make_controller, run_one


def short(seconds):
    cfg = ResolvedConfig()
    plant = dataclasses.replace(cfg.plant, simulation=dataclasses.replace(cfg.plant.simulation, run_length_s=seconds))
    return dataclasses.replace(cfg, plants={"external": plant})


@pytest.mark.parametrize("scenario", ["clutch-only", "full", "full-setpoint"])
def test_the_oracle_never_does_worse_than_the_slmpc_on_its_own_cost(scenario):
    """At plant states along a run, the SLMPC's plan costs at least the oracle's under the
    oracle's (the plant's own) prediction."""
    cfg = short(200)
    plant = VehiclePlant(cfg.plant)
    speeds = cfg.cycle.per_second(200)
    slmpc, mine = make_controller(cfg, scenario), make_controller(cfg, scenario)
    oracle = OracleController(mine, plant, speeds)
    plant.reset()
    slmpc.reset()
    oracle.reset()
    checked = 0
    for k in range(150):
        m = plant.measure(speeds[k])
        before = None if slmpc.last_applied is None else slmpc.last_applied.copy()
        u, _ = slmpc.step(m)
        if k >= 60 and k % 30 == 0:   # after pull-down, a few states
            oracle.k = k
            mine.last_applied = before          # the same operating point as the SLMPC's
            qp, u_op = oracle.plan(m)
            mine.solver.load(qp)
            z_oracle = mine.solver.solve().z
            z_slmpc = slmpc.last_solution
            assert objective(qp, z_oracle) <= objective(qp, z_slmpc) + 1e-6 * max(1.0, abs(objective(qp, z_slmpc)))
            checked += 1
        plant.advance(u, speeds[k])
    assert checked == 3


def test_the_oracle_rolls_the_set_point_out_on_the_plant():
    """Full-setpoint's oracle predicts a set-point move by the plant's own response to it: the
    outlet air follows the shifted set-point up and the compressor draws less."""
    from plant.interface import Commands
    cfg = short(120)
    plant = VehiclePlant(cfg.plant)
    speeds = cfg.cycle.per_second(120)
    oracle = OracleController(make_controller(cfg, "full-setpoint"), plant, speeds)
    plant.reset()
    oracle.reset()
    for k in range(90):   # past pull-down
        plant.advance(Commands(1, 0.5, 1.0), speeds[k])
    oracle.k = 90
    held = np.tile([1.0, 0.5, 1.0, 0.0], (25, 1))
    raised = held.copy()
    raised[:, 3] = 0.5                        # half the set-point's range: +4.5 K
    state, now = list(plant.state), plant.time_s
    base, up = oracle._rollout(state, now, held), oracle._rollout(state, now, raised)
    assert up[-1, 0] > base[-1, 0] + 2.0
    assert up[:, 1].mean() < base[:, 1].mean() - 100.0


def test_oracle_run_and_realized_cost_are_consistent():
    cfg = short(20)
    traj = oracle_run(cfg, "full")
    assert traj.controller_name == "oracle full/relaxed" and len(traj.signals["time_s"]) == 20
    cost = realized_cost(cfg, traj)
    assert np.isfinite(cost) and cost > 0
    assert realized_cost(cfg, traj, {"k_w": 0.0, "k_dpic": 0.0}) < cost
    # Without K_Tair and K_dpi_c every remaining term (energy, fan and AGS moves) is K_W times
    # something, the moves per unit of K_W as the QP counts them: the cost is linear in K_W.
    only_k_w = lambda k_w: realized_cost(cfg, traj, {"k_tair": 0.0, "k_dpic": 0.0, "k_w": k_w})  # noqa: E731
    assert only_k_w(20.0) == pytest.approx(2.0 * only_k_w(10.0), rel=1e-12)


def test_realized_cost_prices_set_point_moves_at_the_scenario_s_weights():
    """A full-setpoint run's cost counts its set-point moves at K_ds per unit of K_W, as the QP
    does, and takes full-setpoint's default K_Tair (weights.k_tair_with_setpoint)."""
    cfg = short(30)
    traj = run_one(cfg, "full-setpoint")
    moved = dataclasses.replace(traj, signals={**traj.signals})
    offset = np.zeros_like(traj.signals["setpoint_offset_command_k"])
    offset[10:20] = 4.5                       # up half the range and back: two moves of 0.5
    moved.signals["setpoint_offset_command_k"] = offset
    flat = dataclasses.replace(traj, signals={**traj.signals, "setpoint_offset_command_k": 0.0 * offset})
    w = cfg.mpc.weights
    assert w.for_scenario("full-setpoint").k_tair == w.k_tair_with_setpoint != w.k_tair
    assert w.for_scenario("full") is w
    assert make_controller(cfg, "full-setpoint").config.weights.k_tair == w.k_tair_with_setpoint
    assert make_controller(cfg, "full-setpoint", parameters={"k_tair": 7.0}).config.weights.k_tair == 7.0
    assert make_controller(cfg, "full").config.weights.k_tair == w.k_tair
    k_w = 2.5 * w.move_weight_reference_k_w          # the set-point's move weight counts per K_W
    extra = (realized_cost(cfg, moved, {"k_w": k_w}, scenario="full-setpoint")
             - realized_cost(cfg, flat, {"k_w": k_w}, scenario="full-setpoint"))
    assert extra == pytest.approx(w.k_dsetpoint * 2.5 * 2 * 0.5 ** 2, rel=1e-9)
    tracking = realized_cost(cfg, flat, {"k_w": 0.0, "k_dpic": 0.0}, scenario="full-setpoint")
    assert tracking == pytest.approx(w.k_tair_with_setpoint / w.k_tair
                                     * realized_cost(cfg, flat, {"k_w": 0.0, "k_dpic": 0.0}, scenario="full"), rel=1e-12)


def test_oracle_command_prints_both_and_refuses_a_run_past_the_cycle():
    from typer.testing import CliRunner
    from study.cli import app
    runner = CliRunner()
    result = runner.invoke(app, ["oracle", "--controller", "clutch-only", "--run-length", "15"])
    assert result.exit_code == 0, result.output
    assert "SLMPC" in result.output and "oracle" in result.output and "realized cost" in result.output
    result = runner.invoke(app, ["oracle", "--run-length", "700"])
    assert result.exit_code == 2 and "--run-length = 700 s runs past the end" in result.output


def test_the_oracle_prices_clutch_patterns_by_the_plants_own_rollouts():
    """clutch = "patterns" in the oracle: each decision is the cheapest pattern under the plant's
    own rollouts (it declutches at a large K_W, keeps the dwell), and an unknown treatment is
    refused."""
    cfg = short(120)
    traj = oracle_run(cfg, "full", {"k_w": 400.0}, clutch="patterns")
    clutch = np.asarray(traj.signals["clutch_command"])
    changes = np.flatnonzero(np.diff(clutch)) + 1
    assert len(changes) >= 1 and clutch.min() == 0
    assert np.all(np.diff(changes) >= cfg.mpc.clutch_patterns.dwell_s)
    with pytest.raises(ValueError, match="'relaxed' or 'patterns'"):
        oracle_run(cfg, "full", clutch="exact")
