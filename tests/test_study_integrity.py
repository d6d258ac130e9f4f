"""The study directory defends itself: one writer at a time, samples and rows checked against the
configuration, damaged task files re-run, workers that die with their parent, clean interrupts."""

import json
import os
import random
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from study.batch.store import StudyStore
from cli_helpers import checked_copy, invoke, snapshot, start_run, wait_for_tasks

runner = CliRunner()


def study_config(tmp_path: Path, n_samples=2, run_length=30, name="cfg") -> Path:
    cfg = tmp_path / name
    cfg.mkdir(exist_ok=True)
    (cfg / "study.toml").write_text(f'name = "t"\nscenarios = ["clutch-only"]\nheld_out_cycles = []\n[sampling]\nn_samples = {n_samples}\n')
    (cfg / "plant.toml").write_text(f"[simulation]\nrun_length_s = {run_length}\n")
    return cfg






@pytest.fixture
def finished(clutch_only_finished):
    """This test's own copy of a finished 3-task study (baseline + 2 clutch-only samples, 30 s
    each, as study_config writes), run once per session (conftest.py)."""
    return checked_copy(clutch_only_finished, study_config)


# --- 3. one writer at a time -------------------------------------------------------------

@pytest.mark.parametrize("command", ["run", "sample", "study", "report"])
def test_a_second_writer_is_refused_naming_the_holder(finished, command):
    cfg, out = finished
    stale = out / "tasks" / ".external.baseline.parquet.abc.tmp"  # the holder's file being written
    stale.write_bytes(b"half")
    with StudyStore(out).lock("run"):
        before = snapshot(out)
        result = invoke(command, cfg, out)
        assert snapshot(out) == before
    assert result.exit_code == 2
    assert f"in use by acstudy run (pid {os.getpid()} on " in result.output
    assert len(result.output.strip().splitlines()) == 1
    # Once the lock is free, the next writer takes it and removes the dead writer's temporary file.
    assert invoke("run", cfg, out, "--workers", "1").exit_code == 0
    assert not stale.exists() and (out / "study.lock").read_bytes() == b""


@pytest.mark.subprocess
def test_a_run_started_beside_a_running_one_is_refused_and_the_first_finishes(tmp_path):
    cfg = study_config(tmp_path, n_samples=10, run_length=596)
    out = tmp_path / "busy"
    assert invoke("sample", cfg, out).exit_code == 0
    first = start_run(cfg, out)
    try:
        wait_for_tasks(out, 1, first)
        for command in ("run", "sample", "study"):
            result = invoke(command, cfg, out)
            assert result.exit_code == 2 and f"(pid {first.pid} on " in result.output, result.output
        assert first.poll() is None, "the first run should still be running"
        _, err = first.communicate(timeout=120)
    finally:
        if first.poll() is None:
            os.killpg(first.pid, 9)
    assert first.returncode == 0, err
    rows = pd.read_parquet(out / "results.parquet")
    assert len(rows) == 11 and rows.task_id.is_unique and (rows.status == "ok").all()
    assert len(StudyStore(out).run_log.read()) == 1


# --- 1. samples checked against a fresh draw ---------------------------------------------

def edit_k_w(frame):
    frame.loc[1, "k_w"] += 1.0
    return frame


@pytest.mark.parametrize("edit, fragment", [
    (edit_k_w, "sample 1 has k_w = "),
    (lambda f: f.assign(unit_k_tair=f.unit_k_tair[::-1].to_numpy()), "sample 0 has unit_k_tair = "),
    (lambda f: f.iloc[:1], "holds 1 samples"),
    (lambda f: f.drop(columns="unit_k_w"), "holds 2 samples with columns"),
], ids=["k_w", "unit-swapped", "row-dropped", "column-dropped"])
def test_samples_edited_after_a_kill_are_refused(finished, edit, fragment):
    cfg, out = finished
    (out / "tasks" / "external.clutch-only-relaxed-0001.parquet").unlink()  # the kill: one task still to run
    samples = pd.read_parquet(out / "samples.parquet")
    edit(samples).to_parquet(out / "samples.parquet", index=False)
    before = snapshot(out)
    for command in ("run", "sample"):
        result = invoke(command, cfg, out)
        assert result.exit_code == 2, result.output
        assert fragment in result.output and "samples.parquet" in result.output
        assert "acstudy sample" in result.output and len(result.output.strip().splitlines()) == 1
    assert snapshot(out) == before


# --- 2. the study's identity: study.json and the rows ------------------------------------

def other_configuration(cfg: Path, out: Path) -> None:
    (out / "study.json").unlink()
    (cfg / "plant.toml").write_text("[simulation]\nrun_length_s = 31\n")


def other_samples_digest(cfg: Path, out: Path) -> None:
    manifest = json.loads((out / "study.json").read_text())
    manifest["samples_sha256"] = "0" * 64
    (out / "study.json").write_text(json.dumps(manifest, indent=2))


@pytest.mark.parametrize("change, fragment", [
    (other_configuration, "(and there is no study.json)"),
    (other_samples_digest, "records samples 000000000000"),
], ids=["no-manifest-other-config", "other-samples-digest"])
def test_another_identity_is_refused_from_the_rows_or_the_manifest(finished, change, fragment):
    cfg, out = finished
    change(cfg, out)
    before = snapshot(out)
    for command in ("run", "sample", "study"):
        result = invoke(command, cfg, out)
        assert result.exit_code == 2 and "refusing to mix" in result.output and fragment in result.output
        assert len(result.output.strip().splitlines()) == 1
    assert snapshot(out) == before


def test_a_lost_manifest_is_restored_from_rows_of_the_same_configuration(finished):
    cfg, out = finished
    manifest = (out / "study.json").read_bytes()
    assert "samples_sha256" in json.loads(manifest)
    tasks = {p.name: p.read_bytes() for p in (out / "tasks").glob("*.parquet")}
    (out / "study.json").unlink()
    result = invoke("run", cfg, out, "--workers", "1")
    assert result.exit_code == 0, result.output
    assert (out / "study.json").read_bytes() == manifest
    assert {p.name: p.read_bytes() for p in (out / "tasks").glob("*.parquet")} == tasks


# --- 4. damaged task files are reported and run again ------------------------------------

TASK = "external.clutch-only-relaxed-0001"


def task_file(out):
    return out / "tasks" / f"{TASK}.parquet"


def series_file(out):
    return out / "timeseries" / "preset=external" / "scenario=clutch-only" / f"{TASK}.parquet"


def truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])


def flip_energy_byte(path: Path) -> None:
    """Change one byte of the energy value in its data page (pyarrow still reads the file)."""
    data = bytearray(path.read_bytes())
    meta = pq.ParquetFile(path).metadata
    chunk = meta.row_group(0).column(meta.schema.names.index("energy_total_kj"))
    value = struct.pack("<d", pd.read_parquet(path).energy_total_kj.iloc[0])
    start = chunk.dictionary_page_offset or chunk.data_page_offset   # the column's pages
    at = data.index(value, start, start + chunk.total_compressed_size)
    data[at] ^= 0x01
    path.write_bytes(bytes(data))
    assert pd.read_parquet(path).energy_total_kj.iloc[0] != struct.unpack("<d", value)[0]


def flip_middle_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))


def rewrite_row(out: Path, **changes) -> None:
    """Replace the task's row by an intact file (right digest) with other contents."""
    from study.batch.files import parquet_bytes
    row = StudyStore(out).read_task_file(task_file(out)).iloc[0].to_dict()
    row.update(changes)
    row = {k: v for k, v in row.items() if v is not DROP}
    task_file(out).write_bytes(parquet_bytes(pd.DataFrame([row]), with_digest=True))


DROP = object()


@pytest.mark.parametrize("damage, fragment", [
    (lambda out: truncate(task_file(out)), "unreadable"),
    (lambda out: flip_energy_byte(task_file(out)), "differ from what was written"),
    (lambda out: shutil.copy(out / "tasks" / "external.clutch-only-relaxed-0000.parquet", task_file(out)),
     "holds task 'external.clutch-only-relaxed-0000'"),
    (lambda out: rewrite_row(out, config_hash="0123456789abcdef"), "configuration 0123456789abcdef"),
    (lambda out: rewrite_row(out, status=DROP), "missing ['status']"),
    (lambda out: task_file(out).write_bytes(pd.read_parquet(task_file(out)).to_parquet()), "no content digest"),
    (lambda out: truncate(series_file(out)), "its trajectory"),
    (lambda out: flip_middle_byte(series_file(out)), "its trajectory"),
    (lambda out: series_file(out).unlink(), "its trajectory"),
], ids=["truncated", "data-byte", "other-task", "other-config", "missing-column", "no-digest",
        "series-truncated", "series-byte", "series-missing"])
def test_a_damaged_task_file_is_reported_and_run_again(finished, damage, fragment):
    cfg, out = finished
    original = pd.read_parquet(out / "results.parquet").set_index("task_id")
    damage(out)
    result = invoke("run", cfg, out, "--workers", "1")
    assert result.exit_code == 0, result.output
    reports = [line for line in result.output.splitlines() if TASK in line]
    assert len(reports) == 1 and fragment in reports[0] and "running the task again" in reports[0], result.output
    rows = pd.read_parquet(out / "results.parquet").set_index("task_id")
    assert len(rows) == 3 and (rows.status == "ok").all()
    metrics = ["rmse_c", "energy_total_kj", "clutch_changes"]
    pd.testing.assert_frame_equal(rows.loc[original.index, metrics], original[metrics])
    assert StudyStore(out).read_task_file(task_file(out)).status.iloc[0] == "ok"  # row and trajectory intact


# --- 5 and 8. killed or interrupted runs: no surviving workers, a clean interrupt ----------

def session_members(session: int) -> list[int]:
    """Live processes of a session, from /proc (zombies hold nothing and are left out)."""
    members = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == session and fields[0] != "Z":
            members.append(int(stat.parent.name))
    return members


@pytest.mark.subprocess
@pytest.mark.multiprocess
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT], ids=lambda s: s.name)
def test_a_killed_run_leaves_no_workers_and_an_interrupted_one_ends_cleanly(tmp_path, sig):
    # 25 tasks of ~0.2 s on two workers: the signal lands while tasks run, however fast they got
    cfg = study_config(tmp_path, n_samples=24, run_length=596)
    out = tmp_path / "signalled"
    assert invoke("sample", cfg, out).exit_code == 0
    proc = start_run(cfg, out, "--workers", "2")
    try:
        wait_for_tasks(out, 1, proc)
        time.sleep(random.uniform(0.0, 0.3))  # somewhere while tasks are running
        os.kill(proc.pid, sig)                # the parent only: its workers must follow by themselves
        _, err = proc.communicate(timeout=30)
        deadline = time.time() + 5
        while session_members(proc.pid) and time.time() < deadline:
            time.sleep(0.1)
        assert session_members(proc.pid) == [], "workers outlived their parent"
    finally:
        for pid in session_members(proc.pid):
            os.kill(pid, signal.SIGKILL)
    if sig == signal.SIGKILL:
        return
    assert proc.returncode == 128 + sig, err
    last = err.strip().splitlines()[-1]
    assert "interrupted with" in last and "run 'acstudy run' again to resume" in last
    assert sum("error:" in line for line in err.splitlines()) == 1 and "Traceback" not in err
    store = StudyStore(out)
    scan = store.scan_tasks()
    assert scan.invalid == {} and 1 <= len(scan.rows) < 25
    assert sorted(pd.read_parquet(out / "results.parquet").task_id) == sorted(scan.rows)
    assert store.run_log.read()[-1]["interrupted"] is True


def test_an_interrupt_right_after_a_task_file_is_written_keeps_that_task_in_the_results(tmp_path, monkeypatch):
    """The race behind a rare SIGINT failure: the interrupt lands after a task's file is on
    disk but before the run recorded it. results.parquet must still list every task kept, and
    the rerun runs only the rest."""
    cfg = study_config(tmp_path)
    out = tmp_path / "study"
    assert invoke("sample", cfg, out).exit_code == 0
    real, calls = StudyStore.write_encoded, []

    def written_then_interrupted(self, task):
        calls.append(task.row["task_id"])
        frame = real(self, task)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return frame

    monkeypatch.setattr(StudyStore, "write_encoded", written_then_interrupted)
    result = invoke("run", cfg, out, "--workers", "1")
    assert result.exit_code != 0 and "interrupted with 2 of 3 tasks done" in result.output, result.output
    monkeypatch.setattr(StudyStore, "write_encoded", real)
    kept = sorted(StudyStore(out).scan_tasks().rows)
    assert kept == sorted(calls) and sorted(pd.read_parquet(out / "results.parquet").task_id) == kept
    result = invoke("run", cfg, out, "--workers", "1")
    assert result.exit_code == 0 and len(pd.read_parquet(out / "results.parquet")) == 3, result.output
    assert "3 tasks ok, 0 failed, 2 of them kept from before" in result.output   # the summary says it resumed


# --- 6. failed tasks run again on request -----------------------------------------------

def test_retry_failed_runs_the_failed_tasks_again(finished, monkeypatch):
    import study.batch.run as run_module
    cfg, out = finished
    real = run_module.run_one

    def broken(config, controller, clutch="relaxed", parameters=None, preset=None):
        raise RuntimeError("synthetic plant failure")

    for path in (out / "tasks").glob("external.clutch-only-*.parquet"):
        path.unlink()
    monkeypatch.setattr(run_module, "run_one", broken)
    result = invoke("run", cfg, out, "--workers", "1")
    assert result.exit_code == 1 and "run 'acstudy run --retry-failed' to run the 2 failed task(s) again" in result.output
    monkeypatch.setattr(run_module, "run_one", real)
    failed_rows = {p.name: p.read_bytes() for p in (out / "tasks").glob("external.clutch-only-*.parquet")}
    assert invoke("run", cfg, out, "--workers", "1").exit_code == 1  # without the flag: kept as failed
    assert {p.name: p.read_bytes() for p in (out / "tasks").glob("external.clutch-only-*.parquet")} == failed_rows
    result = invoke("run", cfg, out, "--workers", "1", "--retry-failed")
    assert result.exit_code == 0, result.output
    rows = pd.read_parquet(out / "results.parquet")
    assert len(rows) == 3 and (rows.status == "ok").all()


# --- 7. Dask: tasks on the cluster, every scheduler failure one line -----------------------

@pytest.mark.multiprocess
def test_a_one_thread_cluster_runs_every_task_on_its_worker(finished):
    distributed = pytest.importorskip("distributed")
    cfg, out = finished
    shutil.rmtree(out / "tasks")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        result = invoke("run", cfg, out, "--backend", "dask", "--scheduler", cluster.scheduler_address)
    assert result.exit_code == 0, result.output
    rows = pd.read_parquet(out / "results.parquet")
    assert len(rows) == 3 and (rows.status == "ok").all()
    assert os.getpid() not in set(rows.pid)  # not joblib's sequential fallback in this process


@pytest.mark.parametrize("args, fragment, within_s", [
    (["--backend", "dask", "--scheduler", "garbage://x"], "not a Dask scheduler address", 1.0),
    (["--backend", "dask", "--scheduler", "127.0.0.1:notaport"], "not a Dask scheduler address", 1.0),
    pytest.param(["--backend", "dask", "--scheduler", "tcp://127.0.0.1:9"], "cannot reach the Dask scheduler", 6.5,
                 marks=pytest.mark.waits),   # waits out the connect timeout
    (["--scheduler", "tcp://127.0.0.1:9"], "--scheduler: only used with --backend dask", 1.0),
    (["--backend", "dask"], "--backend dask needs --scheduler", 1.0),
], ids=["scheme", "port", "unreachable", "no-backend", "no-scheduler"])
def test_a_bad_scheduler_is_one_line_exit_2_in_time(finished, args, fragment, within_s):
    cfg, out = finished
    (out / "tasks" / "external.baseline.parquet").unlink()  # something to run
    before = snapshot(out)
    started = time.time()
    result = invoke("run", cfg, out, *args)
    assert time.time() - started < within_s
    assert result.exit_code == 2 and fragment in result.output, result.output
    assert len(result.output.strip().splitlines()) == 1
    assert snapshot(out) == before


@pytest.mark.multiprocess
def test_a_scheduler_without_workers_or_one_that_dies_is_one_line_exit_2(finished):
    distributed = pytest.importorskip("distributed")
    cfg, out = finished
    (out / "tasks" / "external.baseline.parquet").unlink()
    with distributed.LocalCluster(n_workers=0, processes=False, protocol="tcp", host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        started = time.time()
        result = invoke("run", cfg, out, "--backend", "dask", "--scheduler", cluster.scheduler_address)
    assert time.time() - started < 7.0
    assert result.exit_code == 2 and "has no workers" in result.output, result.output
    assert len(result.output.strip().splitlines()) == 1
    # A scheduler that dies mid-run.
    cfg = study_config(out.parent, n_samples=8, run_length=596, name="long")
    out = out.parent / "long-study"
    assert invoke("sample", cfg, out).exit_code == 0
    cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None)

    def kill_scheduler_after_first_task():
        while not list((out / "tasks").glob("*.parquet")):
            time.sleep(0.02)
        cluster.close()

    killer = threading.Thread(target=kill_scheduler_after_first_task)
    killer.start()
    result = invoke("run", cfg, out, "--backend", "dask", "--scheduler", cluster.scheduler_address)
    killer.join()
    assert result.exit_code == 2 and "lost the Dask scheduler" in result.output, result.output
    assert "run again to resume" in result.output
    scan = StudyStore(out).scan_tasks()
    assert scan.invalid == {} and 1 <= len(scan.rows) < 25


def _dask_cli(kind: str, *args: str, log: Path) -> subprocess.Popen:
    """A ``dask scheduler`` / ``dask worker`` on 127.0.0.1 in a session of its own (killed as a group)."""
    return subprocess.Popen([sys.executable, "-m", f"distributed.cli.dask_{kind}", *args, "--host", "127.0.0.1",
                             "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=log.open("wb"),
                            start_new_session=True,
                            env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})


def _lines_of(stream, into: list) -> threading.Thread:
    """Read ``stream`` line by line into ``into`` in the background (the test waits on it, bounded)."""
    def read():
        for line in stream:
            into.append((time.time(), line.rstrip("\n")))
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    return reader


@pytest.mark.subprocess
@pytest.mark.multiprocess
def test_every_dask_worker_killed_mid_run_is_said_in_time_and_a_new_worker_finishes_the_run(tmp_path):
    pytest.importorskip("distributed")
    cfg = study_config(tmp_path, n_samples=40, run_length=596)
    out = tmp_path / "orphan"
    assert invoke("sample", cfg, out).exit_code == 0
    info = tmp_path / "scheduler.json"
    procs = [_dask_cli("scheduler", "--port", "0", "--scheduler-file", str(info), log=tmp_path / "scheduler.log")]
    try:
        deadline = time.time() + 30
        while not info.exists() and time.time() < deadline:
            time.sleep(0.05)
        address = json.loads(info.read_text())["address"]
        worker_args = (address, "--nthreads", "1", "--no-nanny")
        procs.append(_dask_cli("worker", *worker_args, log=tmp_path / "worker1.log"))
        run = start_run(cfg, out, "--backend", "dask", "--scheduler", address)
        procs.append(run)
        err: list = []
        _lines_of(run.stderr, err)
        wait_for_tasks(out, 1, run, timeout=90)
        os.killpg(procs[1].pid, signal.SIGKILL)   # the whole worker group, no goodbye to the scheduler
        killed_at = time.time()
        done_before = len(list((out / "tasks").glob("*.parquet")))
        assert done_before < 41, "the run finished before its worker was killed"

        def said(fragment):
            return [at for at, line in err if fragment in line]

        while not said("no workers") and time.time() < killed_at + 20 and run.poll() is None:
            time.sleep(0.05)
        assert said("no workers"), (run.poll(), err)
        assert said("no workers")[0] - killed_at < 10.0   # 5 s of grace, then said at once
        [line] = [line for _, line in err if "no workers" in line]
        assert address in line and "waiting" in line and "dask worker" in line, line
        assert run.poll() is None, "the run should wait for a worker, as docs/study.md says"
        procs.append(_dask_cli("worker", *worker_args, log=tmp_path / "worker2.log"))
        run.wait(timeout=180)
        assert run.returncode == 0, err
        assert said("joined"), err
    finally:
        for proc in procs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)
    rows = pd.read_parquet(out / "results.parquet")
    assert len(rows) == 41 and rows.task_id.is_unique and (rows.status == "ok").all()
