"""The report's view of the searches a study folder holds (``acstudy tune``): each search's
front beside the study's own runs of the same family (its Latin Hypercube samples, or a peer's
grid), and the hypervolume against the number of closed loops for both, the convergence curve."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
import plotly.graph_objects as go

from study import families
from study.batch.run import peer_design
from study.batch.tune import Search, convergence, search_rows, searches
from study.report.figures import front_2d
from study.report.findings import USABLE_RMSE_FACTOR, PresetFindings, family_of
from study.schema import heading


@dataclass
class Tuned:
    search: Search
    rows: pd.DataFrame          # the search's rows, trial by trial
    curves: pd.DataFrame        # source ("tune" | "study"), closed_loops, hypervolume_share
    summary: dict


def tuned(config, store, found: PresetFindings) -> list[Tuned]:
    """The searches of ``found``'s preset with at least one row, each beside the study's own runs
    of its family (its LHS samples or grid points, in their order), the hypervolumes against the
    report's reference."""
    out = []
    if found.baseline is None:
        return out
    for search in searches(store):
        if search.preset != found.preset:
            continue
        rows = search_rows(config, store, search)
        if rows.empty:
            continue
        label = family_of(search.scenario, "relaxed" if families.family(search.scenario).is_mpc else "-")
        own = found.runs[found.runs.family == label].sort_values("sample_id", kind="stable")
        reference = found.reference[search.rmse]   # the report's, as its hypervolume table
        curves = [convergence(rows, search.objectives(), reference).assign(source="tune")]
        if len(own):
            curves.append(convergence(own, search.objectives(), reference).assign(source="study"))
        curves = pd.concat(curves, ignore_index=True)
        final = curves[curves.source == "tune"].hypervolume_share.iloc[-1]
        study_curve = curves[curves.source == "study"]
        summary = {"search": search.tag, "family": label, "runs": len(rows), "hypervolume_share": final,
                   "study_sampling": study_sampling(config, search.scenario, search.preset), "study_runs": len(study_curve),
                   "study_hypervolume_share": study_curve.hypervolume_share.iloc[-1] if len(study_curve) else np.nan,
                   "study_at_same_runs": (study_curve.hypervolume_share.iloc[min(len(rows), len(study_curve)) - 1]
                                          if len(study_curve) else np.nan)}
        out.append(Tuned(search, rows, curves, summary))
    return out


def study_sampling(config, scenario: str, preset: str) -> str:
    """How the study ran a family on ``preset``: "LHS" samples (every SLMPC), or a peer's
    :func:`study.batch.run.peer_design`: "LHS", its "grid", or its "grid and LHS"."""
    family = families.family(scenario)
    if family.is_mpc:
        return "LHS"
    return {"lhs": "LHS", "grid": "grid", "grid+lhs": "grid and LHS"}[peer_design(config, family, preset)]


def _own(item: Tuned) -> str:
    return f"{item.summary['family']}, the study's {item.summary['study_sampling']}"


def convergence_figure(preset: str, items: list[Tuned]) -> go.Figure:
    """Hypervolume share against closed loops: each search (solid) and its family's runs in the
    study (dotted)."""
    fig = go.Figure()
    for item in items:
        color = families.color(item.summary["family"])
        for source, dash in (("tune", "solid"), ("study", "dot")):
            curve = item.curves[item.curves.source == source]
            if len(curve):
                name = item.search.tag if source == "tune" else _own(item)
                fig.add_trace(go.Scatter(x=curve.closed_loops, y=curve.hypervolume_share, mode="lines", name=name,
                                         line=dict(color=color, dash=dash, width=2 if source == "tune" else 1.3)))
    fig.update_layout(title=dict(text=f"Convergence, preset {preset}",
                                 subtitle=dict(text="hypervolume share against closed loops: searches solid, the study's runs dotted")),
                      xaxis_title="closed loops", yaxis_title="hypervolume, share of box", height=420,
                      template="plotly_white", margin=dict(t=70))
    return fig


def front_figure(preset: str, items: list[Tuned], found: PresetFindings) -> go.Figure:
    """RMSE against W_T of each search's runs beside its family's runs in the study, each with its
    2-D front (the view of Figure 4(b))."""
    fig = go.Figure()
    for item in items:
        rmse, energy, _ = item.search.objectives()
        color = families.color(item.summary["family"])
        own = found.runs[found.runs.family == item.summary["family"]]
        ok = item.rows[item.rows.status == "ok"]
        for frame, name, symbol, opacity in ((own, _own(item), "circle-open", 0.5), (ok, item.search.tag, "diamond", 0.9)):
            fig.add_trace(go.Scatter(x=frame[energy], y=frame[rmse], mode="markers", name=name, text=list(frame.task_id),
                                     marker=dict(color=color, symbol=symbol, size=7, opacity=opacity)))
            front = front_2d(frame, energy, rmse)
            fig.add_trace(go.Scatter(x=front[:, 0], y=front[:, 1], mode="lines", line_shape="hv", showlegend=False,
                                     hoverinfo="skip", line=dict(color=color, width=1, dash="solid" if symbol == "diamond" else "dot")))
    b, rmse = found.baseline, items[0].search.objectives()[0]
    fig.add_trace(go.Scatter(x=[b.energy_total_kj], y=[b[rmse]], mode="markers", name="baseline",
                             marker=dict(size=12, color=families.color("baseline"), symbol="x")))
    fig.update_yaxes(range=[0.0, USABLE_RMSE_FACTOR * float(b[rmse]) + 1.0])   # the usable region, as Figure 4
    fig.update_layout(title=dict(text=f"Tuned fronts, preset {preset}", subtitle=dict(
        text=f"{heading(rmse)} vs {heading('energy_total_kj')}: searches (diamonds) beside the study's runs")),
        xaxis_title=heading("energy_total_kj"), yaxis_title=heading(rmse), height=480,
        template="plotly_white", margin=dict(t=70))
    return fig


def convergence_table(items: list[Tuned]) -> pd.DataFrame:
    return pd.DataFrame([item.summary for item in items])


def curves_table(items: list[Tuned]) -> pd.DataFrame:
    """Every convergence curve, long form (tune_convergence.csv)."""
    frames = [item.curves.assign(search=item.search.tag, family=item.summary["family"]) for item in items]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
