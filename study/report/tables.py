"""The report's tables: long-form frames for the CSVs and the terminal, and their views for the
page (headings and number formats from :mod:`study.schema`; cells as (class, text)).
"""

from __future__ import annotations

import pandas as pd

from study import families
from study.paper import BASELINE, fuel_with_ac_l_per_100km
from study.report.findings import (COMFORT_BUDGETS_K, RMSE_KINDS, USABLE_RMSE_FACTOR, PresetFindings,
                                   ReportData, held_out_winners, winners)
from study.report.tuning import curves_table
from study.schema import column, heading


def table1(data: ReportData) -> pd.DataFrame:
    """Each preset's baseline beside the paper's GT-Suite baseline."""
    rows = [{"model": "paper: baseline GT-Suite (SC03)", "rmse_c": BASELINE["rmse_c"],
             "energy_total_kj": BASELINE["energy_total_kj"], "clutch_changes_per_min": 0.0}]
    keys = ("rmse_c", "rmse_settled_c", "energy_total_kj", "energy_compressor_kj", "energy_fan_kj",
            "energy_drag_kj", "clutch_changes_per_min", "settled_air_mean_c", "settled_air_min_c",
            "settled_air_max_c", "settled_min_condenser_pressure_kpa", "settled_max_condenser_pressure_kpa",
            "settled_min_evaporator_pressure_kpa", "settled_max_evaporator_pressure_kpa")
    for preset, found in data.findings.items():
        if found.baseline is not None:
            rows.append({"model": f"ours: baseline, preset {preset} ({data.summary['cycle']})",
                         **{k: found.baseline[k] for k in keys}})
    return pd.DataFrame(rows)


def equal_comfort_wide(found: PresetFindings, kind: str) -> pd.DataFrame:
    """Family x budget: 'W_T kJ (saving %) at n/min', the lowest energy within the budget."""
    t = found.equal_comfort
    t = t[t.rmse == kind]
    out = {}
    for family in [f for f in families.labels() if f in set(t.family)]:
        cells = {}
        for budget in COMFORT_BUDGETS_K:
            r = _entry(t, family, budget)
            if r is not None:
                cells[f"≤ {r.rmse_limit_c:.2f} °C (+{budget:g})"] = (
                    f"{r.energy_total_kj:.1f} kJ ({-r.saving_pct + 0.0:+.1f} %) at {r.clutch_changes_per_min:.2f}/min")
            else:
                cells[f"≤ {float(found.baseline[RMSE_KINDS[kind]]) + budget:.2f} °C (+{budget:g})"] = "none"
        out[family] = cells
    return pd.DataFrame(out).T.rename_axis("family").reset_index()


def _signed(value: float, digits: int) -> str:
    """``value`` with its sign, rounded first, so a value that rounds to zero reads +0.0, not -0.0."""
    return f"{round(value, digits) + 0.0:+.{digits}f}"


def _compact(saving_pct: float, per_min: float) -> str:
    return f"{_signed(-saving_pct, 1)} % · {per_min:.1f}/min"


def _entry(table: pd.DataFrame, family: str, budget: float) -> pd.Series | None:
    """``family``'s equal-comfort row at ``budget`` in ``table`` (one RMSE kind), None where no
    run of the family keeps that budget."""
    row = table[(table.family == family) & (table.budget_k == budget)]
    return row.iloc[0] if len(row) and pd.notna(row.iloc[0].get("energy_total_kj")) else None


def _winning(found: PresetFindings, kind: str) -> dict[float, str]:
    """Budget -> the family with the lowest energy within it (:func:`findings.winners`)."""
    return {budget: family for budget, family, _energy, _gap in winners(found.equal_comfort, kind)}


def equal_comfort_view(found: PresetFindings, kind: str) -> dict:
    """The equal-comfort table for the page: family x budget, 'ΔW_T % · n/min' (the kJ are in
    the CSV and the terminal's table), each budget's winner marked ``win``."""
    t = found.equal_comfort[found.equal_comfort.rmse == kind]
    present = [f for f in families.labels() if f in set(t.family) and f != "baseline"]
    best = _winning(found, kind)
    base = float(found.baseline[RMSE_KINDS[kind]])
    headings = ["controller family"] + [f"≤ {base + b:.2f} °C (+{b:g} K)" for b in COMFORT_BUDGETS_K]
    rows = []
    for family in present:
        cells = [("name", family)]
        for budget in COMFORT_BUDGETS_K:
            r = _entry(t, family, budget)
            cells.append(("none", "none") if r is None else
                         ("win" if best.get(budget) == family else "", _compact(r.saving_pct, r.clutch_changes_per_min)))
        rows.append(cells)
    return {"headings": headings, "rows": rows}


def rate_frontier_view(found: PresetFindings) -> dict:
    """Family x clutch-rate cap at the baseline's comfort: 'ΔW_T % · n/min' of the best run within
    the cap, each cap's winner marked ``win`` ('none': no run of the family keeps that comfort)."""
    t = found.rate_frontier
    if t.empty:
        return {"headings": [], "rows": []}
    caps = list(dict.fromkeys(t.max_clutch_per_min))
    present = [f for f in families.labels() if f in set(t.family)]
    headings = ["controller family"] + [f"≤ {c:g} /min" if c != float("inf") else "any rate" for c in caps]
    best = {c: t[t.max_clutch_per_min == c].sort_values("saving_pct", ascending=False).family.iloc[0] for c in caps}
    rows = []
    for family in present:
        cells = [("name", family)]
        for cap in caps:
            r = t[(t.max_clutch_per_min == cap) & (t.family == family)]
            cells.append(("none", "none") if r.empty else
                         ("win" if best[cap] == family else "", _compact(r.iloc[0].saving_pct, r.iloc[0].clutch_changes_per_min)))
        rows.append(cells)
    return {"headings": headings, "rows": rows}


def winners_view(found: PresetFindings) -> dict:
    """Budget x RMSE kind: the family with the lowest energy within it, 'family ΔW_T % · n/min'."""
    t = found.equal_comfort
    best = {kind: _winning(found, kind) for kind in RMSE_KINDS}
    rows = []
    for budget in COMFORT_BUDGETS_K:
        cells = [("", f"+{budget:g} K")]
        for kind in RMSE_KINDS:
            family = best[kind].get(budget)
            r = None if family is None else _entry(t[t.rmse == kind], family, budget)
            cells.append(("none", "none") if r is None else
                         ("name", f"{r.family} {_compact(r.saving_pct, r.clutch_changes_per_min)}"))
        rows.append(cells)
    return {"headings": ["comfort budget", "whole-cycle RMSE", "settled RMSE"], "rows": rows}


def view_frame(view: dict) -> pd.DataFrame:
    """A page view (:func:`table_view`'s form) as a frame of its texts, for the terminal."""
    return pd.DataFrame([[text for _cls, text in row] for row in view["rows"]], columns=view["headings"])


def held_out_view(found: PresetFindings) -> tuple[dict, dict] | None:
    """The held-out scoring for the page: the winner of each budget on each cycle (chosen one
    first), and every winner on every cycle ('ΔW_T % · ΔRMSE K', ``over`` where it leaves the
    budget there, ``win`` the cycle's best within it)."""
    scores = found.held_out
    if scores.empty or not (scores.scored_on == "held out").any():
        return None
    table = held_out_winners(scores)
    cycles = list(dict.fromkeys(scores.cycle))
    chosen = scores[scores.scored_on == "chosen"].cycle.iloc[0]
    label = {c: (f"{c} (chosen on)" if c == chosen else c) for c in cycles}
    best = {(r.rmse, r.budget_k, r.cycle): r for r in table.itertuples()}
    summary = []
    for kind in RMSE_KINDS:
        for budget in COMFORT_BUDGETS_K:
            cells = [("", f"{kind} +{budget:g} K")]
            for cycle in cycles:
                r = best.get((kind, budget, cycle))
                if r is None or r.family == "none":
                    cells.append(("none", "none within budget"))
                else:
                    cells.append(("name", f"{r.family} {_signed(-r.saving_pct, 1)} %"))
            summary.append(cells)
    detail = []
    for (kind, budget, family), group in scores.groupby(["rmse", "budget_k", "family"], sort=False):
        cells = [("", f"{kind} +{budget:g} K"), ("name", family)]
        by_cycle = group.set_index("cycle")
        for cycle in cycles:
            if cycle not in by_cycle.index:
                cells.append(("none", "–"))
                continue
            r = by_cycle.loc[cycle]
            winner = best.get((kind, budget, cycle))
            cls = "over" if not r.within_budget else ("win" if winner is not None and winner.family == family else "")
            cells.append((cls, f"{_signed(-r.saving_pct, 1)} % · {_signed(r.rmse_vs_baseline_k, 2)} K"))
        detail.append(cells)
    return ({"headings": ["budget"] + [label[c] for c in cycles], "rows": summary},
            {"headings": ["budget", "chosen family"] + [label[c] for c in cycles], "rows": detail})


POI_COLUMNS = ["poi", "scenario", "target_per_min", "candidates", "task_id", "rmse_c", "rmse_settled_c",
               "energy_total_kj", "clutch_changes_per_min", "energy_vs_baseline_pct"]
PAPER_COLUMNS = ["poi", "scenario", "paper_rmse_c", "paper_energy_total_kj", "paper_clutch_changes_per_min",
                 "paper_energy_vs_baseline_pct"]


def _with_preset(preset: str, frame: pd.DataFrame) -> pd.DataFrame:
    frame = frame.copy()
    frame.insert(0, "preset", preset)
    return frame


def csv_tables(data: ReportData) -> dict[str, pd.DataFrame]:
    """Every table, long form, one CSV each (a ``preset`` column tells presets apart)."""
    def stack(getter):
        frames = [_with_preset(p, getter(f)) for p, f in data.findings.items() if f.baseline is not None]
        frames = [f for f in frames if not f.empty]
        return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    return {"table1": table1(data),
            "equal_comfort": stack(lambda f: f.equal_comfort),
            "table2": stack(lambda f: f.poi.reindex(columns=POI_COLUMNS + PAPER_COLUMNS[2:])),
            "table2b_usable": stack(lambda f: f.poi_usable.reindex(columns=POI_COLUMNS + PAPER_COLUMNS[2:])),
            "table3": stack(lambda f: f.poi.reindex(columns=["poi", "scenario", "task_id", "k_tair", "k_w", "k_dpic", "k_dsetpoint",
                                                             "paper_k_tair", "paper_k_w", "paper_k_dpic"])),
            "pareto_hypervolume": stack(lambda f: f.hypervolume),
            "held_out": stack(lambda f: f.held_out),
            "spread": stack(lambda f: f.spread),
            "clutch_rate_frontier": stack(lambda f: f.rate_frontier),
            "tune_convergence": stack(lambda f: curves_table(f.tuned)),
            "fuel_economy": fuel_table(data)}


def fuel_table(data: ReportData) -> pd.DataFrame:
    rows = [{"case": "paper: full MPC, best saving", "ac_energy_saving_pct": 37.6,
             "fuel_l_per_100km": fuel_with_ac_l_per_100km(0.376)}]
    for preset, found in data.findings.items():
        if found.baseline is None:
            continue
        b = found.baseline
        for family, group in found.runs.groupby("family"):
            usable = group[group.rmse_c <= b.rmse_c * USABLE_RMSE_FACTOR]
            if family == "baseline" or usable.empty:
                continue
            best = usable.loc[usable.energy_total_kj.idxmin()]
            saving = 1 - best.energy_total_kj / b.energy_total_kj
            rows.append({"case": f"ours, {preset}: {family}, best saving with RMSE within 25 % of baseline "
                                 f"({best.task_id})", "ac_energy_saving_pct": 100 * saving,
                         "fuel_l_per_100km": fuel_with_ac_l_per_100km(saving)})
    return pd.DataFrame(rows)


def table1_by_metric(frame: pd.DataFrame) -> pd.DataFrame:
    """Table 1 turned to metrics x models (a column per model fits any width), each value
    formatted by its metric's declaration."""
    models = frame.set_index("model")
    shown = {"metric": [heading(name) for name in models.columns]}
    for model, row in models.iterrows():
        shown[model] = [column(name).format(value) for name, value in row.items()]
    return pd.DataFrame(shown)


#: Cell classes of columns whose values must not wrap.
NO_WRAP = {"task_id": "id", "scenario": "name", "family": "name"}


def _cell(name: str, value) -> str:
    declared = column(name)
    if pd.api.types.is_scalar(value) and pd.isna(value):
        return declared.missing if declared else "–"
    if declared is not None:
        return declared.format(value)
    return f"{value:.2f}" if isinstance(value, float) else str(value)


def formatted(frame: pd.DataFrame) -> pd.DataFrame:
    """``frame`` as text for people: each column under its heading, each value in its format."""
    return pd.DataFrame({heading(str(n)): [_cell(str(n), v) for v in frame[n]] for n in frame.columns})


def table_view(frame: pd.DataFrame) -> dict:
    """A table for the template: headings (label [unit]) and number formats from
    :mod:`study.schema`, each cell with its class; task ids and names never wrap (a task id over
    three lines is unreadable)."""
    names = [str(n) for n in frame.columns]
    return {"headings": [heading(n) for n in names],
            "rows": [[(NO_WRAP.get(n, ""), _cell(n, v)) for n, v in zip(names, values)]
                     for values in frame.itertuples(index=False)]}
