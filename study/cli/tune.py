"""``acstudy tune``: an adaptive multi-objective search of one family's parameters
(:mod:`study.batch.tune`), into the study's folder."""

from __future__ import annotations

import signal
import time
from enum import Enum
from typing import Annotated, Optional

import typer

from study.cli.common import (Backend, ConfigOpt, CycleOpt, OutOpt, PlantMapOpt, PlantOpt, PresetOpt, check_workers,
                              controller_family, fail, load_inputs, study_store, workers_of)

# Literal here, so the command line starts without importing the search and the report
# (study.batch.tune.make_sampler's optimizers; study.report.findings.RMSE_KINDS).
Sampler = Enum("Sampler", {"tpe": "tpe", "nsga2": "nsga2"}, type=str)
Rmse = Enum("Rmse", {"whole": "whole", "settled": "settled"}, type=str)


def tune(
    scenario: Annotated[str, typer.Option("--scenario", help="the family searched: an SLMPC scenario (clutch-only, full, full-setpoint) or a built-in peer (thermostat, setpoint, thermostat-setpoint)")],
    budget: Annotated[int, typer.Option(help="closed loops the search runs", min=1, max=100000)] = 150,
    batch: Annotated[int, typer.Option(help="closed loops proposed at once and run in parallel (NSGA-II: its population)", min=1, max=1000)] = 10,
    seed: Annotated[Optional[int], typer.Option(help="the optimizer's seed (default: study.toml's sampling.seed); the same seed gives the same rows", min=0, max=2**32 - 1)] = None,
    sampler: Annotated[Sampler, typer.Option(help="tpe: optuna's multi-objective TPE (built for a few hundred evaluations); nsga2: its NSGA-II")] = Sampler.tpe,
    rmse: Annotated[Rmse, typer.Option(help="the comfort objective: whole-cycle (the paper's) or settled RMSE")] = Rmse.whole,
    config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None, cycle: CycleOpt = None,
    preset: PresetOpt = None, out: OutOpt = None,
    workers: Annotated[Optional[int], typer.Option("--workers", min=1, max=512, help="parallel simulations (default from study.toml)")] = None,
    backend: Annotated[Backend, typer.Option(help="loky (local processes) or dask (an existing cluster)")] = Backend.loky,
    scheduler: Annotated[Optional[str], typer.Option(help="Dask scheduler address, e.g. tcp://10.0.0.5:8786 (with --backend dask)")] = None,
):
    """Search one family's parameters for the Pareto front of RMSE, energy and clutch
    frequency, adaptively (optuna), into the study's folder; resumes a killed search where it
    stopped (docs/study.md, "Tuning")."""
    from study.batch.files import StudyError
    from study.batch.tune import Search, run_search, search_space
    from study.config import check_plant_runs
    from plant.configuration import ConfigError
    if (scheduler is not None) != (backend == Backend.dask):
        fail("--backend dask needs --scheduler ADDRESS, and --scheduler only goes with --backend dask")
    resolved = load_inputs(config, preset, cycle, plant, plant_map)
    family = controller_family(scenario, "--scenario")
    try:
        check_plant_runs(resolved, family.name)
    except ConfigError as exc:
        fail(str(exc))
    search = Search(family.name, resolved.preset, budget=budget, batch=batch,
                    seed=resolved.study.sampling.seed if seed is None else seed, sampler=sampler.value, rmse=rmse.value)
    try:
        search_space(resolved, search)
    except StudyError as exc:
        fail(str(exc))
    count, named = workers_of(workers, config, resolved)
    if backend != Backend.dask:
        check_workers(count, named)
    store = study_store(resolved, out)
    received = []

    def interrupt(signum, frame):
        if not received:
            received.append(signum)
            raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    started = time.perf_counter()
    try:
        rows = run_search(resolved, store, search, workers=count, backend=backend.value, scheduler=scheduler,
                          workers_named=named)
    except StudyError as exc:
        fail(str(exc))
    except KeyboardInterrupt as exc:
        fail(str(exc) or f"{store.root}: tune interrupted; run it again to resume",
             code=128 + (received[0] if received else signal.SIGINT))
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    failed = int((rows.status != "ok").sum())
    typer.echo(f"{store.root}: {search.tag} on {resolved.preset}, {len(rows)} closed loops ({failed} failed), "
               f"{time.perf_counter() - started:.1f} s; 'acstudy report' shows its front and convergence")
