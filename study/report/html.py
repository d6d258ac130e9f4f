"""The study report: ``report.html`` and ``figure4.html``, both loading plotly.js from one
``plotly.min.js`` written beside them (the folder opens offline), with the same tables printed
to the terminal and written as CSV beside it (machine-readable column names; the HTML shows
each column's label and unit from :mod:`study.schema`).

Order: per preset the findings in words (who saves most at the baseline's comfort and at each
comfort budget, the held-out scoring, the paper beside it), the best energy each controller
family reaches at equal comfort (winners highlighted), the held-out scoring and Figure 4(b);
then, folded, the other Figure 4 views, the hypervolume table, the paper's points of interest
(Tables 2-3) and their time series, Table 1, the fuel-economy reading and the run summary. The
numbers come from :mod:`study.report.findings`, the tables from :mod:`study.report.tables`.
"""

from __future__ import annotations

from pathlib import Path

import jinja2
import pandas as pd
from markupsafe import Markup
import plotly.graph_objects as go
from plotly.offline import get_plotlyjs

from plant.drive_cycle import sc03
from study import families
from study.config import ResolvedConfig
from study.settings import SETPOINT_WEIGHT
from study.report.findings import USABLE_RMSE_FACTOR, PresetFindings, ReportData, held_out_scores, preset_findings
from study.report.sentences import held_out_sentences, paper_sentences, slmpc_tally, summary_sentences
from study.report.tuning import convergence_figure, convergence_table, front_figure, tuned
from study.report.figures import figure4, timeseries_figure
from study.report.tables import (POI_COLUMNS, PAPER_COLUMNS, csv_tables, equal_comfort_view, held_out_view,
                                 rate_frontier_view, table1_by_metric, table_view, winners_view)
from study.batch.files import StudyError
from study.batch.store import StudyStore

#: POIs whose time series the paper shows (Figures 5 and 6).
TIMESERIES_POIS = (2, 4)


def analyse(config: ResolvedConfig, store: StudyStore) -> ReportData:
    from study.batch.held_out import study_rows
    from study.batch.run import plan_tasks
    tasks = plan_tasks(config, store.read_samples(config.study.sampled_weights()))
    rows, held = study_rows(config, store, tasks)
    planned = [t.task_id for t in tasks + held]
    ok = rows[rows.status == "ok"].copy()
    failed = rows[rows.status != "ok"].copy()
    missing = sorted(set(planned) - set(rows.task_id))
    held_ids = {t.task_id for t in held}
    own, held_rows = ok[~ok.task_id.isin(held_ids)], ok[ok.task_id.isin(held_ids)]
    findings = {p: preset_findings(p, own, config.study) for p in config.study.presets}
    keys = list(dict.fromkeys(t.cycle for t in held))   # the held-out cycles, in plan order
    for found in findings.values():
        found.held_out = held_out_scores(found, held_rows, keys, config.cycle.name)
        found.tuned = tuned(config, store, found)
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
                   notes: list[str] | None = None, gaps: list[str] | None = None) -> list[tuple[str, go.Figure]]:
    """The time-series figures of the POIs in :data:`TIMESERIES_POIS`: the baseline beside the
    usable POI runs (Table 2b), or beside the POI runs of Table 2 where no usable run is at that
    frequency. A POI no SLMPC run reaches has no figure; ``gaps`` is told which and why.

    A trajectory that is missing, unreadable or not what its row records skips its figure (the
    other figures and every table stand: they come from the verified rows, not the trajectory
    files); the reason, naming the file, is appended to ``notes`` for the report and the terminal.
    The report does not refuse for it: 'acstudy run' finds the damaged trajectory and runs its
    task again."""
    figures = []
    if found.poi.empty or "task_id" not in found.poi:
        return figures
    rows = found.runs.set_index("task_id", drop=False)
    base_id = found.baseline.task_id
    for poi in TIMESERIES_POIS:
        usable = found.poi_usable
        picks = usable[(usable.poi == poi) & usable.task_id.notna()] if "task_id" in usable else usable
        source = "usable runs (Table 2b)"
        if picks.empty:
            picks = found.poi[(found.poi.poi == poi) & found.poi.task_id.notna()]
            source = (f"no usable run is at this frequency, so Table 2's runs, RMSE beyond "
                      f"{USABLE_RMSE_FACTOR:g} × the baseline's")
        if picks.empty:
            if gaps is not None:
                target = found.poi[found.poi.poi == poi].target_per_min
                at = f" ({target.iloc[0]:g} clutch changes a minute)" if len(target) else ""
                gaps.append(f"POI {poi}{at}: no SLMPC run of the study is within the tolerance of its "
                            "frequency, so it has no time series.")
            continue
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
        fig = timeseries_figure(runs, reference_c, f"Preset {found.preset}, POI {poi}: {shown}, {source} "
                                f"(cf. the paper's Figure {5 if poi == 2 else 6})", colors=colors)
        figures.append((f"{found.preset}-poi-{poi}", fig))
    return figures


# --- tables ------------------------------------------------------------------------------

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
    gaps: list[str] = []
    series = poi_timeseries(found, store, data.summary["reference_c"], notes, gaps)
    data.notes += notes
    ref = found.reference["whole"]
    poi = not found.poi.empty
    return {
        "name": preset,
        "equal_comfort": [(label, equal_comfort_view(found, kind))
                          for kind, label in (("whole", "whole-cycle RMSE (the paper's)"), ("settled", "settled RMSE"))],
        "rate_frontier": rate_frontier_view(found),
        "sentences": summary_sentences(found, data.summary["cycle"]),
        "tally": slmpc_tally(found),
        "held_out_sentences": held_out_sentences(found),
        "paper_sentences": paper_sentences(found),
        "winners": winners_view(found),
        "held_out": held_out_view(found),
        "figure4": [_plot(name, fig) for name, fig in figure4(found, "whole")],
        "figure4_settled": [_plot(name, fig) for name, fig in figure4(found, "settled")[1:2]],
        "reference": (f"{ref[0]:.1f}", f"{ref[1]:.1f}", f"{ref[2]:.1f}"),
        "hypervolume": table_view(found.hypervolume),
        "spread": table_view(found.spread) if not found.spread.empty else None,
        "tuned": None if not found.tuned else {
            "table": table_view(convergence_table(found.tuned)),
            "convergence": _plot(f"{preset}-tune-convergence", convergence_figure(preset, found.tuned)),
            "front": _plot(f"{preset}-tune-front", front_figure(preset, found.tuned, found))},
        "poi": table_view(found.poi.reindex(columns=POI_COLUMNS)) if poi else None,
        "poi_paper": table_view(found.poi.reindex(columns=PAPER_COLUMNS)) if poi else None,
        "poi_tolerance": f"{config.study.poi_tolerance_per_min:.2f}",
        "poi_usable": (table_view(found.poi_usable.reindex(columns=POI_COLUMNS))
                       if not found.poi_usable.empty else None),
        "table3": (table_view(found.poi.reindex(columns=["poi", "scenario", "task_id", "k_tair", "k_w", "k_dpic", "k_dsetpoint",
                                                          "paper_k_tair", "paper_k_w", "paper_k_dpic"]))
                   if poi else None),
        "notes": notes,
        "series": [_plot(name, fig) for name, fig in series],
        "series_gaps": gaps,
    }


def sampling_text(config: ResolvedConfig) -> str:
    """The sampled weight ranges and where they come from, in one line."""
    sampling = config.study.sampling
    studied = [("K_Δπc", sampling.k_dpic), ("K_Tair", sampling.k_tair), ("K_W", sampling.k_w)]
    if SETPOINT_WEIGHT in config.study.sampled_weights():
        studied.append(("full-setpoint's K_Δs", sampling.k_dsetpoint))
    ranges = ", ".join(f"{label} {r.low:g}–{r.high:g} ({r.scale})" for label, r in studied)
    labels = {"k_dpic": "K_Δπc", "k_tair": "K_Tair", "k_w": "K_W", SETPOINT_WEIGHT: "K_Δs"}
    own = "".join(f"; {r.scenario} samples its own {labels[r.weight]} {r.low:g}–{r.high:g} ({r.scale})"
                  for r in sampling.scenario_ranges)
    return (f"{sampling.n_samples} Latin Hypercube samples (seed {sampling.seed}) of {ranges}{own}, from "
            f"{config.sampling_source or 'the embedded defaults'}")


def clutch_text(config: ResolvedConfig) -> str:
    """How the study's SLMPCs decide the clutch (``clutch_treatments``, ``solver.clutch_rounding``)."""
    relaxed = ("the relaxed QP's clutch rounded with memory (sum-up rounding)"
               if config.mpc.solver.clutch_rounding == "sum-up" else
               f"the relaxed QP's clutch rounded at {config.mpc.solver.rounding_threshold:g} each step (the paper's)")
    told = {"relaxed": relaxed, "exact": "exact enumeration of the clutch patterns over the moves",
            "patterns": "a few clutch patterns priced by rollouts"}
    return "; ".join(told[t] for t in config.study.clutch_treatments)


def peers_text(config: ResolvedConfig) -> str:
    """How the rule-based peers were run (``[peers] sampling``), in one line."""
    if all(families.family(name).is_mpc for name in config.study.scenarios):
        return "none in this study"
    n = config.study.sampling.n_samples
    return {"grid+lhs": f"the thermostat's and the set-point's grids, then Latin Hypercube samples of their own "
                        f"parameters up to {n} runs each; the combined peer {n} samples",
            "grid": f"the thermostat's and the set-point's grids alone; the combined peer {n} samples",
            "lhs": f"{n} Latin Hypercube samples of each family's own parameters"}[config.study.peers.sampling]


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
    text = TEMPLATES.get_template("report.html.j2").render(
        name=config.study.name, plotly_asset=PLOTLY_ASSET, fmu=fmu,
        settled_from_s=f"{config.study.settled_from_s:.0f}", partial=partial, run=run,
        table1=table_view(table1_by_metric(tables["table1"])), cycle=s["cycle"], sampling=sampling_text(config), clutch=clutch_text(config),
        peers=peers_text(config),
        table1_note=None if config.cycle.sha256 == sc03().sha256 else (
            f"The paper's baseline ran SC03; ours ran {s['cycle']}, another drive: the columns are not "
            "comparable value for value."),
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
    for name, frame in list(tables.items()):
        if frame.empty:   # nothing to tabulate (no held-out cycles, no search): no file, not a stale one
            (store.root / f"{name}.csv").unlink(missing_ok=True)
            del tables[name]
            continue
        write_file(store.root / f"{name}.csv", frame.to_csv(index=False).encode())
    return path, tables, data
