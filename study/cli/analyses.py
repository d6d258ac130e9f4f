"""The analyses beside the study: ``bench``, ``table2``, ``table1``, ``sweep``, ``plant-map``
(the prediction model's own, ``oracle``, ``mismatch`` and ``identify``, are in :mod:`study.cli.model`)."""

from __future__ import annotations

import dataclasses
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer

from plant.configuration import ConfigError, did_you_mean
from plant.drive_cycle import MAX_SPEED_MPS
from plant.presets import PRESETS
from study import families
from study.cli.common import (ClutchTreatment, ConfigOpt, CycleOpt, PlantMapOpt, PlantOpt, PresetOpt, WorkersOpt,
                              check_workers, check_writable_folder, controller_family, controller_help, fail,
                              load_inputs, number_list, parameter_assignments, pd_options, plain_values, refuse_fmu,
                              write_output)


#: bench case suffix -> the SLMPC clutch treatment it runs.
CASE_CLUTCH = {"-exact": "exact", "-patterns": "patterns"}


def bench_cases() -> tuple[str, ...]:
    """Every registered family, and each SLMPC's other clutch treatments as ``<name>-exact`` and
    ``<name>-patterns``."""
    return families.names() + tuple(f"{name}{suffix}" for suffix in CASE_CLUTCH for name in families.mpc_names())


def bench_case(case: str) -> tuple[str, str]:
    """(controller, clutch treatment) of a bench case."""
    for suffix, clutch in CASE_CLUTCH.items():
        if case in bench_cases() and case.endswith(suffix) and families.family(case.removesuffix(suffix)).is_mpc:
            return case.removesuffix(suffix), clutch
    return case, "relaxed"


def bench(
    repeats: Annotated[int, typer.Option(min=1, max=1000, help="timed repetitions per case")] = 7,
    cases: Annotated[str, typer.Option(help=f"comma list of: {', '.join(bench_cases())}, or package.module:Class")] = "baseline",
    cycle: CycleOpt = None,
    preset: PresetOpt = None,
    config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None,
    backend: Annotated[Optional[str], typer.Option(help="QP solver for the MPC cases: osqp or daqp (default: mpc.toml's solver.backend)")] = None,
    compile_cost: Annotated[bool, typer.Option("--compile-cost", help="also time one run of the first SLMPC case (else the first case) in a fresh process with an empty numba cache (what a new machine pays once) and again with that cache warm")] = False,
):
    """Time closed loops and MPC steps, per phase; prints medians (the machine is shared and noisy).

    Phases per control step: the plant and the loop around it (wall time minus the controller's),
    and for the SLMPC its linearization, QP build and solve (with the default structured model
    the model, its Jacobians and the discretization are one compiled call with the QP build,
    so linearize is only the operating point; mpc.controller.PHASES)."""
    from study.loop.build import make_controller, make_plant, run_one
    from study.loop.closed_loop import closed_loop, metrics

    chosen = [c.strip() for c in cases.split(",") if c.strip()]
    for case in chosen:
        if case not in bench_cases() and ":" not in case:
            fail(f"--cases: unknown case {case!r}{did_you_mean(case, bench_cases())}; expected a comma list "
                 f"of {', '.join(bench_cases())} or package.module:Class")
        controller_family(bench_case(case)[0], "--cases")
    resolved = load_inputs(config, preset, cycle, plant, plant_map)
    if backend is not None:
        if backend not in ("osqp", "daqp"):
            fail(f"--backend {backend!r}: expected osqp or daqp")
        solver = dataclasses.replace(resolved.mpc.solver, backend=backend)
        resolved = dataclasses.replace(resolved, mpc=dataclasses.replace(resolved.mpc, solver=solver))
    if compile_cost:
        mpc_cases = [bench_case(c)[0] for c in chosen if families.family(bench_case(c)[0]).is_mpc]
        _compile_cost((mpc_cases or [bench_case(chosen[0])[0]])[0], config, preset, cycle, plant, plant_map)
    run_one(resolved, "baseline")  # warm-up: property tables, imports
    for case in chosen:
        controller, clutch = bench_case(case)
        is_mpc = families.family(controller).is_mpc
        walls, ctl_med, ctl_p95 = [], [], []
        phases: dict[str, list[float]] = {}
        for _ in range(repeats):
            plant = make_plant(resolved)
            ctl = make_controller(resolved, controller, clutch)
            t0 = time.perf_counter()
            traj = closed_loop(plant, ctl, resolved.cycle, resolved.run_length_s())
            walls.append(time.perf_counter() - t0)
            m = metrics(traj)
            ctl_med.append(m["controller_time_median_ms"])
            ctl_p95.append(m["controller_time_p95_ms"])
            steps = len(traj.signals["time_s"])
            loop_s = walls[-1] - float(np.sum(traj.signals["controller_time_s"]))
            phases.setdefault("plant+loop", []).append(1e3 * loop_s / steps)
            for phase, times in getattr(ctl, "phase_times", {}).items():
                phases.setdefault(phase, []).append(1e3 * statistics.median(times))
        label = f"{case} [{resolved.mpc.solver.backend}]" if is_mpc else case
        line = (f"{label:<20} {resolved.cycle.name} closed loop wall: median {statistics.median(walls):.3f} s "
                f"(min {min(walls):.3f}, max {max(walls):.3f}, n={repeats})")
        if is_mpc:
            line += (f"; controller per step: median {statistics.median(ctl_med):.3f} ms, "
                     f"p95 {statistics.median(ctl_p95):.3f} ms")
        typer.echo(line)
        typer.echo("  per step, median [ms]: " + ", ".join(f"{phase} {statistics.median(v):.3f}"
                                                         for phase, v in phases.items()))
        sys.stdout.flush()


def _compile_cost(controller, config, preset, cycle, plant=None, plant_map=None) -> None:
    """Wall time of ``simulate --controller CONTROLLER`` in a new process, first with an empty
    numba cache directory (every kernel it runs is compiled and cached), then with it warm."""
    import subprocess
    import tempfile
    args = [sys.executable, "-m", "study", "simulate", "--controller", controller]
    for flag, value in (("--config", config), ("--preset", preset), ("--cycle", cycle), ("--plant", plant),
                        ("--plant-map", plant_map)):
        if value is not None:
            args += [flag, str(value)]
    with tempfile.TemporaryDirectory(prefix="acstudy-numba-cache-") as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        walls = []
        for _ in ("cold", "warm"):
            t0 = time.perf_counter()
            done = subprocess.run(args, env=env, capture_output=True, text=True)
            walls.append(time.perf_counter() - t0)
            if done.returncode != 0:
                fail(f"--compile-cost: the timed run failed: {done.stderr.strip().splitlines()[-1:]}")
    typer.echo(f"compile cost: a {controller} run in a new process takes {walls[0]:.1f} s with an empty "
               f"numba cache (compiles the kernels it runs once per machine) and "
               f"{walls[1]:.1f} s with the cache warm ({walls[0] - walls[1]:.1f} s of compilation)")
    sys.stdout.flush()


def table2(
    clutch: Annotated[ClutchTreatment, typer.Option(help="MPC clutch treatment")] = ClutchTreatment.relaxed,
    config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None,
    cycle: CycleOpt = None,
    preset: PresetOpt = None,
    workers: WorkersOpt = 2,
    csv: Annotated[Optional[Path], typer.Option(help="also write the table as CSV here")] = None,
):
    """The paper's Table 3 weight sets replayed on this plant, beside the paper's Table 2 results
    (the report's Table 2 instead picks POIs from the study's samples)."""
    from study.analyses.paper_tables import format_table2, table2 as compute
    from study.paper import table3_weight_sets

    resolved = load_inputs(config, preset, cycle, plant, plant_map)
    if csv is not None:
        check_writable_folder("--csv", csv.parent)
    check_workers(min(workers, 1 + len(table3_weight_sets())), f"--workers {workers}")
    frame = compute(resolved, clutch.value, workers)
    typer.echo(format_table2(frame, resolved))
    if csv is not None:
        write_output(csv, frame.to_csv(index=False).encode())


def table1(config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None, cycle: CycleOpt = None,
           csv: Annotated[Optional[Path], typer.Option(help="also write the table as CSV here")] = None):
    """Table 1 on every plant preset: the baseline's metrics beside the paper's GT-Suite baseline."""
    refuse_fmu(plant, "table1", "it compares the bundled presets with the paper's vehicle", plant_map)
    if csv is not None:
        check_writable_folder("--csv", csv.parent)
    from study.analyses.paper_tables import preset_baselines
    from study.schema import heading

    from study.schema import COLUMNS

    frame = preset_baselines({p: load_inputs(config, p, cycle) for p in PRESETS})
    shown = frame.set_index("model").T
    shown = shown.apply(lambda col: [COLUMNS[k].format(v) for k, v in col.items()])
    shown.index = [heading(k) for k in shown.index]
    with pd_options():
        typer.echo(shown.to_string())
    if csv is not None:
        write_output(csv, frame.to_csv(index=False).encode())


def sweep(
    weight: Annotated[str, typer.Option(help="the parameter swept: k_tair, k_w or k_dpic for an SLMPC, k_dsetpoint for full-setpoint, or one of the family's own")],
    values: Annotated[str, typer.Option(help="comma list of values")],
    controller: Annotated[str, typer.Option(help=controller_help("the family whose parameter is swept"))] = "clutch-only",
    clutch: Annotated[ClutchTreatment, typer.Option()] = ClutchTreatment.relaxed,
    fixed: Annotated[str, typer.Option(help="other parameters, e.g. 'k_tair=10,k_w=10,k_dpic=100'")] = "",
    config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None,
    cycle: CycleOpt = None,
    preset: PresetOpt = None,
    workers: WorkersOpt = 2,
):
    """Sweep one parameter of a family (an MPC weight: paper 4.1) and print RMSE, energy and
    clutch frequency."""
    from study.analyses.paper_tables import run_weight_sets

    family = controller_family(controller)
    bounds = {name: (r.lo, r.hi) for name, r in family.parameters.items()}
    listed = ", ".join(bounds)
    if not bounds:
        fail(f"--controller {controller}: has no parameters to sweep; the SLMPC families "
             f"({', '.join(families.mpc_names())}) sweep their weights")
    if weight not in bounds:
        fail(f"--weight {weight!r}: not a parameter of {controller}{did_you_mean(weight, bounds)}; expected {listed}")
    base = parameter_assignments("--fixed", fixed, family)
    points = number_list("--values", values, *bounds[weight], f"{weight} values")
    resolved = load_inputs(config, preset, cycle, plant, plant_map)
    jobs = [(controller, clutch.value, {**base, weight: v}) for v in points]
    check_workers(min(workers, len(jobs)), f"--workers {workers}")
    try:
        results = run_weight_sets(resolved, jobs, workers)
    except ConfigError as exc:
        fail(str(exc))
    from study.loop.build import parameters_in_effect
    held = {k: v for k, v in parameters_in_effect(resolved, controller, base).items() if k != weight}
    typer.echo(f"{controller}/{clutch.value} on {resolved.cycle.name}, preset {resolved.preset}, "
               f"sweeping {weight} with {plain_values(held) or 'defaults'}")
    setpoint = family.commands_setpoint   # and its mean offset and reversals
    typer.echo(f"{weight:>10} {'RMSE [°C]':>10} {'settled':>8} {'W_T [kJ]':>9} {'n_dpic/min':>11} {'engaged':>8} {'fan kJ':>7} {'drag kJ':>8}"
               + (f" {'offset K':>9} {'s rev/min':>10}" if setpoint else ""))
    for v, r in zip(points, results):
        typer.echo(f"{v:>10g} {r['rmse_c']:>10.2f} {r['rmse_settled_c']:>8.2f} {r['energy_total_kj']:>9.1f} "
                   f"{r['clutch_changes_per_min']:>11.2f} {r['clutch_engaged_fraction']:>8.2f} "
                   f"{r['energy_fan_kj']:>7.1f} {r['energy_drag_kj']:>8.1f}"
                   + (f" {r['setpoint_offset_mean_k']:>9.2f} {r['setpoint_reversals_per_min']:>10.2f}" if setpoint else ""))


def plant_map_command(
    speeds: Annotated[str, typer.Option(help="comma list of vehicle speeds [m/s]")] = "3,10,20",
    fans: Annotated[str, typer.Option(help="comma list of fan speeds N_hat")] = "0,0.3,0.6,1",
    ags: Annotated[str, typer.Option(help="comma list of AGS openings X")] = "0,1",
    preset: PresetOpt = None,
    config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None,
):
    """Steady plant operating points (clutch engaged, displacement control holding T_ref)."""
    from study.analyses.plant_map import plant_map as steady_points

    lists = [number_list("--speeds", speeds, 0.0, MAX_SPEED_MPS, "speeds [m/s]"),
             number_list("--fans", fans, 0.0, 1.0, "fan speeds"),
             number_list("--ags", ags, 0.0, 1.0, "AGS openings")]
    resolved = load_inputs(config, preset, None, plant, plant_map)
    frame = steady_points(resolved, *lists)
    typer.echo(f"{'v m/s':>6} {'N_hat':>6} {'X':>4} {'W_tot W':>8} {'comp W':>7} {'fan W':>6} {'drag W':>7} "
               f"{'p_c kPa':>8} {'p_e kPa':>8} {'T_eao C':>8} {'clutch':>6}")
    for r in frame.itertuples():
        if isinstance(getattr(r, "error", None), str):
            typer.echo(f"{r.speed_mps:>6g} {r.fan:>6g} {r.ags:>4g}  non-physical: {r.error}")
            continue
        typer.echo(f"{r.speed_mps:>6g} {r.fan:>6g} {r.ags:>4g} {r.total_power_w:>8.0f} {r.compressor_power_w:>7.0f} "
                   f"{r.fan_power_w:>6.0f} {r.drag_power_w:>7.0f} {r.condenser_pressure_kpa:>8.0f} "
                   f"{r.evaporator_pressure_kpa:>8.0f} {r.evaporator_air_out_c:>8.1f} {r.clutch_applied:>6.2f}")


def ranges(
    scenarios: Annotated[Optional[str], typer.Option(help="SLMPC scenarios assessed, a comma list (default: the study's)")] = None,
    rounds: Annotated[int, typer.Option(help="passes, each holding the other weights at the centres of the last pass's ranges (1: the paper's)", min=1, max=10)] = 1,
    output: Annotated[Optional[Path], typer.Option("--output", help="write the [sampling] fragment for study.toml here")] = None,
    config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None,
    cycle: CycleOpt = None,
    preset: PresetOpt = None,
    workers: WorkersOpt = 2,
):
    """The paper's 4.1 sensitivity assessment: each weight raised on a log grid (the others at the
    centres of their ranges) until the paper's criterion for it holds; prints the sweeps and the
    [sampling] fragment (docs/study.md, "Weight ranges")."""
    from study.analyses.ranges import assess_ranges

    resolved = load_inputs(config, preset, cycle, plant, plant_map)
    names = None
    if scenarios is not None:
        names = [controller_family(s.strip(), "--scenarios", mpc=True).name for s in scenarios.split(",") if s.strip()]
    if output is not None:
        check_writable_folder("--output", output.parent)
    check_workers(workers, f"--workers {workers}")

    def progress(scenario, count):
        typer.echo(f"  {scenario}: {count} run{'s' if count != 1 else ''}", err=True)

    try:
        result = assess_ranges(resolved, names, workers, rounds, progress)
    except ValueError as exc:
        fail(str(exc))
    typer.echo(f"sensitivity assessment on {resolved.cycle.name}, preset {resolved.preset}")
    for s in result.sweeps:
        held = ", ".join(f"{k} = {v:.3g}" for k, v in s.held.items())
        end = "the grid's end (still changing)" if s.reached_cap else f"{s.high:.4g}"
        typer.echo(f"{s.scenario}: {s.weight} swept ({held}): high end {end}")
        setpoint = families.family(s.scenario).commands_setpoint   # its reversals a minute
        typer.echo(f"  {'value':>10} {'RMSE':>6} {'settled':>8} {'W_T kJ':>8} {'n/min':>6} {'engaged':>8}"
                   + (f" {'s rev/min':>9}" if setpoint else ""))
        for v, m in zip(s.values, s.metrics):
            typer.echo(f"  {v:>10.4g} {m['rmse_c']:>6.2f} {m['rmse_settled_c']:>8.2f} {m['energy_total_kj']:>8.1f} "
                       f"{m['clutch_changes_per_min']:>6.2f} {m['clutch_engaged_fraction']:>8.2f}"
                       + (f" {m['setpoint_reversals_per_min']:>9.2f}" if setpoint else ""))
    fragment = result.fragment(f"{resolved.cycle.name}, preset {resolved.preset}, "
                               f"{', '.join(sorted({s.scenario for s in result.sweeps}))}")
    typer.echo(fragment)
    if output is not None:
        write_output(output, fragment.encode())
        typer.echo(f"wrote {output}")
