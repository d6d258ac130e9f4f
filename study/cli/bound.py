"""``acstudy bound``: what the plant allows at a comfort level, with the whole cycle known - the
equal-comfort schedule bound (:mod:`study.analyses.bound`) and, with ``--seed``, the seeded bound
(:mod:`study.analyses.seeded_bound`)."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from plant.configuration import ConfigError
from study import families
from study.cli.common import (ClutchTreatment, ConfigOpt, CycleOpt, PlantMapOpt, PlantOpt, PresetOpt,
                              check_writable_folder, controller_family, controller_help, fail, load_inputs,
                              parameter_assignments, plain_values, refuse_fmu, study_rows, warn_short_run,
                              with_run_length, write_outputs)


class SeedComfort(str, Enum):
    seed = "seed"
    baseline = "baseline"


def bound(
    inputs: Annotated[Optional[str], typer.Option(help="the inputs scheduled, a comma list of setpoint, fan, ags (the clutch stays engaged); default setpoint. Not with --seed, which searches the seed's own commands (--search)")] = None,
    block: Annotated[Optional[int], typer.Option("--block-s", help="seconds each scheduled value (with --seed: each fan, AGS and set-point step) holds; default 10 (with --seed 30)", min=1, max=3600)] = None,
    budget: Annotated[float, typer.Option("--budget-k", help="comfort level: the baseline's whole-cycle and settled RMSE plus this [K] (the report's equal-comfort budgets); with --seed, added to --comfort's RMSEs", min=0.0, max=20.0)] = 0.0,
    iterations: Annotated[Optional[int], typer.Option(help="outer iterations of the method of multipliers (each up to 30 L-BFGS-B steps); default 8. Not with --seed (see --rounds)", min=1, max=100)] = None,
    seed: Annotated[Optional[str], typer.Option("--seed", help=controller_help("start from this controller's run and improve its own commands, clutch switches included (docs/controllers.md, \"The seeded bound\")"))] = None,
    seed_parameters: Annotated[str, typer.Option("--seed-parameters", help="the seed's parameters, e.g. 'k_tair=3207.3,k_w=55.2,k_dpic=1.77' or 'upper_band_k=0,lower_band_k=1.25' (default: the family's defaults)")] = "",
    seed_sample: Annotated[Optional[str], typer.Option("--seed-sample", metavar="N|all", help="with --seed: take the seed's parameters and clutch treatment (--seed-clutch overrides it) from sample number N's row of the finished study in --out (its row on the study's cycle and preset); 'all': search from each of the family's distinct runs there (in parallel, resumable) and print the best")] = None,
    workers: Annotated[Optional[int], typer.Option("--workers", min=1, max=512, help="with --seed-sample all: parallel searches (joblib; default 2)")] = None,
    table: Annotated[Optional[Path], typer.Option("--table", help="with --seed-sample all: write one row per seed to this CSV: its sample and the samples whose run is the same, the seed's energy, saving and clutch rate, and the same with both RMSEs at each --max-clutch-rate cap")] = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="with --seed-sample: the finished study's folder it reads (default: outputs/<study name>); --output and --table are what this command writes")] = None,
    seed_clutch: Annotated[Optional[ClutchTreatment], typer.Option("--seed-clutch", help="the seed's clutch treatment, for an SLMPC seed (default relaxed)")] = None,
    comfort: Annotated[Optional[SeedComfort], typer.Option(help="with --seed: the comfort level kept, the seed's own RMSEs or the baseline's (each plus --budget-k)")] = None,
    search: Annotated[Optional[str], typer.Option(help="with --seed: the commands changed, a comma list of clutch, fan, ags, setpoint (default: those the seed's family commands, e.g. the clutch alone for clutch-only and thermostat)")] = None,
    max_clutch_rate: Annotated[Optional[str], typer.Option("--max-clutch-rate", help="with --seed: clutch changes a minute allowed, read to 0.01 (default: the seed's own number); a seed above it first has intervals removed, room above its changes is for inserted intervals. A descending comma list (e.g. 10,7,5,4) searches at each cap in turn, each from the one before, and prints the frontier")] = None,
    rounds: Annotated[Optional[int], typer.Option(help="with --seed: rounds of the local search, default 10 (it also stops after a round that keeps no change)", min=1, max=200)] = None,
    run_length: Annotated[Optional[float], typer.Option("--run-length", help="seconds to simulate (default: the cycle's own length)")] = None,
    output: Annotated[Optional[Path], typer.Option("--output", help="write the bound's per-second trajectory (every signal) to this CSV")] = None,
    cycle: CycleOpt = None,
    preset: PresetOpt = None,
    config: ConfigOpt = None, plant: PlantOpt = None, plant_map: PlantMapOpt = None,
):
    """The equal-comfort bound: the least energy a schedule of the set-point, fan or AGS uses on
    the plant at the baseline's comfort, with the whole cycle known (docs/controllers.md, "The
    equal-comfort bound"). SC03 with the set-point: a few minutes; with all three inputs, ten.
    With --seed, a controller's run with its own commands (clutch switches, fan, AGS, set-point)
    improved by a local search at its own comfort (or the baseline's) and clutch rate (or
    --max-clutch-rate, or each of a descending list of them): SC03, 2-20 s a cap
    (docs/controllers.md, "The seeded bound")."""
    refuse_fmu(plant, "bound", "it restarts the plant from saved states", plant_map)
    if output is not None:
        check_writable_folder("--output", output.parent)
    if seed is not None:
        for name, given in (("--inputs", inputs), ("--iterations", iterations)):
            if given is not None:
                fail(f"{name}: not with --seed (it searches the seed's own commands; --rounds sets its length)")
        if seed_clutch is not None and not controller_family(seed, "--seed").is_mpc:
            fail(f"--seed-clutch: {seed} is not an SLMPC; a clutch treatment is for {', '.join(families.mpc_names())}")
        resolved = with_run_length(load_inputs(config, preset, cycle), run_length)
        sample = _sample_number(seed_sample)
        if seed_parameters and seed_sample is not None:
            fail("--seed-sample: not with --seed-parameters (the sample's row holds the parameters)")
        for name, given in (("--table", table), ("--workers", workers)):
            if given is not None and sample != "all":
                fail(f"{name}: only with --seed-sample all")
        if sample == "all":
            from study.cli.bound_sweep import seeded_sweep
            result = seeded_sweep(resolved, seed, seed_clutch, (comfort or SeedComfort.seed).value, budget,
                                  _rates(max_clutch_rate), block, rounds or 10, _searched(seed, search, block), out,
                                  workers or 2, table, output is not None)
        else:
            if sample is not None:
                seed_parameters, row_clutch = _sample_parameters(resolved, seed, sample, out)
                seed_clutch = seed_clutch or (ClutchTreatment(row_clutch) if row_clutch in ClutchTreatment.__members__
                                              else None)
            elif out is not None:
                fail("--out: the study folder of --seed-sample; give --seed-sample too")
            result = _seeded(resolved, seed, seed_parameters, seed_clutch, (comfort or SeedComfort.seed).value,
                             budget, max_clutch_rate, block, rounds or 10, search)
    else:
        for name, given in (("--seed-parameters", seed_parameters or None), ("--comfort", comfort),
                            ("--max-clutch-rate", max_clutch_rate), ("--rounds", rounds), ("--search", search),
                            ("--seed-clutch", seed_clutch), ("--seed-sample", seed_sample), ("--out", out),
                            ("--table", table), ("--workers", workers)):
            if given is not None:
                fail(f"{name}: only with --seed")
        result = _schedule_bound(config, preset, cycle, run_length, inputs or "setpoint", block or 10, budget,
                                 iterations or 8)
    if output is not None:
        write_outputs({output: result.trajectory.to_frame().to_csv(index=False).encode()})
        typer.echo(f"wrote {output}")


def _schedule_bound(config, preset, cycle, run_length, inputs, block, budget, iterations):
    """``acstudy bound`` without --seed: :func:`study.analyses.bound.equal_comfort_bound`."""
    from study.analyses.bound import BOUND_INPUTS, equal_comfort_bound

    names = tuple(p.strip() for p in inputs.split(",") if p.strip())
    if not names or len(set(names)) != len(names) or any(n not in BOUND_INPUTS for n in names):
        fail(f"--inputs {inputs!r}: a comma list of {', '.join(BOUND_INPUTS)}, each at most once")
    resolved = with_run_length(load_inputs(config, preset, cycle), run_length)
    typer.echo(f"bound of {','.join(names)} in {block}-s blocks on {resolved.cycle.name} "
               f"({resolved.run_length_s():.0f} s), preset {resolved.preset}, comfort: baseline + {budget:g} K")

    def progress(outer, step):
        state = ("outside the comfort level, scaled back to it" if step["restored"] else "meets the comfort level")
        typer.echo(f"  iteration {outer + 1}/{iterations}: {step['energy_kj']:.1f} kJ, RMSE {step['rmse_c']:.3f} / "
                   f"{step['rmse_settled_c']:.3f} °C, {state}", err=True)

    try:
        result = equal_comfort_bound(resolved, names, block, budget, outer_iterations=iterations, progress=progress)
    except (ConfigError, ValueError) as exc:
        fail(str(exc))
    b, m = result.baseline, result.metrics
    typer.echo(f"{'':10} {'W_T kJ':>9} {'RMSE':>6} {'settled':>8} {'limit':>13}")
    typer.echo(f"{'baseline':10} {b['energy_total_kj']:>9.1f} {b['rmse_c']:>6.3f} {b['rmse_settled_c']:>8.3f}")
    typer.echo(f"{'bound':10} {m['energy_total_kj']:>9.1f} {m['rmse_c']:>6.3f} {m['rmse_settled_c']:>8.3f} "
               f"{result.limits_c[0]:>6.3f} {result.limits_c[1]:>6.3f}")
    typer.echo(f"saving {100 * result.saving:.2f} % at the comfort level, set-point offset mean "
               f"{m['setpoint_offset_mean_k']:.2f} K, {result.evaluations} plant runs (most partial), "
               f"{result.wall_time_s:.0f} s")
    warn_short_run(resolved)
    return result


def _sample_parameters(resolved, seed: str, sample: int, out) -> tuple[str, str]:
    """The parameters of ``seed``'s row for ``sample`` in the study in ``out`` (on the study's
    cycle and the preset), as a --seed-parameters list, and the row's clutch treatment; exit 2
    if the study is another configuration's or has no such row."""
    import math

    from study.loop.build import PARAMETER_COLUMNS

    rows, store = study_rows(resolved, out)
    chosen = rows[(rows["scenario"] == seed) & (rows["sample_id"] == sample) & (rows["cycle"] == resolved.cycle.name)
                  & (rows["preset"] == resolved.preset)]
    if chosen.empty:
        held = sorted(rows.loc[rows["scenario"] == seed, "sample_id"].unique().tolist())
        fail(f"--seed-sample {sample}: {store.results_path} has no {seed} row for it on {resolved.cycle.name}, preset "
             f"{resolved.preset}" + (f"; its {seed} samples are {held[0]}-{held[-1]}" if held else f"; it has no {seed} rows"))
    row = chosen.iloc[0]
    names = [name for name in families.family(seed).parameters if name in PARAMETER_COLUMNS
             and not math.isnan(float(row[name]))]
    return ",".join(f"{name}={float(row[name])!r}" for name in names), str(row.get("clutch", ""))


def _seeded(resolved, seed, seed_parameters, seed_clutch, comfort, budget, max_clutch_rate, block, rounds, search):
    """``acstudy bound --seed``: :func:`study.analyses.seeded_bound.seeded_bound`, printed."""
    from study.analyses.seeded_bound import TO_THE_CAP, CapNotMet, clutch_rate_frontier
    from study.loop.build import parameters_in_effect

    family = controller_family(seed, "--seed")
    parameters = parameter_assignments("--seed-parameters", seed_parameters, family)
    inputs = _searched(seed, search, block)
    treatment = (seed_clutch or ClutchTreatment.relaxed).value
    rates = _rates(max_clutch_rate)
    cap = "the seed's changes" if rates == (None,) else f"{', then '.join(f'{r:g}' for r in rates)} changes a minute"
    in_effect = plain_values(parameters_in_effect(resolved, seed, parameters)) or "no parameters"
    typer.echo(f"seeded bound from {seed}{'/' + treatment if family.is_mpc else ''} ({in_effect}) on "
               f"{resolved.cycle.name} ({resolved.run_length_s():.0f} s), preset {resolved.preset}; comfort: the "
               f"{comfort}'s + {budget:g} K; clutch: {cap} at most; searching {','.join(inputs)}")

    def progress(stage, step):
        what = (f"  to the cap: {step['kept']} intervals removed" if stage == TO_THE_CAP
                else f"  round {stage + 1}/{rounds}: {step['kept']} changes kept")
        typer.echo(f"{what}, {step['energy_kj']:.1f} kJ, RMSE {step['rmse_c']:.3f} / {step['rmse_settled_c']:.3f} °C, "
                   f"{step['clutch_changes']} clutch changes ({step['evaluations']} runs)", err=True)

    try:
        results = clutch_rate_frontier(resolved, seed, parameters, treatment, rates=rates, comfort=comfort,
                                       budget_k=budget, block_s=block or 30, rounds=rounds, inputs=inputs,
                                       progress=progress)
    except CapNotMet as exc:
        if exc.results:   # the caps met before it
            _frontier_table(exc.results)
        fail(str(exc))
    except (ConfigError, ValueError) as exc:
        fail(str(exc))
    result = results[-1]
    _frontier_table(results)
    typer.echo(("saved by: " if len(results) == 1 else f"saved at the last cap, from {result.start_energy_kj:.1f} kJ: ")
               + "; ".join(f"{kind} {kj:.1f} kJ ({count} kept)" for kind, (count, kj) in result.saved_by_kind().items()))
    gap = 100 * (result.seed["energy_total_kj"] / result.metrics["energy_total_kj"] - 1)
    against = (f"the seed uses {gap:+.2f} % against the bound" if result.max_changes >= result.seed["clutch_changes"]
               else "the seed cycles above the cap, so the result bounds the seed's strategy below the cap, not the seed")
    typer.echo(f"limits: RMSE {result.limits_c[0]:.3f} / {result.limits_c[1]:.3f} °C, {result.max_changes} clutch changes; "
               f"{against}; {result.evaluations} plant runs (most partial), {result.wall_time_s:.0f} s")
    warn_short_run(resolved)
    return result


def _searched(seed: str, search: str | None, block: int | None) -> tuple[str, ...]:
    """--search's inputs (default: those the seed's family commands), or exit 2."""
    from study.analyses.seeded_bound import BLOCK_INPUTS, searched_inputs
    try:
        inputs = searched_inputs(seed, None if search is None else tuple(p.strip() for p in search.split(",") if p.strip()))
    except ValueError as exc:
        fail(str(exc))
    if block is not None and not set(inputs) & set(BLOCK_INPUTS):
        fail("--block-s: the search changes only the clutch, which moves per second; name fan, ags or "
             "setpoint in --search to step them over blocks")
    return inputs


def _sample_number(given: str | None) -> int | str | None:
    """--seed-sample: a sample number (0 or more) or 'all', or exit 2."""
    if given is None or given == "all":
        return given
    try:
        number = int(given)
    except ValueError:
        number = -1
    if number < 0:
        fail(f"--seed-sample {given!r}: a sample number (0 or more) or 'all'")
    return number


def _frontier_table(results) -> None:
    """The baseline, the seed and each cap's result: energy, saving, both RMSEs, clutch rate."""
    last = results[-1]
    typer.echo(f"{'':10} {'W_T kJ':>9} {'saving':>8} {'RMSE':>6} {'settled':>8} {'n/min':>6}")
    rows = [("baseline", last.baseline), ("seed", last.seed)]
    rows += [("bound" if r.rate_cap is None else f"cap {r.rate_cap:g}", r.metrics) for r in results]
    for label, m in rows:
        typer.echo(f"{label:10} {m['energy_total_kj']:>9.1f} {100 * last.saving(m):>7.2f}% {m['rmse_c']:>6.3f} "
                   f"{m['rmse_settled_c']:>8.3f} {m['clutch_changes_per_min']:>6.2f}")


def _rates(given: str | None) -> tuple[float | None, ...]:
    """--max-clutch-rate's caps: (None,) for the seed's own, else the comma list's numbers, each
    0-60 changes a minute and below the one before (exit 2 otherwise)."""
    if given is None:
        return (None,)
    try:
        rates = tuple(float(part) for part in given.split(","))
    except ValueError:
        rates = ()
    if not rates or any(not 0.0 <= r <= 60.0 for r in rates) or any(b >= a for a, b in zip(rates, rates[1:])):
        fail(f"--max-clutch-rate {given!r}: clutch changes a minute, 0-60, or a comma list of them each below "
             "the one before (e.g. 10,7,5,4)")
    return rates
