"""``acstudy tune``: an adaptive multi-objective search of one controller family's parameters,
run as tasks of the study's own store.

The paper sampled its weights by Latin Hypercube and could not identify a Pareto front from the
samples. A search instead proposes each batch of closed loops from the ones already run: optuna's
multi-objective TPE sampler by default (a Parzen-estimator model of the good and the other runs,
built for budgets of a few hundred evaluations), or its NSGA-II (one generation per batch). It
minimises the study's three metrics (the whole-cycle or settled RMSE, W_T, the clutch frequency)
within the ranges the study samples: an SLMPC scenario's calibrated ``[sampling]`` weights, or a
rule-based peer's ``[peers.lhs]`` parameters, so the peers can be tuned with the same method and
budget.

Each evaluation is a task (``<preset>.tune-<scenario>-<sampler>-<rmse>-b<batch>-s<seed>-<trial>``) of the
study's store: the same workers (joblib or Dask), identity checks and atomic rows, tagged with
its trial and batch (``sample_id``, ``generation``). The optimizer is seeded and told the stored
results in trial order, so it proposes the same trials again: a rerun after a kill replays the
stored evaluations without simulating them and continues where it stopped, ending with the same
rows as an uninterrupted search. The searches a study holds are listed in ``tune.json``.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from study import families
from study.batch.files import StudyError, parquet_bytes, write_file
from study.batch.progress import Progress
from study.batch.run import StudyInterrupted, execute_tasks, pending_tasks
from study.batch.sampling import drawn_names, peer_point
from study.batch.store import StudyStore
from study.batch.task import Task
from study.config import ResolvedConfig
from study.loop.build import settled_offset_k
from study.report.findings import hypervolume_share, objectives, reference_point

#: The searches of a study folder, one JSON object each.
SEARCHES_FILE = "tune.json"
#: Where a study folder keeps its searches' rows (apart from the study's own tasks/).
TASKS_FOLDER = "tune"


@dataclass(frozen=True)
class Search:
    """One search: what it tunes, on which preset, with which optimizer, budget and seed."""
    scenario: str
    preset: str
    budget: int = 150       # closed loops
    batch: int = 10         # closed loops proposed at once (run in parallel); NSGA-II's population
    seed: int = 0
    sampler: str = "tpe"
    rmse: str = "whole"

    @property
    def tag(self) -> str:
        """What names its trials: everything that decides them but the budget (a longer budget
        with the same batch proposes the same first trials, so it extends a search)."""
        return f"tune-{self.scenario}-{self.sampler}-{self.rmse}-b{self.batch}-s{self.seed}"

    def task_id(self, trial: int) -> str:
        return f"{self.preset}.{self.tag}-{trial:04d}"

    @property
    def task_ids(self) -> list[str]:
        return [self.task_id(i) for i in range(self.budget)]

    def objectives(self) -> tuple[str, str, str]:
        """The RMSE it minimises, W_T and the clutch frequency: the report's
        (:func:`study.report.findings.objectives`)."""
        return objectives(self.rmse)


def search_space(config: ResolvedConfig, search: Search) -> tuple[dict, dict]:
    """The optuna distributions of the family's searched parameters, and those it holds fixed (a
    range of zero width). SLMPC: the weights it studies over the ranges the study samples them
    over for this scenario (``Sampling.range_for``: its own or the shared ``[sampling]``; log
    where sampled in log); a built-in peer: its ``[peers.lhs]`` parameters."""
    from optuna.distributions import FloatDistribution
    family = families.family(search.scenario)
    if family.is_mpc:
        if search.scenario not in config.study.scenarios:   # its ranges and settings: in the identity only if run
            raise StudyError(f"--scenario {search.scenario!r}: the study does not run it (scenarios = "
                             f"{list(config.study.scenarios)}), so the study folder's identity covers neither its "
                             "weight ranges nor its settings; add it to study.toml's scenarios")
        ranges = {name: config.study.sampling.range_for(search.scenario, name) for name in family.parameters}
        return {name: FloatDistribution(r.low, r.high, log=r.scale == "log") for name, r in ranges.items()}, {}
    if not family.drawn:
        raise StudyError(f"--scenario {search.scenario!r}: tune searches the SLMPC scenarios "
                         f"({', '.join(families.mpc_names())}) and the built-in peers (thermostat, setpoint, "
                         "thermostat-setpoint), whose ranges the study declares")
    space, fixed = {}, {}
    for name, (low, high) in config.study.peers.lhs.ranges(drawn_names(family.drawn)).items():
        if high > low:
            space[name] = FloatDistribution(low, high)
        else:
            fixed[name] = low
    return space, fixed


def make_sampler(search: Search):
    """The optimizer: optuna's multi-objective TPE (``"tpe"``, the default) or NSGA-II (``"nsga2"``)."""
    import optuna
    if search.sampler == "nsga2":
        return optuna.samplers.NSGAIISampler(population_size=search.batch, seed=search.seed)
    return optuna.samplers.TPESampler(seed=search.seed)


def record_search(store: StudyStore, search: Search) -> None:
    """Add ``search`` to the folder's ``tune.json``: once per tag, with the largest budget run."""
    known = searches(store)
    same = [s for s in known if s.tag == search.tag]
    if same and max(s.budget for s in same) >= search.budget:
        return
    kept = [s for s in known if s.tag != search.tag] + [search]
    write_file(store.root / SEARCHES_FILE, json.dumps([asdict(s) for s in kept], indent=2).encode())


def searches(store: StudyStore) -> list[Search]:
    """The searches recorded in the folder's ``tune.json`` (none if there is none)."""
    path = store.root / SEARCHES_FILE
    if not path.exists():
        return []
    try:
        return [Search(**entry) for entry in json.loads(path.read_bytes())]
    except (OSError, ValueError, TypeError) as exc:
        raise StudyError(f"{path}: unreadable list of searches ({exc}); restore it or remove it "
                         f"(the searches' task rows stay in {TASKS_FOLDER}/)") from exc


def run_search(config: ResolvedConfig, store: StudyStore, search: Search, *, workers: int,
               backend: str = "loky", scheduler: str | None = None, stream=None,
               workers_named: str | None = None) -> pd.DataFrame:
    """Run (or resume) ``search`` in ``store``: batch after batch, ask the optimizer, run the
    closed loops not stored yet, tell it every result in trial order. Returns the search's rows,
    trial by trial. An interrupt keeps what finished and raises StudyInterrupted."""
    import sys
    import optuna
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    stream = stream or sys.stderr
    family = families.family(search.scenario)
    space, fixed = search_space(config, search)
    digest = config.hash()
    store = StudyStore(store.root, TASKS_FOLDER) if store.tasks_folder != TASKS_FOLDER else store
    with store.lock("tune", create=True):
        store.ensure_writable()
        store.bind(config)
        record_search(store, search)
        baseline = _baseline_energy(config, store, search, digest, workers, backend, scheduler, stream)
        reference = reference_point(config.study, baseline)
        study = optuna.create_study(directions=["minimize"] * 3, sampler=make_sampler(search))
        settled = (functools.cache(lambda: settled_offset_k(config, search.preset))   # asked once, not per trial
                   if "centre_from_settled_k" in space | fixed else None)
        finished: dict[str, pd.DataFrame] = {}
        progress = Progress(search.budget, 0, stream)
        told: list[pd.DataFrame] = []
        for start in range(0, search.budget, search.batch):
            trials = [study.ask(space) for _ in range(min(search.batch, search.budget - start))]
            tasks = [_task(search, family, trial, fixed, settled, start // search.batch) for trial in trials]
            pending = pending_tasks(config, store, tasks, finished, digest, False, stream)
            for task in tasks:   # a stored trial of other parameters (a search of an older version)
                if task.task_id in finished and not _same_parameters(finished[task.task_id], task):
                    stream.write(f"{store.task_path(task.task_id)}: ran other parameters than the search "
                                 "proposes now; running the trial again\n")
                    del finished[task.task_id]
                    pending.append(task)
            progress.add(0, done=len(tasks) - len(pending))
            interrupted, _ = execute_tasks(config, store, pending, finished, progress, digest, workers=workers,
                                      backend=backend, scheduler=scheduler, stream=stream,
                                      workers_named=workers_named or f"--workers {workers}")
            if interrupted:   # a task file written just before the interrupt is kept too
                progress.close()
                finished.update(store.scan_tasks(digest, [t.task_id for t in pending if t.task_id not in finished]).rows)
                kept = sum(t in finished for t in search.task_ids)
                raise StudyInterrupted(f"{store.root}: tune interrupted with {kept} of {search.budget} "
                                       "closed loops done and kept; run the same 'acstudy tune' again to resume")
            for trial, task in zip(trials, tasks):
                row = finished[task.task_id]
                told.append(row)
                ok = row["status"].iloc[0] == "ok"
                values = [float(row[c].iloc[0]) for c in search.objectives()] if ok else []
                if ok and all(math.isfinite(v) for v in values):
                    study.tell(trial, values)
                else:
                    study.tell(trial, state=optuna.trial.TrialState.FAIL)
            rows = pd.concat(told, ignore_index=True)
            ok = rows[rows.status == "ok"]
            share = hypervolume_share(ok[list(search.objectives())].to_numpy(dtype=float), reference)
            progress.note(f"tune {search.scenario}: {len(rows)}/{search.budget} closed loops, "
                          f"hypervolume {share:.4f} of the box")
        progress.close()
        consolidate_search(store, search, rows)   # the last batch's rows: every trial's
        return rows


def _same_parameters(row: pd.DataFrame, task: Task) -> bool:
    return all(name in row and float(row[name].iloc[0]) == value for name, value in task.parameters.items())


def _task(search: Search, family, trial, fixed: dict, settled, generation: int) -> Task:
    drawn = {**trial.params, **fixed}
    parameters = drawn if family.is_mpc else peer_point(drawn, settled)
    clutch = "relaxed" if family.is_mpc else "-"
    return Task(search.task_id(trial.number), search.preset, search.scenario, clutch, trial.number,
                {k: float(v) for k, v in parameters.items()}, family.module, generation=generation)


def _baseline_energy(config, store, search, digest, workers, backend, scheduler, stream) -> float:
    """The baseline's W_T on the search's preset (the reference point's energy): the stored
    baseline row of the searches, else run as their task (a few milliseconds)."""
    task = Task(f"{search.preset}.baseline", search.preset, "baseline", "-", -1, {})
    finished: dict[str, pd.DataFrame] = {}
    pending = pending_tasks(config, store, [task], finished, digest, False, stream)
    if pending:
        progress = Progress(1, 0, stream)
        execute_tasks(config, store, pending, finished, progress, digest, workers=1, backend=backend,
                      scheduler=scheduler, stream=stream, workers_named="the baseline")
        progress.close()
    row = finished.get(task.task_id)
    if row is None or row["status"].iloc[0] != "ok":
        raise StudyError(f"{store.task_path(task.task_id)}: the baseline did not run, so the search has no "
                         "reference point; see its error with 'acstudy run'")
    return float(row["energy_total_kj"].iloc[0])


def _files_sha256(folder, task_ids: list[str]) -> str:
    """SHA-256 over the names and bytes of the task files of ``task_ids`` that exist."""
    digest = hashlib.sha256()
    for task_id in task_ids:
        path = folder / f"{task_id}.parquet"
        if path.exists():
            digest.update(f"{task_id}\0{hashlib.sha256(path.read_bytes()).hexdigest()}\n".encode())
    return digest.hexdigest()


def _consolidated(store: StudyStore, search: Search):
    """The search's consolidated rows and their manifest (beside its task files, not ``*.parquet``)."""
    folder = store.root / TASKS_FOLDER
    return folder / f"{search.tag}.consolidated", folder / f"{search.tag}.consolidated.json"


def consolidate_search(store: StudyStore, search: Search, rows: pd.DataFrame) -> None:
    """Keep ``search``'s rows in one Parquet file with a manifest of the task files they come from
    (reading ~150 task files, each checked, takes seconds; this file and its manifest, one)."""
    data, (path, manifest) = parquet_bytes(rows), _consolidated(store, search)
    write_file(path, data)
    write_file(manifest, json.dumps({"rows_sha256": hashlib.sha256(data).hexdigest(), "rows": len(rows),
                                     "task_files_sha256": _files_sha256(path.parent, search.task_ids)}).encode())


def search_rows(config: ResolvedConfig, store: StudyStore, search: Search) -> pd.DataFrame:
    """The intact rows of ``search`` in trial order (fewer than its budget while it is partial):
    its consolidated file where its manifest still names the task files there, else the task
    files themselves, each checked."""
    store = StudyStore(store.root, TASKS_FOLDER)
    path, manifest = _consolidated(store, search)
    try:
        recorded, data = json.loads(manifest.read_bytes()), path.read_bytes()
        if (recorded["rows_sha256"] == hashlib.sha256(data).hexdigest()
                and recorded["task_files_sha256"] == _files_sha256(path.parent, search.task_ids)):
            rows = pq.read_table(pa.BufferReader(data)).to_pandas()
            if len(rows) and set(rows.config_hash.astype(str)) == {config.hash()}:
                return rows
    except (OSError, ValueError, KeyError, TypeError, pa.ArrowException):
        pass   # absent, damaged or stale: the task files are the record
    scan = store.scan_tasks(config.hash(), search.task_ids)
    rows = [scan.rows[t] for t in search.task_ids if t in scan.rows]
    rows = pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()
    if len(rows) == search.budget:   # complete: the next reader reads one file (callers hold the lock)
        consolidate_search(store, search, rows)
    return rows


def convergence(rows: pd.DataFrame, objectives, reference) -> pd.DataFrame:
    """Hypervolume share after each closed loop of ``rows`` (in their order): the convergence curve."""
    points = rows[list(objectives)].to_numpy(dtype=float)
    ok = (rows.status == "ok").to_numpy() if "status" in rows else np.ones(len(rows), dtype=bool)
    return pd.DataFrame({"closed_loops": np.arange(1, len(rows) + 1),
                         "hypervolume_share": [hypervolume_share(points[:n][ok[:n]], reference)
                                               for n in range(1, len(rows) + 1)]})
