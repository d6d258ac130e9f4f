"""What the command modules share: the option types, the one-line failure, reading the
configuration and checking outputs before work starts."""

from __future__ import annotations

import dataclasses
import math
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from plant.configuration import ConfigError, did_you_mean
from plant.drive_cycle import BUNDLED_CYCLES, DriveCycleError
from mpc.parameters import CLUTCH_TREATMENTS
from plant.presets import PRESETS
from study import families

#: Exit code for bad input (configuration, cycle, samples, arguments).
EXIT_BAD_INPUT = 2


def controller_help(what: str = "which controller drives the A/C", mpc: bool = False) -> str:
    """Help of a --controller option: the registered families (study.families) or your class."""
    listed = families.mpc_names() if mpc else families.names()
    return f"{what}: {', '.join(listed)}" + ("" if mpc else ", or package.module:Class (your own)")


def controller_family(name: str, option: str = "--controller", mpc: bool = False) -> families.Family:
    """The family ``name`` names, or exit 2 with one line; ``mpc``: it must be an SLMPC."""
    try:
        family = families.family(name)
    except ConfigError as exc:
        if name in families.FAMILIES or ":" in name:
            fail(f"{option} {name!r}: {exc}")
        fail(f"{option} {name!r}: expected one of {', '.join(families.names())} or package.module:Class"
             f"{did_you_mean(name, families.names())}")
    if mpc and not family.is_mpc:
        fail(f"{option} {name!r}: not an SLMPC family; expected one of {', '.join(families.mpc_names())}")
    return family


#: The SLMPC's clutch treatments as CLI choices (mpc.parameters.CLUTCH_TREATMENTS).
ClutchTreatment = Enum("ClutchTreatment", {name: name for name in CLUTCH_TREATMENTS}, type=str)


def fail(message: str, code: int = EXIT_BAD_INPUT) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def number(option: str, item: str, lo: float, hi: float, allowed: str) -> float:
    """``item`` of option ``option`` as a float, finite and in [lo, hi], or exit 2 saying ``allowed``."""
    try:
        value = float(item)
    except ValueError:
        fail(f"{option} {item!r}: not a number; expected {allowed}")
    if not math.isfinite(value):
        fail(f"{option} {item!r}: not finite; expected {allowed}")
    if not lo <= value <= hi:
        fail(f"{option} {item!r}: out of range; expected {allowed}")
    return value


def number_list(option: str, text: str, lo: float, hi: float, what: str) -> list[float]:
    """The comma list ``text`` of option ``option`` as floats, each finite and in [lo, hi], or exit 2."""
    allowed = f"a comma list of {what} in [{lo:g}, {hi:g}]"
    values = [number(option, item, lo, hi, allowed) for item in (p.strip() for p in text.split(",")) if item]
    if not values:
        fail(f"{option} {text!r}: empty; expected {allowed}")
    return values


def parameter_assignments(option: str, text: str, family: families.Family) -> dict[str, float]:
    """``text``, a comma list of name=number for ``family``'s parameters (e.g.
    'k_tair=10,k_w=10'), each within its range, or exit 2 naming the option and what is allowed."""
    bounds = {name: (r.lo, r.hi) for name, r in family.parameters.items()}
    listed = ", ".join(bounds) or "none: this family has no parameters"
    values = {}
    for item in (part.strip() for part in text.split(",") if part.strip()):
        name, equals, value = (part.strip() for part in item.partition("="))
        if not equals:
            fail(f"{option} {item!r}: expected name=number with a name of {listed}")
        if name not in bounds:
            fail(f"{option} {item!r}: unknown parameter {name!r}; expected {listed}{did_you_mean(name, bounds)}")
        lo, hi = bounds[name]
        values[name] = number(f"{option} {name}", value, lo, hi, f"a value in [{lo:g}, {hi:g}]")
    return values


def write_output(path: Path, data: bytes) -> None:
    """Write one output file atomically, or exit 2 naming it (read-only folder, full disk)."""
    write_outputs({path: data})


def write_outputs(files: dict[Path, bytes]) -> None:
    """Write every output file or none, or exit 2 naming the one that failed."""
    from study.batch.files import StudyError, write_files
    try:
        write_files(files)
    except StudyError as exc:
        fail(str(exc))


def check_writable_folder(option: str, folder: Path) -> None:
    """Exit 2 before any work if ``folder`` (or, when it does not exist yet, the nearest folder
    above it, where it would be made) cannot take a new file: a probe file is made and removed,
    which also catches a read-only file system and a path through a file. Makes nothing."""
    import tempfile
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        fail(f"{option} {folder}: {existing} is not a folder")
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as exc:
        fail(f"{option} {folder}: cannot write in {existing} ({exc.strerror or exc}); make it writable "
             "or write elsewhere")


def load_inputs(config_dir: Optional[Path], preset: Optional[str] = None,
                cycle: Optional[str] = None, plant: Optional[str] = None,
                plant_map: Optional[Path] = None):
    """The resolved configuration (with ``--preset``, ``--cycle`` and ``--plant`` applied), or exit 2."""
    from study.config import load_config
    if plant is None and plant_map is not None:
        fail("--plant-map applies only with --plant fmu:PATH.fmu")
    try:
        resolved = load_config(config_dir, preset=preset, cycle=cycle)
        if plant is not None:
            from plant.fmu import load_fmu_source
            resolved.check_one_vehicle()   # before the FMU is read and its binary loaded
            resolved = resolved.with_plant_source(load_fmu_source(plant, plant_map))
    except (ConfigError, DriveCycleError) as exc:
        fail(str(exc))
    return resolved


def warn_short_run(resolved) -> None:
    """After a run's results: one line on stderr if its runs end before the settled window."""
    warning = resolved.short_run_warning()
    if warning:
        typer.echo(warning, err=True)


def refuse_fmu(plant: Optional[str], command: str, why: str, plant_map: Optional[Path] = None) -> None:
    """Exit 2 if ``--plant`` (or ``--plant-map``) was given to a command that needs the bundled
    plant's internals."""
    if plant is not None or plant_map is not None:
        fail(f"{command} needs the bundled plant ({why}); --plant and --plant-map do not apply")


def require_model_data(resolved, command: str) -> None:
    """Exit 2 if the run's FMU map declares unavailable the theta that ``command`` fits or scores."""
    from study.config import check_plant_has_theta
    try:
        check_plant_has_theta(resolved, command)
    except ConfigError as exc:
        fail(str(exc))


ConfigOpt = Annotated[Optional[Path], typer.Option("--config", help="configuration directory (plant.toml, mpc.toml, study.toml); default: embedded defaults")]
CycleOpt = Annotated[Optional[str], typer.Option("--cycle", help=f"drive cycle: a bundled name ({', '.join(BUNDLED_CYCLES)}) or a CSV path (time_s and speed_mph, speed_kph or speed_mps); default: study.toml's, SC03")]
PresetOpt = Annotated[Optional[str], typer.Option("--preset", help=f"plant preset: {', '.join(PRESETS)}; default: study.toml's presets, 'external'")]
PlantOpt = Annotated[Optional[str], typer.Option("--plant", help="fmu:PATH.fmu: run on an FMI 2.0 co-simulation FMU instead of the bundled plant (with --plant-map; docs/own-plant-or-controller.md)")]
PlantMapOpt = Annotated[Optional[Path], typer.Option("--plant-map", help="TOML mapping the FMU's variables and units to the plant interface (with --plant)")]
KTairOpt = Annotated[Optional[float], typer.Option("--k-tair", help="SLMPC: K_Tair weight (default from mpc.toml: k_tair, or k_tair_with_setpoint for full-setpoint)")]
KWOpt = Annotated[Optional[float], typer.Option("--k-w", help="SLMPC: K_W weight (default from mpc.toml)")]
KDpicOpt = Annotated[Optional[float], typer.Option("--k-dpic", help="SLMPC: K_dpi_c weight (default from mpc.toml)")]
KDsetpointOpt = Annotated[Optional[float], typer.Option("--k-dsetpoint", help="full-setpoint: K_ds, the set-point's move weight (default from mpc.toml, 2000)")]
WorkersOpt = Annotated[int, typer.Option("--workers", min=1, max=512, help="parallel simulations (joblib)")]


def plain_values(values: dict) -> str:
    """``{'k_tair': 52.83}`` as ``k_tair = 52.83``: plain numbers at full precision (the shortest
    text that reads back as the same float), no dict or numpy repr."""
    return ", ".join(f"{k} = {float(v)!r}" for k, v in values.items())


def json_ready(m: dict) -> dict:
    """``m`` with NaN (e.g. a pull-down that never happens) as null: strict JSON has no NaN."""
    return {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in m.items()}


def format_metrics(m: dict, *, mpc: bool) -> str:
    """The metrics of one run, a line each (SLMPC-only lines left out for rule-based runs)."""
    from study.schema import METRICS, MPC_ONLY
    lines = []
    for column in METRICS:
        if column.name in m and (mpc or column.name not in MPC_ONLY):
            lines.append(f"{column.heading:<38} {column.format(m[column.name]):>12}")
    return "\n".join(lines)


def pd_options():
    import pandas as pd
    return pd.option_context("display.width", 250, "display.max_columns", 30, "display.max_colwidth", 60,
                             "display.float_format", lambda v: f"{v:.4g}")


class Backend(str, Enum):
    loky = "loky"
    dask = "dask"


OutOpt = Annotated[Optional[Path], typer.Option("--out", help="study directory (default: outputs/<study name>)")]


def study_store(resolved, out: Optional[Path]):
    from study.batch.store import StudyStore
    return StudyStore(out if out is not None else Path("outputs") / resolved.study.name)


def study_rows(resolved, out):
    """The verified rows of the study in ``out`` and its store (``--seed-sample``'s); exit 2 if
    it is not a study of this configuration."""
    from study.batch.files import StudyError

    store = study_store(resolved, out)
    try:
        store.require_study()
        store.check_identity(resolved)
        rows = store.verified_results(resolved.hash(), [], warn=lambda line: typer.echo(line, err=True))
    except StudyError as exc:
        fail(f"--seed-sample: {exc}")
    return rows, store


def check_scenarios(resolved) -> None:
    """Exit 2 before a study writes anything if a scenario cannot run with its controller."""
    from study.config import check_study_scenarios
    try:
        check_study_scenarios(resolved)
    except ConfigError as exc:
        fail(str(exc))


def workers_of(workers: Optional[int], config: Optional[Path], resolved) -> tuple[int, str]:
    """The worker count (``--workers``, else study.toml's) and where it came from, for messages."""
    if workers:
        return workers, f"--workers {workers}"
    path = config / "study.toml" if config is not None else None
    where = f"{path}: key 'workers'" if path is not None and path.is_file() else "study.toml's default 'workers'"
    return resolved.study.workers, f"{where} = {resolved.study.workers}"


def check_workers(count: int, named: str) -> None:
    """Exit 2 if ``count`` local workers would not fit in memory; warn (one line) above the cores."""
    from study.batch.executors import check_local_workers
    from study.batch.files import StudyError
    try:
        warning = check_local_workers(count, named)
    except StudyError as exc:
        fail(str(exc))
    if warning:
        typer.echo(warning, err=True)


def with_run_length(resolved, run_length: Optional[float]):
    """``resolved`` with every preset's run length set to ``--run-length`` (None: unchanged), or exit 2."""
    if run_length is None:
        return resolved
    try:
        resolved.cycle.run_length_s(run_length)
    except DriveCycleError as exc:
        fail(str(exc).replace("simulation.run_length_s", "--run-length"))
    plants = {name: dataclasses.replace(p, simulation=dataclasses.replace(p.simulation, run_length_s=run_length))
              for name, p in resolved.plants.items()}
    return dataclasses.replace(resolved, plants=plants)
