"""The study report: one self-contained HTML file (plotly.js embedded, opens offline), with the
same tables printed to the terminal and written as CSV beside it.

Contents: run summary; Table 1 (baseline); the Figure 4 views (3-D and three projections,
clutch-only vs full) with the formal Pareto front highlighted and its hypervolume; Table 2
(points of interest at the paper's clutch frequencies) and Table 3 (their weights), each beside
the paper's numbers; Figure 5/6-style time series for two POIs; the fuel-economy reading.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import plotly.graph_objects as go
from plotly.offline import get_plotlyjs

from study.config import ResolvedConfig
from study.paper import BASELINE, POINTS_OF_INTEREST, fuel_with_ac_l_per_100km
from study.pareto import OBJECTIVES, hypervolume_3d, non_dominated
from study.plots import timeseries_figure
from study.store import StudyError, StudyStore

SCENARIO_COLORS = {"clutch-only": "#1f77b4", "full": "#d62728"}
LABELS = {"rmse_c": "T_eao RMSE [°C]", "energy_total_kj": "W_T [kJ]",
          "clutch_changes_per_min": "clutch changes [1/min]"}
#: POIs whose time series the paper shows (Figures 5 and 6).
TIMESERIES_POIS = (2, 4)
#: "Usable" runs keep the air-temperature RMSE within this factor of the baseline's (Table 2b).
USABLE_RMSE_FACTOR = 1.25


@dataclass
class ReportData:
    results: pd.DataFrame      # successful MPC runs, with pareto flags
    failed: pd.DataFrame
    baseline: pd.Series
    poi: pd.DataFrame
    poi_usable: pd.DataFrame   # same rule among runs with RMSE within USABLE_RMSE_FACTOR of baseline
    hypervolume: pd.DataFrame
    reference: tuple[float, float, float]
    fuel: pd.DataFrame
    summary: dict


def points_of_interest(results: pd.DataFrame, baseline: pd.Series, frequencies, tolerance) -> pd.DataFrame:
    """Per scenario and paper frequency: the lowest-energy run within +-tolerance of it."""
    rows = []
    for poi, f in enumerate(frequencies, start=1):
        for scenario in ("full", "clutch-only"):
            pool = results[(results.scenario == scenario)
                           & ((results.clutch_changes_per_min - f).abs() <= tolerance + 1e-9)]
            paper = POINTS_OF_INTEREST.get(poi, {}).get(scenario)
            row = {"poi": poi, "scenario": scenario, "target_per_min": f, "candidates": len(pool)}
            if len(pool):
                best = pool.loc[pool.energy_total_kj.idxmin()]
                row.update({k: best[k] for k in ("task_id", "k_tair", "k_w", "k_dpic", "rmse_c",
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


def analyse(config: ResolvedConfig, store: StudyStore) -> ReportData:
    rows = store.read_results()
    if "status" not in rows:
        raise StudyError(f"{store.root}: results have no status column; not an acstudy study")
    ok = rows[rows.status == "ok"].copy()
    failed = rows[rows.status != "ok"].copy()
    base = ok[ok.scenario == "baseline"]
    if base.empty:
        raise StudyError(f"{store.root}: the baseline task has not finished; run 'acstudy run' "
                         "(with --retry-failed if it failed)")
    baseline = base.iloc[0]
    mpc = ok[ok.scenario != "baseline"].copy()
    pts = mpc[list(OBJECTIVES)].to_numpy()
    mpc["pareto_joint"] = non_dominated(pts) if len(mpc) else []
    mpc["pareto_scenario"] = False
    for _, group in mpc.groupby("scenario"):
        mpc.loc[group.index, "pareto_scenario"] = non_dominated(group[list(OBJECTIVES)].to_numpy())
    st = config.study
    reference = (st.hypervolume_reference_rmse_c, float(baseline.energy_total_kj),
                 st.hypervolume_reference_clutch_per_min)
    hv_rows = []
    for label, group in [("joint", mpc)] + list(mpc.groupby("scenario")):
        pts = group[list(OBJECTIVES)].to_numpy()
        front = group["pareto_joint" if label == "joint" else "pareto_scenario"].to_numpy(dtype=bool)
        # Identical outcomes (e.g. every run that never declutches) do not dominate each other.
        hv_rows.append({"set": label, "runs": len(group), "runs_on_front": int(front.sum()),
                        "distinct_front_points": len(np.unique(pts[front].round(9), axis=0)) if front.any() else 0,
                        "hypervolume": hypervolume_3d(pts, reference)})
    poi = points_of_interest(mpc, baseline, st.poi_clutch_frequencies_per_min, st.poi_tolerance_per_min)
    usable = mpc[mpc.rmse_c <= USABLE_RMSE_FACTOR * baseline.rmse_c]
    poi_usable = points_of_interest(usable, baseline, st.poi_clutch_frequencies_per_min, st.poi_tolerance_per_min)
    fuel_rows = [{"case": "paper: full MPC, best saving", "ac_energy_saving_pct": 37.6,
                  "fuel_l_per_100km": fuel_with_ac_l_per_100km(0.376)}]
    for scenario, group in mpc.groupby("scenario"):
        usable = group[group.rmse_c <= baseline.rmse_c * USABLE_RMSE_FACTOR]
        if len(usable):
            best = usable.loc[usable.energy_total_kj.idxmin()]
            saving = 1 - best.energy_total_kj / baseline.energy_total_kj
            fuel_rows.append({"case": f"ours: {scenario}, best saving with RMSE within 25 % of baseline ({best.task_id})",
                              "ac_energy_saving_pct": 100 * saving,
                              "fuel_l_per_100km": fuel_with_ac_l_per_100km(saving)})
    wall = rows["task_wall_time_s"]
    runs = store.read_run_log()
    summary = {"tasks": len(rows), "ok": len(ok), "failed": len(failed), "runs": runs,
               "task_wall_time_sum_s": float(wall.sum()), "task_wall_time_median_s": float(wall.median()),
               "config_hash": config.hash(), "run_length_s": float(baseline.run_length_s),
               "scenarios": ", ".join(st.scenarios), "clutch": ", ".join(st.clutch_treatments)}
    return ReportData(mpc, failed, baseline, poi, poi_usable, pd.DataFrame(hv_rows), reference,
                      pd.DataFrame(fuel_rows), summary)


# --- figures -----------------------------------------------------------------------------

def _hover(df: pd.DataFrame) -> list[str]:
    return [f"{r.task_id}<br>K_Tair {r.k_tair:.1f}, K_W {r.k_w:.1f}, K_dpic {r.k_dpic:.1f}<br>"
            f"RMSE {r.rmse_c:.2f} °C, W_T {r.energy_total_kj:.0f} kJ, n {r.clutch_changes_per_min:.2f}/min"
            for r in df.itertuples()]


#: Marker tiers: on the joint front, on the own scenario's front only, on neither.
TIER_STYLE = {
    "joint": {"label": " (joint Pareto front)", "size": 9, "symbol": "diamond", "symbol3d": "diamond",
              "opacity": 1.0, "line": 1},
    "scenario": {"label": " (own scenario's front)", "size": 7, "symbol": "circle-open", "symbol3d": "circle-open",
                 "opacity": 1.0, "line": 1},
    "none": {"label": "", "size": 6, "symbol": "circle", "symbol3d": "circle", "opacity": 0.4, "line": 0},
}


def _tiers(group: pd.DataFrame):
    joint = group.pareto_joint.astype(bool)
    own = group.pareto_scenario.astype(bool) & ~joint
    for tier, mask in (("none", ~joint & ~own), ("scenario", own), ("joint", joint)):
        if mask.any():
            yield tier, group[mask]


def figure4(data: ReportData) -> list[tuple[str, go.Figure]]:
    """Figure 4 (a) 3-D and (b)-(d) projections; joint and per-scenario Pareto fronts highlighted."""
    pairs = [("b", "energy_total_kj", "rmse_c"), ("c", "clutch_changes_per_min", "energy_total_kj"),
             ("d", "clutch_changes_per_min", "rmse_c")]
    out = []
    fig = go.Figure()
    for scenario, group in data.results.groupby("scenario"):
        for tier, g in _tiers(group):
            style = TIER_STYLE[tier]
            fig.add_trace(go.Scatter3d(
                x=g.clutch_changes_per_min, y=g.energy_total_kj, z=g.rmse_c, mode="markers",
                name=f"{scenario}{style['label']}", text=_hover(g), hoverinfo="text",
                marker=dict(size=style["size"] * 0.6, color=SCENARIO_COLORS.get(scenario, "gray"),
                            symbol=style["symbol3d"], opacity=style["opacity"],
                            line=dict(width=style["line"], color="black"))))
    b = data.baseline
    fig.add_trace(go.Scatter3d(x=[b.clutch_changes_per_min], y=[b.energy_total_kj], z=[b.rmse_c],
                               mode="markers", name="baseline", marker=dict(size=7, color="black", symbol="x")))
    fig.update_layout(title="Figure 4(a): all runs in the space of the three metrics",
                      scene=dict(xaxis_title=LABELS["clutch_changes_per_min"], yaxis_title=LABELS["energy_total_kj"],
                                 zaxis_title=LABELS["rmse_c"]), height=650, template="plotly_white")
    out.append(("figure-4a", fig))
    for tag, x, y in pairs:
        fig = go.Figure()
        for scenario, group in data.results.groupby("scenario"):
            for tier, g in _tiers(group):
                style = TIER_STYLE[tier]
                fig.add_trace(go.Scatter(
                    x=g[x], y=g[y], mode="markers", text=_hover(g), hoverinfo="text",
                    name=f"{scenario}{style['label']}",
                    marker=dict(size=style["size"], color=SCENARIO_COLORS.get(scenario, "gray"),
                                symbol=style["symbol"], opacity=style["opacity"],
                                line=dict(width=style["line"], color="black"))))
        fig.add_trace(go.Scatter(x=[b[x]], y=[b[y]], mode="markers", name="baseline",
                                 marker=dict(size=12, color="black", symbol="x")))
        fig.update_layout(title=f"Figure 4({tag}): {LABELS[y]} vs {LABELS[x]}", xaxis_title=LABELS[x],
                          yaxis_title=LABELS[y], height=480, template="plotly_white")
        out.append((f"figure-4{tag}", fig))
    return out


def poi_timeseries(data: ReportData, store: StudyStore) -> list[tuple[str, go.Figure]]:
    figures = []
    for poi in TIMESERIES_POIS:
        table = data.poi_usable
        picks = table[(table.poi == poi) & table.task_id.notna()] if "task_id" in table else pd.DataFrame()
        ids = ["baseline"] + list(picks.task_id)
        frames = store.read_timeseries(ids)
        runs = {"baseline": frames[frames.task_id == "baseline"]}
        for r in picks.itertuples():
            runs[f"{r.scenario} ({r.task_id})"] = frames[frames.task_id == r.task_id]
        ref = data.summary.get("reference_c", 4.0)
        fig = timeseries_figure(runs, ref, f"POI {poi}: baseline vs clutch-only vs full "
                                           f"(cf. the paper's Figure {5 if poi == 2 else 6})")
        figures.append((f"poi-{poi}", fig))
    return figures


# --- tables ------------------------------------------------------------------------------

def table1(data: ReportData) -> pd.DataFrame:
    b = data.baseline
    return pd.DataFrame([
        {"model": "paper: baseline GT-Suite", "rmse_c": BASELINE["rmse_c"],
         "energy_total_kj": BASELINE["energy_total_kj"], "clutch_changes_per_min": 0.0},
        {"model": "ours: baseline on the acstudy plant", "rmse_c": b.rmse_c,
         "energy_total_kj": b.energy_total_kj, "clutch_changes_per_min": b.clutch_changes_per_min,
         "energy_compressor_kj": b.energy_compressor_kj, "energy_fan_kj": b.energy_fan_kj,
         "energy_drag_kj": b.energy_drag_kj}])


def table2(data: ReportData, usable: bool = False) -> pd.DataFrame:
    cols = ["poi", "scenario", "target_per_min", "candidates", "task_id", "rmse_c", "energy_total_kj",
            "clutch_changes_per_min", "energy_vs_baseline_pct", "rmse_vs_baseline_pct", "paper_rmse_c",
            "paper_energy_total_kj", "paper_clutch_changes_per_min", "paper_energy_vs_baseline_pct",
            "paper_rmse_vs_baseline_pct"]
    return (data.poi_usable if usable else data.poi).reindex(columns=cols)


def table3(data: ReportData) -> pd.DataFrame:
    cols = ["poi", "scenario", "task_id", "k_tair", "k_w", "k_dpic", "paper_k_tair", "paper_k_w", "paper_k_dpic"]
    return data.poi.reindex(columns=cols)


def _html_table(frame: pd.DataFrame) -> str:
    return frame.to_html(index=False, na_rep="–", float_format=lambda v: f"{v:.2f}", classes="t", border=0)


CSS = """body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
h1{font-size:1.6em}h2{margin-top:2em;border-bottom:1px solid #ddd}table.t{border-collapse:collapse;font-size:.85em}
table.t td,table.t th{padding:3px 8px;border-bottom:1px solid #eee;text-align:right}
.note{color:#555;font-size:.9em}.plot{margin:1em 0}"""


def render(config: ResolvedConfig, store: StudyStore, data: ReportData) -> tuple[str, dict[str, pd.DataFrame]]:
    data.summary["reference_c"] = config.plant.displacement_control.evaporator_air_reference_c
    tables = {"table1": table1(data), "table2": table2(data), "table2b_usable": table2(data, usable=True),
              "table3": table3(data),
              "pareto_hypervolume": data.hypervolume, "fuel_economy": data.fuel}
    figures = figure4(data) + poi_timeseries(data, store)
    s = data.summary
    ref = data.reference
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>acstudy report: {html.escape(config.study.name)}</title>",
             f"<style>{CSS}</style><script type='text/javascript'>{get_plotlyjs()}</script></head><body>",
             f"<h1>acstudy weight-tuning study '{html.escape(config.study.name)}'</h1>",
             "<p class='note'>Every number labelled <b>ours</b> was computed by acstudy on its own physics "
             "plant; numbers labelled <b>paper</b> are quoted from the paper (GT-Suite plant) for comparison.</p>",
             "<h2>Run summary</h2>",
             f"<p>{s['ok']} of {s['tasks']} tasks ok, {s['failed']} failed; scenarios {s['scenarios']}, clutch "
             f"{s['clutch']}; SC03 run length {s['run_length_s']:.0f} s (clutch frequency = changes / "
             f"{s['run_length_s'] / 60:.3f} min); task wall time sum {s['task_wall_time_sum_s']:.1f} s, median "
             f"{s['task_wall_time_median_s']:.3f} s; configuration hash <code>{s['config_hash']}</code>.</p>"]
    if s["runs"]:
        log = pd.DataFrame(s["runs"]).reindex(columns=["finished_at", "wall_time_s", "tasks_run", "failed", "workers", "backend"])
        parts += [f"<p>Wall time of the {len(log)} 'acstudy run' invocation(s) that produced these results: "
                  f"{log.wall_time_s.sum():.1f} s in all.</p>", _html_table(log)]
    if len(data.failed):
        parts.append(_html_table(data.failed.reindex(columns=["task_id", "error"])))
    parts += ["<h2>Table 1: baseline</h2>", _html_table(tables["table1"])]
    parts += ["<h2>Figure 4: the trade-off, clutch-only vs full</h2>",
              "<p class='note'>Diamonds: the formal Pareto front (non-dominated over RMSE, energy and clutch "
              "frequency) of both scenarios together; open circles: on their own scenario's front only. "
              "The paper could not identify either.</p>"]
    for name, fig in figures[:4]:
        parts.append(f"<div class='plot' id='{name}'>{fig.to_html(full_html=False, include_plotlyjs=False)}</div>")
    parts += [f"<h3>Pareto front and hypervolume</h3><p class='note'>Hypervolume dominated up to the reference "
              f"point RMSE {ref[0]:.1f} °C, W_T {ref[1]:.1f} kJ (our baseline), {ref[2]:.1f} clutch changes/min; "
              "larger is better.</p>", _html_table(data.hypervolume)]
    tol = config.study.poi_tolerance_per_min
    parts += ["<h2>Table 2: points of interest</h2>",
              f"<p class='note'>At each of the paper's clutch frequencies: the lowest-energy run among those within "
              f"±{tol:.2f} changes/min of it ('candidates' counts them; none means no run that close). "
              "Percentages are against the respective baseline.</p>", _html_table(tables["table2"]),
              f"<h3>Table 2b: the same rule among usable runs (RMSE within {USABLE_RMSE_FACTOR:.2f} x the baseline's)</h3>",
              "<p class='note'>The lowest-energy run at a clutch frequency is often one whose compressor stays off "
              "(no clutch changes, no cooling); this table keeps only runs that still air-condition.</p>",
              _html_table(tables["table2b_usable"]),
              "<h2>Table 3: weights of the points of interest</h2>", _html_table(tables["table3"])]
    parts.append(f"<h2>Time series of two points of interest (Table 2b's POIs {TIMESERIES_POIS[0]} and {TIMESERIES_POIS[1]})</h2>")
    for name, fig in figures[4:]:
        parts.append(f"<div class='plot' id='{name}'>{fig.to_html(full_html=False, include_plotlyjs=False)}</div>")
    parts += ["<h2>Fuel economy reading</h2>",
              "<p class='note'>The paper's reading: 9.8 L/100 km without A/C, about 1.0 L/100 km for the A/C; an A/C "
              "energy saving shrinks that 1.0 L/100 km in proportion.</p>", _html_table(data.fuel),
              "</body></html>"]
    return "\n".join(parts), tables


def figure4_page(data: ReportData) -> str:
    """The four Figure 4 views on one self-contained page, two by two."""
    cells = []
    for _, fig in figure4(data):
        fig.update_layout(height=520, margin=dict(l=50, r=20, t=50, b=40), legend=dict(font=dict(size=10)))
        cells.append(f"<div>{fig.to_html(full_html=False, include_plotlyjs=False)}</div>")
    return ("<!doctype html><html><head><meta charset='utf-8'><title>Figure 4</title>"
            f"<script type='text/javascript'>{get_plotlyjs()}</script><style>body{{margin:0;font-family:sans-serif}}"
            ".grid{display:grid;grid-template-columns:1fr 1fr;gap:4px}</style></head><body>"
            f"<div class='grid'>{''.join(cells)}</div></body></html>")


def write_report(config: ResolvedConfig, store: StudyStore) -> tuple[Path, dict[str, pd.DataFrame], ReportData]:
    data = analyse(config, store)
    text, tables = render(config, store, data)
    from study.store import atomic_write_bytes
    path = store.root / "report.html"
    atomic_write_bytes(path, text.encode())
    atomic_write_bytes(store.root / "figure4.html", figure4_page(data).encode())
    for name, frame in tables.items():
        atomic_write_bytes(store.root / f"{name}.csv", frame.to_csv(index=False).encode())
    return path, tables, data
