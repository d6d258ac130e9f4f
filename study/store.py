"""The study directory on disk. Every write is atomic (temporary file + rename), so a study
killed at any moment leaves only whole files and resumes where it stopped. Every writer holds the
directory's exclusive advisory lock (``study.lock``), so two processes never write one study.

Layout of ``outputs/<name>/``::

    study.lock                  who holds the lock now (pid, host, command); empty when free
    study.json                  resolved configuration and its hash (guards against mixing)
    samples.parquet             LHS samples: unit-cube coordinates and scaled weights
    tasks/<task_id>.parquet     one result row per finished task (its presence = done)
    timeseries/scenario=<s>/<task_id>.parquet   per-second trajectory (hive-partitioned)
    results.parquet             all task rows, consolidated after each run
    report.html, table*.csv     written by ``acstudy report``
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from contextlib import contextmanager
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from plant.files import atomic_write_bytes
from study.config import ResolvedConfig


class StudyError(ValueError):
    """A study directory is unusable: missing or corrupt files, a configuration mismatch."""


def atomic_write_parquet(path: Path, frame: pd.DataFrame) -> None:
    sink = pa.BufferOutputStream()
    pq.write_table(pa.Table.from_pandas(frame, preserve_index=False), sink)
    atomic_write_bytes(path, sink.getvalue().to_pybytes())


class StudyStore:
    """Read and write one study directory."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self._lock_fd: int | None = None

    # paths
    @property
    def lock_path(self) -> Path:
        return self.root / "study.lock"

    @property
    def manifest(self) -> Path:
        return self.root / "study.json"

    @property
    def samples_path(self) -> Path:
        return self.root / "samples.parquet"

    @property
    def tasks_dir(self) -> Path:
        return self.root / "tasks"

    @property
    def timeseries_dir(self) -> Path:
        return self.root / "timeseries"

    @property
    def results_path(self) -> Path:
        return self.root / "results.parquet"

    @property
    def run_log_path(self) -> Path:
        return self.root / "runs.jsonl"

    def log_run(self, entry: dict) -> None:
        """Append one line per 'acstudy run' (wall time, tasks run, workers, backend)."""
        with self.lock():
            lines = self.run_log_path.read_text() if self.run_log_path.exists() else ""
            atomic_write_bytes(self.run_log_path, (lines + json.dumps(entry) + "\n").encode())

    def read_run_log(self) -> list[dict]:
        if not self.run_log_path.exists():
            return []
        out = []
        for line in self.run_log_path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
        return out

    def task_path(self, task_id: str) -> Path:
        return self.tasks_dir / f"{task_id}.parquet"

    def timeseries_path(self, scenario: str, task_id: str) -> Path:
        return self.timeseries_dir / f"scenario={scenario}" / f"{task_id}.parquet"

    # the writer's lock
    @contextmanager
    def lock(self, command: str = "write"):
        """Hold the study's exclusive lock while writing (re-entrant within this store).

        ``fcntl.flock`` on ``study.lock``: the kernel releases it when the holder exits, however it
        dies, so a stale lock never blocks a resume. The holder writes who it is into the file,
        so a refused writer can name it. Only the holder removes stale temporary files.
        """
        if self._lock_fd is not None:
            yield
            return
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise StudyError(f"{self.root}: output directory is not writable ({exc.strerror})") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 4096, 0).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise StudyError(f"{self.root}: in use by {holder}; wait for it to finish or stop it, "
                             "then run again") from None
        holder = (f"acstudy {command} (pid {os.getpid()} on {socket.gethostname()}, "
                  f"since {time.strftime('%Y-%m-%dT%H:%M:%S')})")
        os.ftruncate(fd, 0)
        os.pwrite(fd, holder.encode(), 0)
        self._lock_fd = fd
        try:
            yield
        finally:
            self._lock_fd = None
            os.ftruncate(fd, 0)  # free again: the file names no holder
            os.close(fd)         # closing the descriptor releases the lock

    # manifest and configuration guard
    def ensure_writable(self) -> None:
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            probe = self.root / ".write-probe"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as exc:
            raise StudyError(f"{self.root}: output directory is not writable ({exc.strerror})") from exc

    def bind(self, config: ResolvedConfig) -> None:
        """Record the configuration, or refuse if the directory holds another one's results."""
        with self.lock():
            self.ensure_writable()
            # Under the lock no other writer is active: every temporary file is a dead writer's.
            for stale in self.root.rglob(".*.tmp"):
                stale.unlink(missing_ok=True)
            digest = config.hash()
            if self.manifest.exists():
                stored = self.read_manifest()
                if stored.get("config_hash") != digest:
                    raise StudyError(
                        f"{self.root}: holds results of configuration {stored.get('config_hash')}, "
                        f"but the current configuration is {digest}; refusing to mix them. Use another "
                        "study name (study.toml 'name' or --out) or remove the directory.")
                return
            body = {"config_hash": digest, "config": config.as_dict()}
            atomic_write_bytes(self.manifest, json.dumps(body, indent=2).encode())

    def read_manifest(self) -> dict:
        try:
            return json.loads(self.manifest.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise StudyError(f"{self.manifest}: unreadable study manifest ({exc})") from exc

    # samples
    def write_samples(self, samples: pd.DataFrame) -> None:
        with self.lock():
            atomic_write_parquet(self.samples_path, samples)

    def read_samples(self) -> pd.DataFrame:
        if not self.samples_path.exists():
            raise StudyError(f"{self.samples_path}: no samples file; run 'acstudy sample' first")
        try:
            frame = pd.read_parquet(self.samples_path)
        except Exception as exc:  # pyarrow raises several types for a damaged file
            raise StudyError(f"{self.samples_path}: corrupt samples file ({exc})") from exc
        needed = {"sample_id", "k_tair", "k_w", "k_dpic"}
        missing = needed - set(frame.columns)
        if missing:
            raise StudyError(f"{self.samples_path}: missing columns {sorted(missing)}")
        return frame

    # tasks
    def done_task_ids(self) -> set[str]:
        if not self.tasks_dir.exists():
            return set()
        return {p.stem for p in self.tasks_dir.glob("*.parquet")}

    def write_task(self, row: dict, trajectory: pd.DataFrame | None) -> None:
        """Trajectory first, then the row: a row on disk means the task is complete."""
        with self.lock():
            if trajectory is not None:
                atomic_write_parquet(self.timeseries_path(row["scenario"], row["task_id"]), trajectory)
            atomic_write_parquet(self.task_path(row["task_id"]), pd.DataFrame([row]))

    def read_task_rows(self) -> pd.DataFrame:
        paths = sorted(self.tasks_dir.glob("*.parquet")) if self.tasks_dir.exists() else []
        if not paths:
            return pd.DataFrame()
        return pd.concat([pd.read_parquet(p) for p in paths], ignore_index=True)

    def consolidate(self) -> pd.DataFrame:
        rows = self.read_task_rows()
        if not rows.empty:
            with self.lock():
                atomic_write_parquet(self.results_path, rows)
        return rows

    def read_results(self) -> pd.DataFrame:
        if self.results_path.exists():
            return pd.read_parquet(self.results_path)
        rows = self.read_task_rows()
        if rows.empty:
            raise StudyError(f"{self.root}: no results; run 'acstudy run' first")
        return rows

    def read_timeseries(self, task_ids: list[str] | None = None) -> pd.DataFrame:
        """The per-second trajectories as one table (pyarrow dataset, scenario partition)."""
        import pyarrow.dataset as ds
        dataset = ds.dataset(self.timeseries_dir, format="parquet", partitioning="hive")
        flt = ds.field("task_id").isin(task_ids) if task_ids else None
        return dataset.to_table(filter=flt).to_pandas()

