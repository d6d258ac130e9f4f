"""The oracle bound: the SLMPC's cost with plant rollouts as the prediction."""

import dataclasses
import math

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
    """A full-setpoint run's cost counts its set-point moves at K_ds per unit of K_Tair (or of
    K_W), as the QP does, and takes full-setpoint's default K_Tair (weights.k_tair_with_setpoint)."""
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
    k_w = 2.5 * w.move_weight_reference_k_w
    assert w.setpoint_move_weight_reference_k_tair == 300.0   # the default: per K_Tair, as in the QP
    extra = (realized_cost(cfg, moved, {"k_w": k_w, "k_tair": 60.0}, scenario="full-setpoint")
             - realized_cost(cfg, flat, {"k_w": k_w, "k_tair": 60.0}, scenario="full-setpoint"))
    assert extra == pytest.approx(w.k_dsetpoint * 0.2 * 2 * 0.5 ** 2, rel=1e-9)
    per_k_w = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, weights=dataclasses.replace(
        w, setpoint_move_weight_reference_k_tair=0.0)))   # or per K_W, as the fan's
    extra = (realized_cost(per_k_w, moved, {"k_w": k_w}, scenario="full-setpoint")
             - realized_cost(per_k_w, flat, {"k_w": k_w}, scenario="full-setpoint"))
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


def test_a_rollout_that_leaves_the_plants_physics_is_a_failed_step_that_holds_the_last_input(monkeypatch):
    """Where a rollout of the plant's copy leaves its physics (an evaporator run dry), the oracle
    has no prediction: that step fails and holds the last commanded inputs, the plant's state is
    restored, and the run goes on; acstudy oracle says how many steps failed, and a closed loop
    whose own plant leaves its physics is one line and exit 1, not a traceback."""
    from typer.testing import CliRunner
    from plant.errors import NonPhysicalStateError
    from study.cli import app
    from study.loop.build import score
    import study.analyses.oracle as oracle
    rolled = oracle.OracleController._rollout

    def dry_at_step_5(self, start_state, start_time, inputs):
        if self.k == 5:
            self.plant.state[0] = -1.0       # the copy ends elsewhere: it must be restored
            raise NonPhysicalStateError("evaporator left the two-phase region: void fraction 1.000")
        return rolled(self, start_state, start_time, inputs)

    cfg = short(10)
    plain = oracle_run(cfg, "full")
    monkeypatch.setattr(oracle.OracleController, "_rollout", dry_at_step_5)
    traj = oracle_run(cfg, "full")
    failed = np.asarray(traj.signals["qp_failed"], dtype=bool)
    assert failed.tolist() == [k == 5 for k in range(len(failed))]
    assert "oracle rollout left the plant's physics" in str(traj.signals["solver_status"][5])
    commands = {name: np.asarray(traj.signals[name]) for name in ("fan_speed_command", "ags_command")}
    assert all(c[5] == c[4] for c in commands.values())   # held
    # the plant's state restored: up to the held step the run is the unbroken one, and after it
    # the held inputs (in the pull-down, the ones the plan would choose) leave the pressure within
    # a few kPa of it, not where the broken copy ended
    pressure, unbroken = (np.asarray(t.signals["condenser_pressure_kpa"]) for t in (traj, plain))
    assert np.array_equal(pressure[:6], unbroken[:6])
    assert np.abs(pressure - unbroken).max() < 20.0
    assert score(cfg, traj)["qp_failures"] == 1
    result = CliRunner().invoke(app, ["oracle", "--controller", "full", "--run-length", "10"])
    assert result.exit_code == 0, result.output
    assert "note: at 1 step(s) of the oracle run a rollout of the plant left its physics" in result.output

    def plant_leaves(*args, **kwargs):
        raise NonPhysicalStateError("evaporator left the two-phase region: void fraction 1.000")

    monkeypatch.setattr(oracle, "closed_loop", plant_leaves)
    result = CliRunner().invoke(app, ["oracle", "--controller", "full", "--run-length", "10"])
    assert result.exit_code == 1 and "error: the plant left its physics: evaporator left" in result.output
    assert "Traceback" not in result.output


def test_the_oracle_prices_clutch_patterns_by_the_plants_own_rollouts():
    """clutch = "patterns" in the oracle: each decision is the cheapest pattern under the plant's
    own rollouts (it declutches at a large K_W, keeps the dwell), and an unknown treatment is
    refused."""
    cfg = short(120)
    traj = oracle_run(cfg, "full", {"k_w": 400.0, "k_dpic": 100.0}, clutch="patterns")
    clutch = np.asarray(traj.signals["clutch_command"])
    changes = np.flatnonzero(np.diff(clutch)) + 1
    assert len(changes) >= 1 and clutch.min() == 0
    assert np.all(np.diff(changes) >= cfg.mpc.clutch_patterns.dwell_s)
    with pytest.raises(ValueError, match="'relaxed' or 'patterns'"):
        oracle_run(cfg, "full", clutch="exact")


def trial(k_tair, rmse, settled, energy=1000.0):
    return {"k_tair": k_tair, "rmse_c": rmse, "rmse_settled_c": settled, "energy_total_kj": energy,
            "clutch_changes_per_min": 0.0}


def test_the_comfort_search_brackets_then_trisects_in_log_k_tair():
    """From the start it steps down a decade a round while the comfort holds, up while it fails,
    then trisects the bracket; meeting means both RMSEs within the limits (1e-9 K slack)."""
    from study.analyses.oracle import BRACKET_FACTORS, ComfortSearch
    search = ComfortSearch(4.0, 1.0)
    assert search.next_k_tair(100.0, 1e6) == [100.0, 100.0 / BRACKET_FACTORS[0]]
    search.trials += [trial(100.0, 3.9, 0.9), trial(100.0 / 10 ** 0.5, 3.95, 1.0 + 5e-10)]
    assert not search.bracketed
    assert search.next_k_tair(100.0, 1e6) == pytest.approx([10.0 ** 1.5 / f for f in BRACKET_FACTORS])
    search.trials += [trial(10.0, 4.1, 0.9), trial(10.0 ** 0.5, 4.2, 1.1)]   # whole-cycle RMSE fails at 10
    assert search.bracketed
    assert search.next_k_tair(100.0, 1e6) == pytest.approx([10.0 ** (1 + 0.5 / 3), 10.0 ** (1 + 1.0 / 3)])
    failing = ComfortSearch(4.0, 1.0, [trial(1e5, 4.5, 0.9)])
    assert failing.next_k_tair(1e5, 1e6) == [1e5 * 10 ** 0.5, 1e6]   # up, within the weight's range
    assert ComfortSearch(4.0, 1.0, [trial(1e6, 4.5, 0.9)]).next_k_tair(1e6, 1e6) == []
    # a settled limit that is not finite (a run too short to settle) is not checked
    assert ComfortSearch(4.0, float("nan")).meets(trial(1.0, 3.0, float("nan")))


def test_the_comfort_search_keeps_the_least_energy_that_meets_the_comfort():
    from study.analyses.oracle import ComfortSearch
    search = ComfortSearch(4.0, 1.0, [trial(30.0, 3.9, 0.9, 1010.0), trial(20.0, 3.99, 0.95, 1002.0),
                                      trial(10.0, 4.2, 1.2, 990.0)])
    assert search.best["k_tair"] == 20.0
    assert ComfortSearch(3.0, 1.0, search.trials).best is None


@pytest.mark.cycle
def test_the_oracle_at_a_comfort_level_meets_it_with_less_energy_than_at_a_stricter_one():
    """On a short run: the search's best meets the limits, every trial is an oracle run at its
    K_Tair (the first the known one, not rerun), and a looser comfort costs no more energy."""
    from study.analyses.oracle import _oracle_metrics, oracle_at_comfort
    cfg = short(120)
    weights = {"k_tair": 10.0, "k_w": 10.0, "k_dpic": 100.0}
    known = _oracle_metrics(cfg, "full", weights, None, "relaxed")
    seen = []
    strict = oracle_at_comfort(cfg, "full", weights, (known["rmse_c"], known["rmse_settled_c"]), refinements=1,
                               workers=1, known=known, progress=lambda t, meets: seen.append((t, meets)))
    assert strict.trials[0] == known and seen[0] == (known, True)
    assert len(strict.trials) == len(seen) >= 3
    meeting = [t for t in strict.trials if strict.meets(t)]
    assert strict.best == min(meeting, key=lambda t: t["energy_total_kj"]) and strict.ended
    looser = oracle_at_comfort(cfg, "full", weights, (known["rmse_c"] + 0.5, known["rmse_settled_c"] + 0.5),
                               refinements=1, workers=1, known=known)
    assert looser.best["energy_total_kj"] <= strict.best["energy_total_kj"]
    again = _oracle_metrics(cfg, "full", {**weights, "k_tair": strict.trials[-1]["k_tair"]}, None, "relaxed")
    assert again == strict.trials[-1]


@pytest.mark.cycle
def test_oracle_match_comfort_prints_the_trail_and_the_oracle_beside_the_slmpc(tmp_path):
    """``acstudy oracle --match-comfort slmpc``: every trial a line, then the oracle's least
    energy at the SLMPC run's comfort and how the SLMPC's energy compares (it meets its own)."""
    import re
    from typer.testing import CliRunner
    from study.cli import app
    (tmp_path / "plant.toml").write_text("[simulation]\nrun_length_s = 60.0\n")
    result = CliRunner().invoke(app, ["oracle", "--match-comfort", "slmpc", "--workers", "1", "--config", str(tmp_path)])
    assert result.exit_code == 0, result.output
    trail = re.findall(r"^\s+[\d.e+]+\s+[\d.]+\s+[\d.]+\s+\S+\s+[\d.]+  (yes|no)$", result.output, re.M)
    assert len(trail) >= 4 and "yes" in trail
    oracle_kj = float(re.search(r"oracle at that comfort: ([\d.]+) kJ", result.output).group(1))
    slmpc_kj, gap = map(float, re.search(r"SLMPC at these weights: ([\d.]+) kJ .* it uses ([+-][\d.]+) % against",
                                         result.output).groups())
    assert gap == pytest.approx(100 * (slmpc_kj / oracle_kj - 1), abs=100 * 0.1 / oracle_kj)   # kJ printed to 0.1


def fake_oracle(monkeypatch, reachable_from):
    """An oracle whose comfort holds from K_Tair ``reachable_from`` up (RMSE falls with K_Tair,
    energy rises), in place of the closed loops."""
    import study.analyses.oracle as oracle

    def metrics(config, scenario, parameters, preset, clutch):
        k = parameters["k_tair"]
        return trial(k, 4.0 if k >= reachable_from else 4.5, 1.0, 1000.0 + math.log10(k))
    monkeypatch.setattr(oracle, "_oracle_metrics", metrics)
    return oracle


@pytest.mark.parametrize("start, reachable_from, ended", [
    (10.0, 2e5, "rounds without bracketing"), (1e5, 1e7, "upper limit 1e+06"),
    (10.0, 30.0, "the bracket refined"), (10.0, 1e-9, "rounds without bracketing")])
def test_the_comfort_search_stops_and_says_why(monkeypatch, start, reachable_from, ended):
    """A comfort reached only beyond the rounds' reach (3.5 decades from 10), beyond K_Tair's
    range, bracketed (then refined to within a few per cent of the edge), or met everywhere tried."""
    oracle = fake_oracle(monkeypatch, reachable_from)
    search = oracle.oracle_at_comfort(ResolvedConfig(), "full", {"k_tair": start}, (4.0, 1.0), workers=1)
    assert ended in search.ended
    rounds = (len(search.trials) + 1) // 2
    assert rounds <= oracle.MAX_BRACKET_ROUNDS + 3
    if reachable_from == 30.0:
        assert search.bracketed and 30.0 <= search.best["k_tair"] <= 30.0 * 1.1
    elif reachable_from == 1e-9:
        assert search.best["k_tair"] == min(t["k_tair"] for t in search.trials) < 10.0 / 10 ** 3
    else:
        assert search.best is None
