"""Running the study: every sample x scenario x clutch treatment (plus the baseline once) is one
closed-loop task. Workers get configuration values, build their own plant and controller and
return a flat row plus the trajectory; the parent writes each result the moment it arrives.
"""

from __future__ import annotations

import math
import os
import socket
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass

import pandas as pd
from joblib import Parallel, delayed, parallel_config

from plant.drive_cycle import DriveCycle
from study.config import ResolvedConfig
from study.runner import run_one
from study.sampling import draw_samples
from study.simulation import metrics
from study.store import StudyError, StudyStore, samples_sha256

BASELINE_TASK = "baseline"
#: Seconds to wait for a Dask scheduler before giving up.
SCHEDULER_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class Task:
    task_id: str
    scenario: str          # baseline, clutch-only, full
    clutch: str            # relaxed, exact ("-" for baseline)
    sample_id: int         # -1 for the baseline
    weights: dict


def plan_tasks(config: ResolvedConfig, samples: pd.DataFrame) -> list[Task]:
    """The baseline once, then every sample for every scenario and clutch treatment."""
    tasks = [Task(BASELINE_TASK, "baseline", "-", -1, {})]
    for scenario in config.study.scenarios:
        for clutch in config.study.clutch_treatments:
            for row in samples.itertuples():
                weights = {"k_tair": float(row.k_tair), "k_w": float(row.k_w), "k_dpic": float(row.k_dpic)}
                tasks.append(Task(f"{scenario}-{clutch}-{int(row.sample_id):04d}", scenario, clutch,
                                  int(row.sample_id), weights))
    return tasks


def execute_task(config: ResolvedConfig, cycle: DriveCycle, task: Task, config_hash: str):
    """Run one task; never raises: a failure becomes a row with its message."""
    started = time.perf_counter()
    row = {"task_id": task.task_id, "scenario": task.scenario, "clutch": task.clutch,
           "sample_id": task.sample_id, "k_tair": task.weights.get("k_tair", math.nan),
           "k_w": task.weights.get("k_w", math.nan), "k_dpic": task.weights.get("k_dpic", math.nan),
           "config_hash": config_hash, "host": socket.gethostname(), "pid": os.getpid()}
    try:
        controller = "baseline" if task.scenario == "baseline" else task.scenario
        traj = run_one(config, cycle, controller, task.clutch if task.clutch != "-" else "relaxed",
                       task.weights or None)
        row.update(metrics(traj))
        row.update(status="ok", error="")
        frame = traj.to_frame()
        frame.insert(0, "task_id", task.task_id)
        frame["solver_status"] = frame["solver_status"].astype(str)
    except Exception as exc:  # recorded, never retried forever
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}",
                   traceback=traceback.format_exc(limit=3))
        frame = None
    row["task_wall_time_s"] = time.perf_counter() - started
    return row, frame


@contextmanager
def dask_backend(address: str):
    """joblib's dask backend on an existing cluster; fails fast if it cannot be reached."""
    try:
        from distributed import Client
    except ImportError as exc:  # pragma: no cover - distributed is a core dependency
        raise StudyError("the dask backend needs the 'distributed' package") from exc
    try:
        client = Client(address, timeout=SCHEDULER_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise StudyError(f"cannot reach the Dask scheduler at {address} within "
                         f"{SCHEDULER_TIMEOUT_S:.0f} s ({exc})") from exc
    try:
        with parallel_config(backend="dask", scheduler_host=address):
            yield client
    finally:
        client.close()


class Progress:
    """Completed / failed counts and an ETA on stderr (a live line on a terminal)."""

    def __init__(self, total: int, already: int, stream):
        self.total, self.done, self.failed = total, already, 0
        self.stream = stream
        self.start = time.perf_counter()
        self.started_with = already
        self.live = hasattr(stream, "isatty") and stream.isatty()
        self.last_print = 0.0

    def update(self, ok: bool) -> None:
        self.done += 1
        self.failed += 0 if ok else 1
        now = time.perf_counter()
        if self.live or now - self.last_print > 5.0 or self.done == self.total:
            self.last_print = now
            self.render(now)

    def render(self, now: float) -> None:
        fresh = self.done - self.started_with
        rate = fresh / max(now - self.start, 1e-9)
        eta = (self.total - self.done) / rate if rate > 0 else math.inf
        eta_text = f"{eta:5.0f} s" if math.isfinite(eta) else "   -- "
        width = 30
        filled = int(width * self.done / max(self.total, 1))
        line = (f"[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} done, "
                f"{self.failed} failed, {rate:4.1f} tasks/s, ETA {eta_text}")
        self.stream.write(("\r" + line) if self.live else (line + "\n"))
        self.stream.flush()

    def close(self) -> None:
        if self.live:
            self.stream.write("\n")
            self.stream.flush()


def run_study(config: ResolvedConfig, cycle: DriveCycle, store: StudyStore, *, workers: int,
              backend: str = "loky", scheduler: str | None = None, stream=None) -> pd.DataFrame:
    """Run every pending task, writing each result as it finishes; returns all result rows.
    Holds the study directory's lock throughout (a second writer is refused)."""
    with store.lock("run"):
        return _run_pending(config, cycle, store, workers=workers, backend=backend,
                            scheduler=scheduler, stream=stream)


def _run_pending(config: ResolvedConfig, cycle: DriveCycle, store: StudyStore, *, workers: int,
                 backend: str, scheduler: str | None, stream) -> pd.DataFrame:
    import sys
    stream = stream or sys.stderr
    digest = config.hash()
    store.check_identity(config)  # before the samples, so another configuration is named as such
    sampling = config.study.sampling
    samples = store.verify_samples(draw_samples(sampling), sampling.seed)
    store.bind(config, samples_sha256=samples_sha256(samples))
    tasks = plan_tasks(config, samples)
    scan = store.scan_tasks(digest, [t.task_id for t in tasks])
    for task_id, reason in sorted(scan.invalid.items()):
        stream.write(f"{store.task_path(task_id)}: {reason}; running the task again\n")
    finished = dict(scan.rows)
    pending = [t for t in tasks if t.task_id not in finished]
    progress = Progress(len(tasks), len(tasks) - len(pending), stream)
    started = time.perf_counter()
    if pending:
        calls = (delayed(execute_task)(config, cycle, t, digest) for t in pending)
        if backend == "dask":
            if not scheduler:
                raise StudyError("--backend dask needs --scheduler ADDRESS (e.g. tcp://host:8786)")
            with dask_backend(scheduler):
                for row, frame in Parallel(n_jobs=-1, return_as="generator_unordered")(calls):
                    finished[row["task_id"]] = store.write_task(row, frame)
                    progress.update(row["status"] == "ok")
        else:
            parallel = Parallel(n_jobs=workers, backend="loky" if workers > 1 else "sequential",
                                return_as="generator_unordered", batch_size=1)
            for row, frame in parallel(calls):
                finished[row["task_id"]] = store.write_task(row, frame)
                progress.update(row["status"] == "ok")
    progress.close()
    rows = store.consolidate([finished[t.task_id] for t in tasks if t.task_id in finished])
    store.log_run({"finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"), "wall_time_s": time.perf_counter() - started,
                   "tasks_run": len(pending), "failed": progress.failed, "workers": workers if backend != "dask" else None,
                   "backend": backend, "scheduler": scheduler})
    return rows
