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

import html
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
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


def _html_table(frame: pd.DataFrame) -> str:
    """A table whose headings (label [unit]) and number formats come from :mod:`study.schema`;
    task ids and names never wrap (a task id over three lines is unreadable)."""
    esc = html.escape
    names = [str(n) for n in frame.columns]
    head = "".join(f"<th>{esc(heading(n))}</th>" for n in names)
    body = []
    for values in frame.itertuples(index=False):
        cells = "".join(f"<td class='{NO_WRAP.get(n, '')}'>{esc(_cell(n, v))}</td>" for n, v in zip(names, values))
        body.append(f"<tr>{cells}</tr>")
    return f"<table class='t'><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


CSS = """body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
h1{font-size:1.6em}h2{margin-top:2em;border-bottom:1px solid #ddd}table.t{border-collapse:collapse;font-size:.85em;margin:.5em 0}
table.t td,table.t th{padding:3px 8px;border-bottom:1px solid #eee;text-align:right;vertical-align:top}
table.t th{font-weight:600;vertical-align:bottom}table.t td:first-child,table.t th:first-child{text-align:left}
table.t td.id,table.t td.name{white-space:nowrap}table.t td.id{font-family:ui-monospace,monospace;font-size:.9em;text-align:left}
.note{color:#555;font-size:.9em}.plot{margin:1em 0}.summary{font-size:1.05em;line-height:1.5}
.warn{background:#fff4e0;border-left:4px solid #e6a23c;padding:.5em 1em}"""
#: plotly.js, written once beside the HTML pages, which load it by a relative path (offline).
PLOTLY_ASSET = "plotly.min.js"
PLOTLY_SCRIPT = f"<script src='{PLOTLY_ASSET}'></script>"
PLOT_CONFIG = {"responsive": True}


def _plot(name: str, fig: go.Figure) -> str:
    return (f"<div class='plot' id='{name}'>"
            f"{fig.to_html(full_html=False, include_plotlyjs=False, config=PLOT_CONFIG)}</div>")


def render(config: ResolvedConfig, store: StudyStore, data: ReportData) -> tuple[str, dict[str, pd.DataFrame]]:
    tables = csv_tables(data)
    s = data.summary
    esc = html.escape
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>acstudy report: {esc(config.study.name)}</title>",
             f"<style>{CSS}</style>{PLOTLY_SCRIPT}</head><body>",
             f"<h1>acstudy study '{esc(config.study.name)}': SLMPC beside its rule-based peers</h1>",
             "<h2>Findings</h2><div class='summary'>"]
    for found in data.findings.values():
        head, *rest = summary_sentences(found, s["cycle"])
        parts.append(f"<p>{esc(head)}</p><ul>" + "".join(f"<li>{esc(t)}</li>" for t in rest) + "</ul>")
    source = config.plant_source
    plant_text = ("its own physics plant" if source is None else
                  f"the FMU plant {esc(source.model_identifier)} (GUID {esc(source.guid)}, file sha256 "
                  f"<code>{source.sha256[:16]}</code>, map {esc(source.plant_map.path)}), its controllers "
                  f"calibrated by preset {esc(config.preset)}")
    parts.append("</div><p class='note'>Every number labelled <b>ours</b> was computed by acstudy on "
                 f"{plant_text}; numbers labelled <b>paper</b> are quoted from the paper (GT-Suite plant, SC03). "
                 "Settled RMSE: every 1-s sample from "
                 f"{config.study.settled_from_s:.0f} s on (a fixed time; the first minute is the pull-down from the "
                 "soaked cabin, the same for every controller).</p>")
    if data.missing or len(data.failed):
        parts.append(f"<p class='warn'>Partial study: {len(data.missing)} of {s['tasks']} planned tasks have not run "
                     f"({esc(', '.join(data.missing[:8]))}{' …' if len(data.missing) > 8 else ''}) and "
                     f"{len(data.failed)} failed. Run 'acstudy run' to complete it ('acstudy run --retry-failed' runs the failed ones again).</p>")
    for preset, found in data.findings.items():
        if found.baseline is None:
            continue
        parts.append(f"<h2>Best energy at equal comfort, preset {esc(preset)}</h2>"
                     "<p class='note'>For each comfort budget (the baseline's RMSE plus 0 … 1 K): the lowest W_T each "
                     "controller family reaches within it, its change against the baseline and its clutch "
                     "frequency.</p>")
        for kind, label in (("whole", "whole-cycle RMSE (the paper's)"), ("settled", "settled RMSE")):
            parts += [f"<h3>{label}</h3>", _html_table(equal_comfort_wide(found, kind))]
    parts += ["<h2>Run summary</h2>",
              f"<p>{s['ok']} tasks ok, {s['failed']} failed, {len(data.missing)} not run, of {s['tasks']} planned; "
              f"presets {esc(', '.join(config.study.presets))}; scenarios {esc(s['scenarios'])}; clutch {esc(s['clutch'])}; "
              f"cycle {esc(s['cycle'])} (content hash <code>{s['cycle_sha256']}</code>), run length "
              f"{s['run_length_s']:.0f} s (clutch frequency = changes / {s['run_length_s'] / 60:.3f} min); task "
              f"wall time sum {s['task_wall_time_sum_s']:.1f} s, median {s['task_wall_time_median_s']:.3f} s; "
              f"configuration hash <code>{s['config_hash']}</code>.</p>"]
    if s["runs"]:
        log = pd.DataFrame(s["runs"]).reindex(columns=["finished_at", "wall_time_s", "tasks_run", "failed", "workers", "backend"])
        parts += [f"<p>Wall time of the {len(log)} 'acstudy run' invocation(s) that produced these results: "
                  f"{log.wall_time_s.sum():.1f} s in all.</p>", _html_table(log)]
    if len(data.failed):
        parts.append(_html_table(data.failed.reindex(columns=["task_id", "error"])))
    parts += ["<h2>Table 1: baselines</h2>", _html_table(table1_by_metric(tables["table1"]))]
    for preset, found in data.findings.items():
        if found.baseline is None:
            continue
        parts += [f"<h2>Figure 4, preset {esc(preset)}: the trade-off, every controller family</h2>",
                  "<p class='note'>Diamonds: the formal Pareto front (non-dominated over RMSE, energy and clutch "
                  "frequency) of all families together; open circles: on their own family's front only; the paper "
                  "could not identify either. Views with an RMSE axis open zoomed on the usable region "
                  f"(up to {USABLE_RMSE_FACTOR:.2f} × the baseline's RMSE + 1 K); drag or double-click to see the rest.</p>"]
        parts += [_plot(name, fig) for name, fig in figure4(found, "whole")]
        parts += ["<h3>The same trade-off over the settled RMSE</h3>"]
        parts += [_plot(name, fig) for name, fig in figure4(found, "settled")[1:2]]
        ref = found.reference["whole"]
        parts += [f"<h3>Pareto front and hypervolume, preset {esc(preset)}</h3><p class='note'>Hypervolume as a share "
                  f"of the box from the origin to the reference point RMSE {ref[0]:.1f} °C, W_T {ref[1]:.1f} kJ (the "
                  f"baseline's), {ref[2]:.1f} clutch changes/min; larger is better. 'front points' counts distinct "
                  "outcomes.</p>",
                  _html_table(found.hypervolume)]
        if not found.poi.empty:
            tol = config.study.poi_tolerance_per_min
            parts += [f"<h2>Table 2 from the study's samples, preset {esc(preset)}: points of interest</h2>",
                      f"<p class='note'>At each of the paper's clutch frequencies: the lowest-energy SLMPC run among "
                      f"the study's samples within ±{tol:.2f} changes/min of it, as the paper picked its POIs. Ours "
                      "first, the paper's below. (<code>acstudy table2</code> instead replays the paper's Table 3 "
                      "weights on this plant.)</p>",
                      _html_table(found.poi.reindex(columns=POI_COLUMNS)),
                      "<p class='note'>The paper's Table 2 (GT-Suite plant):</p>",
                      _html_table(found.poi.reindex(columns=PAPER_COLUMNS))]
        if not found.poi_usable.empty:
            parts += [f"<h3>Table 2b: the same rule among usable runs (RMSE within {USABLE_RMSE_FACTOR:.2f} × the "
                      "baseline's)</h3>", _html_table(found.poi_usable.reindex(columns=POI_COLUMNS))]
        if not found.poi.empty:
            parts += ["<h3>Table 3: weights of the points of interest</h3>",
                      _html_table(found.poi.reindex(columns=["poi", "scenario", "task_id", "k_tair", "k_w", "k_dpic",
                                                             "paper_k_tair", "paper_k_w", "paper_k_dpic"]))]
        notes = []
        series = poi_timeseries(found, store, s["reference_c"], notes)
        data.notes += notes
        parts += [f"<p class='warn'>{esc(note)}</p>" for note in notes]
        if series:
            parts.append(f"<h2>Time series of Table 2b's POIs {TIMESERIES_POIS[0]} and {TIMESERIES_POIS[1]}, preset "
                         f"{esc(preset)}</h2>")
            parts += [_plot(name, fig) for name, fig in series]
    parts += ["<h2>Fuel economy reading</h2>",
              "<p class='note'>The paper's reading: 9.8 L/100 km without A/C, about 1.0 L/100 km for the A/C; an A/C "
              "energy saving shrinks that 1.0 L/100 km in proportion.</p>", _html_table(tables["fuel_economy"]),
              "</body></html>"]
    return "\n".join(parts), tables


def figure4_page(data: ReportData) -> str:
    """The four Figure 4 views of the first preset on one page, two by two (legends below the
    plots, so each half of the page is plot)."""
    found = next((f for f in data.findings.values() if f.baseline is not None), None)
    cells = []
    for _, fig in (figure4(found) if found is not None else []):
        fig.update_layout(height=620, margin=dict(l=60, r=20, t=70, b=40),
                          legend=dict(orientation="h", yanchor="top", y=-0.14, x=0, traceorder="normal", font=dict(size=11)))
        cells.append(f"<div>{fig.to_html(full_html=False, include_plotlyjs=False, config=PLOT_CONFIG)}</div>")
    return ("<!doctype html><html><head><meta charset='utf-8'><title>Figure 4</title>"
            f"{PLOTLY_SCRIPT}<style>body{{margin:0;font-family:sans-serif}}"
            ".grid{display:grid;grid-template-columns:minmax(0,1fr) minmax(0,1fr);gap:4px}</style></head><body>"
            f"<div class='grid'>{''.join(cells)}</div></body></html>")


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
