"""What the command-line tests share: a runner, the one-line refusal check, a study invocation,
a byte-for-byte snapshot of a folder, a study run in a process of its own, and the small
clutch-only study's configuration, sampled and run."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from typer.testing import CliRunner

from study.cli import app

runner = CliRunner()


def refused(args: list, *fragments: str) -> str:
    """Run the CLI; assert exit 2, one 'error:' line on stderr holding ``fragments``, no traceback."""
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    assert not isinstance(result.exception, Exception) or isinstance(result.exception, SystemExit), result.exception
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


def invoke(command: str, cfg: Path, out: Path, *extra: str):
    return runner.invoke(app, [command, "--config", str(cfg), "--out", str(out), *extra])


def snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def checked_copy(finished: tuple[Path, Path], study_config) -> tuple[Path, Path]:
    """``finished`` (a test's copy of the session's clutch-only study) after checking that the
    module's own ``study_config`` still writes that study's configuration."""
    cfg, out = finished
    expected = out.parent / "expected"
    expected.mkdir()
    assert snapshot(cfg) == snapshot(study_config(expected))
    shutil.rmtree(expected)
    return cfg, out


def start_run(cfg: Path, out: Path, *extra: str) -> subprocess.Popen:
    """``acstudy run`` in its own session (so the test can find every process it started)."""
    return subprocess.Popen([sys.executable, "-m", "study", "run", "--config", str(cfg), "--out", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})


def wait_for_tasks(out: Path, count: int, proc: subprocess.Popen, timeout: float = 60.0,
                   poll_s: float = 0.02) -> None:
    """Wait until ``count`` task files exist (checked every ``poll_s``), or fail after ``timeout``."""
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        if len(list((out / "tasks").glob("*.parquet"))) >= count:
            return
        time.sleep(poll_s)
    raise AssertionError(f"the run did not reach {count} finished tasks (exit {proc.poll()})")


def clutch_only_config(folder: Path, run_length_s: float = 30) -> Path:
    """The configuration of the shared study: 2 clutch-only samples, 30-s runs (or ``run_length_s``)."""
    cfg = folder / "cfg"
    cfg.mkdir(exist_ok=True)
    (cfg / "study.toml").write_text('name = "t"\nscenarios = ["clutch-only"]\nheld_out_cycles = []\n[sampling]\nn_samples = 2\n')
    (cfg / "plant.toml").write_text(f"[simulation]\nrun_length_s = {run_length_s:g}\n")
    return cfg


def sample_and_run(cfg: Path, out: Path) -> None:
    """``acstudy sample`` and ``acstudy run --workers 1`` of configuration ``cfg`` into ``out``."""
    for args in (["sample"], ["run", "--workers", "1"]):
        result = runner.invoke(app, [*args, "--config", str(cfg), "--out", str(out)])
        assert result.exit_code == 0, result.output
