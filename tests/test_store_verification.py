"""results.parquet is derived from the checksummed task files and is never trusted by itself:
'report' verifies it against them (cheaply, by a manifest) and rebuilds it, or refuses in one
line. A damaged run log or trajectory is one line, not a traceback. Consolidation survives an
interrupt, and the lock survives a deleted study.lock."""

import hashlib
import json
import os
import shutil
import signal
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from study.batch.run_log import RunLog
from study.batch.store import StudyStore
from cli_helpers import invoke, snapshot, start_run, wait_for_tasks

runner = CliRunner()
BASELINE = "external.baseline"


def study_config(tmp_path: Path, n_samples=2, run_length=30, name="cfg") -> Path:
    cfg = tmp_path / name
    cfg.mkdir(exist_ok=True)
    (cfg / "study.toml").write_text(f'name = "t"\nscenarios = ["full"]\nheld_out_cycles = []\n[sampling]\nn_samples = {n_samples}\n')
    (cfg / "plant.toml").write_text(f"[simulation]\nrun_length_s = {run_length}\n")
    return cfg


def one_study(base: Path, n_samples: int, run_length: int = 30) -> tuple[Path, Path]:
    cfg = study_config(base, n_samples, run_length, name=f"cfg{n_samples}-{run_length}")
    out = base / f"study{n_samples}-{run_length}"
    assert invoke("sample", cfg, out).exit_code == 0
    result = invoke("run", cfg, out, "--workers", "1")
    assert result.exit_code == 0, result.output
    return cfg, out


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A finished 4-task study (baseline + 3 full samples, 30 s each) and another study's folder."""
    base = tmp_path_factory.mktemp("built")
    cfg, out = one_study(base, 3)
    result = invoke("report", cfg, out)
    assert result.exit_code == 0 and "warning" not in result.output, result.output
    return (cfg, out), one_study(base, 2, run_length=31)


@pytest.fixture
def finished(built, tmp_path):
    """A fresh copy of the finished study (copying changes no byte the manifest covers)."""
    (cfg, out), _ = built
    copy = tmp_path / "study"
    shutil.copytree(out, copy)
    return cfg, copy


def task_energy(out: Path, task_id: str) -> float:
    return float(StudyStore(out).read_task_file(out / "tasks" / f"{task_id}.parquet").energy_total_kj.iloc[0])


def warnings_in(output: str) -> list[str]:
    """The warning lines, less the one every 30-s test run gets (its settled window is empty)."""
    return [line for line in output.splitlines()
            if line.startswith("warning:") and not line.startswith("warning: runs last")]


# --- item 3: results.parquet verified against the task files, rebuilt or refused --------------

def truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])


def edit_baseline_energy_with_pandas(out: Path, built) -> None:
    rows = pd.read_parquet(out / "results.parquet")
    rows.loc[rows.task_id == BASELINE, "energy_total_kj"] = 999.0
    rows.to_parquet(out / "results.parquet", index=False)


def edit_baseline_energy_keeping_the_metadata(out: Path, built) -> None:
    table = pq.read_table(out / "results.parquet")
    energy = table.column("energy_total_kj").to_pylist()
    energy[table.column("task_id").to_pylist().index(BASELINE)] = 999.0
    index = table.column_names.index("energy_total_kj")
    pq.write_table(table.set_column(index, "energy_total_kj", pa.array(energy)), out / "results.parquet")


def another_studys_results(out: Path, built) -> None:
    _, (_, other) = built
    shutil.copy(other / "results.parquet", out / "results.parquet")


def another_studys_results_and_manifest(out: Path, built) -> None:
    another_studys_results(out, built)
    shutil.copy(other_manifest(built), out / "results.manifest.json")


def other_manifest(built) -> Path:
    _, (_, other) = built
    return other / "results.manifest.json"


def stale_results(out: Path, built) -> None:
    """results.parquet (and its manifest) as a run left it with 2 of the 4 tasks done: the run
    that finished the rest was stopped before it consolidated them."""
    store = StudyStore(out)
    aside = out.parent / "aside"
    aside.mkdir()
    later = sorted((out / "tasks").glob("*.parquet"))[2:]
    for path in later:
        path.rename(aside / path.name)
    store.consolidate([store.read_task_file(p) for p in sorted((out / "tasks").glob("*.parquet"))])
    for path in later:
        (aside / path.name).rename(path)


@pytest.mark.report
@pytest.mark.parametrize("damage, fragment", [
    (lambda out, built: truncate(out / "results.parquet"), "SHA-256 mismatch"),
    (edit_baseline_energy_with_pandas, "SHA-256 mismatch"),
    (edit_baseline_energy_keeping_the_metadata, "SHA-256 mismatch"),
    (another_studys_results, "SHA-256 mismatch"),
    (another_studys_results_and_manifest, "other than the 4 in tasks/ now"),
    (stale_results, "holds 2 rows consolidated from 2 task file(s) other than the 4 in tasks/ now"),
    (lambda out, built: (out / "results.manifest.json").unlink(), "has no manifest"),
    (lambda out, built: (out / "results.parquet").unlink(), "absent"),
], ids=["truncated", "edited-pandas", "edited-keeping-metadata", "another-study", "another-study-with-manifest",
        "stale", "no-manifest", "absent"])
def test_report_rebuilds_a_damaged_foreign_or_stale_results_file_from_the_task_files(finished, built, damage, fragment):
    cfg, out = finished
    intact = (out / "results.parquet").read_bytes()
    damage(out, built)
    result = invoke("report", cfg, out)
    assert result.exit_code == 0, result.output
    assert "Traceback" not in result.output and "partial study" not in result.output
    [warning] = warnings_in(result.output)
    assert f"{out / 'results.parquet'}: " in warning and fragment in warning, warning
    assert "rebuilt it from the 4 intact task file(s)" in warning
    # The rebuilt file is the one the run wrote, byte for byte, and the report's numbers are the task files'.
    assert (out / "results.parquet").read_bytes() == intact
    table1 = pd.read_csv(out / "table1.csv")
    assert table1.energy_total_kj.iloc[1] == pytest.approx(task_energy(out, BASELINE))
    assert StudyStore(out).results_problem() is None
    # Verified now: the next report trusts it and says nothing.
    again = invoke("report", cfg, out)
    assert again.exit_code == 0 and warnings_in(again.output) == [], again.output


@pytest.mark.report
def test_an_intact_results_file_is_trusted_without_rewriting(finished):
    cfg, out = finished
    (out / "report.html").unlink()
    before = {n: (out / n).stat().st_mtime_ns for n in ("results.parquet", "results.manifest.json")}
    result = invoke("report", cfg, out)
    assert result.exit_code == 0 and warnings_in(result.output) == [], result.output
    assert {n: (out / n).stat().st_mtime_ns for n in before} == before


@pytest.mark.report
def test_a_damaged_task_file_is_left_out_of_the_rebuild_and_named(finished):
    cfg, out = finished
    truncate(out / "tasks" / "external.full-relaxed-0001.parquet")
    result = invoke("report", cfg, out)
    assert result.exit_code == 0, result.output
    [warning] = warnings_in(result.output)
    assert "rebuilt it from the 3 intact task file(s); 1 damaged task file(s) left out" in warning
    assert "partial study: 1 tasks not run (external.full-relaxed-0001)" in result.output
    assert sorted(pd.read_parquet(out / "results.parquet").task_id) == [
        BASELINE, "external.full-relaxed-0000", "external.full-relaxed-0002"]


@pytest.mark.parametrize("damage", [
    lambda out: truncate(out / "results.parquet"),
    lambda out: None,   # results.parquet intact, but it cannot be verified without its task files
], ids=["truncated", "intact"])
def test_results_without_task_files_to_verify_them_by_are_refused_in_one_line(finished, damage):
    cfg, out = finished
    damage(out)
    shutil.rmtree(out / "tasks")
    before = snapshot(out)
    result = invoke("report", cfg, out)
    assert result.exit_code == 2, result.output
    assert result.output.count("\n") == 1 and result.output.startswith("error: ")
    assert f"{out / 'results.parquet'}: " in result.output and "no intact task file" in result.output
    assert snapshot(out) == before


NOT_UTF8 = b'{"finished_at": "2024-01-01T00:00:00", "wall_time_s": 1.0}\n\xff\xfe\x80 not text\n'


@pytest.mark.report
def test_a_run_log_that_is_not_utf8_is_set_aside_with_one_line(finished):
    cfg, out = finished
    (out / "runs.jsonl").write_bytes(NOT_UTF8)
    (out / "tasks" / f"{BASELINE}.parquet").unlink()   # something for the run to do
    result = invoke("run", cfg, out, "--workers", "1")
    assert result.exit_code == 0 and "Traceback" not in result.output, result.output
    [warning] = warnings_in(result.output)
    assert f"{out / 'runs.jsonl'}: damaged" in warning and "set aside as runs.jsonl.damaged-1" in warning
    assert (out / "runs.jsonl.damaged-1").read_bytes() == NOT_UTF8
    assert len(StudyStore(out).run_log.read()) == 1 and len(pd.read_parquet(out / "results.parquet")) == 4
    # The same for the report, and a second damaged log does not overwrite the first one set aside.
    (out / "runs.jsonl").write_bytes(NOT_UTF8)
    result = invoke("report", cfg, out)
    assert result.exit_code == 0 and "Traceback" not in result.output, result.output
    [warning] = warnings_in(result.output)
    assert "set aside as runs.jsonl.damaged-2" in warning
    assert (out / "runs.jsonl.damaged-1").exists() and not (out / "runs.jsonl").exists()
    assert invoke("report", cfg, out).exit_code == 0


def trajectory(out: Path, task_id: str) -> Path:
    scenario = "baseline" if task_id == BASELINE else "full"
    return out / "timeseries" / "preset=external" / f"scenario={scenario}" / f"{task_id}.parquet"


def not_in_a_figure(out: Path) -> str:
    """A task whose trajectory no POI figure shows."""
    shown = pd.read_csv(out / "table2b_usable.csv").query("poi in (2, 4)").task_id.dropna()
    return sorted({p.stem for p in (out / "tasks").glob("*full*.parquet")} - set(shown))[0]


@pytest.mark.report
@pytest.mark.parametrize("in_figure", [True, False], ids=["in-the-figures", "elsewhere"])
@pytest.mark.parametrize("damage", [truncate, Path.unlink], ids=["truncated", "missing"])
def test_a_damaged_trajectory_leaves_out_only_its_figures_with_one_line_each(finished, in_figure, damage):
    cfg, out = finished
    page = (out / "report.html").read_text()
    figures = page.count("class='plot' id='external-poi-")
    assert "Time series of POIs 2 and 4" in page and figures   # the study has POI figures
    task_id = BASELINE if in_figure else not_in_a_figure(out)
    damage(trajectory(out, task_id))
    result = invoke("report", cfg, out)
    assert result.exit_code == 0 and "Traceback" not in result.output, result.output
    page = (out / "report.html").read_text()
    if in_figure:   # the baseline is in every POI figure: each is left out, with a note naming the file
        warnings = warnings_in(result.output)
        assert len(warnings) == figures and all(str(trajectory(out, task_id)) in w and "left out" in w
                                                and "'acstudy run' runs its task again" in w for w in warnings)
        assert "class='plot' id='external-poi-" not in page and page.count("left out: ") == figures
    else:           # in no figure: not even read
        assert warnings_in(result.output) == [] and "Time series of POIs 2 and 4" in page


# --- item 12: consolidation survives an interrupt; the lock survives a deleted study.lock -----

@pytest.mark.parametrize("where", ["progress-close", "consolidate", "log"])
def test_an_interrupt_after_the_last_task_still_consolidates_every_task(finished, monkeypatch, where):
    """The first Ctrl-C raises KeyboardInterrupt wherever the run is; right after the last task
    file is written that is past the task loop (closing the progress bar, consolidating,
    logging). results.parquet must still be written, from every task, and verify."""
    import study.batch.run as run_module
    cfg, out = finished
    (out / "results.parquet").unlink()
    for path in sorted((out / "tasks").glob("*.parquet"))[2:]:
        path.unlink()
    targets = {"progress-close": (run_module.Progress, "close"), "consolidate": (StudyStore, "consolidate"),
               "log": (RunLog, "append")}
    owner, name = targets[where]
    real, calls = getattr(owner, name), []

    def interrupted_once(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(owner, name, interrupted_once)
    result = invoke("run", cfg, out, "--workers", "1")
    assert result.exit_code == 130 and "interrupted with 4 of 4 tasks done and kept" in result.output, result.output
    assert len(pd.read_parquet(out / "results.parquet")) == 4
    assert StudyStore(out).results_problem() is None






@pytest.mark.subprocess
def test_ctrl_c_right_after_the_last_task_file_leaves_results_of_every_task(finished):
    cfg, out = finished
    (out / "results.parquet").unlink()
    (out / "tasks" / "external.full-relaxed-0002.parquet").unlink()   # the last task of the plan
    proc = start_run(cfg, out, "--workers", "1")
    try:
        wait_for_tasks(out, 4, proc, timeout=90.0, poll_s=0.005)
        os.kill(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode in (0, 130) and "Traceback" not in err, err
    assert len(pd.read_parquet(out / "results.parquet")) == 4, err
    assert StudyStore(out).results_problem() is None


@pytest.mark.subprocess
def test_deleting_study_lock_during_a_run_does_not_let_a_second_writer_in(tmp_path):
    cfg = study_config(tmp_path, n_samples=10, run_length=596)
    out = tmp_path / "busy"
    assert invoke("sample", cfg, out).exit_code == 0
    first = start_run(cfg, out)
    try:
        wait_for_tasks(out, 1, first, timeout=90.0, poll_s=0.005)
        (out / "study.lock").unlink()
        for command in ("run", "report", "sample", "study"):
            result = invoke(command, cfg, out)
            assert result.exit_code == 2 and "in use by" in result.output, result.output
            assert len(result.output.strip().splitlines()) == 1
        assert first.poll() is None, "the first run should still be running"
        _, err = first.communicate(timeout=180)
    finally:
        if first.poll() is None:
            os.killpg(first.pid, signal.SIGKILL)
    assert first.returncode == 0, err
    rows = pd.read_parquet(out / "results.parquet")
    assert len(rows) == 11 and (rows.status == "ok").all()


def test_a_file_removed_while_being_written_names_that_cause(tmp_path, monkeypatch):
    from study.batch.files import StudyError, write_file

    def vanished(path, data):
        raise FileNotFoundError(2, os.strerror(2))

    monkeypatch.setattr("study.batch.files.atomic_write_bytes", vanished)
    with pytest.raises(StudyError) as caught:
        write_file(tmp_path / "x.parquet", b"")
    assert "removed while it was being written" in str(caught.value) and "disk space" not in str(caught.value)


@pytest.mark.parametrize("command", ["run", "report"])
def test_run_or_report_of_a_folder_that_is_not_there_creates_nothing(tmp_path, command):
    cfg = study_config(tmp_path)
    for out in (tmp_path / "nonexist_dir", tmp_path / "typo_dir" / "x"):
        result = invoke(command, cfg, out)
        assert result.exit_code == 2 and result.output.count("\n") == 1, result.output
        assert f"error: {out}: no study here (no such folder)" in result.output
        assert not out.exists() and not (tmp_path / "typo_dir").exists()


@pytest.mark.parametrize("command, fragment", [("run", "no samples file"), ("report", "holds no study")])
def test_a_refused_run_or_report_leaves_no_lock_file_in_a_folder_that_had_none(tmp_path, command, fragment):
    cfg = study_config(tmp_path)
    out = tmp_path / "empty"
    out.mkdir()
    result = invoke(command, cfg, out)
    assert result.exit_code == 2 and fragment in result.output and result.output.count("\n") == 1, result.output
    assert list(out.iterdir()) == []


def test_a_refused_report_keeps_an_existing_lock_file(finished):
    cfg, out = finished
    assert (out / "study.lock").read_bytes() == b""
    (out / "samples.parquet").unlink()
    assert invoke("report", cfg, out).exit_code == 2
    assert (out / "study.lock").read_bytes() == b""


def test_a_resumed_scan_takes_rows_from_a_verified_results_file_and_still_hashes_trajectories(finished, monkeypatch):
    """While results.parquet's manifest matches the task files, a resumed run's scan takes the
    rows from it (no task file is parsed) and they equal the files' own; a changed trajectory is
    still caught, and a changed task file sends the scan back to the files."""
    cfg, out = finished
    store = StudyStore(out)
    ids = sorted(p.stem for p in (out / "tasks").glob("*.parquet"))
    digest = store.read_manifest()["config_hash"]
    by_files = store.scan_tasks()
    monkeypatch.setattr(StudyStore, "read_task_file", lambda self, path: pytest.fail(f"parsed {path}"))
    fast = store.scan_tasks(digest, ids)
    assert sorted(fast.rows) == ids and not fast.invalid
    for task_id in ids:
        own = by_files.rows[task_id]
        pd.testing.assert_frame_equal(fast.rows[task_id][own.columns], own, check_dtype=False)
    row = fast.rows[BASELINE].iloc[0]
    series = store.timeseries_path(row["preset"], row["scenario"], BASELINE)
    series.write_bytes(series.read_bytes()[:-8])
    assert "its trajectory" in store.scan_tasks(digest, ids).invalid[BASELINE]
    monkeypatch.undo()
    task = out / "tasks" / f"{ids[-1]}.parquet"
    task.write_bytes(task.read_bytes()[:-8])          # the manifest no longer matches: files again
    assert "unreadable" in store.scan_tasks(digest, ids).invalid[ids[-1]]


def test_an_unreadable_results_file_that_matches_its_manifest_sends_the_scan_to_the_task_files(finished, monkeypatch):
    """A results.parquet whose SHA-256 its manifest records but that pyarrow cannot read (only a
    pyarrow unable to read its own file could leave one) costs the shortcut, not the resume; and
    rebuilding a stale results file checks the task files against it once, not twice."""
    cfg, out = finished
    store = StudyStore(out)
    ids = sorted(p.stem for p in (out / "tasks").glob("*.parquet"))
    digest = store.read_manifest()["config_hash"]
    by_files = store.scan_tasks()
    garbage = b"PAR1 not a parquet file"
    manifest = json.loads(store.results_manifest_path.read_bytes())
    store.results_path.write_bytes(garbage)
    store.results_manifest_path.write_text(json.dumps({**manifest, "results_sha256": hashlib.sha256(garbage).hexdigest()}))
    assert store.results_problem() is None
    scan = store.scan_tasks(digest, ids)
    assert sorted(scan.rows) == ids and not scan.invalid
    pd.testing.assert_frame_equal(scan.rows[BASELINE], by_files.rows[BASELINE])
    calls = []
    real = StudyStore.results_problem
    monkeypatch.setattr(StudyStore, "results_problem", lambda self: calls.append(1) or real(self))
    warned = []
    rebuilt = store.verified_results(digest, ids, warn=warned.append)
    assert len(rebuilt) == len(ids) and "unreadable" in warned[0] and len(calls) == 1
