"""Running the study: per plant preset, the baseline, every LHS sample x SLMPC scenario x clutch
treatment and every grid point of every rule-based peer family is one closed-loop task. Workers get configuration values, build their own plant and controller and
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

from study.config import ResolvedConfig
from study.parameters import PEER_SCENARIOS
from study.runner import PARAMETER_COLUMNS, run_one, score
from study.store import StudyError, StudyStore

#: Seconds to wait for a Dask scheduler before giving up.
SCHEDULER_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class Task:
    task_id: str
    preset: str            # plant preset (plant/presets/)
    scenario: str          # baseline, thermostat, setpoint, clutch-only, full
    clutch: str            # relaxed, exact for the SLMPC ("-" otherwise)
    sample_id: int         # LHS sample or peer grid point; -1 for the baseline
    parameters: dict       # the family's parameters (weights, bands, set-point offset)


def peer_points(config: ResolvedConfig, scenario: str) -> list[dict[str, float]]:
    """The grid of a rule-based peer family (study.toml [peers.<family>])."""
    return getattr(config.study.peers, scenario).points()


def plan_tasks(config: ResolvedConfig, samples: pd.DataFrame) -> list[Task]:
    """Per preset: the baseline once, every LHS sample for every SLMPC scenario and clutch
    treatment, every grid point of every peer family."""
    tasks = []
    for preset in config.study.presets:
        tasks.append(Task(f"{preset}.baseline", preset, "baseline", "-", -1, {}))
        for scenario in config.study.scenarios:
            if scenario in PEER_SCENARIOS:
                for i, point in enumerate(peer_points(config, scenario)):
                    tasks.append(Task(f"{preset}.{scenario}-{i:03d}", preset, scenario, "-", i, point))
                continue
            for clutch in config.study.clutch_treatments:
                for row in samples.itertuples():
                    weights = {"k_tair": float(row.k_tair), "k_w": float(row.k_w), "k_dpic": float(row.k_dpic)}
                    tasks.append(Task(f"{preset}.{scenario}-{clutch}-{int(row.sample_id):04d}", preset,
                                      scenario, clutch, int(row.sample_id), weights))
    return tasks


def execute_task(config: ResolvedConfig, task: Task, config_hash: str):
    """Run one task; never raises: a failure becomes a row with its message."""
    started = time.perf_counter()
    row = {"task_id": task.task_id, "preset": task.preset, "scenario": task.scenario,
           "clutch": task.clutch, "sample_id": task.sample_id,
           **{k: task.parameters.get(k, math.nan) for k in PARAMETER_COLUMNS},
           "cycle": config.cycle.name, "cycle_sha256": config.cycle.sha256,
           "config_hash": config_hash, "host": socket.gethostname(), "pid": os.getpid()}
    try:
        traj = run_one(config, task.scenario, task.clutch if task.clutch != "-" else "relaxed",
                       task.parameters, task.preset)
        row.update(score(config, traj))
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


def run_study(config: ResolvedConfig, store: StudyStore, *, workers: int,
              backend: str = "loky", scheduler: str | None = None, stream=None) -> pd.DataFrame:
    """Run every pending task, writing each result as it finishes; returns all result rows."""
    import sys
    stream = stream or sys.stderr
    store.bind(config)
    samples = store.read_samples()
    expected = config.study.sampling.n_samples
    if len(samples) != expected:
        raise StudyError(f"{store.samples_path}: holds {len(samples)} samples but the configuration "
                         f"asks for {expected}; run 'acstudy sample' again")
    tasks = plan_tasks(config, samples)
    done = store.done_task_ids()
    pending = [t for t in tasks if t.task_id not in done]
    digest = config.hash()
    progress = Progress(len(tasks), len(tasks) - len(pending), stream)
    started = time.perf_counter()
    if pending:
        calls = (delayed(execute_task)(config, t, digest) for t in pending)
        if backend == "dask":
            if not scheduler:
                raise StudyError("--backend dask needs --scheduler ADDRESS (e.g. tcp://host:8786)")
            with dask_backend(scheduler):
                for row, frame in Parallel(n_jobs=-1, return_as="generator_unordered")(calls):
                    store.write_task(row, frame)
                    progress.update(row["status"] == "ok")
        else:
            parallel = Parallel(n_jobs=workers, backend="loky" if workers > 1 else "sequential",
                                return_as="generator_unordered", batch_size=1)
            for row, frame in parallel(calls):
                store.write_task(row, frame)
                progress.update(row["status"] == "ok")
    progress.close()
    rows = store.consolidate()
    store.log_run({"finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"), "wall_time_s": time.perf_counter() - started,
                   "tasks_run": len(pending), "failed": progress.failed, "workers": workers if backend != "dask" else None,
                   "backend": backend, "scheduler": scheduler})
    return rows
