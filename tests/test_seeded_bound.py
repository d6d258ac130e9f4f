"""The seeded bound: a run's own commands, clutch switches included, improved on the plant at a
comfort level and a clutch-rate cap, never using more energy than the run it started from."""

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from plant.vehicle import VehiclePlant

from study.analyses.replay import Replay, ReplayController, seed_commands
from study.analyses.seeded_bound import (SETPOINT_STEP_K, TO_THE_CAP, CapNotMet, _interval_inserted, _interval_removed,
                                         _switch_move, clutch_rate_frontier, seeded_bound)
from study.cli import app
from study.config import load_config
from study.loop.build import run_one, score
from study.loop.closed_loop import closed_loop
from tests.cli_helpers import clutch_only_config, refused, runner, sample_and_run
from tests.test_bound import short

#: A thermostat that cycles within the first 240 s (pull-down ends near 100 s).
CYCLING = {"upper_band_k": 0.0, "lower_band_k": 1.25}


def replayed(cfg, commands):
    return score(cfg, closed_loop(VehiclePlant(cfg.plant), ReplayController(commands), cfg.cycle, cfg.run_length_s()))


def test_a_replayed_run_is_the_run_and_a_restart_from_a_saved_second_is_the_whole_run():
    cfg = short(240)
    seed = run_one(cfg, "thermostat", parameters=CYCLING)
    m = score(cfg, seed)
    assert m["clutch_changes_per_min"] > 1.0   # the seed cycles: there are switches to move
    again = replayed(cfg, seed_commands(seed))
    for key in ("energy_total_kj", "rmse_c", "rmse_settled_c", "clutch_changes_per_min"):
        assert again[key] == pytest.approx(m[key], rel=1e-12), key
    replay = Replay(cfg, "external", seed_commands(seed))
    energy, whole, settled, changes = replay.current
    assert (energy, whole, settled) == pytest.approx((m["energy_total_kj"], m["rmse_c"], m["rmse_settled_c"]), rel=1e-12)
    assert changes == round(m["clutch_changes_per_min"] * 4)
    # a change from second 150 on, run from the state saved there, is the closed loop of the changed table
    changed = replay.commands.copy()
    changed[150:180, 1] = 1.0                              # the fan full on for 30 s
    run = replay.run(changed, 150)
    whole_run = replayed(cfg, changed)
    values = replay.values(*run[:3])
    assert values[:3] == pytest.approx((whole_run["energy_total_kj"], whole_run["rmse_c"], whole_run["rmse_settled_c"]),
                                       rel=1e-12)
    assert values[0] != pytest.approx(energy, rel=1e-6)   # the change is seen
    # and a clutch change: the applied clutch and its count too
    flipped = replay.commands.copy()
    flipped[150:165, 0] = 1.0 - flipped[150:165, 0]
    run = replay.run(flipped, 150)
    closed = closed_loop(VehiclePlant(cfg.plant), ReplayController(flipped), cfg.cycle, cfg.run_length_s())
    np.testing.assert_array_equal(run[2], closed.signals["clutch_applied"])
    assert replay.values(*run[:3])[3] == score(cfg, closed)["clutch_changes"] != changes


def test_a_switch_moves_within_its_neighbours_only():
    clutch = np.array([1, 1, 1, 0, 0, 1, 1, 1, 1, 1], dtype=float)   # switches at 3 and 5
    k0, later = _switch_move(clutch, 0, 1, later=True)
    assert k0 == 3 and later.tolist() == [1, 1, 1, 1, 0, 1, 1, 1, 1, 1]
    k0, earlier = _switch_move(clutch, 0, 2, later=False)
    assert k0 == 1 and earlier.tolist() == [1, 0, 0, 0, 0, 1, 1, 1, 1, 1]
    assert _switch_move(clutch, 0, 2, later=True) is None     # would reach the next switch
    assert _switch_move(clutch, 0, 3, later=False) is None    # would reach the run's start
    assert _switch_move(clutch, 1, 5, later=True) is None     # would reach the run's end
    k0, later = _switch_move(clutch, 1, 4, later=True)
    assert k0 == 5 and later.tolist() == [1, 1, 1, 0, 0, 0, 0, 0, 0, 1]


def test_an_interval_is_removed_or_inserted_whole():
    clutch = np.array([1, 1, 1, 0, 0, 1, 1, 1, 1, 1], dtype=float)   # switches at 3 and 5
    k0, removed = _interval_removed(clutch, 0)
    assert k0 == 3 and removed.tolist() == [1.0] * 10
    k0, inserted = _interval_inserted(clutch, 6, 2)
    assert k0 == 6 and inserted.tolist() == [1, 1, 1, 0, 0, 1, 0, 0, 1, 1]
    assert _interval_inserted(clutch, 5, 2) is None    # would touch the switch at 5
    assert _interval_inserted(clutch, 7, 3) is None    # would end with the run
    assert _interval_inserted(clutch, 0, 2) is None    # would start with the run


def test_the_search_descends_from_the_seed_within_its_comfort_and_clutch_cap():
    cfg = short(240)
    result = seeded_bound(cfg, "thermostat", CYCLING, rounds=3)
    seed, m = result.seed, result.metrics
    assert m["energy_total_kj"] < seed["energy_total_kj"] - 0.1   # it finds something to take
    assert m["rmse_c"] <= seed["rmse_c"] + 1e-9 and m["rmse_settled_c"] <= seed["rmse_settled_c"] + 1e-9
    assert result.limits_c == pytest.approx((seed["rmse_c"], seed["rmse_settled_c"]))
    assert round(m["clutch_changes_per_min"] * 4) <= result.max_changes == round(seed["clutch_changes_per_min"] * 4)
    energies = [step["energy_kj"] for step in result.history]
    assert all(b <= a for a, b in zip(energies, energies[1:]))   # a descent, round by round
    assert energies[-1] == pytest.approx(m["energy_total_kj"], rel=1e-12)   # the closed loop of what it kept
    by_kind = result.saved_by_kind()   # what each kind of change saved adds up to the whole saving
    assert sum(kj for _, kj in by_kind.values()) == pytest.approx(seed["energy_total_kj"] - m["energy_total_kj"], rel=1e-9)
    assert all(kj > 0 for count, kj in by_kind.values() if count) and sum(c for c, _ in by_kind.values()) > 0
    # by default only the seed's own actuators: a thermostat's fan and AGS stay the baseline logic's
    assert result.inputs == ("clutch",)
    seed_table = seed_commands(run_one(cfg, "thermostat", parameters=CYCLING))
    np.testing.assert_array_equal(result.commands[:, 1:], seed_table[:, 1:])
    wider = seeded_bound(cfg, "thermostat", CYCLING, rounds=1, inputs=("clutch", "fan", "ags"))
    assert wider.metrics["energy_total_kj"] <= wider.seed["energy_total_kj"]
    assert not np.array_equal(wider.commands[:, 1], seed_table[:, 1])   # the fan was searched
    # the set-point peer's offset is searched, a step at a time, also beyond the SLMPC's 9-K travel
    shifted = seeded_bound(cfg, "setpoint", {"setpoint_offset_k": 1.0}, rounds=1)
    assert shifted.inputs == ("setpoint",) and shifted.saved_by_kind()["set-point stepped"][0] > 0
    wide = seeded_bound(cfg, "setpoint", {"setpoint_offset_k": 11.0}, rounds=1)
    assert np.abs(wide.commands[:, 3] - 11.0).max() <= SETPOINT_STEP_K + 1e-12
    # with room under the cap, intervals are inserted: from the baseline, which never cycles
    inserted = seeded_bound(cfg, "baseline", comfort="baseline", budget_k=0.5, max_clutch_rate=4, rounds=1,
                            inputs=("clutch",))
    count, kj = inserted.saved_by_kind()["interval inserted"]
    assert count >= 1 and kj > 0 and inserted.metrics["clutch_changes"] <= inserted.max_changes == 16
    assert set(inserted.saved_by_kind()) == {"switch moved", "interval removed", "interval inserted"}   # no cap stage
    with pytest.raises(ValueError, match="before the settled window starts"):
        seeded_bound(short(60), "thermostat", CYCLING)
    with pytest.raises(ValueError, match="not with an FMU plant"):
        seeded_bound(dataclasses.replace(cfg, plant_source="fmu:x.fmu"), "thermostat", CYCLING)
    with pytest.raises(ValueError, match="the seed baseline commands none of clutch"):
        seeded_bound(cfg, "baseline")
    # a lower clutch cap is met too; the baseline's comfort is another level
    capped = seeded_bound(cfg, "thermostat", CYCLING, max_clutch_rate=seed["clutch_changes_per_min"] + 0.5, rounds=1)
    assert capped.max_changes == int(np.floor((seed["clutch_changes_per_min"] + 0.5) * 4 + 1e-9))
    with pytest.raises(ValueError, match=r"removing its intervals within the comfort level leaves 5 \(1.25 a minute\), "
                                         "more than --max-clutch-rate 0 allows .*allow at least 1.25"):
        seeded_bound(cfg, "thermostat", CYCLING, max_clutch_rate=0.0)   # each removal leaves the seed's own comfort
    with pytest.raises(ValueError, match="outside the comfort level"):
        seeded_bound(cfg, "setpoint", {"setpoint_offset_k": 6.0}, comfort="baseline", inputs=("fan",))   # 6 K warmer


def test_a_cap_below_the_seed_is_met_by_removing_intervals_and_each_cap_starts_from_the_last():
    cfg = short(240)
    seed = score(cfg, run_one(cfg, "thermostat", parameters=CYCLING))
    assert seed["clutch_changes"] == 5   # 1.25 a minute
    first, second = clutch_rate_frontier(cfg, "thermostat", CYCLING, rates=(1.0, 0.5), budget_k=0.5, rounds=1)
    for result, allowed in ((first, 4), (second, 2)):
        m = result.metrics
        assert result.max_changes == allowed and m["clutch_changes"] <= allowed
        assert m["rmse_c"] <= seed["rmse_c"] + 0.5 + 1e-9 and m["rmse_settled_c"] <= seed["rmse_settled_c"] + 0.5 + 1e-9
        stage = result.history[0]
        assert stage["round"] == TO_THE_CAP and stage["kept"] >= 1   # intervals removed first
        by_kind = result.saved_by_kind()   # the cap stage included, the savings add up from where the cap started
        assert sum(kj for _, kj in by_kind.values()) == pytest.approx(
            result.start_energy_kj - m["energy_total_kj"], rel=1e-9)
    assert first.start_energy_kj == pytest.approx(seed["energy_total_kj"], rel=1e-12)
    assert second.start_energy_kj == pytest.approx(first.metrics["energy_total_kj"], rel=1e-12)
    assert second.saved_by_kind()[TO_THE_CAP][1] < 0   # meeting the lower cap costs energy here
    for rates in ((0.5, 1.0), (1.0, 1.0), (None, 1.0), ()):
        with pytest.raises(ValueError, match="each below the one before"):
            clutch_rate_frontier(cfg, "thermostat", CYCLING, rates=rates)
    with pytest.raises(ValueError, match="does not change the clutch; name it in --search"):
        clutch_rate_frontier(cfg, "thermostat", CYCLING, rates=(0.5,), inputs=("fan",))
    with pytest.raises(CapNotMet, match="the result at 1 a minute changes the clutch 3 times") as refused_cap:
        clutch_rate_frontier(cfg, "thermostat", CYCLING, rates=(1.0, 0.0), budget_k=0.5, rounds=1)
    assert [r.rate_cap for r in refused_cap.value.results] == [1.0]   # the caps met before it are kept


def test_acstudy_bound_seeded_prints_the_seed_and_the_bound_and_refuses_bad_input(tmp_path):
    out = tmp_path / "seeded.csv"
    result = runner.invoke(app, ["bound", "--seed", "thermostat", "--seed-parameters", "upper_band_k=0,lower_band_k=1.25",
                                 "--run-length", "240", "--rounds", "1", "--output", str(out)])
    assert result.exit_code == 0, result.output
    assert "seeded bound from thermostat (upper_band_k = 0.0, lower_band_k = 1.25, min_on_s = 0.0" in result.stdout
    assert "searching clutch" in result.stdout
    assert "the seed uses +" in result.stdout and "round 1/1" in result.stderr
    assert out.read_text().startswith("time_s,")
    refused(["bound", "--seed", "thermostat", "--inputs", "fan"], "--inputs", "not with --seed")
    refused(["bound", "--comfort", "seed"], "--comfort", "only with --seed")
    refused(["bound", "--rounds", "3"], "--rounds", "only with --seed")
    refused(["bound", "--seed", "thermostat", "--search", "fan,drag"], "--search", "clutch, fan, ags, setpoint")
    refused(["bound", "--seed-clutch", "exact"], "--seed-clutch", "only with --seed")
    refused(["bound", "--seed", "thermostat", "--seed-clutch", "exact"], "--seed-clutch", "not an SLMPC")
    refused(["bound", "--seed", "thermostat", "--block-s", "10"], "--block-s", "only the clutch")
    refused(["bound", "--seed", "baseline"], "nothing to search", "--search")
    refused(["bound", "--seed", "thermostat", "--seed-parameters", "k_w=3"], "--seed-parameters 'k_w=3'",
            "unknown parameter 'k_w'")
    refused(["bound", "--seed", "thermostatt"], "--seed 'thermostatt'")
    refused(["bound", "--seed", "thermostat", "--seed-parameters", "upper_band_k=0,lower_band_k=1.25", "--max-clutch-rate",
             "0", "--run-length", "240"], "leaves 5", "more than --max-clutch-rate 0 allows", "allow at least 1.25")
    for rates in ("2,3", "x", "61", "4,,3"):
        refused(["bound", "--seed", "thermostat", "--max-clutch-rate", rates], f"--max-clutch-rate {rates!r}",
                "each below the one before")
    frontier = runner.invoke(app, ["bound", "--seed", "thermostat", "--seed-parameters", "upper_band_k=0,lower_band_k=1.25",
                                   "--run-length", "240", "--rounds", "1", "--budget-k", "0.5", "--max-clutch-rate", "1,0.5"])
    assert frontier.exit_code == 0, frontier.output
    assert "clutch: 1, then 0.5 changes a minute at most" in frontier.stdout
    assert "\ncap 1 " in frontier.stdout and "\ncap 0.5 " in frontier.stdout and "saved at the last cap, from" in frontier.stdout
    assert "the seed cycles above the cap" in frontier.stdout and "to the cap: 1 intervals removed" in frontier.stderr
    stopped = runner.invoke(app, ["bound", "--seed", "thermostat", "--seed-parameters", "upper_band_k=0,lower_band_k=1.25",
                                  "--run-length", "240", "--rounds", "1", "--budget-k", "0.5", "--max-clutch-rate", "1,0"])
    assert stopped.exit_code == 2 and "Traceback" not in stopped.output
    assert stopped.stderr.strip().splitlines()[-1].startswith(
        "error: the result at 1 a minute changes the clutch 3 times (0.75 a minute); removing its intervals")
    assert "\ncap 1 " in stopped.stdout and "\ncap 0 " not in stopped.stdout   # the cap met before it is printed


def test_acstudy_bound_seeds_from_a_study_sample_of_the_same_configuration(tmp_path):
    cfg, out = clutch_only_config(tmp_path, run_length_s=150), tmp_path / "study"   # past the settled window
    sample_and_run(cfg, out)
    sample = pd.read_parquet(out / "samples.parquet").set_index("sample_id").loc[1]
    result = runner.invoke(app, ["bound", "--seed", "clutch-only", "--seed-sample", "1", "--config", str(cfg),
                                 "--out", str(out), "--rounds", "1"])
    assert result.exit_code == 0, result.output
    assert f"k_tair = {float(sample['k_tair'])!r}" in result.stdout   # the sample's own weights, to the last digit
    assert "seeded bound from clutch-only/relaxed (" in result.stdout   # and its row's clutch treatment
    refused(["bound", "--seed", "clutch-only", "--seed-sample", "7", "--config", cfg, "--out", out],
            "--seed-sample 7", "no clutch-only row", "samples are 0-1")
    refused(["bound", "--seed", "clutch-only", "--seed-sample", "1", "--seed-parameters", "k_w=3", "--config", cfg,
             "--out", out], "--seed-sample", "not with --seed-parameters")
    refused(["bound", "--seed", "clutch-only", "--out", out], "--out", "--seed-sample")
    refused(["bound", "--seed", "clutch-only", "--seed-sample", "1", "--out", out], "--seed-sample",
            "holds results of configuration")   # the default configuration is not the study's


def test_acstudy_bound_searches_from_every_run_of_a_study_and_a_rerun_resumes(tmp_path):
    cfg, out = clutch_only_config(tmp_path, run_length_s=150), tmp_path / "study"
    sample_and_run(cfg, out)
    table = tmp_path / "seeds.csv"
    args = ["bound", "--seed", "clutch-only", "--seed-sample", "all", "--config", str(cfg), "--out", str(out),
            "--rounds", "1", "--workers", "1", "--table", str(table)]
    first = runner.invoke(app, args)
    assert first.exit_code == 0, first.output
    rows = pd.read_parquet(out / "results.parquet")
    runs = rows[rows["scenario"] == "clutch-only"]
    assert f"from each of {len(runs)} distinct clutch-only runs ({len(runs)} samples)" in first.stdout
    assert first.stderr.count("  seed ") == len(runs) and "best so far sample" in first.stderr
    seeds = pd.read_csv(table)
    assert sorted(seeds["sample_id"]) == sorted(runs["sample_id"])
    assert (seeds["bound_energy_kj"] <= seeds["seed_energy_kj"] + 1e-9).all()   # each search descends from its seed
    assert seeds["bound_energy_kj"].is_monotonic_increasing                     # best first
    best = seeds.iloc[0]
    assert f"best {best['bound_saving_pct']:.2f} %" in first.stdout
    for _, seed in seeds.iterrows():   # each row is that sample's own seeded bound
        alone = seeded_bound(load_config(cfg), "clutch-only", sample_weights(runs, int(seed["sample_id"])), rounds=1)
        assert alone.metrics["energy_total_kj"] == pytest.approx(seed["bound_energy_kj"], rel=1e-12)
    # killed after the first seed: the file keeps what finished, and a rerun searches only the rest
    kept = next((out / "seeded").glob("*.json"))
    body = json.loads(kept.read_text())
    body["outcomes"] = body["outcomes"][:1]
    kept.write_text(json.dumps(body))
    again = runner.invoke(app, args)
    assert again.exit_code == 0, again.output
    assert "1 searched before, kept in" in again.stdout and again.stderr.count("  seed ") == len(runs) - 1
    pd.testing.assert_frame_equal(pd.read_csv(table), seeds)
    # other options are another sweep, and --output writes the best seed's run; bad input is refused
    run = tmp_path / "best.csv"
    capped = runner.invoke(app, args[:-2] + ["--max-clutch-rate", "0", "--comfort", "baseline", "--budget-k", "1",
                                             "--output", str(run)])
    assert capped.exit_code == 0, capped.output
    assert "searched before" not in capped.stdout and len(list((out / "seeded").glob("*.json"))) == 2
    assert "searching again from sample" in capped.stderr and run.read_text().startswith("time_s,")
    assert pd.read_csv(run)["clutch_applied"].diff().abs().sum() == 0   # the cap of 0: the clutch never changes
    refused(["bound", "--seed", "clutch-only", "--seed-sample", "-1", "--out", out], "--seed-sample '-1'", "or 'all'")
    refused(["bound", "--seed", "clutch-only", "--table", tmp_path / "t.csv"], "--table", "only with --seed-sample all")
    refused(["bound", "--seed", "thermostat", "--seed-sample", "all", "--config", cfg, "--out", out],
            "--seed-sample all", "no ok thermostat run")


def sample_weights(runs, sample_id: int) -> dict:
    row = runs.set_index("sample_id").loc[sample_id]
    return {name: float(row[name]) for name in ("k_tair", "k_w", "k_dpic")}
