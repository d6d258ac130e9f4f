"""``acstudy oracle``, ``mismatch`` and ``identify``: the prediction model against the plant
(the oracle's perfect model, the one-step mismatch, identification). ``bound`` is in
:mod:`study.cli.bound`."""

from __future__ import annotations

import time
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from plant.configuration import ConfigError
from plant.errors import NonPhysicalStateError
from study import families
from study.cli.common import (ConfigOpt, CycleOpt, KDpicOpt, KDsetpointOpt, KTairOpt, KWOpt, PlantMapOpt, PlantOpt,
                              PresetOpt, WorkersOpt, check_workers, check_writable_folder, fail, load_inputs,
                              number_list, plain_values, refuse_fmu, require_model_data, warn_short_run,
                              with_run_length, write_outputs)

#: The oracle's --controller choices: every SLMPC scenario (study.families).
MPCName = Enum("MPCName", {name: name for name in families.mpc_names()}, type=str)


class OracleClutch(str, Enum):
    relaxed = "relaxed"
    patterns = "patterns"


class MatchComfort(str, Enum):
    slmpc = "slmpc"
    baseline = "baseline"


def oracle(
    controller: Annotated[MPCName, typer.Option(help="SLMPC scenario")] = MPCName("full"),
    clutch: Annotated[OracleClutch, typer.Option(help="clutch treatment of both: the relaxed QP rounded, or patterns priced by rollouts (the oracle's by the plant's)")] = OracleClutch.relaxed,
    k_tair: KTairOpt = None,
    k_w: KWOpt = None,
    k_dpic: KDpicOpt = None,
    k_dsetpoint: KDsetpointOpt = None,
    run_length: Annotated[Optional[float], typer.Option("--run-length", help="seconds to simulate (default: the cycle's own length; the oracle rolls the plant over the horizon for every move, about 0.02 s a step: ~13 s for SC03)")] = None,
    cycle: CycleOpt = None,
    preset: PresetOpt = None,
    config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None,
    match_comfort: Annotated[Optional[MatchComfort], typer.Option("--match-comfort", help="then search the oracle's K_Tair (the other weights held) for its least energy with both RMSEs within the SLMPC run's or the baseline's: what the same cost with a perfect model uses at that comfort, K_Tair retuned (SC03: 2-7 rounds of two oracle runs, on up to two --workers; 30 s to 2 min)")] = None,
    workers: WorkersOpt = 2,
):
    """The oracle bound: the SLMPC's cost with the plant itself as the prediction (perfect speed
    preview), beside the SLMPC on the same weights; with --match-comfort, the oracle at the
    SLMPC's or the baseline's comfort (docs/results.md, "The oracle at equal comfort")."""
    refuse_fmu(plant, "oracle", "its prediction copies and rolls out the plant's state", plant_map)
    from study.analyses.oracle import oracle_run, realized_cost
    from study.loop.build import run_one, score
    from study.schema import COLUMNS

    resolved = with_run_length(load_inputs(config, preset, cycle), run_length)
    weights = {k: v for k, v in (("k_tair", k_tair), ("k_w", k_w), ("k_dpic", k_dpic), ("k_dsetpoint", k_dsetpoint))
               if v is not None}
    if match_comfort is not None:
        from study.analyses.oracle import RUNS_PER_ROUND
        workers = min(workers, RUNS_PER_ROUND)   # a round runs no more at a time
        check_workers(workers, f"--workers {workers}")
        from study.loop.build import parameters_in_effect
        if not parameters_in_effect(resolved, controller.value, weights)["k_tair"] > 0.0:
            fail("--match-comfort steps K_Tair on a log scale: it needs --k-tair > 0")
    try:
        runs = {"SLMPC": run_one(resolved, controller.value, clutch.value, weights),
                "oracle": oracle_run(resolved, controller.value, weights, clutch=clutch.value)}
    except ConfigError as exc:
        fail(str(exc))
    except NonPhysicalStateError as exc:
        fail(f"the plant left its physics: {exc}", code=1)
    typer.echo(f"{controller.value}/{clutch.value} on {resolved.cycle.name} ({resolved.run_length_s():.0f} s), preset "
               f"{resolved.preset}, weights {plain_values(weights) or 'default'}")
    typer.echo(f"{'':8} {'cost':>10} {'W_T kJ':>9} {'RMSE':>6} {'settled':>8} {'n/min':>6}")
    costs, scored = {}, {}
    for label, traj in runs.items():
        m = scored[label] = score(resolved, traj)
        costs[label] = realized_cost(resolved, traj, weights, controller.value)
        settled = COLUMNS["rmse_settled_c"].format(m["rmse_settled_c"])
        typer.echo(f"{label:8} {costs[label]:>10.2f} {m['energy_total_kj']:>9.1f} {m['rmse_c']:>6.2f} "
                   f"{settled:>8} {m['clutch_changes_per_min']:>6.2f}")
    typer.echo(f"the SLMPC's realized cost is {100 * (costs['SLMPC'] / costs['oracle'] - 1):+.1f} % against the oracle's")
    for label, m in scored.items():
        if m["qp_failures"]:
            what = ("a rollout of the plant left its physics or the QP failed" if label == "oracle"
                    else "the QP failed")
            typer.echo(f"note: at {m['qp_failures']} step(s) of the {label} run {what}; it held its last "
                       "commanded input there")
    if match_comfort is not None:
        _oracle_at_comfort(resolved, controller.value, clutch.value, weights, match_comfort, scored, workers)
    warn_short_run(resolved)


def _oracle_at_comfort(resolved, scenario: str, clutch: str, weights: dict, match: MatchComfort,
                       scored: dict, workers: int) -> None:
    """``acstudy oracle --match-comfort``: the search's trail and the oracle's energy at the comfort."""
    from study.analyses.oracle import oracle_at_comfort
    from study.loop.build import run_one, score

    baseline = score(resolved, run_one(resolved, "baseline"))
    slmpc = scored["SLMPC"]
    level = slmpc if match is MatchComfort.slmpc else baseline
    limits = (level["rmse_c"], level["rmse_settled_c"])
    typer.echo(f"\nthe oracle at the {'SLMPC run' if match is MatchComfort.slmpc else 'baseline'}'s comfort "
               f"(RMSE <= {limits[0]:.3f}, settled <= {limits[1]:.3f} °C): K_Tair searched, "
               f"{workers} oracle runs at a time")
    typer.echo(f"{'K_Tair':>10} {'W_T kJ':>9} {'RMSE':>7} {'settled':>8} {'n/min':>6}  meets")

    def progress(trial, meets):
        typer.echo(f"{trial['k_tair']:>10.4g} {trial['energy_total_kj']:>9.1f} {trial['rmse_c']:>7.3f} "
                   f"{trial['rmse_settled_c']:>8.3f} {trial['clutch_changes_per_min']:>6.2f}  {'yes' if meets else 'no'}")

    try:
        search = oracle_at_comfort(resolved, scenario, weights, limits, clutch=clutch, workers=workers,
                                   progress=progress, known=scored["oracle"])
    except ValueError as exc:
        fail(f"--match-comfort: {exc}")
    base_kj = baseline["energy_total_kj"]

    def against_baseline(kj):
        return f"{100 * (kj / base_kj - 1):+.2f} % against the baseline's {base_kj:.1f} kJ"

    best = search.best
    if best is None:
        typer.echo(f"no oracle trial met that comfort (the trail above): the search stopped with {search.ended}")
        return
    typer.echo(f"oracle at that comfort: {best['energy_total_kj']:.1f} kJ at K_Tair {best['k_tair']:.4g} "
               f"({against_baseline(best['energy_total_kj'])})")
    if not search.bracketed:
        typer.echo(f"  every trial met the comfort: the search stopped with {search.ended}; a lower K_Tair, "
                   "untried, may use less")
    if search.meets(slmpc):
        gap = 100 * (slmpc["energy_total_kj"] / best["energy_total_kj"] - 1)
        typer.echo(f"SLMPC at these weights: {slmpc['energy_total_kj']:.1f} kJ ({against_baseline(slmpc['energy_total_kj'])}); "
                   f"it uses {gap:+.2f} % against the oracle at the same comfort")
    else:
        typer.echo(f"SLMPC at these weights: {slmpc['rmse_c']:.2f} / {slmpc['rmse_settled_c']:.2f} °C, outside that comfort")


class MismatchModel(str, Enum):
    config = "config"
    plant = "plant"
    paper = "paper"


def mismatch(config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None, cycle: CycleOpt = None, preset: PresetOpt = None,
             model: Annotated[MismatchModel, typer.Option(help="the prediction model to score: the configuration's controller's (config), the structured model (plant) or the paper's eqs. (6)-(9) (paper)")] = MismatchModel.config):
    """How far the MPC's prediction drifts from the plant, one step ahead, on a baseline run."""
    from study.analyses.mismatch import mismatch_model, mismatch_summary, one_step_mismatch

    resolved = load_inputs(config, preset, cycle, plant, plant_map)
    require_model_data(resolved, "mismatch")
    _, name = mismatch_model(resolved, model.value)
    summary = mismatch_summary(one_step_mismatch(resolved, model.value))
    typer.echo(f"model {name}")
    typer.echo(f"one-step (1 s) prediction error, as the QP predicts, on a baseline run of {resolved.cycle.name} "
               "after pull-down, beside the mean 1-s change; raw output bias (model minus measured, before "
               "the bias correction):")
    for key, value in summary.items():
        typer.echo(f"  {key:<36} {value:10.2f}")


def identify(
    config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None,
    preset: PresetOpt = None,
    cycle: Annotated[Optional[str], typer.Option("--cycle", help="excitation drive cycle (bundled name or CSV); default UDDS, so SC03 stays an evaluation cycle")] = "udds",
    output: Annotated[Path, typer.Option(help="folder for <preset>.toml (the fitted [model] table) and <preset>-errors.csv")] = Path("outputs/identify"),
    evaluations: Annotated[int, typer.Option(min=1, max=10000, help="least-squares evaluations (scipy's max_nfev); each rolls the model out over every training window, and each also takes one rollout per free parameter for its finite-difference Jacobian")] = 60,
    ambients: Annotated[Optional[str], typer.Option(help="comma list of ambient temperatures [degC] to excite at and fit on together, e.g. 25,35,43 (default: the preset's own)")] = None,
):
    """Fit the structured prediction model on excitation data; print held-out RMS prediction
    errors (1, 10, 30, 60 steps) against persistence and the paper model."""
    from study.analyses.identify import FREE_PARAMETERS, QP_PREDICTORS, identify as run_identification, model_toml
    from study.analyses.prediction_errors import ERROR_COLUMNS

    ambient_list = tuple(number_list("--ambients", ambients, -20.0, 55.0, "ambient temperatures [degC]")) if ambients else ()
    if ambient_list and plant is not None:
        fail("--ambients: sets the bundled plant's ambient; an FMU plant's ambient is its own")
    resolved = load_inputs(config, preset, cycle, plant, plant_map)
    require_model_data(resolved, "identify")
    check_writable_folder("--output", output)
    for name in resolved.study.presets:
        typer.echo(f"identifying preset {name!r} on {resolved.cycle.name} "
                   f"(up to {evaluations} least-squares evaluations, {len(FREE_PARAMETERS) + 1} rollouts of "
                   "every training window each; about a minute)...")
        started = time.perf_counter()

        def progress(calls, cost, started=started):
            # the nominal point, then each least-squares point (each followed by one rollout per
            # free parameter for its finite-difference Jacobian)
            if calls == 1 or (calls - 2) % (len(FREE_PARAMETERS) + 1) == 0:
                typer.echo(f"  rollout {calls}: scaled cost {cost:.4g} "
                           f"({time.perf_counter() - started:.0f} s)", err=True)

        try:
            result = run_identification(resolved, name, max_evaluations=evaluations, progress=progress,
                                        ambients_c=ambient_list)
        except ValueError as exc:
            fail(str(exc))
        typer.echo(f"fitted in {time.perf_counter() - started:.0f} s: scaled cost {result.cost_before:.4g} "
                   f"-> {result.cost_after:.4g} over {result.train_windows} training windows; "
                   f"errors on {result.test_windows} held-out windows:")
        typer.echo(result.errors.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
        for column in ERROR_COLUMNS[:2]:
            for steps in (10, 30):
                typer.echo(f"  {column} at {steps} steps: {100 * result.improvement('identified', 'persistence', column, steps):.1f} % "
                           f"below persistence, {100 * result.improvement('identified', 'paper', column, steps):.1f} % below the paper model")
        h = resolved.mpc.horizon
        formulation = (f"horizon.free_response = {h.free_response!r}, clutch_response = {h.clutch_response!r}, "
                       f"move_response = {h.move_response!r}")
        qp = QP_PREDICTORS.get((h.free_response, h.clutch_response, h.move_response))
        if qp is None:
            typer.echo(f"  the QP's prediction ({formulation}) is not among the predictors above")
        else:
            typer.echo(f"  the QP's prediction ({formulation}: '{qp}') against persistence:")
            for column in ERROR_COLUMNS[:2]:
                typer.echo(f"    {column}: " + ", ".join(
                    f"{100 * result.improvement(qp, 'persistence', column, steps):+.1f} % at {steps} steps"
                    for steps in (10, 30, 60)) + " (negative: worse than persistence)")
        d = result.parasitic
        if d:
            typer.echo(f"  engaged compressor's drag over the {d['steps']} fully engaged steps: model {d['model_kj']:.1f} kJ, "
                       f"plant {d['plant_kj']:.1f} kJ ({d['energy_error_pct']:+.1f} %; median step error "
                       f"{d['median_step_error_pct']:.1f} %; the plant's {d['plant_min_w']:.0f}-{d['plant_max_w']:.0f} W)")
        e = result.errors.set_index(["predictor", "steps"])[list(ERROR_COLUMNS[:2])]
        held, mapped = (e.loc[p] for p in ("identified, speed previewed", "identified, speed and compressor map previewed"))
        typer.echo("  with the speeds previewed (horizon.speed_preview), RMS errors at 30 / 60 steps, the flow per "
                   "unit stroke held -> following the compressor map: " + "; ".join(
                       f"{c} {held.at[30, c]:.2f} / {held.at[60, c]:.2f} -> {mapped.at[30, c]:.2f} / {mapped.at[60, c]:.2f}"
                       for c in ERROR_COLUMNS[:2]))
        speeds, rpm = (result.model["compressor_speed_map_vehicle_speeds_mps"],
                       result.model["compressor_speed_map_rpm"])
        typer.echo("  compressor speed the controller infers, by vehicle speed (the speed preview's map): " +
                   ", ".join(f"{v:.1f} m/s {n:.0f} rpm" for v, n in zip(speeds, rpm)))
        if result.at_bounds:
            typer.echo(f"  warning: ended on a bound of its fit range: {', '.join(result.at_bounds)}")
        command = f"acstudy identify --preset {name} --cycle {cycle}" + (f" --ambients {ambients}" if ambients else "")
        command += (f" --config {config}" if config is not None else "") + \
            (f" --evaluations {evaluations}" if evaluations != 60 else "")
        write_outputs({output / f"{name}.toml": model_toml(result, command).encode(),
                       output / f"{name}-errors.csv": result.errors.to_csv(index=False).encode()})
        typer.echo(f"wrote {output / f'{name}.toml'} and {output / f'{name}-errors.csv'}")
