"""The study report: ``report.html`` and ``figure4.html``, both loading plotly.js from one
``plotly.min.js`` written beside them (the folder opens offline), with the same tables printed
to the terminal and written as CSV beside it (machine-readable column names; the HTML shows
each column's label and unit from :mod:`study.schema`).

Order: the findings in a paragraph; the best energy each controller family reaches at equal
comfort; the run summary (and what is missing while a study is partial); Table 1 (each preset's
baseline beside the paper's); per preset the Figure 4 views with every family and the formal
Pareto fronts, the hypervolume table, the paper's points of interest (Tables 2-3) and their time
series; the fuel-economy reading. The numbers come from :mod:`study.report.findings`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import jinja2
import pandas as pd
from markupsafe import Markup
import plotly.graph_objects as go
from plotly.offline import get_plotlyjs

from study import families
from study.config import ResolvedConfig
from study.report.findings import (COMFORT_BUDGETS_K, RMSE_KINDS, USABLE_RMSE_FACTOR,
                            PresetFindings, preset_findings, summary_sentences)
from study.paper import BASELINE, fuel_with_ac_l_per_100km
from study.report.figures import figure4, timeseries_figure
from study.schema import column, heading
from study.batch.files import StudyError
from study.batch.store import StudyStore

#: POIs whose time series the paper shows (Figures 5 and 6).
TIMESERIES_POIS = (2, 4)


@dataclass
class ReportData:
    findings: dict[str, PresetFindings]
    failed: pd.DataFrame
    missing: list[str]
    summary: dict
    notes: list[str] = field(default_factory=list)   # what the report left out, and why


def analyse(config: ResolvedConfig, store: StudyStore) -> ReportData:
    from study.batch.run import plan_tasks
    planned = [t.task_id for t in plan_tasks(config, store.read_samples())]
    rows = store.verified_results(config.hash(), planned)
    ok = rows[rows.status == "ok"].copy()
    failed = rows[rows.status != "ok"].copy()
    missing = sorted(set(planned) - set(rows.task_id))
    findings = {p: preset_findings(p, ok, config.study) for p in config.study.presets}
    wall = rows["task_wall_time_s"]
    summary = {"tasks": len(planned), "rows": len(rows), "ok": len(ok), "failed": len(failed),
               "runs": store.run_log.read(), "task_wall_time_sum_s": float(wall.sum()),
               "task_wall_time_median_s": float(wall.median()), "config_hash": config.hash(),
               "run_length_s": config.run_length_s(), "cycle": config.cycle.name,
               "cycle_sha256": config.cycle.sha256, "scenarios": ", ".join(config.study.scenarios),
               "clutch": ", ".join(config.study.clutch_treatments),
               "reference_c": config.plant.displacement_control.evaporator_air_reference_c}
    return ReportData(findings, failed, missing, summary)


# --- figures ---------------------------------------------------------------------------

def poi_timeseries(found: PresetFindings, store: StudyStore, reference_c: float,
                   notes: list[str] | None = None) -> list[tuple[str, go.Figure]]:
    """The time-series figures of the POIs in :data:`TIMESERIES_POIS`.

    A trajectory that is missing, unreadable or not what its row records skips its figure (the
    other figures and every table stand: they come from the verified rows, not the trajectory
    files); the reason, naming the file, is appended to ``notes`` for the report and the terminal.
    The report does not refuse for it: 'acstudy run' finds the damaged trajectory and runs its
    task again."""
    figures = []
    table = found.poi_usable
    if table.empty or "task_id" not in table:
        return figures
    rows = found.runs.set_index("task_id", drop=False)
    base_id = found.baseline.task_id
    for poi in TIMESERIES_POIS:
        picks = table[(table.poi == poi) & table.task_id.notna()]
        try:
            runs = {"baseline": store.read_trajectory(rows.loc[base_id])}
            colors = {"baseline": families.color("baseline")}
            for r in picks.itertuples():
                label = f"{r.scenario} ({r.task_id})"
                runs[label] = store.read_trajectory(rows.loc[r.task_id])
                colors[label] = families.color(r.scenario)
        except StudyError as exc:
            if notes is not None:
                notes.append(f"time series of POI {poi}, preset {found.preset}, left out: {exc}; "
                             "'acstudy run' runs its task again")
            continue
        shown = " vs ".join(["baseline"] + sorted(set(picks.scenario)))
        fig = timeseries_figure(runs, reference_c, f"Preset {found.preset}, POI {poi}: {shown} "
                                f"(cf. the paper's Figure {5 if poi == 2 else 6})", colors=colors)
        figures.append((f"{found.preset}-poi-{poi}", fig))
    return figures


# --- tables ------------------------------------------------------------------------------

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
            row = t[(t.family == family) & (t.budget_k == budget)]
            if len(row) and pd.notna(row.iloc[0].get("energy_total_kj")):
                r = row.iloc[0]
                cells[f"≤ {r.rmse_limit_c:.2f} °C (+{budget:g})"] = (
                    f"{r.energy_total_kj:.1f} kJ ({-r.saving_pct + 0.0:+.1f} %) at {r.clutch_changes_per_min:.2f}/min")
            else:
                cells[f"≤ {float(found.baseline[RMSE_KINDS[kind]]) + budget:.2f} °C (+{budget:g})"] = "none"
        out[family] = cells
    return pd.DataFrame(out).T.rename_axis("family").reset_index()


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
            "table3": stack(lambda f: f.poi.reindex(columns=["poi", "scenario", "task_id", "k_tair", "k_w", "k_dpic",
                                                             "paper_k_tair", "paper_k_w", "paper_k_dpic"])),
            "pareto_hypervolume": stack(lambda f: f.hypervolume),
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


#: The report's templates (autoescaped HTML, Jinja2), beside this module.
TEMPLATES = jinja2.Environment(loader=jinja2.PackageLoader("study.report", "templates"),
                               autoescape=jinja2.select_autoescape(default=True, default_for_string=True),
                               undefined=jinja2.StrictUndefined, keep_trailing_newline=True)
#: plotly.js, written once beside the HTML pages, which load it by a relative path (offline).
PLOTLY_ASSET = "plotly.min.js"
PLOT_CONFIG = {"responsive": True}


def _plot(name: str, fig: go.Figure) -> dict:
    return {"name": name, "html": Markup(fig.to_html(full_html=False, include_plotlyjs=False, config=PLOT_CONFIG))}


def _preset_section(config: ResolvedConfig, store: StudyStore, data: ReportData, preset: str,
                    found: PresetFindings) -> dict:
    """What the template shows of one preset: its tables, figures and notes."""
    notes: list[str] = []
    series = poi_timeseries(found, store, data.summary["reference_c"], notes)
    data.notes += notes
    ref = found.reference["whole"]
    poi = not found.poi.empty
    return {
        "name": preset,
        "equal_comfort": [(label, table_view(equal_comfort_wide(found, kind)))
                          for kind, label in (("whole", "whole-cycle RMSE (the paper's)"), ("settled", "settled RMSE"))],
        "figure4": [_plot(name, fig) for name, fig in figure4(found, "whole")],
        "figure4_settled": [_plot(name, fig) for name, fig in figure4(found, "settled")[1:2]],
        "reference": (f"{ref[0]:.1f}", f"{ref[1]:.1f}", f"{ref[2]:.1f}"),
        "hypervolume": table_view(found.hypervolume),
        "poi": table_view(found.poi.reindex(columns=POI_COLUMNS)) if poi else None,
        "poi_paper": table_view(found.poi.reindex(columns=PAPER_COLUMNS)) if poi else None,
        "poi_tolerance": f"{config.study.poi_tolerance_per_min:.2f}",
        "poi_usable": (table_view(found.poi_usable.reindex(columns=POI_COLUMNS))
                       if not found.poi_usable.empty else None),
        "table3": (table_view(found.poi.reindex(columns=["poi", "scenario", "task_id", "k_tair", "k_w", "k_dpic",
                                                          "paper_k_tair", "paper_k_w", "paper_k_dpic"]))
                   if poi else None),
        "notes": notes,
        "series": [_plot(name, fig) for name, fig in series],
    }


def render(config: ResolvedConfig, store: StudyStore, data: ReportData) -> tuple[str, dict[str, pd.DataFrame]]:
    """report.html's text (templates/report.html.j2) and the tables written as CSV."""
    tables = csv_tables(data)
    s = data.summary
    source = config.plant_source
    fmu = None if source is None else {"model_identifier": source.model_identifier, "guid": source.guid,
                                       "sha256": source.sha256[:16], "map": str(source.plant_map.path),
                                       "preset": config.preset}
    partial = None
    if data.missing or len(data.failed):
        partial = {"missing": len(data.missing), "tasks": s["tasks"], "failed": len(data.failed),
                   "shown": ", ".join(data.missing[:8]) + (" …" if len(data.missing) > 8 else "")}
    run = {"ok": s["ok"], "failed": s["failed"], "missing": len(data.missing), "tasks": s["tasks"],
           "presets": ", ".join(config.study.presets), "scenarios": s["scenarios"], "clutch": s["clutch"],
           "cycle": s["cycle"], "cycle_sha256": s["cycle_sha256"], "run_length": f"{s['run_length_s']:.0f}",
           "run_minutes": f"{s['run_length_s'] / 60:.3f}", "wall_sum": f"{s['task_wall_time_sum_s']:.1f}",
           "wall_median": f"{s['task_wall_time_median_s']:.3f}", "config_hash": s["config_hash"], "log": None,
           "failed_table": table_view(data.failed.reindex(columns=["task_id", "error"])) if len(data.failed) else None}
    if s["runs"]:
        log = pd.DataFrame(s["runs"]).reindex(columns=["finished_at", "wall_time_s", "tasks_run", "failed", "workers", "backend"])
        run.update(log=table_view(log), log_count=len(log), log_wall=f"{log.wall_time_s.sum():.1f}")
    findings = []
    for found in data.findings.values():
        head, *rest = summary_sentences(found, s["cycle"])
        findings.append((head, rest))
    text = TEMPLATES.get_template("report.html.j2").render(
        name=config.study.name, plotly_asset=PLOTLY_ASSET, findings=findings, fmu=fmu,
        settled_from_s=f"{config.study.settled_from_s:.0f}", partial=partial, run=run,
        table1=table_view(table1_by_metric(tables["table1"])),
        presets=[_preset_section(config, store, data, preset, found)
                 for preset, found in data.findings.items() if found.baseline is not None],
        usable_factor=f"{USABLE_RMSE_FACTOR:.2f}", timeseries_pois=TIMESERIES_POIS,
        fuel=table_view(tables["fuel_economy"]))
    return text, tables


def figure4_page(data: ReportData) -> str:
    """The four Figure 4 views of the first preset on one page, two by two (legends below the
    plots, so each half of the page is plot)."""
    found = next((f for f in data.findings.values() if f.baseline is not None), None)
    cells = []
    for _, fig in (figure4(found) if found is not None else []):
        fig.update_layout(height=620, margin=dict(l=60, r=20, t=70, b=40),
                          legend=dict(orientation="h", yanchor="top", y=-0.14, x=0, traceorder="normal", font=dict(size=11)))
        cells.append(Markup(fig.to_html(full_html=False, include_plotlyjs=False, config=PLOT_CONFIG)))
    return TEMPLATES.get_template("figure4.html.j2").render(plotly_asset=PLOTLY_ASSET, figures=cells)


def write_report(config: ResolvedConfig, store: StudyStore) -> tuple[Path, dict[str, pd.DataFrame], ReportData]:
    store.require_study()
    store.check_identity(config)  # the report describes this configuration's results only
    data = analyse(config, store)
    text, tables = render(config, store, data)
    from study.batch.files import write_file
    path = store.root / "report.html"
    write_file(path, text.encode())
    write_file(store.root / "figure4.html", figure4_page(data).encode())
    write_file(store.root / PLOTLY_ASSET, get_plotlyjs().encode())
    for name, frame in tables.items():
        write_file(store.root / f"{name}.csv", frame.to_csv(index=False).encode())
    return path, tables, data
