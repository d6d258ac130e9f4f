"""The ``acstudy`` command line."""

from __future__ import annotations

import json
import math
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
        controller, _, clutch = case.partition("-exact")
        if controller not in ("baseline", "clutch-only", "full"):
            fail(f"--cases: unknown case {case!r}")
        clutch = "exact" if case.endswith("-exact") else "relaxed"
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


def main() -> None:  # pragma: no cover - console entry point
    app()
