"""acstudy tune: an adaptive multi-objective search in the study's store, repeatable by its seed
and resumable after a kill with the same rows as an uninterrupted search."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from study.batch.files import encode_task
from study.batch.store import StudyStore
from study.cli import app

runner = CliRunner()
REPO = Path(__file__).resolve().parents[1]
#: What a rerun reproduces exactly (not timings, host or process).
SAME = ["task_id", "sample_id", "generation", "k_tair", "k_w", "k_dpic", "energy_total_kj", "rmse_c",
        "clutch_changes", "status", "config_hash"]
SEARCH = "tune-full-tpe-whole-b4-s7"


def tune_config(tmp_path: Path, folder: str = "cfg") -> Path:
    cfg = tmp_path / folder
    cfg.mkdir(exist_ok=True)
    (cfg / "study.toml").write_text('name = "t"\nscenarios = ["full"]\n[sampling]\nn_samples = 4\n')
    (cfg / "plant.toml").write_text("[simulation]\nrun_length_s = 30\n")
    return cfg


def tune(cfg: Path, out: Path, *extra: str):
    return runner.invoke(app, ["tune", "--scenario", "full", "--budget", "8", "--batch", "4", "--seed", "7",
                               "--workers", "1", "--config", str(cfg), "--out", str(out), *extra])


def rows_of(out: Path) -> pd.DataFrame:
    frames = [pd.read_parquet(p) for p in sorted((out / "tune").glob(f"external.{SEARCH}-*.parquet"))]
    return pd.concat(frames, ignore_index=True)[SAME]


def test_a_search_runs_in_the_study_store_and_the_report_shows_its_convergence(tmp_path):
    cfg, out = tune_config(tmp_path), tmp_path / "study"
    result = tune(cfg, out)
    assert result.exit_code == 0, result.output
    assert "tune full: 4/8 closed loops, hypervolume" in result.output and "8 closed loops (0 failed)" in result.output
    rows = rows_of(out)
    assert list(rows.sample_id) == list(range(8)) and list(rows.generation) == [0] * 4 + [1] * 4
    assert (rows.status == "ok").all() and rows[["k_tair", "k_w", "k_dpic"]].nunique().min() == 8
    study = json.loads((out / "study.json").read_text())
    assert (rows.config_hash == study["config_hash"]).all()
    assert json.loads((out / "tune.json").read_text())[0]["seed"] == 7
    assert not (out / "tasks").exists() or not list((out / "tasks").glob("*tune*"))   # apart from the study's rows
    sampling = {w: (r["low"], r["high"]) for w, r in study["config"]["study"]["sampling"].items()
                if w in ("k_tair", "k_w", "k_dpic")}   # full's weights (k_dsetpoint is full-setpoint's)
    for weight, (low, high) in sampling.items():   # within the ranges the study samples
        assert rows[weight].between(low, high).all(), weight
    assert runner.invoke(app, ["sample", "--config", str(cfg), "--out", str(out)]).exit_code == 0
    assert runner.invoke(app, ["run", "--workers", "1", "--config", str(cfg), "--out", str(out)]).exit_code == 0
    result = runner.invoke(app, ["report", "--config", str(cfg), "--out", str(out)])
    assert result.exit_code == 0 and "warning" not in result.output, result.output   # the study's rows stay consolidated
    assert "searches (acstudy tune), preset external" in result.output and SEARCH in result.output
    page = (out / "report.html").read_text()
    assert "Tuned fronts, preset external (acstudy tune)" in page and SEARCH in page
    curves = pd.read_csv(out / "tune_convergence.csv")
    assert set(curves.source) == {"tune", "study"} and len(curves[curves.source == "tune"]) == 8
    assert curves[curves.source == "tune"].hypervolume_share.is_monotonic_increasing
    # the report reads the search's consolidated rows, and the task files once those change
    from study.batch.tune import Search, search_rows
    from study.config import load_config
    config, search = load_config(cfg), Search("full", "external", budget=8, batch=4, seed=7)
    assert (out / "tune" / f"{SEARCH}.consolidated").exists()
    pd.testing.assert_frame_equal(search_rows(config, StudyStore(out), search)[SAME], rows)
    (out / "tune" / f"external.{SEARCH}-0003.parquet").unlink()   # a lost row: the consolidation is stale
    assert list(search_rows(config, StudyStore(out), search).sample_id) == [0, 1, 2, 4, 5, 6, 7]


def test_the_same_seed_gives_the_same_rows_and_a_rerun_runs_nothing(tmp_path):
    cfg = tune_config(tmp_path)
    assert tune(cfg, tmp_path / "a").exit_code == 0
    assert tune(cfg, tmp_path / "b").exit_code == 0
    pd.testing.assert_frame_equal(rows_of(tmp_path / "a"), rows_of(tmp_path / "b"))
    before = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "a" / "tune").glob("*.parquet")}
    assert tune(cfg, tmp_path / "a").exit_code == 0
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "a" / "tune").glob("*.parquet")} == before


def test_an_interrupted_search_resumes_to_the_rows_of_an_uninterrupted_one(tmp_path, monkeypatch):
    cfg = tune_config(tmp_path)
    assert tune(cfg, tmp_path / "whole").exit_code == 0
    real, written = StudyStore.write_encoded, []

    def interrupted(self, task):
        frame, row = real(self, task), task.row
        written.append(row["task_id"])
        if len(written) == 6:   # the baseline, then five trials: in the second batch
            raise KeyboardInterrupt
        return frame

    monkeypatch.setattr(StudyStore, "write_encoded", interrupted)
    result = tune(cfg, tmp_path / "cut")
    assert result.exit_code == 130 and "tune interrupted with 5 of 8 closed loops done and kept" in result.output, result.output
    monkeypatch.setattr(StudyStore, "write_encoded", real)
    result = tune(cfg, tmp_path / "cut")
    assert result.exit_code == 0, result.output
    pd.testing.assert_frame_equal(rows_of(tmp_path / "cut"), rows_of(tmp_path / "whole"))


@pytest.mark.subprocess
def test_a_killed_search_resumes_to_the_rows_of_an_uninterrupted_one(tmp_path):
    """SIGKILL mid-search (no chance to clean up), then the same command again."""
    cfg = tune_config(tmp_path)
    assert tune(cfg, tmp_path / "whole").exit_code == 0
    out = tmp_path / "killed"
    command = [sys.executable, "-m", "study", "tune", "--scenario", "full", "--budget", "8", "--batch", "4",
               "--seed", "7", "--workers", "1", "--config", str(cfg), "--out", str(out)]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None and len(list((out / "tune").glob("*tune-*.parquet"))) < 5:
            time.sleep(0.02)
        assert proc.poll() is None, "the search ended before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert 5 <= len(list((out / "tune").glob("*tune-*.parquet"))) < 8
    result = tune(cfg, out)
    assert result.exit_code == 0, result.output
    pd.testing.assert_frame_equal(rows_of(out), rows_of(tmp_path / "whole"))


@pytest.mark.parametrize("scenario, fragment", [
    ("baseline", "tune searches the SLMPC scenarios"),
    ("warp", "--scenario 'warp'"),
])
def test_a_family_tune_cannot_search_is_refused_in_one_line(tmp_path, scenario, fragment):
    result = runner.invoke(app, ["tune", "--scenario", scenario, "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and fragment in result.output, result.output
    assert not (tmp_path / "o").exists()


def test_a_peer_is_searched_over_its_own_ranges_with_its_band_where_the_air_settles(tmp_path):
    """The combined thermostat + set-point peer: [peers.lhs]'s ranges, the fixed minimum times
    held, the band centred on the baseline's settled air (here a run without a settled window:
    T_ref) plus the shift."""
    cfg, out = tune_config(tmp_path), tmp_path / "peer"
    result = runner.invoke(app, ["tune", "--scenario", "thermostat-setpoint", "--budget", "4", "--batch", "2",
                                 "--workers", "1", "--config", str(cfg), "--out", str(out)])
    assert result.exit_code == 0, result.output
    rows = pd.concat([pd.read_parquet(p) for p in sorted((out / "tune").glob("*tune-thermostat-setpoint-*.parquet"))])
    assert len(rows) == 4 and (rows.status == "ok").all()
    assert rows.upper_band_k.between(0.25, 4.0).all() and rows.lower_band_k.between(0.0, 3.0).all()
    assert (rows.min_on_s == 0).all() and (rows.min_off_s == 0).all()
    shift = rows.setpoint_offset_k
    assert shift.between(0.0, 9.0).all() and (rows.centre_offset_k - shift).between(-1.0, 1.0).all()


def test_an_slmpc_is_searched_over_the_ranges_the_study_samples_for_it():
    """Full-setpoint's own K_dpi_c range ([sampling.full-setpoint.k_dpic]), full's the shared one."""
    import dataclasses
    from study.batch.files import StudyError
    from study.batch.tune import Search, search_space
    from study.config import load_config
    cfg = load_config(None)
    own, _ = search_space(cfg, Search("full-setpoint", "external"))
    shared, _ = search_space(cfg, Search("full", "external"))
    assert own["k_dpic"].high == cfg.study.sampling.range_for("full-setpoint", "k_dpic").high < shared["k_dpic"].high
    assert shared["k_dpic"].high == cfg.study.sampling.k_dpic.high and own["k_dpic"].log
    assert own["k_w"].high == shared["k_w"].high
    assert own["k_dsetpoint"].high == cfg.study.sampling.k_dsetpoint.high and "k_dsetpoint" not in shared
    with pytest.raises(StudyError, match="the study does not run it"):   # an SLMPC the store's identity leaves out
        search_space(dataclasses.replace(cfg, study=dataclasses.replace(cfg.study, scenarios=("full",))),
                     Search("full-setpoint", "external"))


def test_a_longer_budget_extends_a_search_and_a_stored_trial_of_other_parameters_runs_again(tmp_path):
    cfg, out = tune_config(tmp_path), tmp_path / "study"
    assert tune(cfg, out, "--budget", "4").exit_code == 0
    first = rows_of(out)
    assert tune(cfg, out).exit_code == 0   # budget 8: the same first 4 trials, then 4 more
    rows = rows_of(out)
    pd.testing.assert_frame_equal(rows.iloc[:4], first)
    assert len(rows) == 8 and [s["budget"] for s in json.loads((out / "tune.json").read_text())] == [8]
    store = StudyStore(out, "tune")   # trial 2's file holding trial 1's parameters, intact
    row = store.read_task_file(out / "tune" / f"external.{SEARCH}-0001.parquet").iloc[0].to_dict()
    store.write_encoded(encode_task({**row, "task_id": f"external.{SEARCH}-0002", "sample_id": 2}, None))
    result = tune(cfg, out)
    assert result.exit_code == 0 and "ran other parameters than the search proposes now" in result.output, result.output
    pd.testing.assert_frame_equal(rows_of(out), rows)
