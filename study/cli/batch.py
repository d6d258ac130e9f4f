"""The study's commands: ``sample``, ``run``, ``report`` and ``study`` (all three in turn)."""

from __future__ import annotations

import signal
import time
from typing import Annotated, Optional

import typer

from study.cli.common import (Backend, ConfigOpt, CycleOpt, OutOpt, PlantMapOpt, PlantOpt, PresetOpt,
                              check_scenarios, fail, load_inputs, pd_options, study_store,
                              warn_short_run, workers_of)


def do_sample(resolved, store) -> None:
    from study.batch.sampling import draw_samples
    from study.batch.files import StudyError, samples_sha256
    check_scenarios(resolved)
    sampling = resolved.study.sampling
    samples = draw_samples(sampling, resolved.study.sampled_weights())
    try:
        with store.lock("sample", create=True):
            store.check_identity(resolved)
            if store.samples_path.exists():
                store.verify_samples(samples, sampling.seed)
            store.bind(resolved, samples_sha256=samples_sha256(samples))
            if store.samples_path.exists():
                typer.echo(f"{store.samples_path}: {len(samples)} samples already drawn (same seed)")
                return
            store.write_samples(samples)
    except StudyError as exc:
        fail(str(exc))
    typer.echo(f"wrote {len(samples)} LHS samples to {store.samples_path} (seed {sampling.seed})")


def sample(config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None, cycle: CycleOpt = None, preset: PresetOpt = None,
           out: OutOpt = None):
    """Draw the Latin Hypercube weight samples (equation 37) into the study directory."""
    resolved = load_inputs(config, preset, cycle, plant, plant_map)
    do_sample(resolved, study_store(resolved, out))


def do_run(resolved, store, workers, backend, scheduler, retry_failed=False, workers_named=None) -> int:
    from study.batch.run import run_study
    from study.batch.files import StudyError
    check_scenarios(resolved)
    received = []

    def interrupt(signum, frame):
        if not received:  # the first signal stops the run; later ones wait for its clean end
            received.append(signum)
            raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    started = time.perf_counter()
    try:
        rows = run_study(resolved, store, workers=workers, backend=backend.value,
                         scheduler=scheduler, retry_failed=retry_failed, workers_named=workers_named)
    except StudyError as exc:
        fail(str(exc))
    except KeyboardInterrupt as exc:  # StudyInterrupted says how far it got
        fail(str(exc) or f"{store.root}: interrupted; finished tasks are kept, run 'acstudy run' again to resume",
             code=128 + (received[0] if received else signal.SIGINT))
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    failed = rows[rows.status != "ok"] if not rows.empty else rows
    ok = len(rows) - len(failed)
    entries = store.run_log.read(warn=lambda line: typer.echo(line, err=True))
    ran = entries[-1].get("tasks_run") if entries else None
    kept = f", {len(rows) - ran} of them kept from before" if isinstance(ran, int) and 0 < len(rows) - ran else ""
    typer.echo(f"{store.root}: {ok} tasks ok, {len(failed)} failed{kept} "
               f"({time.perf_counter() - started:.1f} s this run)")
    warn_short_run(resolved)
    for r in failed.itertuples():
        typer.echo(f"  failed {r.task_id}: {r.error}", err=True)
    if len(failed):
        typer.echo(f"run 'acstudy run --retry-failed' to run the {len(failed)} failed task(s) again", err=True)
    return 1 if len(failed) else 0


def run(
    config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None,
    cycle: CycleOpt = None,
    preset: PresetOpt = None,
    out: OutOpt = None,
    workers: Annotated[Optional[int], typer.Option("--workers", min=1, max=512, help="joblib workers (default from study.toml)")] = None,
    backend: Annotated[Backend, typer.Option(help="loky (local processes) or dask (an existing cluster)")] = Backend.loky,
    scheduler: Annotated[Optional[str], typer.Option(help="Dask scheduler address, e.g. tcp://10.0.0.5:8786 (with --backend dask)")] = None,
    retry_failed: Annotated[bool, typer.Option("--retry-failed", help="also run the tasks that failed before")] = False,
):
    """Run every task of the study as a closed loop; resumes a killed study where it stopped."""
    if scheduler is not None and backend != Backend.dask:
        fail("--scheduler: only used with --backend dask; add --backend dask or drop --scheduler")
    if backend == Backend.dask and scheduler is None:
        fail("--backend dask needs --scheduler ADDRESS (e.g. tcp://10.0.0.5:8786)")
    if backend == Backend.dask:
        from study.batch.executors import check_scheduler_address
        from study.batch.files import StudyError
        try:
            check_scheduler_address(scheduler)
        except StudyError as exc:
            fail(str(exc))
    resolved = load_inputs(config, preset, cycle, plant, plant_map)
    count, named = workers_of(workers, config, resolved)
    code = do_run(resolved, study_store(resolved, out), count, backend, scheduler, retry_failed, named)
    raise typer.Exit(code)


def do_report(resolved, store) -> None:
    from study.report.html import write_report
    from study.batch.files import StudyError
    started = time.perf_counter()
    try:
        with store.lock("report"):
            path, tables, data = write_report(resolved, store)
    except StudyError as exc:
        fail(str(exc))
    from study.report.sentences import held_out_sentences, summary_sentences
    from study.report.tables import equal_comfort_wide, formatted, held_out_view, table1_by_metric, view_frame
    for note in data.notes:
        typer.echo(f"warning: {note}", err=True)
    for found in data.findings.values():
        typer.echo(" ".join(summary_sentences(found, resolved.cycle.name) + held_out_sentences(found)) + "\n")
    if data.missing or len(data.failed):
        shown = ", ".join(data.missing[:8]) + (" …" if len(data.missing) > 8 else "")
        typer.echo(f"partial study: {len(data.missing)} tasks not run ({shown or 'none'}), "
                   f"{len(data.failed)} failed\n")
    with pd_options():
        typer.echo("Table 1:\n" + table1_by_metric(tables["table1"]).to_string(index=False))
        for preset, found in data.findings.items():
            if found.baseline is None:
                continue
            for kind in ("whole", "settled"):
                typer.echo(f"\nbest energy at equal comfort, preset {preset}, {kind} RMSE:")
                typer.echo(formatted(equal_comfort_wide(found, kind)).to_string(index=False))
            held = held_out_view(found)
            if held is not None:
                typer.echo(f"\nheld-out scoring, preset {preset}: each budget's winner among the families' winners "
                           f"chosen on {resolved.cycle.name}, on each cycle:")
                typer.echo(view_frame(held[0]).to_string(index=False))
        for preset, found in data.findings.items():
            if found.tuned:
                from study.report.tuning import convergence_table
                typer.echo(f"\nsearches (acstudy tune), preset {preset}, hypervolume share beside the study's runs:")
                typer.echo(formatted(convergence_table(found.tuned)).to_string(index=False))
        if "pareto_hypervolume" in tables:   # written once a baseline has finished
            typer.echo("\nPareto front and hypervolume:\n"
                       + formatted(tables["pareto_hypervolume"]).to_string(index=False))
    typer.echo(f"\nwrote {path} and CSV tables beside it ({', '.join(tables)}; "
               f"{time.perf_counter() - started:.1f} s)")


def report(config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None, cycle: CycleOpt = None, preset: PresetOpt = None,
           out: OutOpt = None):
    """Write the study report (HTML, opens offline) and print its tables."""
    resolved = load_inputs(config, preset, cycle, plant, plant_map)
    do_report(resolved, study_store(resolved, out))


def study(
    config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None,
    cycle: CycleOpt = None,
    preset: PresetOpt = None,
    out: OutOpt = None,
    workers: Annotated[Optional[int], typer.Option("--workers", min=1, max=512, help="parallel simulations (default from study.toml)")] = None,
):
    """The main job: sample, run and report the default study into outputs/<name>/."""
    from study.batch.files import StudyError
    resolved = load_inputs(config, preset, cycle, plant, plant_map)
    check_scenarios(resolved)
    count, named = workers_of(workers, config, resolved)
    store = study_store(resolved, out)
    try:
        with store.lock("study", create=True):  # one lock over all three steps: no writer slips in between
            do_sample(resolved, store)
            code = do_run(resolved, store, count, Backend.loky, None, workers_named=named)
            do_report(resolved, store)
    except StudyError as exc:
        fail(str(exc))
    raise typer.Exit(code)


