"""``acstudy bound --seed F --seed-sample all``: the seeded bound from every distinct run of family
F in a finished study (:mod:`study.analyses.seeded_study`), in parallel, resumable, the best
printed with the spread."""

from __future__ import annotations

import statistics
from pathlib import Path

import typer

from study.cli.common import check_workers, controller_family, fail, study_rows, write_outputs

#: Seeds listed at the end, best first (``--table`` writes them all).
SHOWN = 10


def seeded_sweep(resolved, seed: str, seed_clutch, comfort: str, budget: float, rates, block, rounds: int,
                 inputs: tuple[str, ...], out, workers: int, table: Path | None, want_trajectory: bool):
    """Search from each seed, print each as it ends and the best at the end; returns the best
    seed's last :class:`study.analyses.seeded_bound.SeededResult` (searched again here) when
    ``want_trajectory`` (``--output``), else None."""
    from study.analyses.seeded_bound import clutch_rate_frontier
    from study.analyses.seeded_study import (load_outcomes, outcome_path, outcomes_frame, save_outcomes,
                                             search_seed, study_seeds, sweep_key)
    from study.batch.executors import local_results
    from study.batch.files import StudyError

    family = controller_family(seed, "--seed")
    rows, store = study_rows(resolved, out)
    rows = rows[(rows["cycle"] == resolved.cycle.name) & (rows["preset"] == resolved.preset)]
    if family.is_mpc:
        treatment = (seed_clutch.value if seed_clutch is not None else "relaxed")
        rows = rows[(rows["scenario"] != seed) | (rows["clutch"] == treatment)]
    base = rows[rows["scenario"] == "baseline"]
    if base.empty:
        fail(f"--seed-sample all: {store.results_path} has no baseline row on {resolved.cycle.name}, preset "
             f"{resolved.preset}")
    base = base.iloc[0]
    limits = ((float(base["rmse_c"]) + budget, float(base["rmse_settled_c"]) + budget) if comfort == "baseline" else None)
    seeds, outside = study_seeds(rows, seed, limits)
    level = f"the baseline's comfort + {budget:g} K" if limits else "each seed's own comfort"
    if not seeds:
        fail(f"--seed-sample all: {store.results_path} has no ok {seed} run on {resolved.cycle.name}, preset "
             f"{resolved.preset}" + (f", within {level}" if limits else ""))
    search = {"rates": tuple(rates), "comfort": comfort, "budget_k": budget, "block_s": block or 30,
              "rounds": rounds, "inputs": inputs}   # clutch_rate_frontier's keywords
    path = outcome_path(store.root, sweep_key(resolved, seed, {**search, "clutch": seed_clutch and seed_clutch.value}))
    wanted = {s.sample_id for s in seeds}
    done = {k: o for k, o in load_outcomes(path).items() if k in wanted}
    samples = len(seeds) + sum(len(s.same_as) for s in seeds)
    cap = "the seed's changes" if rates == (None,) else f"{', then '.join(f'{r:g}' for r in rates)} changes a minute"
    typer.echo(f"seeded bound from each of {len(seeds)} distinct {seed} runs ({samples} samples) of {store.root} on "
               f"{resolved.cycle.name}, preset {resolved.preset}; comfort: {level}; clutch: {cap} at most; searching "
               f"{','.join(inputs)}" + (f"; {outside} distinct runs outside that comfort are not searched" if outside else "")
               + (f"; {len(done)} searched before, kept in {path}" if done else ""))
    todo = [s for s in seeds if s.sample_id not in done]
    check_workers(min(workers, max(1, len(todo))), f"--workers {workers}")
    baseline_kj = float(base["energy_total_kj"])
    keeping = True
    try:
        for outcome in local_results(search_seed, [(resolved, seed, s, search) for s in todo], workers):
            done[outcome.sample_id] = outcome
            if keeping:
                try:
                    save_outcomes(path, done, search)
                except (StudyError, OSError) as exc:
                    keeping = False
                    typer.echo(f"warning: {exc}; the sweep goes on but cannot resume", err=True)
            best = min(done.values(), key=lambda o: (o.final_energy_kj(), o.sample_id))
            typer.echo(f"  seed {len(done)}/{len(seeds)}: sample {outcome.sample_id}: {_last(outcome, baseline_kj)} "
                       f"({outcome.wall_time_s:.0f} s); best so far sample {best.sample_id}: {_last(best, baseline_kj)}",
                       err=True)
    except KeyboardInterrupt:
        fail(f"interrupted: {len(done)} of {len(seeds)} seeds searched" + (f", kept in {path}; run the same command "
             "again to resume" if keeping else ""), code=130)
    frame = outcomes_frame(list(done.values()), baseline_kj)
    _print_best(frame, rates, baseline_kj)
    if table is not None:
        write_outputs({table: frame.to_csv(index=False).encode()})
        typer.echo(f"wrote {table}")
    if not want_trajectory:
        return None
    best = next(s for s in seeds if s.sample_id == int(frame.iloc[0]["sample_id"]))
    if frame.iloc[0]["not_met"]:
        fail("--output: no seed met every cap, so there is no best run to write")
    typer.echo(f"searching again from sample {best.sample_id} for its run (--output)", err=True)
    return clutch_rate_frontier(resolved, seed, best.parameters, best.clutch, **search)[-1]


def _last(outcome, baseline_kj: float) -> str:
    """The last cap's result of ``outcome`` in words."""
    if outcome.not_met is not None:
        return f"cap not met ({len(outcome.caps)} of the caps met)"
    last = outcome.caps[-1]
    return (f"{last['energy_kj']:.1f} kJ ({100 * (1 - last['energy_kj'] / baseline_kj):.2f} %) at "
            f"{last['clutch_changes_per_min']:.2f} a minute")


def _print_best(frame, rates, baseline_kj: float) -> None:
    """The best seeds at the last cap (with each cap's saving) and the spread over all seeds;
    "+same" counts the other samples whose run is the seed's."""
    import pandas as pd

    labels = ["bound" if r is None else f"cap_{r:g}" for r in rates]

    def cell(row, column: str, width: int, suffix: str = "") -> str:
        value = row.get(column)
        return f" {'-':>{width}}" if value is None or pd.isna(value) else f" {value:>{width - len(suffix)}.2f}{suffix}"

    typer.echo(f"baseline {baseline_kj:.1f} kJ; the saving at each cap, best {min(SHOWN, len(frame))} seeds at the last:")
    typer.echo(f"{'sample':>7} {'+same':>5} {'seed kJ':>8} {'n/min':>6}"
               + "".join(f" {lb.replace('_', ' '):>8}" for lb in labels) + f" {'n/min':>6}")
    for _, row in frame.head(SHOWN).iterrows():
        same = len(row["same_as"].split()) if row["same_as"] else 0
        typer.echo(f"{int(row['sample_id']):>7} {same:>5} {row['seed_energy_kj']:>8.1f} {row['seed_clutch_changes_per_min']:>6.2f}"
                   + "".join(cell(row, f"{lb}_saving_pct", 8, "%") for lb in labels)
                   + cell(row, f"{labels[-1]}_clutch_changes_per_min", 6))
    met = frame[frame["not_met"] == ""]
    if met.empty:
        typer.echo(f"no seed of {len(frame)} met every cap")
        return
    savings = met[f"{labels[-1]}_saving_pct"].tolist()
    typer.echo(f"at the last cap over {len(met)} seeds: best {max(savings):.2f} %, median {statistics.median(savings):.2f} %, "
               f"worst {min(savings):.2f} %" + (f"; {len(frame) - len(met)} could not meet a cap" if len(met) < len(frame) else ""))
