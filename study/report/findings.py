"""What a study found, as tables (no HTML): the report renders these, and
:mod:`study.report.sentences` says them in words.

Per plant preset: the baseline (Table 1), every controller family's runs with their Pareto flags
over (RMSE, W_T, clutch frequency) for the whole-cycle and the settled RMSE, the normalised
hypervolume per family, the "best energy at equal comfort" table and the paper's points of
interest (Tables 2-3) for the SLMPC families.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import moocore
import numpy as np
import pandas as pd

from study.paper import BASELINE, POINTS_OF_INTEREST
from study import families
from study.batch.task import held_out_task_id

#: The two comfort measures a front or budget can be taken over.
RMSE_KINDS = {"whole": "rmse_c", "settled": "rmse_settled_c"}
#: Comfort budgets of the equal-comfort table [K above the baseline's RMSE].
COMFORT_BUDGETS_K = (0.0, 0.1, 0.25, 0.5, 1.0)
#: Slack of "RMSE within the limit" [K]: a run at the baseline's own RMSE, recomputed, meets it.
COMFORT_SLACK_K = 1e-9


def within_comfort(rmse_c: float, rmse_settled_c: float, limits: tuple[float, float]) -> bool:
    """Both RMSEs of one run within ``limits`` (whole-cycle, settled) [degC], with
    :data:`COMFORT_SLACK_K`; a limit that is not finite (the settled RMSE of a run too short to
    settle) is not checked. The equal-comfort rule for one run; :func:`baseline_comfort` is its
    form on a frame of runs."""
    return all(not math.isfinite(limit) or value <= limit + COMFORT_SLACK_K
               for value, limit in ((rmse_c, limits[0]), (rmse_settled_c, limits[1])))
#: "Usable" runs keep the whole-cycle RMSE within this factor of the baseline's (Table 2b).
USABLE_RMSE_FACTOR = 1.25
#: Rounding [digits] under which two outcomes count as the same point on a front.
SAME_POINT_DIGITS = 9


@dataclass
class ReportData:
    """Everything the report shows: each preset's findings and the study's state."""
    findings: dict[str, PresetFindings]
    failed: pd.DataFrame
    missing: list[str]
    summary: dict
    notes: list[str] = field(default_factory=list)   # what the report left out, and why


def non_dominated(points: np.ndarray) -> np.ndarray:
    """Boolean mask of the rows of ``points`` (n, d) no other row dominates (all objectives
    minimised); equal rows all count, as each is a run (moocore's ``keep_weakly``)."""
    return moocore.is_nondominated(points, keep_weakly=True)


def family_of(scenario: str, clutch: str) -> str:
    return families.label(scenario, clutch)


def objectives(kind: str) -> tuple[str, str, str]:
    return (RMSE_KINDS[kind], "energy_total_kj", "clutch_changes_per_min")


@dataclass
class PresetFindings:
    preset: str
    baseline: pd.Series | None
    runs: pd.DataFrame                    # successful runs with family and Pareto flags
    hypervolume: pd.DataFrame
    equal_comfort: pd.DataFrame
    poi: pd.DataFrame
    poi_usable: pd.DataFrame
    reference: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    #: the winners scored on the held-out cycles (:func:`held_out_scores`), when they have run
    held_out: pd.DataFrame = field(default_factory=pd.DataFrame)
    #: how each SLMPC family's samples spread (:func:`sample_spread`)
    spread: pd.DataFrame = field(default_factory=pd.DataFrame)
    #: the searches of this preset (study.report.tuning.Tuned), when the folder holds any
    tuned: list = field(default_factory=list)
    #: the best run at the baseline's comfort within each clutch rate (:func:`clutch_rate_frontier`)
    rate_frontier: pd.DataFrame = field(default_factory=pd.DataFrame)


def mark_fronts(runs: pd.DataFrame) -> pd.DataFrame:
    """Adds pareto_joint_<kind> (over every family) and pareto_family_<kind> columns."""
    runs = runs.copy()
    for kind in RMSE_KINDS:
        cols = list(objectives(kind))
        pts = runs[cols].to_numpy(dtype=float)
        finite = np.isfinite(pts).all(axis=1)
        joint = np.zeros(len(runs), dtype=bool)
        joint[finite] = non_dominated(pts[finite]) if finite.any() else []
        runs[f"pareto_joint_{kind}"] = joint
        own = np.zeros(len(runs), dtype=bool)
        for _, idx in runs.groupby("family").indices.items():
            ok = idx[finite[idx]]
            if len(ok):
                own[ok] = non_dominated(pts[ok])
        runs[f"pareto_family_{kind}"] = own
    return runs


def reference_point(study, baseline_energy_kj: float) -> tuple[float, float, float]:
    """The report's reference point for the hypervolume: ``study``'s RMSE and clutch-frequency
    references, the baseline's W_T."""
    return (study.hypervolume_reference_rmse_c, float(baseline_energy_kj), study.hypervolume_reference_clutch_per_min)


def hypervolume_share(points: np.ndarray, reference: tuple[float, float, float]) -> float:
    """Hypervolume of the finite rows of ``points`` (n, 3) as a share of the box from the origin
    to ``reference`` (all three objectives are >= 0): 0 without a point, NaN for an empty box."""
    points = points[np.isfinite(points).all(axis=1)] if len(points) else points
    box = reference[0] * reference[1] * reference[2]
    if box <= 0:
        return math.nan
    return float(moocore.hypervolume(points, ref=reference)) / box if len(points) else 0.0


def hypervolumes(runs: pd.DataFrame, references: dict[str, tuple[float, float, float]]) -> pd.DataFrame:
    """Per family (and all together) and RMSE kind: front size and the hypervolume as a share of
    the box from the origin to the reference point (all three objectives are >= 0)."""
    rows = []
    groups = [("all families", runs)] + [(f, runs[runs.family == f]) for f in families.labels()
                                         if (runs.family == f).any()]
    for kind, ref in references.items():
        for label, group in groups:
            pts = group[list(objectives(kind))].to_numpy(dtype=float)
            pts = pts[np.isfinite(pts).all(axis=1)]
            front = non_dominated(pts) if len(pts) else np.zeros(0, dtype=bool)
            distinct = len(np.unique(pts[front].round(SAME_POINT_DIGITS), axis=0)) if front.any() else 0
            rows.append({"rmse": kind, "family": label, "runs": len(group),
                         "front_points": distinct, "hypervolume_share": hypervolume_share(pts, ref)})
    return pd.DataFrame(rows)


def equal_comfort(runs: pd.DataFrame, baseline: pd.Series) -> pd.DataFrame:
    """For each RMSE kind and budget: each family's lowest W_T among runs whose RMSE is within
    baseline + budget, with its clutch frequency and saving against the baseline."""
    rows = []
    present = [f for f in families.labels() if f in set(runs.family)]
    # Only the columns read: a boolean mask takes every column, and an Arrow string column's take
    # is slow (0.65 of 0.76 s for a default study's 1801 rows with all columns).
    runs = runs[["family", "task_id", "energy_total_kj", "clutch_changes_per_min", *RMSE_KINDS.values()]]
    for kind, col in RMSE_KINDS.items():
        for budget in COMFORT_BUDGETS_K:
            limit = float(baseline[col]) + budget + COMFORT_SLACK_K
            for family in present:
                pool = runs[(runs.family == family) & (runs[col] <= limit)]
                row = {"rmse": kind, "budget_k": budget, "rmse_limit_c": limit - COMFORT_SLACK_K, "family": family,
                       "candidates": len(pool)}
                if len(pool):
                    best = pool.loc[pool.energy_total_kj.idxmin()]
                    row.update(task_id=best.task_id, energy_total_kj=best.energy_total_kj,
                               saving_pct=100.0 * (1.0 - best.energy_total_kj / baseline.energy_total_kj),
                               clutch_changes_per_min=best.clutch_changes_per_min, rmse_c=best[col])
                rows.append(row)
    return pd.DataFrame(rows)


def points_of_interest(results: pd.DataFrame, baseline: pd.Series, frequencies, tolerance) -> pd.DataFrame:
    """Per SLMPC family and paper frequency: the lowest-energy run within +-tolerance of it."""
    rows = []
    shown = ("task_id", "k_tair", "k_w", "k_dpic", "k_dsetpoint", "rmse_c", "rmse_settled_c",
             "energy_total_kj", "clutch_changes_per_min")
    results = results[[c for c in ("scenario", *shown) if c in results.columns]]   # only these, as in equal_comfort
    for poi, f in enumerate(frequencies, start=1):
        for scenario in ("full", "clutch-only", "full-setpoint"):
            pool = results[(results.scenario == scenario)
                           & ((results.clutch_changes_per_min - f).abs() <= tolerance + 1e-9)]
            paper = POINTS_OF_INTEREST.get(poi, {}).get(scenario)
            row = {"poi": poi, "scenario": scenario, "target_per_min": f, "candidates": len(pool)}
            if len(pool):
                best = pool.loc[pool.energy_total_kj.idxmin()]
                row.update({k: best.get(k, math.nan) for k in shown})
                row["energy_vs_baseline_pct"] = 100 * (best.energy_total_kj / baseline.energy_total_kj - 1)
                row["rmse_vs_baseline_pct"] = 100 * (best.rmse_c / baseline.rmse_c - 1)
            for k in ("rmse_c", "energy_total_kj", "clutch_changes_per_min", "k_tair", "k_w", "k_dpic"):
                row[f"paper_{k}"] = paper[k] if paper else math.nan
            if paper:
                row["paper_energy_vs_baseline_pct"] = 100 * (paper["energy_total_kj"] / BASELINE["energy_total_kj"] - 1)
                row["paper_rmse_vs_baseline_pct"] = 100 * (paper["rmse_c"] / BASELINE["rmse_c"] - 1)
            rows.append(row)
    return pd.DataFrame(rows)


def family_runs(ok: pd.DataFrame, preset: str) -> tuple[pd.DataFrame, pd.Series | None]:
    """``preset``'s successful rows with their family label, and its baseline row (None before
    the baseline has finished)."""
    rows = ok[ok.preset == preset].copy()
    rows["family"] = [family_of(s, c) for s, c in zip(rows.scenario, rows.clutch)]
    base = rows[rows.scenario == "baseline"]
    return rows, (base.iloc[0] if len(base) else None)


def chosen_task_ids(table: pd.DataFrame) -> list[str]:
    """The equal-comfort table's winning runs of every family but the baseline, each once, in
    the table's order (RMSE kind, budget, family): what held-out scoring runs again."""
    picked = table[table.task_id.notna() & (table.family != "baseline")] if "task_id" in table else table.iloc[:0]
    return list(dict.fromkeys(picked.task_id))


def preset_findings(preset: str, ok: pd.DataFrame, study) -> PresetFindings:
    """Everything the report shows for one preset's successful rows."""
    rows, baseline = family_runs(ok, preset)
    runs = mark_fronts(rows)
    if baseline is None:
        empty = pd.DataFrame()
        return PresetFindings(preset, None, runs, empty, empty, empty, empty)
    references = {kind: reference_point(study, baseline.energy_total_kj) for kind in RMSE_KINDS}
    mpc = runs[runs.scenario.isin(families.mpc_names()) & (runs.clutch == "relaxed")]
    if mpc.empty:
        mpc = runs[runs.scenario.isin(families.mpc_names())]
    usable = mpc[mpc.rmse_c <= USABLE_RMSE_FACTOR * baseline.rmse_c]
    freq, tol = study.poi_clutch_frequencies_per_min, study.poi_tolerance_per_min
    return PresetFindings(preset, baseline, runs, hypervolumes(runs, references),
                          equal_comfort(runs, baseline),
                          points_of_interest(mpc, baseline, freq, tol) if len(mpc) else pd.DataFrame(),
                          points_of_interest(usable, baseline, freq, tol) if len(usable) else pd.DataFrame(),
                          references, spread=sample_spread(runs, baseline, study.hypervolume_reference_rmse_c),
                          rate_frontier=clutch_rate_frontier(runs, baseline, freq))


def clutch_rate_frontier(runs: pd.DataFrame, baseline: pd.Series, rates_per_min) -> pd.DataFrame:
    """Per clutch rate (each of ``rates_per_min``, the paper's POI frequencies, then any) and family:
    the lowest-W_T run at the baseline's comfort (:func:`baseline_comfort`) that changes the clutch
    at most that often, so a family's saving is read beside the clutch wear it costs."""
    rows = []
    for rate in (*rates_per_min, math.inf):
        best = baseline_comfort(runs, baseline, max_clutch_per_min=rate + RATE_SLACK_PER_MIN)
        rows += [{"max_clutch_per_min": rate, **row} for row in best.to_dict("records")]
    return pd.DataFrame(rows)


#: A run's clutch frequency within this of a cap counts as at most the cap [1/min]: the paper
#: gives its rates to 0.01 a minute, and 2 changes in SC03's 596 s are 0.2013 a minute.
RATE_SLACK_PER_MIN = 0.005


#: A sample "equals the baseline" within this energy [kJ] (the study's spread criterion).
SAME_AS_BASELINE_KJ = 0.1


def sample_spread(runs: pd.DataFrame, baseline: pd.Series, off_edge_rmse_c: float) -> pd.DataFrame:
    """How each SLMPC family's samples spread over the trade-off: the share within
    :data:`SAME_AS_BASELINE_KJ` of the baseline's energy, the energy's interquartile range as a
    share of the baseline's, the share that changes the clutch at all, the highest clutch
    frequency, and the share beyond the compressor-off edge (whole-cycle RMSE above
    ``off_edge_rmse_c``, the hypervolume reference: no longer air conditioning)."""
    rows = []
    for family in families.labels():
        group = runs[runs.family == family]
        if group.empty or families.is_peer(family):
            continue
        energy = group.energy_total_kj
        q1, q3 = energy.quantile([0.25, 0.75])
        rows.append({"family": family, "runs": len(group),
                     "same_as_baseline_pct": 100.0 * float(((energy - baseline.energy_total_kj).abs()
                                                             <= SAME_AS_BASELINE_KJ).mean()),
                     "energy_iqr_pct": 100.0 * (q3 - q1) / baseline.energy_total_kj,
                     "clutch_cycling_pct": 100.0 * float((group.clutch_changes >= 1).mean()),
                     "clutch_changes_per_min": group.clutch_changes_per_min.max(),
                     "off_edge_pct": 100.0 * float((group.rmse_c > off_edge_rmse_c).mean())})
    return pd.DataFrame(rows)


def held_out_scores(found: PresetFindings, held: pd.DataFrame, keys: list[str], cycle_name: str) -> pd.DataFrame:
    """Each family's equal-comfort winners (chosen on the study's cycle, ``cycle_name``) scored on
    that cycle and on each held-out cycle ``keys`` (``held``: the held-out rows): W_T and its
    saving against the baseline on the same cycle, the RMSE of the budget's kind and its change
    against that baseline [K], and whether the run stays within the baseline's RMSE + the budget
    there. Long form, one row per winner and cycle; ``scored_on`` is "chosen" or "held out"."""
    if not keys or found.baseline is None or found.equal_comfort.empty or "task_id" not in found.equal_comfort:
        return pd.DataFrame()
    by_id = held.set_index("task_id", drop=False) if len(held) else pd.DataFrame()
    own = found.runs.set_index("task_id", drop=False)
    rows = []
    for r in found.equal_comfort.itertuples():
        if not isinstance(r.task_id, str) or r.family == "baseline":
            continue
        col = RMSE_KINDS[r.rmse]
        scored = [("chosen", cycle_name, own.loc[r.task_id], found.baseline)]
        for key in keys:
            run_id, base_id = held_out_task_id(r.task_id, found.preset, key), f"{found.preset}.{key}.baseline"
            if run_id in by_id.index and base_id in by_id.index:
                scored.append(("held out", by_id.loc[run_id].cycle, by_id.loc[run_id], by_id.loc[base_id]))
        for role, cycle, run, base in scored:
            rows.append({"rmse": r.rmse, "budget_k": r.budget_k, "family": r.family, "task_id": r.task_id,
                         "scored_on": role, "cycle": cycle, "energy_total_kj": run.energy_total_kj,
                         "saving_pct": 100.0 * (1.0 - run.energy_total_kj / base.energy_total_kj),
                         "rmse_c": run[col], "rmse_vs_baseline_k": run[col] - base[col],
                         "within_budget": bool(run[col] <= base[col] + r.budget_k + COMFORT_SLACK_K),
                         "clutch_changes_per_min": run.clutch_changes_per_min})
    return pd.DataFrame(rows)


def held_out_winners(scores: pd.DataFrame) -> pd.DataFrame:
    """Per RMSE kind, budget and cycle: the family with the largest saving among the winners that
    stay within the budget on that cycle ("none" if no family's does)."""
    rows = []
    if scores.empty:
        return pd.DataFrame(rows)
    for (kind, budget, cycle), group in scores.groupby(["rmse", "budget_k", "cycle"], sort=False):
        within = group[group.within_budget]
        row = {"rmse": kind, "budget_k": budget, "cycle": cycle, "scored_on": group.scored_on.iloc[0]}
        if len(within):
            best = within.loc[within.saving_pct.idxmax()]
            row.update(family=best.family, saving_pct=best.saving_pct, task_id=best.task_id,
                       clutch_changes_per_min=best.clutch_changes_per_min)
        else:
            row.update(family="none")
        rows.append(row)
    return pd.DataFrame(rows)


def winners(table: pd.DataFrame, kind: str) -> list[tuple[float, str, float, float]]:
    """(budget, winning family, its W_T, best SLMPC minus best peer in % of baseline energy)."""
    out = []
    sub = table[(table.rmse == kind) & table.energy_total_kj.notna()]
    for budget, group in sub.groupby("budget_k"):
        best = group.loc[group.energy_total_kj.idxmin()]
        peer = group.family.map(families.is_peer).astype(bool)
        peers, mpc = group[peer], group[~peer]
        gap = math.nan
        if len(peers) and len(mpc):
            gap = float(peers.saving_pct.max() - mpc.saving_pct.max())
        out.append((float(budget), best.family, float(best.energy_total_kj), gap))
    return out


def baseline_comfort(runs: pd.DataFrame, baseline: pd.Series,
                     max_clutch_per_min: float = math.inf) -> pd.DataFrame:
    """Per family but the baseline: the lowest-W_T run at the baseline's comfort, both its
    whole-cycle and its settled RMSE at most the baseline's (the settled one only where the run
    has a settled window), with its saving and clutch frequency. Sorted by saving, best first.
    ``max_clutch_per_min``: only runs changing the clutch at most this often.
    :func:`within_comfort` is the same rule for one run."""
    within = runs.rmse_c <= float(baseline.rmse_c) + COMFORT_SLACK_K
    within &= runs.clutch_changes_per_min <= max_clutch_per_min
    if pd.notna(baseline.rmse_settled_c):
        within &= runs.rmse_settled_c <= float(baseline.rmse_settled_c) + COMFORT_SLACK_K
    rows = []
    for family in families.labels():
        pool = runs[within & (runs.family == family)]
        if family == "baseline" or pool.empty:
            continue
        best = pool.loc[pool.energy_total_kj.idxmin()]
        rows.append({"family": family, "task_id": best.task_id, "candidates": len(pool),
                     "energy_total_kj": best.energy_total_kj,
                     "saving_pct": 100.0 * (1.0 - best.energy_total_kj / baseline.energy_total_kj),
                     "clutch_changes_per_min": best.clutch_changes_per_min})
    out = pd.DataFrame(rows)
    return out.sort_values("saving_pct", ascending=False, kind="stable").reset_index(drop=True) if len(out) else out
