"""The study directory defends itself: one writer at a time, samples and rows checked against the
configuration, damaged task files re-run, workers that die with their parent, clean interrupts."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from study.cli import app
from study.store import StudyStore

runner = CliRunner()


def study_config(tmp_path: Path, n_samples=2, run_length=30, name="cfg") -> Path:
    cfg = tmp_path / name
    cfg.mkdir(exist_ok=True)
    (cfg / "study.toml").write_text(f'name = "t"\nscenarios = ["clutch-only"]\n[sampling]\nn_samples = {n_samples}\n')
    (cfg / "plant.toml").write_text(f"[simulation]\nrun_length_s = {run_length}\n")
    return cfg


def invoke(command: str, cfg: Path, out: Path, *extra: str):
    return runner.invoke(app, [command, "--config", str(cfg), "--out", str(out), *extra])


def snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def start_run(cfg: Path, out: Path, *extra: str) -> subprocess.Popen:
    """``acstudy run`` in its own session (so the test can find every process it started)."""
    return subprocess.Popen([sys.executable, "-m", "study", "run", "--config", str(cfg), "--out", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})


def wait_for_tasks(out: Path, count: int, proc: subprocess.Popen, timeout=60.0) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        if len(list((out / "tasks").glob("*.parquet"))) >= count:
            return
        time.sleep(0.02)
    raise AssertionError(f"the run did not reach {count} finished tasks (exit {proc.poll()})")


@pytest.fixture
def finished(tmp_path):
    """A finished 3-task study (baseline + 2 clutch-only samples, 30 s each)."""
    cfg = study_config(tmp_path)
    out = tmp_path / "study"
    assert invoke("sample", cfg, out).exit_code == 0
    result = invoke("run", cfg, out, "--workers", "1")
    assert result.exit_code == 0, result.output
    return cfg, out


# --- 3. one writer at a time -------------------------------------------------------------

@pytest.mark.parametrize("command", ["run", "sample", "study", "report"])
def test_a_second_writer_is_refused_naming_the_holder(finished, command):
    cfg, out = finished
    stale = out / "tasks" / ".baseline.parquet.abc.tmp"  # the holder's file being written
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
    assert len(StudyStore(out).read_run_log()) == 1
