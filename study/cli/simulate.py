"""``acstudy simulate`` (one closed loop) and ``acstudy config`` (the resolved configuration)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from plant.configuration import ConfigError, to_toml
from plant.fmu_map import FMUError
from plant.vehicle import NonPhysicalStateError
from study.cli.common import (ClutchTreatment, ConfigOpt, CycleOpt, KDpicOpt, KDsetpointOpt, KTairOpt, KWOpt, PlantMapOpt,
                              PlantOpt, PresetOpt, check_writable_folder, controller_family, controller_help, fail,
                              format_metrics, json_ready, load_inputs, plain_values, warn_short_run, write_outputs)


def simulate(
    controller: Annotated[str, typer.Option(help=controller_help())] = "baseline",
    clutch: Annotated[ClutchTreatment, typer.Option(help="MPC clutch treatment: relaxed-and-rounded (paper), exact enumeration over the moves, or patterns priced by nonlinear rollouts")] = ClutchTreatment.relaxed,
    k_tair: KTairOpt = None,
    k_w: KWOpt = None,
    k_dpic: KDpicOpt = None,
    k_dsetpoint: KDsetpointOpt = None,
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
    from study.loop.build import parameters_in_effect, run_one, score

    family = controller_family(controller)
    resolved = load_inputs(config, preset, cycle, plant, plant_map)
    given = {"k_tair": k_tair, "k_w": k_w, "k_dpic": k_dpic, "k_dsetpoint": k_dsetpoint, "upper_band_k": upper_band,
             "lower_band_k": lower_band, "min_on_s": min_on, "min_off_s": min_off,
             "setpoint_offset_k": setpoint_offset}
    option = {"k_tair": "--k-tair", "k_w": "--k-w", "k_dpic": "--k-dpic", "k_dsetpoint": "--k-dsetpoint",
              "upper_band_k": "--upper-band",
              "lower_band_k": "--lower-band", "min_on_s": "--min-on", "min_off_s": "--min-off",
              "setpoint_offset_k": "--setpoint-offset"}
    parameters = {k: v for k, v in given.items() if v is not None}
    for name in parameters:
        if name not in family.parameters:
            fail(f"{option[name]} does not apply to --controller {controller}")
    if out is not None:
        check_writable_folder("--out", out)
    try:
        traj = run_one(resolved, controller, clutch.value, parameters)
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
    is_mpc = family.is_mpc
    plant_name = ("bundled" if resolved.plant_source is None
                  else f"fmu:{resolved.plant_source.model_identifier}")
    # Every parameter and setting in effect, at full precision: ResolvedConfig.from_record and
    # run_one rerun the record exactly (tests/test_misuse.py).
    m.update(controller=controller, clutch=clutch.value if is_mpc else "-",
             parameters=parameters_in_effect(resolved, controller, parameters),
             plant=plant_name, preset=resolved.preset, cycle=resolved.cycle.name,
             cycle_sha256=resolved.cycle.sha256, config_hash=resolved.hash(),
             configuration=resolved.as_dict())
    if out is not None:  # created only now: a run that fails leaves nothing behind
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            fail(f"{out}: cannot create output directory: {exc.strerror}")
        from study.report.figures import standalone_html, timeseries_figure
        from study.batch.files import parquet_bytes
        fig = timeseries_figure({controller: traj.to_frame()}, traj.reference_c,
                                f"{controller} on {resolved.cycle.name}, preset {resolved.preset}")
        write_outputs({out / "trajectory.parquet": parquet_bytes(traj.to_frame()),
                       out / "metrics.json": json.dumps(json_ready(m), indent=2).encode(),
                       out / "plot.html": standalone_html(fig).encode()})
    if as_json:
        typer.echo(json.dumps(json_ready(m)))
    else:
        typer.echo(f"{controller} on {resolved.cycle.name} ({m['run_length_s']:.0f} s), "
                   + (f"plant {plant_name}, " if resolved.plant_source is not None else "")
                   + f"preset {resolved.preset}, config {m['config_hash']}"
                   + (f", {plain_values(m['parameters'])}" if m["parameters"] else ""))
        typer.echo(format_metrics(m, mpc=is_mpc))
        if out is not None:
            typer.echo(f"wrote {out}/trajectory.parquet, metrics.json, plot.html")
    warn_short_run(resolved)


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


