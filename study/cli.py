"""The ``acstudy`` command line."""

from __future__ import annotations

import json
import math
import signal
import time
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from plant.configuration import ConfigError, did_you_mean, to_toml
from plant.drive_cycle import BUNDLED_CYCLES, DriveCycleError
from plant.presets import PRESETS
from plant.fmu import FMUError
from plant.vehicle import NonPhysicalStateError

try:  # typer >= 0.2x carries its own copy of click; older versions use click itself
    from typer import _click as click_api
except ImportError:  # pragma: no cover - depends on the installed typer
    import click as click_api

#: Exit code for bad input (configuration, cycle, samples, arguments).
EXIT_BAD_INPUT = 2


def given_value(args, param) -> str | None:
    """What the command line gave option ``param`` (the last of ``--opt V`` or ``--opt=V``)."""
    opts = set(getattr(param, "opts", ()) or ()) | set(getattr(param, "secondary_opts", ()) or ())
    value = None
    for i, arg in enumerate(args):
        name, eq, rest = arg.partition("=")
        if name in opts:
            value = rest if eq else (args[i + 1] if i + 1 < len(args) else None)
    return value


#: click's and typer's wordings of a bad value, and ours (one phrase each).
VALUE_PHRASES = (
    (r"^input should be a valid number.*|^'.*' is not a valid float\.?$", "not a number"),
    (r"^input should be a valid integer.*|^'.*' is not a valid integer\.?$", "not an integer"),
    (r"^input should be greater than or equal to (\S+?)\.?$", r"expected at least \1"),
    (r"^input should be less than or equal to (\S+?)\.?$", r"expected at most \1"),
    (r"^input should be greater than (\S+?)\.?$", r"expected more than \1"),
    (r"^input should be less than (\S+?)\.?$", r"expected less than \1"),
)


def one_line_usage_error(exc, args) -> str:
    """A click usage error as one line: the option, the value given and what is allowed."""
    import re
    message = " ".join(exc.format_message().split()).replace("Value error, ", "")
    ctx = getattr(exc, "ctx", None)
    see = f" (see '{ctx.command_path if ctx is not None else 'acstudy'} --help')"
    if hasattr(exc, "option_name") and hasattr(exc, "possibilities"):  # click's NoSuchOption
        close = sorted(exc.possibilities or ())
        return f"no such option {exc.option_name}" + (f"; did you mean {close[0]}?" if close else see)
    command = re.match(r"No such command '([^']*)'", message)
    if command and ctx is not None:
        known = ctx.command.list_commands(ctx)
        return f"no such command {command.group(1)!r}; expected one of {', '.join(known)}" + \
            did_you_mean(command.group(1), known)
    param = getattr(exc, "param", None)
    if param is None:
        return message[0].lower() + message[1:].rstrip(".") + see
    name = (getattr(param, "opts", None) or [param.name])[0]
    if type(exc).__name__ == "MissingParameter":
        return f"missing option {name}{see}"
    value = given_value(args, param)
    choices = re.search(r"is not one of (.*?)\.?$", message)
    if choices:
        allowed = re.findall(r"'([^']*)'", choices.group(1))
        return f"{name} {value!r}: expected one of {', '.join(allowed)}{did_you_mean(value, allowed)}"
    reason = re.sub(r"^Invalid value for '[^']*': ", "", message)
    reason = reason[0].lower() + reason[1:] if reason else "invalid"
    for pattern, phrase in VALUE_PHRASES:
        reason = re.sub(pattern, phrase, reason)
    return f"{name} {value!r}: {reason}" if value is not None else f"{name}: {reason}"


class OneLineErrors(typer.core.TyperGroup):
    """The command group with click's usage errors (bad option values, unknown options) printed
    as one line 'error: ...' naming the option, the value and what is allowed, exit 2, instead of
    a usage block (and, with Rich, a box)."""

    def invoke(self, ctx):
        # An interrupt that a command does not handle itself (e.g. while run still imports its
        # pipeline, or during a simulate) ends like one it handles: one line, status 130, where
        # typer would exit silently. Every output is written atomically, so none is half-written.
        from study import console
        if console.started():
            typer.echo("error: interrupted while acstudy was starting; nothing was run or written", err=True)
            raise typer.Exit(128 + signal.SIGINT)
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt:
            typer.echo("error: interrupted; no output was left half-written", err=True)
            raise typer.Exit(128 + signal.SIGINT) from None

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        import sys
        args = list(sys.argv[1:] if args is None else args)
        try:
            result = super().main(args=args, prog_name="acstudy", complete_var=complete_var,
                                  standalone_mode=False, **extra)
        except click_api.exceptions.UsageError as exc:
            if type(exc).__name__ == "NoArgsIsHelpError" or exc.ctx is not None and not args:
                exc.show()  # no arguments at all: the help, as no_args_is_help asks
                code = exc.exit_code
            else:
                typer.echo(f"error: {one_line_usage_error(exc, args)}", err=True)
                code = EXIT_BAD_INPUT
            if not standalone_mode:
                raise
            sys.exit(code)
        except typer.Abort:
            if not standalone_mode:
                raise
            typer.echo("aborted", err=True)
            sys.exit(1)
        if standalone_mode:
            sys.exit(result if isinstance(result, int) else 0)
        return result


# Plain click help (no Rich markup): a flag shows no value placeholder, and a unit in brackets
# such as "[m/s]" is printed as written instead of being read as a Rich style tag.
app = typer.Typer(cls=OneLineErrors, add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  help="Design and tune model predictive control of a vehicle A/C.")


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version
        typer.echo(f"acstudy {version('acstudy')}")
        raise typer.Exit()


@app.callback()
def main_options(version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                                       help="print the version and exit")] = False):
    """Design and tune model predictive control of a vehicle A/C."""


class ControllerName(str, Enum):
    baseline = "baseline"
    thermostat = "thermostat"
    setpoint = "setpoint"
    clutch_only = "clutch-only"
    full = "full"
    full_setpoint = "full-setpoint"


MPC_CONTROLLERS = (ControllerName.clutch_only, ControllerName.full, ControllerName.full_setpoint)


class SLMPCName(str, Enum):
    """The controller families that have MPC weights (what ``sweep`` can sweep)."""
    clutch_only = "clutch-only"
    full = "full"
    full_setpoint = "full-setpoint"


class ClutchTreatment(str, Enum):
    relaxed = "relaxed"
    exact = "exact"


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


def write_output(path: Path, data: bytes) -> None:
    """Write one output file atomically, or exit 2 naming it (read-only folder, full disk)."""
    write_outputs({path: data})


def write_outputs(files: dict[Path, bytes]) -> None:
    """Write every output file or none, or exit 2 naming the one that failed."""
    from study.store import StudyError, write_files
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
    if resolved.plant_source is not None:
        try:
            resolved.plant_source.check_model_data(command)
        except ConfigError as exc:
            fail(str(exc))


def main() -> None:
    """The console entry point: :data:`app`, with a configuration or FMU failure that a command
    does not catch itself (e.g. deep inside ``sweep`` or ``table2``) reported in one line, exit 2."""
    try:
        app()
    except (ConfigError, FMUError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise SystemExit(EXIT_BAD_INPUT) from None


ConfigOpt = Annotated[Optional[Path], typer.Option("--config", help="configuration directory (plant.toml, mpc.toml, study.toml); default: embedded defaults")]
CycleOpt = Annotated[Optional[str], typer.Option("--cycle", help=f"drive cycle: a bundled name ({', '.join(BUNDLED_CYCLES)}) or a CSV path (time_s and speed_mph, speed_kph or speed_mps); default: study.toml's, SC03")]
PresetOpt = Annotated[Optional[str], typer.Option("--preset", help=f"plant preset: {', '.join(PRESETS)}; default: study.toml's presets, 'external'")]
PlantOpt = Annotated[Optional[str], typer.Option("--plant", help="fmu:PATH.fmu: run on an FMI 2.0 co-simulation FMU instead of the bundled plant (with --plant-map; README 'Use your own plant')")]
PlantMapOpt = Annotated[Optional[Path], typer.Option("--plant-map", help="TOML mapping the FMU's variables and units to the plant interface (with --plant)")]
KTairOpt = Annotated[Optional[float], typer.Option("--k-tair", help="SLMPC: K_Tair weight (default from mpc.toml)")]
KWOpt = Annotated[Optional[float], typer.Option("--k-w", help="SLMPC: K_W weight (default from mpc.toml)")]
KDpicOpt = Annotated[Optional[float], typer.Option("--k-dpic", help="SLMPC: K_dpi_c weight (default from mpc.toml)")]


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


@app.command()
def simulate(
    controller: Annotated[ControllerName, typer.Option(help="which controller drives the A/C")] = ControllerName.baseline,
    clutch: Annotated[ClutchTreatment, typer.Option(help="MPC clutch treatment: relaxed-and-rounded (paper) or exact enumeration")] = ClutchTreatment.relaxed,
    k_tair: KTairOpt = None,
    k_w: KWOpt = None,
    k_dpic: KDpicOpt = None,
    upper_band: Annotated[Optional[float], typer.Option("--upper-band", help="thermostat: engage above T_ref + this [K] (default 1)")] = None,
    lower_band: Annotated[Optional[float], typer.Option("--lower-band", help="thermostat: release below T_ref - this [K] (default 0)")] = None,
    min_on: Annotated[Optional[float], typer.Option("--min-on", help="thermostat: minimum clutch on time [s] (default 0)")] = None,
    min_off: Annotated[Optional[float], typer.Option("--min-off", help="thermostat: minimum clutch off time [s] (default 0)")] = None,
    setpoint_offset: Annotated[Optional[float], typer.Option("--setpoint-offset", help="setpoint: shift of the displacement set-point [K] (default 3)")] = None,
    cycle: CycleOpt = None,
    preset: PresetOpt = None,
    config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None,
    out: Annotated[Optional[Path], typer.Option(help="write trajectory.parquet, metrics.json and plot.html here")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print the metrics as one JSON object")] = False,
):
    """Run one closed-loop drive-cycle simulation and print its metrics."""
    from study.runner import FAMILY_PARAMETERS, parameters_in_effect, run_one, score

    resolved = load_inputs(config, preset, cycle, plant, plant_map)
    given = {"k_tair": k_tair, "k_w": k_w, "k_dpic": k_dpic, "upper_band_k": upper_band,
             "lower_band_k": lower_band, "min_on_s": min_on, "min_off_s": min_off,
             "setpoint_offset_k": setpoint_offset}
    option = {"k_tair": "--k-tair", "k_w": "--k-w", "k_dpic": "--k-dpic", "upper_band_k": "--upper-band",
              "lower_band_k": "--lower-band", "min_on_s": "--min-on", "min_off_s": "--min-off",
              "setpoint_offset_k": "--setpoint-offset"}
    parameters = {k: v for k, v in given.items() if v is not None}
    for name in parameters:
        if name not in FAMILY_PARAMETERS[controller.value]:
            fail(f"{option[name]} does not apply to --controller {controller.value}")
    if out is not None:
        check_writable_folder("--out", out)
    try:
        traj = run_one(resolved, controller.value, clutch.value, parameters)
    except ConfigError as exc:
        message = str(exc)
        for name, flag in option.items():  # name the option the user typed
            message = message.replace(f"key '{name}'", flag).replace(name, flag)
        fail(message)
    except NonPhysicalStateError as exc:
        fail(f"the plant left its physics: {exc}", code=1)
    except FMUError as exc:
        fail(str(exc))
    m = score(resolved, traj)
    is_mpc = controller in MPC_CONTROLLERS
    plant_name = ("bundled" if resolved.plant_source is None
                  else f"fmu:{resolved.plant_source.model_identifier}")
    # Every parameter and setting in effect, at full precision: ResolvedConfig.from_record and
    # run_one rerun the record exactly (tests/test_misuse.py).
    m.update(controller=controller.value, clutch=clutch.value if is_mpc else "-",
             parameters=parameters_in_effect(resolved, controller.value, parameters),
             plant=plant_name, preset=resolved.preset, cycle=resolved.cycle.name,
             cycle_sha256=resolved.cycle.sha256, config_hash=resolved.hash(),
             configuration=resolved.as_dict())
    if out is not None:  # created only now: a run that fails leaves nothing behind
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            fail(f"{out}: cannot create output directory: {exc.strerror}")
        from study.plots import standalone_html, timeseries_figure
        from study.store import parquet_bytes
        fig = timeseries_figure({controller.value: traj.to_frame()}, traj.reference_c,
                                f"{controller.value} on {resolved.cycle.name}, preset {resolved.preset}")
        write_outputs({out / "trajectory.parquet": parquet_bytes(traj.to_frame()),
                       out / "metrics.json": json.dumps(json_ready(m), indent=2).encode(),
                       out / "plot.html": standalone_html(fig).encode()})
    if as_json:
        typer.echo(json.dumps(json_ready(m)))
    else:
        typer.echo(f"{controller.value} on {resolved.cycle.name} ({m['run_length_s']:.0f} s), "
                   + (f"plant {plant_name}, " if resolved.plant_source is not None else "")
                   + f"preset {resolved.preset}, config {m['config_hash']}"
                   + (f", {plain_values(m['parameters'])}" if m["parameters"] else ""))
        typer.echo(format_metrics(m, mpc=is_mpc))
        if out is not None:
            typer.echo(f"wrote {out}/trajectory.parquet, metrics.json, plot.html")
    warn_short_run(resolved)


@app.command("config")
def show_config(config: ConfigOpt = None, preset: PresetOpt = None,
                section: Annotated[str, typer.Option(help="plant, mpc or study")] = "plant"):
    """Print one section of the resolved configuration as TOML, with units and sources.

    The plant section is the one of the preset named (default: the study's first). With
    model.identified on, the mpc section ends with that preset's identified values as comments."""
    if section not in ("plant", "mpc", "study"):
        fail(f"--section {section!r}: expected plant, mpc or study")
    resolved = load_inputs(config, preset)
    typer.echo(to_toml(getattr(resolved, section)), nl=False)
    table = resolved.identified_models.get(resolved.preset) if section == "mpc" else None
    if table:
        typer.echo(f"# model.identified = true: preset {resolved.preset!r}'s controller replaces these "
                   "[model] values with its identified table:")
        for key, value in table.items():
            typer.echo(f"#   {key} = {value!r}")


def pd_options():
    import pandas as pd
    return pd.option_context("display.width", 250, "display.max_columns", 30, "display.max_colwidth", 60,
                             "display.float_format", lambda v: f"{v:.4g}")


class Backend(str, Enum):
    loky = "loky"
    dask = "dask"


OutOpt = Annotated[Optional[Path], typer.Option("--out", help="study directory (default: outputs/<study name>)")]


def study_store(resolved, out: Optional[Path]):
    from study.store import StudyStore
    return StudyStore(out if out is not None else Path("outputs") / resolved.study.name)


def check_scenarios(resolved) -> None:
    """Exit 2 before a study writes anything if a scenario cannot run with its controller."""
    from study.config import check_study_scenarios
    try:
        check_study_scenarios(resolved)
    except ConfigError as exc:
        fail(str(exc))


def do_sample(resolved, store) -> None:
    from study.sampling import draw_samples
    from study.store import StudyError, samples_sha256
    check_scenarios(resolved)
    sampling = resolved.study.sampling
    samples = draw_samples(sampling)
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


@app.command()
def sample(config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None, cycle: CycleOpt = None, preset: PresetOpt = None,
           out: OutOpt = None):
    """Draw the Latin Hypercube weight samples (equation 37) into the study directory."""
    resolved = load_inputs(config, preset, cycle, plant, plant_map)
    do_sample(resolved, study_store(resolved, out))


def workers_of(workers: Optional[int], config: Optional[Path], resolved) -> tuple[int, str]:
    """The worker count (``--workers``, else study.toml's) and where it came from, for messages."""
    if workers:
        return workers, f"--workers {workers}"
    path = config / "study.toml" if config is not None else None
    where = f"{path}: key 'workers'" if path is not None and path.is_file() else "study.toml's default 'workers'"
    return resolved.study.workers, f"{where} = {resolved.study.workers}"


def check_workers(count: int, named: str) -> None:
    """Exit 2 if ``count`` local workers would not fit in memory; warn (one line) above the cores."""
    from study.executors import check_local_workers
    from study.store import StudyError
    try:
        warning = check_local_workers(count, named)
    except StudyError as exc:
        fail(str(exc))
    if warning:
        typer.echo(warning, err=True)


def do_run(resolved, store, workers, backend, scheduler, retry_failed=False, workers_named=None) -> int:
    from study.run import run_study
    from study.store import StudyError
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
    typer.echo(f"{store.root}: {ok} tasks ok, {len(failed)} failed "
               f"({time.perf_counter() - started:.1f} s this run)")
    warn_short_run(resolved)
    for r in failed.itertuples():
        typer.echo(f"  failed {r.task_id}: {r.error}", err=True)
    if len(failed):
        typer.echo(f"run 'acstudy run --retry-failed' to run the {len(failed)} failed task(s) again", err=True)
    return 1 if len(failed) else 0


@app.command()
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
        from study.executors import check_scheduler_address
        from study.store import StudyError
        try:
            check_scheduler_address(scheduler)
        except StudyError as exc:
            fail(str(exc))
    resolved = load_inputs(config, preset, cycle, plant, plant_map)
    count, named = workers_of(workers, config, resolved)
    code = do_run(resolved, study_store(resolved, out), count, backend, scheduler, retry_failed, named)
    raise typer.Exit(code)


def do_report(resolved, store) -> None:
    from study.report import write_report
    from study.store import StudyError
    started = time.perf_counter()
    try:
        with store.lock("report"):
            path, tables, data = write_report(resolved, store)
    except StudyError as exc:
        fail(str(exc))
    from study.findings import summary_sentences
    from study.report import equal_comfort_wide, formatted, table1_by_metric
    for note in data.notes:
        typer.echo(f"warning: {note}", err=True)
    for found in data.findings.values():
        typer.echo(" ".join(summary_sentences(found, resolved.cycle.name)) + "\n")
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
        typer.echo("\nPareto front and hypervolume:\n"
                   + formatted(tables["pareto_hypervolume"]).to_string(index=False))
    typer.echo(f"\nwrote {path} and CSV tables beside it ({', '.join(tables)}; "
               f"{time.perf_counter() - started:.1f} s)")


@app.command()
def report(config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None, cycle: CycleOpt = None, preset: PresetOpt = None,
           out: OutOpt = None):
    """Write the study report (HTML, opens offline) and print its tables."""
    resolved = load_inputs(config, preset, cycle, plant, plant_map)
    do_report(resolved, study_store(resolved, out))


@app.command()
def study(
    config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None,
    cycle: CycleOpt = None,
    preset: PresetOpt = None,
    out: OutOpt = None,
    workers: Annotated[Optional[int], typer.Option("--workers", min=1, max=512, help="parallel simulations (default from study.toml)")] = None,
):
    """The main job: sample, run and report the default study into outputs/<name>/."""
    from study.store import StudyError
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


# The analysis commands live beside this module; importing it registers them on ``app``.
from study import cli_analysis  # noqa: E402,F401

if __name__ == "__main__":  # pragma: no cover - python -m study.cli
    main()
