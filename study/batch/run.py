"""Running the study: per plant preset, the baseline, every LHS sample x SLMPC scenario x clutch
treatment and every grid point of every rule-based peer family is one closed-loop task. Workers
get configuration values and a batch of tasks (:data:`TASKS_PER_BATCH`: one message, one copy of
the configuration per batch, not per task), build their own plant and controller per task and
return a flat row plus the trajectory of each; the parent writes each batch's results the moment
they arrive. A killed run loses at most the batches in flight.
"""

from __future__ import annotations

import itertools
import math
import os
import socket
import time
import traceback
from contextlib import closing, nullcontext

import pandas as pd

from study.config import ResolvedConfig
from study.batch.executors import (WorkerDied, check_local_workers, dask_client, dask_results, isolated_result,
                             isolated_results, local_results)
from study import families
from study.loop.build import PARAMETER_COLUMNS, run_one, score, settled_offset_k
from study.batch.sampling import draw_peer_points, draw_samples, scale
from study.batch.files import EncodedTask, StudyError, encode_task, samples_sha256, trajectory_table
from study.batch.store import StudyStore
from study.batch.task import Task
from study.batch.held_out import plan_held_out, stale_cycle_rows, task_config
from study.batch.progress import Progress


def plan_tasks(config: ResolvedConfig, samples: pd.DataFrame) -> list[Task]:
    """Per preset: the baseline once, every LHS sample for every SLMPC scenario and clutch
    treatment, every grid point of every peer family."""
    tasks = []
    for preset in config.study.presets:
        tasks.append(Task(f"{preset}.baseline", preset, "baseline", "-", -1, {}))
        for scenario in config.study.scenarios:
            family = families.family(scenario)
            if not family.is_mpc:
                for i, point in enumerate(peer_points(config, family, preset)):
                    tasks.append(Task(f"{preset}.{scenario}-{i:03d}", preset, scenario, "-", i, point,
                                      family.module))
                continue
            # each sample's unit-cube point over this scenario's own range of each weight
            scaled = {name: scale(samples[f"unit_{name}"].to_numpy(), config.study.sampling.range_for(scenario, name))
                      for name in family.parameters}
            for clutch in config.study.clutch_treatments:
                for i, row in enumerate(samples.itertuples()):
                    weights = {name: float(values[i]) for name, values in scaled.items()}
                    tasks.append(Task(f"{preset}.{scenario}-{clutch}-{int(row.sample_id):04d}", preset,
                                      scenario, clutch, int(row.sample_id), weights, family.module))
    return tasks


def peer_design(config: ResolvedConfig, family, preset: str) -> str:
    """How the study runs a rule-based family on ``preset``: ``"lhs"`` (``[peers] sampling =
    "lhs"``, and always for a drawn family without a grid), ``"grid"``, or ``"grid+lhs"`` (the
    default, where the family draws and its grid has fewer runs than an SLMPC scenario)."""
    mode = config.study.peers.sampling
    if family.drawn and (family.points is None or mode == "lhs"):
        return "lhs"
    if (family.drawn and mode == "grid+lhs"
            and len(family.study_points(config, preset)) < config.study.sampling.n_samples):
        return "grid+lhs"
    return "grid"


def peer_points(config: ResolvedConfig, family, preset: str) -> list[dict]:
    """A rule-based family's runs on ``preset`` by its :func:`peer_design`: its grid; as many
    LHS draws of its own parameters as an SLMPC scenario has, a thermostat band centred where
    the preset's baseline air settles (:func:`study.loop.build.settled_offset_k`); or its grid
    and then draws up to that budget."""
    design = peer_design(config, family, preset)

    def settled() -> float:   # asked once, only by a family with a band
        return settled_offset_k(config, preset)

    if design == "lhs":
        return draw_peer_points(config, family.drawn, settled)
    points = family.study_points(config, preset)
    if design == "grid+lhs":
        points = points + draw_peer_points(config, family.drawn, settled,
                                           count=config.study.sampling.n_samples - len(points))
    return points


#: Most tasks sent to a worker in one message. Small enough that a killed run loses little and
#: progress stays live (a batch of SLMPC runs is ~3 s here), large enough that the per-message
#: cost (pickling the configuration, the round trip) is paid per batch.
TASKS_PER_BATCH = 8
#: Batches per worker at least, so a small study still spreads over every worker.
MIN_BATCHES_PER_WORKER = 4


def batches(tasks: list, workers: int) -> list[list]:
    """``tasks`` in consecutive batches of at most :data:`TASKS_PER_BATCH`, smaller when there
    are too few tasks for :data:`MIN_BATCHES_PER_WORKER` batches per worker."""
    size = max(1, min(TASKS_PER_BATCH, len(tasks) // (MIN_BATCHES_PER_WORKER * max(workers, 1))))
    return [tasks[i:i + size] for i in range(0, len(tasks), size)]


def execution_order(tasks: list[Task], workers: int) -> list[Task]:
    """The order the workers get ``tasks`` in (results keep the plan's): one batch of SLMPC
    tasks, the rule-based ones but their last two batches a worker, the other SLMPC tasks, then
    those. On a cold numba cache the first worker compiles the controller while the others run
    the peers, which need only the plant's kernels; warm, short tasks still end the run. The
    SLMPC tasks take their scenarios in turn, so each scenario's cost is known early (the ETA,
    :class:`study.batch.progress.Progress`: full-setpoint's runs take twice clutch-only's)."""
    by_scenario: dict[str, list[Task]] = {}
    rules = []
    for t in tasks:
        if families.family(t.scenario, t.module).is_mpc:
            by_scenario.setdefault(t.scenario, []).append(t)
        else:
            rules.append(t)
    slmpc = [t for turn in itertools.zip_longest(*by_scenario.values()) for t in turn if t is not None]
    head = len(batches(tasks, workers)[0]) if tasks else 0
    tail = min(len(rules), 2 * head * max(workers, 1))
    return slmpc[:head] + rules[:len(rules) - tail] + slmpc[head:] + rules[len(rules) - tail:]


def execute_batch(config: ResolvedConfig, tasks: list[Task], config_hash: str) -> list:
    """:func:`execute_task` for each task of a batch, in order (a held-out task on its own
    cycle, :mod:`study.batch.held_out`)."""
    return [execute_task(task_config(config, task), task, config_hash) for task in tasks]


def _task_row(config: ResolvedConfig, task: Task, config_hash: str) -> dict:
    """The identifying columns of a task's result row."""
    tags = {"generation": task.generation} if task.generation is not None else {}
    return {"task_id": task.task_id, "preset": task.preset, "scenario": task.scenario,
            "clutch": task.clutch, "sample_id": task.sample_id, **tags,
            **{k: task.parameters.get(k, math.nan) for k in PARAMETER_COLUMNS},
            "cycle": config.cycle.name, "cycle_sha256": config.cycle.sha256,
            "config_hash": config_hash, "host": socket.gethostname(), "pid": os.getpid()}


def crashed_task_row(config: ResolvedConfig, task: Task, config_hash: str, reason: str) -> dict:
    """The failed row of a task whose worker process died running it."""
    return {**_task_row(task_config(config, task), task, config_hash), "status": "failed", "task_wall_time_s": math.nan,
            "error": f"WorkerDied: the process running this task died ({reason}); with an FMU plant, "
                     "a crash in its binary", "traceback": ""}


def execute_task(config: ResolvedConfig, task: Task, config_hash: str) -> EncodedTask:
    """Run one task and encode its files (the parent only writes them); never raises: a failure
    becomes a row with its message."""
    started = time.perf_counter()
    row = _task_row(config, task, config_hash)
    try:
        families.family(task.scenario, task.module)  # registers a user's family in this worker
        traj = run_one(config, task.scenario, task.clutch if task.clutch != "-" else "relaxed",
                       task.parameters, task.preset)
        row.update(score(config, traj))
        row.update(status="ok", error="")
        frame = trajectory_table(task.task_id, traj)
    except Exception as exc:  # recorded, never retried forever
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}",
                   traceback=traceback.format_exc(limit=3))
        frame = None
    row["task_wall_time_s"] = time.perf_counter() - started
    try:
        return encode_task(row, frame)
    except Exception as exc:  # a run whose files cannot be encoded is a failed task, not a lost batch
        row.update(status="failed", error=f"{type(exc).__name__} encoding its files: {exc}",
                   traceback=traceback.format_exc(limit=3))
        return encode_task(row, None)


class StudyInterrupted(KeyboardInterrupt):
    """A run stopped by Ctrl-C or SIGTERM after writing every finished task and results.parquet."""


def run_study(config: ResolvedConfig, store: StudyStore, *, workers: int,
              backend: str = "loky", scheduler: str | None = None, stream=None,
              retry_failed: bool = False, workers_named: str | None = None) -> pd.DataFrame:
    """Run every pending task (missing or damaged; with ``retry_failed`` also the failed ones),
    writing each result as it finishes; returns all result rows. Holds the study directory's
    lock throughout (a second writer is refused). A KeyboardInterrupt stops the workers, keeps
    what finished and raises StudyInterrupted. Local workers the memory cannot hold are refused
    (StudyError), more than the cores are warned of; ``workers_named`` says where their count came
    from (default '--workers N')."""
    with store.lock("run"):
        return _run_pending(config, store, workers=workers, backend=backend,
                            scheduler=scheduler, stream=stream, retry_failed=retry_failed,
                            workers_named=workers_named or f"--workers {workers}")


def _run_pending(config: ResolvedConfig, store: StudyStore, *, workers: int,
                 backend: str, scheduler: str | None, stream, retry_failed: bool,
                 workers_named: str) -> pd.DataFrame:
    import sys
    stream = stream or sys.stderr
    started = time.perf_counter()   # the invocation's wall time (runs.jsonl): planning and scan too
    digest = config.hash()
    store.check_identity(config)  # before the samples, so another configuration is named as such
    sampling = config.study.sampling
    samples = store.verify_samples(draw_samples(sampling, config.study.sampled_weights()), sampling.seed)
    store.bind(config, samples_sha256=samples_sha256(samples))
    if backend == "dask" and not scheduler:
        raise StudyError("--backend dask needs --scheduler ADDRESS (e.g. tcp://host:8786)")
    tasks = plan_tasks(config, samples)
    finished: dict[str, pd.DataFrame] = {}
    pending = pending_tasks(config, store, tasks, finished, digest, retry_failed, stream)
    progress = Progress(len(tasks), len(tasks) - len(pending), stream)
    for t in tasks:   # a resume: the kept tasks' times price what is left
        if t.task_id in finished:
            progress.seed(cost_kind(t), float(finished[t.task_id]["task_wall_time_s"].iloc[0]))
    interrupted, used = False, 0
    chosen = None   # the study cycle's rows as one frame, once complete (concatenated once: ~1 s)
    try:   # an interrupt between the phases, outside execute_tasks' own guard, stops the run the same way
        interrupted, used = execute_tasks(config, store, pending, finished, progress, digest, workers=workers,
                                          backend=backend, scheduler=scheduler, stream=stream,
                                          workers_named=workers_named)
        # Held-out scoring: once every task of the study's own cycle has a row, its winners are known.
        if not interrupted and all(t.task_id in finished for t in tasks):
            chosen = (len(tasks), pd.concat([finished[t.task_id] for t in tasks], ignore_index=True))
            held = plan_held_out(config, tasks, chosen[1], warn=progress.note)
            tasks += held
            pending = pending_tasks(config, store, held, finished, digest, retry_failed, stream)
            progress.add(len(held), done=len(held) - len(pending))
            if pending:
                cycles = ", ".join(dict.fromkeys(t.cycle for t in held))
                progress.note(f"held-out scoring: the equal-comfort winners chosen on {config.cycle.name}, "
                              f"{len(pending)} task(s) to run on {cycles}")
            interrupted, more = execute_tasks(config, store, pending, finished, progress, digest, workers=workers,
                                              backend=backend, scheduler=scheduler, stream=stream,
                                              workers_named=workers_named)
            used = max(used, more)
    except KeyboardInterrupt:
        interrupted = True
    # From here on an interrupt (only the first signal raises, see 'acstudy run') must not stop
    # the consolidation: it is noted and the step done again, so results.parquet always lists
    # every task kept. (A reader would notice a stale results.parquet and rebuild it, but a run
    # that stops should leave its study consistent.)
    while True:
        try:
            progress.close()
            if interrupted:
                # An interrupt between a task file's (atomic) write and its entry here leaves that
                # task on disk only: take the intact files of the tasks not recorded.
                unrecorded = [t.task_id for t in tasks if t.task_id not in finished]
                finished.update(store.scan_tasks(digest, unrecorded).rows)
            head, rows = (0, []) if chosen is None else (chosen[0], [chosen[1]])
            rows = store.consolidate(rows + [finished[t.task_id] for t in tasks[head:] if t.task_id in finished])
            break
        except KeyboardInterrupt:
            interrupted = True
    entry = {"finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"), "wall_time_s": time.perf_counter() - started,
             "tasks_run": progress.done - progress.started_with, "failed": progress.failed,
             "workers": (used or workers) if backend != "dask" else None, "backend": backend,
             "scheduler": scheduler, "interrupted": interrupted}
    try:
        store.run_log.append(entry, warn=lambda line: stream.write(line + "\n"))
    except KeyboardInterrupt:  # the log is a record only; the results are consolidated
        interrupted = True
    if interrupted:
        raise StudyInterrupted(f"{store.root}: interrupted with {len(finished)} of {len(tasks)} tasks done "
                               "and kept; run 'acstudy run' again to resume")
    return rows


def pending_tasks(config: ResolvedConfig, store: StudyStore, tasks: list[Task], finished: dict, digest: str,
                  retry_failed: bool, stream) -> list[Task]:
    """The tasks of ``tasks`` still to run: no intact row of this configuration (damaged files and
    held-out rows of another cycle version are named on ``stream``), or a failed one with
    ``retry_failed``. The intact rows kept go into ``finished``."""
    scan = store.scan_tasks(digest, [t.task_id for t in tasks])
    shas = {task_id: str(row["cycle_sha256"].iloc[0]) for task_id, row in scan.rows.items()}
    invalid = {**scan.invalid, **stale_cycle_rows(config, tasks, shas)}
    for task_id, reason in sorted(invalid.items()):
        stream.write(f"{store.task_path(task_id)}: {reason}; running the task again\n")
    finished.update({task_id: row for task_id, row in scan.rows.items() if task_id not in invalid
                     and not (retry_failed and row["status"].iloc[0] != "ok")})
    return [t for t in tasks if t.task_id not in finished]


def cost_kind(task: Task) -> tuple[str, str]:
    """What a task's run costs, for the ETA: (SLMPC or rule-based, its family on its cycle)."""
    group = "SLMPC" if families.family(task.scenario, task.module).is_mpc else "rule-based"
    return group, f"{task.scenario} on {task.cycle or 'the study cycle'}"


def execute_tasks(config: ResolvedConfig, store: StudyStore, pending: list[Task], finished: dict, progress: Progress,
                  digest: str, *, workers: int, backend: str, scheduler: str | None, stream,
                  workers_named: str) -> tuple[bool, int]:
    """Run ``pending`` on the workers, writing each row the moment it arrives (into the store and
    ``finished``). Returns whether an interrupt stopped it, and the local workers started."""
    if not pending:
        return False, 0
    if backend != "dask" and workers > len(pending):
        stream.write(f"{workers_named}: only {len(pending)} task(s) to run, starting {len(pending)} worker(s)\n")
        workers = len(pending)
    if backend != "dask":
        warning = check_local_workers(workers, workers_named)
        if warning:
            stream.write(warning + "\n")
    kinds = {t.task_id: cost_kind(t) for t in pending}   # for the ETA
    progress.expect(kinds.values(), workers if backend != "dask" else None)
    jobs = [(config, batch, digest) for batch in batches(execution_order(pending, workers), workers)]
    try:
        with dask_client(scheduler) if backend == "dask" else nullcontext() as client:
            if backend == "dask":
                results = dask_results(client, execute_batch, jobs, notice=progress.note)
            elif workers == 1 and config.plant_source is not None:
                results = isolated_results(execute_batch, jobs)   # an FMU runs outside this process
            else:
                results = local_results(execute_batch, jobs, workers)
            with closing(results):   # an interrupt stops the workers here, not when collected
                for batch_results in results:
                    for encoded in batch_results:
                        row = encoded.row
                        finished[row["task_id"]] = store.write_encoded(encoded)
                        progress.update(row["status"] == "ok", kinds.get(row["task_id"]), row.get("task_wall_time_s"))
    except WorkerDied as exc:
        # A worker's process died (e.g. a crash in an FMU's binary): run each unfinished task
        # in a process of its own, and record the one whose process dies as a failed row.
        remaining = [t for t in pending if t.task_id not in finished]
        stream.write(f"a worker process died ({exc}); running the {len(remaining)} unfinished "
                     "task(s) one at a time, each in its own process\n")
        try:
            for task in remaining:
                try:
                    [encoded] = isolated_result(execute_batch, (config, [task], digest))
                except WorkerDied as died:
                    encoded = encode_task(crashed_task_row(config, task, digest, str(died)), None)
                row = encoded.row
                finished[row["task_id"]] = store.write_encoded(encoded)
                progress.update(row["status"] == "ok", kinds.get(row["task_id"]), row.get("task_wall_time_s"))
        except KeyboardInterrupt:
            return True, workers
    except KeyboardInterrupt:  # Ctrl-C, or SIGTERM turned into it by the command line
        return True, workers
    return False, workers
