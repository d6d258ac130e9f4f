"""What a study found, as tables and sentences (no HTML): the report renders these.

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

#: The two comfort measures a front or budget can be taken over.
RMSE_KINDS = {"whole": "rmse_c", "settled": "rmse_settled_c"}
#: Comfort budgets of the equal-comfort table [K above the baseline's RMSE].
COMFORT_BUDGETS_K = (0.0, 0.1, 0.25, 0.5, 1.0)
#: "Usable" runs keep the whole-cycle RMSE within this factor of the baseline's (Table 2b).
USABLE_RMSE_FACTOR = 1.25
#: Rounding [digits] under which two outcomes count as the same point on a front.
SAME_POINT_DIGITS = 9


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


def hypervolumes(runs: pd.DataFrame, references: dict[str, tuple[float, float, float]]) -> pd.DataFrame:
    """Per family (and all together) and RMSE kind: front size and the hypervolume as a share of
    the box from the origin to the reference point (all three objectives are >= 0)."""
    rows = []
    groups = [("all families", runs)] + [(f, runs[runs.family == f]) for f in families.labels()
                                         if (runs.family == f).any()]
    for kind, ref in references.items():
        box = ref[0] * ref[1] * ref[2]
        for label, group in groups:
            pts = group[list(objectives(kind))].to_numpy(dtype=float)
            pts = pts[np.isfinite(pts).all(axis=1)]
            front = non_dominated(pts) if len(pts) else np.zeros(0, dtype=bool)
            distinct = len(np.unique(pts[front].round(SAME_POINT_DIGITS), axis=0)) if front.any() else 0
            hv = moocore.hypervolume(pts, ref=ref) if len(pts) else 0.0
            rows.append({"rmse": kind, "family": label, "runs": len(group),
                         "front_points": distinct, "hypervolume_share": hv / box if box > 0 else math.nan})
    return pd.DataFrame(rows)


def equal_comfort(runs: pd.DataFrame, baseline: pd.Series) -> pd.DataFrame:
    """For each RMSE kind and budget: each family's lowest W_T among runs whose RMSE is within
    baseline + budget, with its clutch frequency and saving against the baseline."""
    rows = []
    present = [f for f in families.labels() if f in set(runs.family)]
    for kind, col in RMSE_KINDS.items():
        for budget in COMFORT_BUDGETS_K:
            limit = float(baseline[col]) + budget + 1e-9
            for family in present:
                pool = runs[(runs.family == family) & (runs[col] <= limit)]
                row = {"rmse": kind, "budget_k": budget, "rmse_limit_c": limit - 1e-9, "family": family,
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
    for poi, f in enumerate(frequencies, start=1):
        for scenario in ("full", "clutch-only", "full-setpoint"):
            pool = results[(results.scenario == scenario)
                           & ((results.clutch_changes_per_min - f).abs() <= tolerance + 1e-9)]
            paper = POINTS_OF_INTEREST.get(poi, {}).get(scenario)
            row = {"poi": poi, "scenario": scenario, "target_per_min": f, "candidates": len(pool)}
            if len(pool):
                best = pool.loc[pool.energy_total_kj.idxmin()]
                row.update({k: best[k] for k in ("task_id", "k_tair", "k_w", "k_dpic", "rmse_c", "rmse_settled_c",
                                                  "energy_total_kj", "clutch_changes_per_min")})
                row["energy_vs_baseline_pct"] = 100 * (best.energy_total_kj / baseline.energy_total_kj - 1)
                row["rmse_vs_baseline_pct"] = 100 * (best.rmse_c / baseline.rmse_c - 1)
            for k in ("rmse_c", "energy_total_kj", "clutch_changes_per_min", "k_tair", "k_w", "k_dpic"):
                row[f"paper_{k}"] = paper[k] if paper else math.nan
            if paper:
                row["paper_energy_vs_baseline_pct"] = 100 * (paper["energy_total_kj"] / BASELINE["energy_total_kj"] - 1)
                row["paper_rmse_vs_baseline_pct"] = 100 * (paper["rmse_c"] / BASELINE["rmse_c"] - 1)
            rows.append(row)
    return pd.DataFrame(rows)


def preset_findings(preset: str, ok: pd.DataFrame, study) -> PresetFindings:
    """Everything the report shows for one preset's successful rows."""
    rows = ok[ok.preset == preset].copy()
    rows["family"] = [family_of(s, c) for s, c in zip(rows.scenario, rows.clutch)]
    base = rows[rows.scenario == "baseline"]
    baseline = base.iloc[0] if len(base) else None
    runs = mark_fronts(rows)
    if baseline is None:
        empty = pd.DataFrame()
        return PresetFindings(preset, None, runs, empty, empty, empty, empty)
    references = {kind: (study.hypervolume_reference_rmse_c, float(baseline.energy_total_kj),
                         study.hypervolume_reference_clutch_per_min) for kind in RMSE_KINDS}
    mpc = runs[runs.scenario.isin(families.mpc_names()) & (runs.clutch == "relaxed")]
    if mpc.empty:
        mpc = runs[runs.scenario.isin(families.mpc_names())]
    usable = mpc[mpc.rmse_c <= USABLE_RMSE_FACTOR * baseline.rmse_c]
    freq, tol = study.poi_clutch_frequencies_per_min, study.poi_tolerance_per_min
    return PresetFindings(preset, baseline, runs, hypervolumes(runs, references),
                          equal_comfort(runs, baseline),
                          points_of_interest(mpc, baseline, freq, tol) if len(mpc) else pd.DataFrame(),
                          points_of_interest(usable, baseline, freq, tol) if len(usable) else pd.DataFrame(),
                          references)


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


def summary_sentences(found: PresetFindings, cycle_name: str) -> list[str]:
    """The findings in words, computed from the equal-comfort table: who wins at which budget."""
    b = found.baseline
    if b is None:
        return [f"Preset {found.preset}: the baseline has not finished, so nothing can be compared yet."]
    settled = "no" if math.isnan(b.rmse_settled_c) else f"{b.rmse_settled_c:.2f} °C"
    text = [f"Preset {found.preset} on {cycle_name}: the baseline uses {b.energy_total_kj:.1f} kJ at "
            f"{b.rmse_c:.2f} °C whole-cycle and {settled} settled RMSE."]
    for kind, label in (("whole", "whole-cycle"), ("settled", "settled")):
        results = winners(found.equal_comfort, kind)
        if not results:
            continue
        by_family: dict[str, list[str]] = {}
        for budget, family, _energy, _gap in results:
            by_family.setdefault(family, []).append(f"+{budget:g}")
        wins = "; ".join(f"{family} at {', '.join(budgets)} K" for family, budgets in by_family.items())
        gaps = ", ".join("n/a" if math.isnan(g) else f"{-g + 0.0:+.1f}" for _b, _f, _e, g in results)
        text.append(f"Lowest energy within the {label} RMSE budget: {wins} (best SLMPC minus best "
                    f"rule-based peer, points of saving at +{', +'.join(f'{r[0]:g}' for r in results)} K: "
                    f"{gaps}).")
    return text
