"""Held-out scoring: each family's equal-comfort winners, chosen on the study's cycle, run again
on other bundled cycles as tasks of the same study, scored against a baseline there."""

import html

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from plant.configuration import ConfigError
from plant.drive_cycle import bundled_cycle
from study.batch.held_out import stale_cycle_rows
from study.batch.store import StudyStore
from study.batch.task import Task, held_out_task_id
from study.cli import app
from study.config import load_config
from study.report.findings import (PresetFindings, chosen_task_ids, equal_comfort, family_runs, held_out_scores,
                                   held_out_winners)
from study.report.sentences import held_out_sentences

runner = CliRunner()
#: Columns a rerun reproduces exactly (not timings, host or process).
SAME = ["task_id", "cycle", "cycle_sha256", "energy_total_kj", "rmse_c", "rmse_settled_c", "clutch_changes",
        "fan_travel", "status", "config_hash"]


def held_out_config(tmp_path, cycles='["udds", "us06"]', cycle="sc03", folder="cfg"):
    cfg = tmp_path / folder
    cfg.mkdir(exist_ok=True)
    (cfg / "study.toml").write_text(
        f'name = "h"\ncycle = "{cycle}"\nscenarios = ["full", "thermostat"]\nheld_out_cycles = {cycles}\n'
        '[sampling]\nn_samples = 3\n[peers.thermostat]\nupper_band_k = [0.5, 1.0]\nlower_band_k = [0.25]\n')
    (cfg / "plant.toml").write_text("[simulation]\nrun_length_s = 40\n")
    return cfg


def run(cfg, out, *extra):
    for command in (["sample"], ["run", "--workers", "1", *extra]):
        result = runner.invoke(app, [*command, "--config", str(cfg), "--out", str(out)])
        assert result.exit_code == 0, result.output
    return result


def chosen_on_own_cycle(rows: pd.DataFrame, cycle_name: str) -> list[str]:
    own = rows[(rows.cycle == cycle_name) & (rows.status == "ok")]
    runs, baseline = family_runs(own, "external")
    return chosen_task_ids(equal_comfort(runs, baseline))


def test_the_winners_run_again_on_each_held_out_cycle_in_the_same_store(tmp_path):
    cfg, out = held_out_config(tmp_path), tmp_path / "study"
    result = run(cfg, out)
    assert "held-out scoring: the equal-comfort winners chosen on SC03" in result.output
    rows = pd.read_parquet(out / "results.parquet")
    chosen = chosen_on_own_cycle(rows, "SC03")
    assert chosen and all(t.startswith(("external.full-", "external.thermostat-")) for t in chosen)
    held = rows[rows.cycle != "SC03"]
    assert set(held.task_id) == ({f"external.{key}.baseline" for key in ("udds", "us06")}
                                 | {held_out_task_id(t, "external", key) for t in chosen for key in ("udds", "us06")})
    # the baseline, 3 full samples, the thermostat's 2 grid bands and 1 draw (3 runs, n_samples), the held-out runs
    assert (held.status == "ok").all() and len(rows) == 1 + 3 + 3 + len(held)
    store, own = StudyStore(out), rows.set_index("task_id")
    for key, label in (("udds", "UDDS"), ("us06", "US06")):
        cycle = bundled_cycle(key)
        on_it = held[held.cycle == label]
        assert len(on_it) == len(chosen) + 1 and (on_it.cycle_sha256 == cycle.sha256).all()
        for row in on_it.itertuples():   # the cycle's own speed, the winner's own parameters
            speed = store.read_trajectory(row._asdict()).set_index("time_s").vehicle_speed_mps
            assert np.allclose(speed.loc[[5.0, 20.0, 39.0]], [cycle.speed_at(t) for t in (5.0, 20.0, 39.0)])
            if row.scenario != "baseline":
                winner = own.loc["external." + row.task_id.split(".", 2)[2]]
                for name in ("k_tair", "k_w", "k_dpic", "upper_band_k", "lower_band_k"):
                    assert getattr(row, name) == winner[name] or (np.isnan(getattr(row, name)) and np.isnan(winner[name]))
    scores = pd.read_csv(out / "held_out.csv") if (out / "held_out.csv").exists() else None
    assert scores is None   # written by the report, not the run
    result = runner.invoke(app, ["report", "--config", str(cfg), "--out", str(out)])
    assert result.exit_code == 0, result.output
    scores = pd.read_csv(out / "held_out.csv")
    assert set(scores.cycle) == {"SC03", "UDDS", "US06"} and set(scores.task_id) == set(chosen)
    page = html.unescape((out / "report.html").read_text())
    assert "Held-out scoring, preset external: chosen on SC03, scored on the other cycles" in page
    assert "The paper's baseline ran SC03" not in page
    # the finding first, in words, winners highlighted; what backs it folded below
    order = [page.index(text) for text in ("Findings, preset external", "At the baseline's comfort",
                                           "Best energy at equal comfort", "Held-out scoring", "<details>",
                                           "Table 1: baselines")]
    assert order == sorted(order) and "<td class='win'>" in page
    again = runner.invoke(app, ["run", "--workers", "1", "--config", str(cfg), "--out", str(out)])
    assert again.exit_code == 0 and "task(s) to run" not in again.output, again.output


def test_the_held_out_list_is_not_the_studys_identity_and_its_own_cycle_is_skipped(tmp_path):
    """Changing held_out_cycles adds or drops held-out tasks and keeps every other row; the
    study's own cycle (here US06) is not scored again; Table 1 notes the paper's SC03."""
    cfg, out = held_out_config(tmp_path, '["us06", "udds"]', cycle="us06"), tmp_path / "study"
    run(cfg, out)
    rows = pd.read_parquet(out / "results.parquet")
    assert set(rows.cycle) == {"US06", "UDDS"}
    before = {p.name: p.read_bytes() for p in (out / "tasks").glob("*.parquet")}
    held_out_config(tmp_path, '["udds", "hwfet"]', cycle="us06")
    result = run(cfg, out)
    chosen = chosen_on_own_cycle(rows, "US06")
    assert f"{len(chosen) + 1} task(s) to run on udds, hwfet" in result.output, result.output
    after = {p.name: p.read_bytes() for p in (out / "tasks").glob("*.parquet")}
    assert all(after[name] == data for name, data in before.items())
    assert len(after) == len(before) + len(chosen) + 1
    result = runner.invoke(app, ["report", "--config", str(cfg), "--out", str(out)])
    assert result.exit_code == 0, result.output
    page = html.unescape((out / "report.html").read_text())
    assert "The paper's baseline ran SC03; ours ran US06" in page
    assert set(pd.read_csv(out / "held_out.csv").cycle) == {"US06", "UDDS", "HWFET"}
    held_out_config(tmp_path, "[]", cycle="us06")
    result = runner.invoke(app, ["report", "--config", str(cfg), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "Held-out scoring" not in (out / "report.html").read_text()
    assert not (out / "held_out.csv").exists()   # no stale table from the report before
    assert set(pd.read_parquet(out / "results.parquet").cycle) >= {"US06"}


def test_an_interrupt_in_the_held_out_phase_resumes_to_the_rows_of_an_uninterrupted_run(tmp_path, monkeypatch):
    whole = tmp_path / "whole"
    run(held_out_config(tmp_path, folder="a"), whole)
    cfg, out = held_out_config(tmp_path, folder="b"), tmp_path / "study"
    assert runner.invoke(app, ["sample", "--config", str(cfg), "--out", str(out)]).exit_code == 0
    real, written = StudyStore.write_encoded, []

    def interrupted_in_held_out(self, task):
        frame, row = real(self, task), task.row
        written.append(row["task_id"])
        if row["cycle"] != "SC03" and sum(t.count(".") == 2 for t in written) == 2:
            raise KeyboardInterrupt
        return frame

    monkeypatch.setattr(StudyStore, "write_encoded", interrupted_in_held_out)
    result = runner.invoke(app, ["run", "--workers", "1", "--config", str(cfg), "--out", str(out)])
    assert result.exit_code == 130 and "interrupted with" in result.output, result.output
    monkeypatch.setattr(StudyStore, "write_encoded", real)
    result = runner.invoke(app, ["run", "--workers", "1", "--config", str(cfg), "--out", str(out)])
    assert result.exit_code == 0, result.output
    resumed = pd.read_parquet(out / "results.parquet")[SAME].sort_values("task_id", ignore_index=True)
    expected = pd.read_parquet(whole / "results.parquet")[SAME].sort_values("task_id", ignore_index=True)
    pd.testing.assert_frame_equal(resumed, expected)


def test_a_held_out_row_of_another_cycle_version_runs_again():
    config = load_config(None)
    task = Task("external.full-relaxed-0001", "external", "full", "relaxed", 1, {}).on_cycle("udds")
    assert task.task_id == "external.udds.full-relaxed-0001" and task.cycle == "udds"
    own = Task("external.baseline", "external", "baseline", "-", -1, {})
    shas = {task.task_id: bundled_cycle("udds").sha256, own.task_id: "anything"}
    assert stale_cycle_rows(config, [task, own], shas) == {}
    shas[task.task_id] = "0" * 64
    assert "ran on cycle udds with content 0000" in stale_cycle_rows(config, [task, own], shas)[task.task_id]


def test_an_unknown_held_out_cycle_is_refused_naming_the_key(tmp_path):
    (tmp_path / "study.toml").write_text('held_out_cycles = ["udds", "ftp75"]\n')
    with pytest.raises(ConfigError) as error:
        load_config(tmp_path)
    message = str(error.value)
    assert "study.toml" in message and "held_out_cycles" in message and "'hwfet'" in message


def synthetic_findings():
    def r(task, scenario, rmse, energy, freq, cycle="SC03"):
        return {"task_id": task, "preset": "external", "scenario": scenario, "clutch": "-", "family": scenario,
                "rmse_c": rmse, "rmse_settled_c": rmse - 3.0, "energy_total_kj": energy,
                "clutch_changes_per_min": freq, "cycle": cycle}
    own = pd.DataFrame([r("external.baseline", "baseline", 4.40, 1350.0, 0.0),
                        r("external.thermostat-000", "thermostat", 4.45, 1300.0, 10.0),
                        r("external.full-relaxed-0000", "full", 4.42, 1310.0, 2.0)])
    held = pd.DataFrame([r("external.udds.baseline", "baseline", 5.00, 2000.0, 0.0, "UDDS"),
                         r("external.udds.thermostat-000", "thermostat", 5.30, 1800.0, 9.0, "UDDS"),   # +0.3 K
                         r("external.udds.full-relaxed-0000", "full", 5.20, 1900.0, 1.0, "UDDS")])     # +0.2 K
    baseline = own.iloc[0]
    found = PresetFindings("external", baseline, own, pd.DataFrame(), equal_comfort(own, baseline),
                           pd.DataFrame(), pd.DataFrame())
    return found, held


def test_held_out_scores_judge_each_winner_against_the_baseline_of_the_same_cycle():
    found, held = synthetic_findings()
    scores = held_out_scores(found, held, ["udds"], "SC03")
    row = scores[(scores.rmse == "whole") & (scores.budget_k == 0.1) & (scores.family == "thermostat")
                 & (scores.cycle == "UDDS")].iloc[0]
    assert row.scored_on == "held out" and row.saving_pct == pytest.approx(10.0)
    assert row.rmse_vs_baseline_k == pytest.approx(0.3) and not row.within_budget
    winners = held_out_winners(scores).set_index(["rmse", "budget_k", "cycle"])
    assert winners.loc[("whole", 0.1, "SC03"), "family"] == "thermostat"   # chosen: 1300 kJ beats 1310
    assert winners.loc[("whole", 0.1, "UDDS"), "family"] == "none"         # held out, both leave +0.1 K
    assert winners.loc[("whole", 0.25, "UDDS"), "family"] == "full"        # only full keeps +0.25 K there
    assert winners.loc[("whole", 0.5, "UDDS"), "family"] == "thermostat"   # within +0.5 K it saves more
    assert ("whole", 0.0, "UDDS") not in winners.index                     # nothing was chosen at +0 K
    found.held_out = scores
    [sentence] = held_out_sentences(found)
    assert "UDDS: thermostat 4, none 2, full 2 (on SC03: thermostat 8)" in sentence   # settled as whole
    assert "in 75 % (full), 50 % (thermostat) of the cases" in sentence    # +0.2 K and +0.3 K there
