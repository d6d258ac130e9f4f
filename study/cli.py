"""The ``acstudy`` command line."""

from __future__ import annotations

import json
import math
import signal
import statistics
import sys
import time
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from plant.configuration import ConfigError, to_toml
from plant.drive_cycle import DriveCycleError, load_drive_cycle, sc03
from plant.vehicle import NonPhysicalStateError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Design and tune model predictive control of a vehicle A/C.")

#: Exit code for bad input (configuration, cycle, samples, arguments).
EXIT_BAD_INPUT = 2


class ControllerName(str, Enum):
    baseline = "baseline"
    clutch_only = "clutch-only"
    full = "full"


class ClutchTreatment(str, Enum):
    relaxed = "relaxed"
    exact = "exact"


def fail(message: str, code: int = EXIT_BAD_INPUT) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def load_inputs(config_dir: Optional[Path], cycle_path: Optional[Path]):
    from study.config import load_config
    try:
        config = load_config(config_dir)
        cycle = load_drive_cycle(cycle_path) if cycle_path else sc03()
    except (ConfigError, DriveCycleError) as exc:
        fail(str(exc))
    return config, cycle


ConfigOpt = Annotated[Optional[Path], typer.Option("--config", help="configuration directory (plant.toml, mpc.toml, study.toml); default: embedded defaults")]
CycleOpt = Annotated[Optional[Path], typer.Option("--cycle", help="drive-cycle CSV (time_s and speed_mph|speed_kph|speed_mps); default: bundled SC03")]


METRIC_LABELS = [
    ("rmse_c", "T_eao RMSE [°C]", "{:.2f}"),
    ("energy_total_kj", "W_T [kJ]", "{:.1f}"),
    ("energy_compressor_kj", "  compressor [kJ]", "{:.1f}"),
    ("energy_fan_kj", "  fan [kJ]", "{:.1f}"),
    ("energy_drag_kj", "  drag [kJ]", "{:.1f}"),
    ("clutch_changes", "clutch changes", "{:d}"),
    ("clutch_changes_per_min", "n_dpic [1/min]", "{:.2f}"),
    ("clutch_engaged_fraction", "clutch engaged [share of run]", "{:.2f}"),
    ("high_pressure_cutouts", "high-pressure cut-outs", "{:d}"),
    ("qp_failures", "QP failures", "{:d}"),
    ("slack_steps", "steps using pressure slack", "{:d}"),
    ("max_slack_kpa", "max slack [kPa]", "{:.2f}"),
    ("min_condenser_pressure_kpa", "p_c min [kPa]", "{:.0f}"),
    ("max_condenser_pressure_kpa", "p_c max [kPa]", "{:.0f}"),
    ("min_evaporator_pressure_kpa", "p_e min [kPa]", "{:.0f}"),
    ("max_evaporator_pressure_kpa", "p_e max [kPa]", "{:.0f}"),
    ("pulldown_time_s", "within 3 K of T_ref at [s]", "{:.0f}"),
    ("energy_closure_error", "energy closure error [-]", "{:.2e}"),
    ("controller_time_median_ms", "controller median [ms/step]", "{:.3f}"),
    ("controller_time_p95_ms", "controller p95 [ms/step]", "{:.3f}"),
    ("wall_time_s", "wall time [s]", "{:.3f}"),
    ("run_length_s", "run length [s]", "{:.0f}"),
]


def format_metrics(m: dict) -> str:
    lines = []
    for key, label, fmt in METRIC_LABELS:
        value = m[key]
        text = "nan" if isinstance(value, float) and math.isnan(value) else fmt.format(value)
        lines.append(f"{label:<30} {text:>12}")
    return "\n".join(lines)


@app.command()
def simulate(
    controller: Annotated[ControllerName, typer.Option(help="which controller drives the A/C")] = ControllerName.baseline,
    clutch: Annotated[ClutchTreatment, typer.Option(help="MPC clutch treatment: relaxed-and-rounded (paper) or exact enumeration")] = ClutchTreatment.relaxed,
    k_tair: Annotated[Optional[float], typer.Option("--k-tair", min=0.0, help="K_Tair weight (default from mpc.toml)")] = None,
    k_w: Annotated[Optional[float], typer.Option("--k-w", min=0.0, help="K_W weight")] = None,
    k_dpic: Annotated[Optional[float], typer.Option("--k-dpic", min=0.0, help="K_dpi_c weight")] = None,
    cycle: CycleOpt = None,
    config: ConfigOpt = None,
    out: Annotated[Optional[Path], typer.Option(help="write trajectory.parquet, metrics.json and plot.html here")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print the metrics as one JSON object")] = False,
):
    """Run one closed-loop drive-cycle simulation and print its metrics."""
    from study.runner import run_one
    from study.simulation import metrics

    resolved, drive_cycle = load_inputs(config, cycle)
    weights = {k: v for k, v in (("k_tair", k_tair), ("k_w", k_w), ("k_dpic", k_dpic)) if v is not None}
    if out is not None:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            fail(f"{out}: cannot create output directory: {exc.strerror}")
    try:
        traj = run_one(resolved, drive_cycle, controller.value, clutch.value, weights)
    except NonPhysicalStateError as exc:
        fail(f"the plant left its physics: {exc}", code=1)
    m = metrics(traj)
    m.update(controller=controller.value, clutch=clutch.value if controller != ControllerName.baseline else "-",
             cycle=drive_cycle.name, config_hash=resolved.hash())
    if out is not None:
        from study.plots import timeseries_figure, write_html
        traj.to_frame().to_parquet(out / "trajectory.parquet", index=False)
        (out / "metrics.json").write_text(json.dumps(m, indent=2))
        fig = timeseries_figure({controller.value: traj.to_frame()}, traj.reference_c,
                                f"{controller.value} on {drive_cycle.name}")
        write_html(fig, out / "plot.html")
    if as_json:
        typer.echo(json.dumps(m))
    else:
        typer.echo(f"{controller.value} on {drive_cycle.name} ({m['run_length_s']:.0f} s), "
                   f"config {m['config_hash']}")
        typer.echo(format_metrics(m))
        if out is not None:
            typer.echo(f"wrote {out}/trajectory.parquet, metrics.json, plot.html")


@app.command("config")
def show_config(config: ConfigOpt = None,
                section: Annotated[str, typer.Option(help="plant, mpc or study")] = "plant"):
    """Print the resolved configuration of one section as TOML (units and sources as comments)."""
    resolved, _ = load_inputs(config, None)
    if section not in ("plant", "mpc", "study"):
        fail(f"--section {section!r}: expected plant, mpc or study")
    typer.echo(to_toml(getattr(resolved, section)), nl=False)


@app.command()
def bench(
    repeats: Annotated[int, typer.Option(min=1, max=1000, help="timed repetitions per case")] = 7,
    cases: Annotated[str, typer.Option(help="comma list of: baseline, clutch-only, full, full-exact, clutch-only-exact, step")] = "baseline",
    config: ConfigOpt = None,
):
    """Time SC03 closed loops and MPC steps; prints medians (the machine is shared and noisy)."""
    from study.runner import run_one
    from study.simulation import metrics

    resolved, cycle = load_inputs(config, None)
    run_one(resolved, cycle, "baseline")  # warm-up: property tables, imports
    for case in [c.strip() for c in cases.split(",") if c.strip()]:
        controller = case.removesuffix("-exact")
        clutch = "exact" if case.endswith("-exact") else "relaxed"
        if controller not in ("baseline", "clutch-only", "full") or (controller == "baseline" and clutch == "exact"):
            fail(f"--cases: unknown case {case!r}")
        walls, ctl_med, ctl_p95 = [], [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            traj = run_one(resolved, cycle, controller, clutch)
            walls.append(time.perf_counter() - t0)
            m = metrics(traj)
            ctl_med.append(m["controller_time_median_ms"])
            ctl_p95.append(m["controller_time_p95_ms"])
        line = (f"{case:<20} SC03 closed loop wall: median {statistics.median(walls):.3f} s "
                f"(min {min(walls):.3f}, max {max(walls):.3f}, n={repeats})")
        if controller != "baseline":
            line += (f"; controller per step: median {statistics.median(ctl_med):.3f} ms, "
                     f"p95 {statistics.median(ctl_p95):.3f} ms")
        typer.echo(line)
        sys.stdout.flush()


WorkersOpt = Annotated[int, typer.Option("--workers", min=1, max=512, help="parallel simulations (joblib)")]


@app.command()
def table2(
    clutch: Annotated[ClutchTreatment, typer.Option(help="MPC clutch treatment")] = ClutchTreatment.relaxed,
    config: ConfigOpt = None,
    cycle: CycleOpt = None,
    workers: WorkersOpt = 2,
    csv: Annotated[Optional[Path], typer.Option(help="also write the table as CSV here")] = None,
):
    """Our metrics at the paper's Table 3 weights, beside the paper's Table 2."""
    from study.analysis import table2 as compute
    from study.tables import format_table2

    resolved, drive_cycle = load_inputs(config, cycle)
    frame = compute(resolved, drive_cycle, clutch.value, workers)
    typer.echo(format_table2(frame, resolved.plant.simulation.run_length_s))
    if csv is not None:
        frame.to_csv(csv, index=False)


@app.command()
def sweep(
    weight: Annotated[str, typer.Option(help="k_tair, k_w or k_dpic")],
    values: Annotated[str, typer.Option(help="comma list of values")],
    controller: Annotated[ControllerName, typer.Option()] = ControllerName.clutch_only,
    clutch: Annotated[ClutchTreatment, typer.Option()] = ClutchTreatment.relaxed,
    fixed: Annotated[str, typer.Option(help="other weights, e.g. 'k_tair=10,k_w=10,k_dpic=100'")] = "",
    config: ConfigOpt = None,
    workers: WorkersOpt = 2,
):
    """Sweep one MPC weight and print RMSE, energy and clutch frequency (paper 4.1)."""
    from study.analysis import run_weight_sets

    if weight not in ("k_tair", "k_w", "k_dpic"):
        fail(f"--weight {weight!r}: expected k_tair, k_w or k_dpic")
    if controller == ControllerName.baseline:
        fail("--controller: a weight sweep needs an MPC controller (clutch-only or full)")
    try:
        base = {k: float(v) for k, v in (item.split("=") for item in fixed.split(",") if item)}
        points = [float(v) for v in values.split(",") if v.strip()]
    except ValueError:
        fail(f"--fixed {fixed!r} / --values {values!r}: expected 'name=number,...' and 'number,...'")
    unknown = set(base) - {"k_tair", "k_w", "k_dpic"}
    if unknown:
        fail(f"--fixed: unknown weight {sorted(unknown)[0]!r}; expected k_tair, k_w, k_dpic")
    resolved, drive_cycle = load_inputs(config, None)
    jobs = [(controller.value, clutch.value, {**base, weight: v}) for v in points]
    results = run_weight_sets(resolved, drive_cycle, jobs, workers)
    typer.echo(f"{controller.value}/{clutch.value}, sweeping {weight} with {base or 'defaults'}")
    typer.echo(f"{weight:>10} {'RMSE [°C]':>10} {'W_T [kJ]':>9} {'n_dpic/min':>11} {'engaged':>8} {'fan kJ':>7} {'drag kJ':>8}")
    for v, r in zip(points, results):
        typer.echo(f"{v:>10g} {r['rmse_c']:>10.2f} {r['energy_total_kj']:>9.1f} {r['clutch_changes_per_min']:>11.2f} "
                   f"{r['clutch_engaged_fraction']:>8.2f} {r['energy_fan_kj']:>7.1f} {r['energy_drag_kj']:>8.1f}")


@app.command("plant-map")
def plant_map_command(
    speeds: Annotated[str, typer.Option(help="comma list of vehicle speeds [m/s]")] = "3,10,20",
    fans: Annotated[str, typer.Option(help="comma list of fan speeds N_hat")] = "0,0.3,0.6,1",
    ags: Annotated[str, typer.Option(help="comma list of AGS openings X")] = "0,1",
    config: ConfigOpt = None,
):
    """Steady plant operating points (clutch engaged, displacement control holding T_ref)."""
    from study.analysis import plant_map

    try:
        lists = [[float(x) for x in text.split(",") if x.strip()] for text in (speeds, fans, ags)]
    except ValueError:
        fail("--speeds/--fans/--ags: expected comma lists of numbers")
    if any(not (0.0 <= x <= 1.0) for x in lists[1] + lists[2]):
        fail("--fans/--ags: values must lie in [0, 1]")
    resolved, _ = load_inputs(config, None)
    frame = plant_map(resolved, *lists)
    typer.echo(f"{'v m/s':>6} {'N_hat':>6} {'X':>4} {'W_tot W':>8} {'comp W':>7} {'fan W':>6} {'drag W':>7} "
               f"{'p_c kPa':>8} {'p_e kPa':>8} {'T_eao C':>8} {'clutch':>6}")
    for r in frame.itertuples():
        if isinstance(getattr(r, "error", None), str):
            typer.echo(f"{r.speed_mps:>6g} {r.fan:>6g} {r.ags:>4g}  non-physical: {r.error}")
            continue
        typer.echo(f"{r.speed_mps:>6g} {r.fan:>6g} {r.ags:>4g} {r.total_power_w:>8.0f} {r.compressor_power_w:>7.0f} "
                   f"{r.fan_power_w:>6.0f} {r.drag_power_w:>7.0f} {r.condenser_pressure_kpa:>8.0f} "
                   f"{r.evaporator_pressure_kpa:>8.0f} {r.evaporator_air_out_c:>8.1f} {r.clutch_applied:>6.2f}")


@app.command()
def mismatch(config: ConfigOpt = None, cycle: CycleOpt = None):
    """How far the MPC's prediction model drifts from the plant, one step ahead, on a baseline run."""
    from study.analysis import mismatch_summary, one_step_mismatch

    resolved, drive_cycle = load_inputs(config, cycle)
    summary = mismatch_summary(one_step_mismatch(resolved, drive_cycle))
    typer.echo("one-step (1 s, forward Euler) prediction error of the eq. (6)-(9) model after pull-down:")
    for key, value in summary.items():
        typer.echo(f"  {key:<36} {value:10.2f}")


class Backend(str, Enum):
    loky = "loky"
    dask = "dask"


OutOpt = Annotated[Optional[Path], typer.Option("--out", help="study directory (default: outputs/<study name>)")]


def study_store(resolved, out: Optional[Path]):
    from study.store import StudyStore
    return StudyStore(out if out is not None else Path("outputs") / resolved.study.name)


def do_sample(resolved, store) -> None:
    from study.sampling import draw_samples
    from study.store import StudyError, samples_sha256
    sampling = resolved.study.sampling
    samples = draw_samples(sampling)
    try:
        with store.lock("sample"):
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


@app.command()
def sample(config: ConfigOpt = None, out: OutOpt = None):
    """Draw the Latin Hypercube weight samples (eq. 37) into the study directory."""
    resolved, _ = load_inputs(config, None)
    do_sample(resolved, study_store(resolved, out))


def do_run(resolved, drive_cycle, store, workers, backend, scheduler, retry_failed=False) -> int:
    from study.run import run_study
    from study.store import StudyError
    received = []

    def interrupt(signum, frame):
        if not received:  # the first signal stops the run; later ones wait for its clean end
            received.append(signum)
            raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    started = time.perf_counter()
    try:
        rows = run_study(resolved, drive_cycle, store, workers=workers, backend=backend.value,
                         scheduler=scheduler, retry_failed=retry_failed)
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
    typer.echo(f"{store.root}: {ok} tasks ok, {len(failed)} failed "
               f"({time.perf_counter() - started:.1f} s this run)")
    for r in failed.itertuples():
        typer.echo(f"  failed {r.task_id}: {r.error}", err=True)
    if len(failed):
        typer.echo(f"run 'acstudy run --retry-failed' to run the {len(failed)} failed task(s) again", err=True)
    return 1 if len(failed) else 0


@app.command()
def run(
    config: ConfigOpt = None,
    cycle: CycleOpt = None,
    out: OutOpt = None,
    workers: Annotated[Optional[int], typer.Option("--workers", min=1, max=512, help="joblib workers (default from study.toml)")] = None,
    backend: Annotated[Backend, typer.Option(help="loky (local processes) or dask (an existing cluster)")] = Backend.loky,
    scheduler: Annotated[Optional[str], typer.Option(help="Dask scheduler address, e.g. tcp://10.0.0.5:8786 (with --backend dask)")] = None,
    retry_failed: Annotated[bool, typer.Option("--retry-failed", help="also run the tasks that failed before")] = False,
):
    """Run every sample x scenario as a closed loop; resumes a killed study where it stopped."""
    if scheduler is not None and backend != Backend.dask:
        fail("--scheduler: only used with --backend dask; add --backend dask or drop --scheduler")
    if backend == Backend.dask and scheduler is None:
        fail("--backend dask needs --scheduler ADDRESS (e.g. tcp://10.0.0.5:8786)")
    if backend == Backend.dask:
        from study.executors import check_scheduler_address
        from study.store import StudyError
        try:
            check_scheduler_address(scheduler)
        except StudyError as exc:
            fail(str(exc))
    resolved, drive_cycle = load_inputs(config, cycle)
    code = do_run(resolved, drive_cycle, study_store(resolved, out), workers or resolved.study.workers,
                  backend, scheduler, retry_failed)
    raise typer.Exit(code)


def do_report(resolved, store) -> None:
    from study.report import write_report
    from study.store import StudyError
    import pandas as pd
    started = time.perf_counter()
    try:
        with store.lock("report"):
            path, tables, data = write_report(resolved, store)
    except StudyError as exc:
        fail(str(exc))
    with pd.option_context("display.width", 200, "display.max_columns", 30,
                           "display.float_format", lambda v: f"{v:.2f}"):
        for name in ("table1", "table2", "table2b_usable", "table3", "pareto_hypervolume", "fuel_economy"):
            typer.echo(f"\n{name}:")
            typer.echo(tables[name].to_string(index=False))
    typer.echo(f"\nwrote {path} and CSV tables beside it ({time.perf_counter() - started:.1f} s)")


@app.command()
def report(config: ConfigOpt = None, out: OutOpt = None):
    """Write the study report (HTML, opens offline) and print its tables."""
    resolved, _ = load_inputs(config, None)
    do_report(resolved, study_store(resolved, out))


@app.command()
def study(
    config: ConfigOpt = None,
    out: OutOpt = None,
    workers: Annotated[Optional[int], typer.Option("--workers", min=1, max=512)] = None,
):
    """The main job: sample, run and report the default study into outputs/<name>/."""
    from study.store import StudyError
    resolved, drive_cycle = load_inputs(config, None)
    store = study_store(resolved, out)
    try:
        with store.lock("study"):  # one lock over all three steps: no writer slips in between
            do_sample(resolved, store)
            code = do_run(resolved, drive_cycle, store, workers or resolved.study.workers, Backend.loky, None)
            do_report(resolved, store)
    except StudyError as exc:
        fail(str(exc))
    raise typer.Exit(code)


def main() -> None:  # pragma: no cover - console entry point
    app()
