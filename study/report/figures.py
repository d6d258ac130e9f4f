"""Plotly figures: trajectories (the paper's Figures 5-6 style) and the trade-off (Figure 4).

Every figure colours a controller family the same way (:func:`study.families.color`) and names every
line style and marker shape in its legend.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from study import families
from study.report.findings import USABLE_RMSE_FACTOR, PresetFindings, non_dominated, objectives
from study.schema import heading

#: Colour of legend entries that explain a line style or marker shape, not a family.
KEY_COLOR = "#666666"

PANELS = ("Vehicle speed [m/s]", "Evaporator air out [°C]",
          "Pressures [kPa]: p_c solid, p_e dotted", "Clutch π_c [-]",
          "Fan N̂ solid, AGS X dotted [-]", "Power W_total [kW]")
#: Shown below the others when a run moved the displacement set-point (full-setpoint).
SETPOINT_PANEL = "Displacement set-point offset [K]"
PALETTE = ["#444444", "#1f77b4", "#d62728", "#2ca02c", "#9467bd"]
#: Legend entries of the two line styles shared by the pressure and fan/AGS panels.
LINE_STYLES = (("solid", "solid: p_c, fan N̂"), ("dot", "dotted: p_e, AGS X"))
TIMESERIES_HEIGHT_PX = 1250


def _legend_key(name: str, **style) -> go.Scatter:
    """A legend-only entry (no data) explaining a line style or marker shape."""
    return go.Scatter(x=[None], y=[None], name=name, hoverinfo="skip", **style)


def timeseries_figure(runs: dict[str, pd.DataFrame], reference_c: float, title: str,
                      colors: dict[str, str] | None = None) -> go.Figure:
    """One column of stacked panels comparing named runs (label -> trajectory frame); ``colors``
    maps a label to its colour (default: the family colour of a label that names a family, else
    a fixed palette in order)."""
    offsets = any("setpoint_offset_command_k" in df and (df["setpoint_offset_command_k"] != 0).any()
                  for df in runs.values())
    panels = PANELS + ((SETPOINT_PANEL,) if offsets else ())
    fig = make_subplots(rows=len(panels), cols=1, shared_xaxes=True, vertical_spacing=0.035,
                        subplot_titles=panels)
    first = next(iter(runs.values()))
    fig.add_trace(go.Scatter(x=first["time_s"], y=first["vehicle_speed_mps"], name="vehicle speed",
                             showlegend=False, line=dict(color="#888888", width=1.2)), 1, 1)
    for i, (label, df) in enumerate(runs.items()):
        color = (colors or {}).get(label, families.color(label) or PALETTE[i % len(PALETTE)])
        t = df["time_s"]
        common = dict(legendgroup=label, line=dict(color=color, width=1.3))
        dotted = dict(legendgroup=label, showlegend=False, line=dict(color=color, width=1.3, dash="dot"))
        fig.add_trace(go.Scatter(x=t, y=df["evaporator_air_out_c"], name=label, **common), 2, 1)
        fig.add_trace(go.Scatter(x=t, y=df["condenser_pressure_kpa"], name=f"{label} p_c",
                                 showlegend=False, **common), 3, 1)
        fig.add_trace(go.Scatter(x=t, y=df["evaporator_pressure_kpa"], name=f"{label} p_e", **dotted), 3, 1)
        fig.add_trace(go.Scatter(x=t, y=df["clutch_command"], name=f"{label} π_c",
                                 showlegend=False, line_shape="hv", **common), 4, 1)
        fig.add_trace(go.Scatter(x=t, y=df["fan_speed_command"], name=f"{label} N̂",
                                 showlegend=False, **common), 5, 1)
        fig.add_trace(go.Scatter(x=t, y=df["ags_command"], name=f"{label} X", **dotted), 5, 1)
        fig.add_trace(go.Scatter(x=t, y=df["total_power_w"] / 1000.0, name=f"{label} W_total",
                                 showlegend=False, **common), 6, 1)
        if offsets and "setpoint_offset_command_k" in df:
            fig.add_trace(go.Scatter(x=t, y=df["setpoint_offset_command_k"], name=f"{label} offset",
                                     showlegend=False, **common), 7, 1)
    fig.add_trace(go.Scatter(x=first["time_s"], y=[reference_c] * len(first), name="T_ref",
                             line=dict(color="black", dash="dash", width=1)), 2, 1)
    for dash, name in LINE_STYLES:
        fig.add_trace(_legend_key(name, mode="lines", line=dict(color=KEY_COLOR, width=1.3, dash=dash)), 3, 1)
    fig.update_yaxes(range=[-0.05, 1.05], tickvals=[0, 1], ticktext=["0 off", "1 on"], row=4, col=1)
    fig.update_yaxes(range=[-0.05, 1.05], tickvals=[0, 0.5, 1], row=5, col=1)
    fig.update_xaxes(title_text="time [s]", row=len(panels), col=1)
    # The legend sits above the first panel's title (y > 1 + that title's height / plot height)
    # and below the figure title, in the top margin.
    height = round(TIMESERIES_HEIGHT_PX * len(panels) / len(PANELS))
    fig.update_layout(title=dict(text=title, y=0.995, yanchor="top"), height=height,
                      template="plotly_white", margin=dict(t=120, b=60),
                      legend=dict(orientation="h", yanchor="bottom", y=1.035, x=0, xanchor="left"))
    return fig


def standalone_html(fig: go.Figure) -> str:
    """Self-contained HTML page of ``fig`` (plotly.js embedded, opens offline)."""
    return fig.to_html(include_plotlyjs=True, full_html=True, config={"responsive": True})


# --- Figure 4 ----------------------------------------------------------------------------

#: Marker tiers: on the joint front, on the own family's front only, on neither.
TIER_STYLE = {
    "joint": {"label": "on the joint front (all families)", "size": 9, "symbol": "diamond",
              "opacity": 1.0, "line": 1},
    "family": {"label": "on its own family's front only", "size": 8, "symbol": "circle-open",
               "opacity": 1.0, "line": 2},
    "none": {"label": "on neither front (faded)", "size": 6, "symbol": "circle", "opacity": 0.35,
             "line": 0},
}
HOVER_PARAMETERS = ("k_tair", "k_w", "k_dpic", "k_dsetpoint", "upper_band_k", "lower_band_k", "centre_offset_k", "setpoint_offset_k")


def _hover(df: pd.DataFrame) -> list[str]:
    # Column lists, not itertuples: iterating the rows' Arrow-backed columns one value at a time
    # was most of the report's Figure 4 time.
    params = {heading(k): df[k].tolist() for k in HOVER_PARAMETERS if k in df.columns}
    task, rmse, settled, energy, clutch = (df[c].tolist() for c in (
        "task_id", "rmse_c", "rmse_settled_c", "energy_total_kj", "clutch_changes_per_min"))
    out = []
    for i in range(len(task)):
        shown = ", ".join(f"{name} {values[i]:.2f}" for name, values in params.items() if pd.notna(values[i]))
        out.append(f"{task[i]}<br>{shown}<br>RMSE {rmse[i]:.2f} °C (settled {settled[i]:.2f}), "
                   f"W_T {energy[i]:.0f} kJ, n_Δπc {clutch[i]:.2f}/min")
    return out


def _tiers(group: pd.DataFrame, kind: str):
    joint = group[f"pareto_joint_{kind}"].astype(bool)
    own = group[f"pareto_family_{kind}"].astype(bool) & ~joint
    for tier, mask in (("none", ~joint & ~own), ("family", own), ("joint", joint)):
        if mask.any():
            yield tier, group[mask]


def _families(runs: pd.DataFrame):
    for family in families.labels():
        group = runs[runs.family == family]
        if len(group) and family != "baseline":
            yield family, group


def front_2d(frame: pd.DataFrame, x: str, y: str) -> np.ndarray:
    """The distinct non-dominated points of ``frame`` in the (x, y) plane (both minimised),
    sorted by x: the 2-D front of a projection, which the 3-D front projected to 2-D is not."""
    pts = frame[[x, y]].to_numpy(dtype=float)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        return pts
    return np.unique(pts[non_dominated(pts)], axis=0)  # np.unique sorts by x, then y


def _family_keys(present, *, scatter=go.Scatter, **size) -> list:
    """Legend entries: one per family (its colour) and one per marker tier (grey)."""
    keys = [scatter(x=[None], y=[None], **({"z": [None]} if scatter is go.Scatter3d else {}),
                    mode="markers", name=family, legendgroup=family, hoverinfo="skip",
                    marker=dict(color=families.color(family), symbol="circle", size=size.get("size", 10)))
            for family in present]
    for style in TIER_STYLE.values():
        keys.append(scatter(x=[None], y=[None], **({"z": [None]} if scatter is go.Scatter3d else {}),
                            mode="markers", name=style["label"], legendgroup="marker shapes",
                            hoverinfo="skip",
                            marker=dict(color=KEY_COLOR, symbol=style["symbol"], size=size.get("size", 10),
                                        opacity=max(style["opacity"], 0.6),
                                        line=dict(width=style["line"], color=KEY_COLOR))))
    return keys


def _usable_range(values: pd.Series, pad_fraction: float = 0.04) -> list[float]:
    low, high = float(values.min()), float(values.max())
    pad = pad_fraction * (high - low) if high > low else 1.0
    return [low - pad, high + pad]


def figure4(found: PresetFindings, kind: str = "whole") -> list[tuple[str, go.Figure]]:
    """Figure 4 (a) 3-D and (b)-(d) projections over the ``kind`` RMSE, every family, fronts.

    Markers: diamonds on the joint 3-objective front, open circles on the own family's front
    only. Each 2-D view also draws the 2-D fronts of its projected points: the joint one as a
    black step line, each family's as a thin dotted step line in its colour."""
    rmse, energy, clutch = objectives(kind)
    pairs = [("b", energy, rmse), ("c", clutch, energy), ("d", clutch, rmse)]
    runs, b = found.runs, found.baseline
    present = [family for family, _ in _families(runs)]
    out = []
    fig = go.Figure()
    for family, group in _families(runs):
        color = families.color(family)
        for tier, g in _tiers(group, kind):
            style = TIER_STYLE[tier]
            # Scatter3d draws an open symbol in marker.color: it must be the family's colour.
            fig.add_trace(go.Scatter3d(
                x=g[clutch], y=g[energy], z=g[rmse], mode="markers", name=f"{family}, {style['label']}",
                legendgroup=family, showlegend=False, text=_hover(g), hoverinfo="text",
                marker=dict(size=style["size"] * 0.6, color=color, symbol=style["symbol"],
                            opacity=style["opacity"], line=dict(width=style["line"], color=color))))
    fig.add_traces(_family_keys(present, scatter=go.Scatter3d, size=6))
    # A 3-D 'x' marker renders as an empty box: a solid diamond, labelled, marks the baseline.
    fig.add_trace(go.Scatter3d(x=[b[clutch]], y=[b[energy]], z=[b[rmse]], mode="markers+text", name="baseline",
                               text=["baseline"], textposition="top center", hoverinfo="name",
                               marker=dict(size=8, color=families.color("baseline"), symbol="diamond",
                                           line=dict(width=2, color="white"))))
    over = "" if kind == "whole" else ", over the settled RMSE"
    fig.update_layout(title=dict(text=f"Figure 4(a), preset {found.preset}{over}",
                                 subtitle=dict(text="every run in the space of the three metrics")),
                      scene=dict(xaxis_title=heading(clutch), yaxis_title=heading(energy), zaxis_title=heading(rmse),
                                 camera=dict(eye=dict(x=1.6, y=1.6, z=0.95))),
                      height=680, margin=dict(l=0, r=0, t=70, b=10), template="plotly_white")
    out.append((f"{found.preset}-figure-4a-{kind}", fig))
    for tag, x, y in pairs:
        fig = go.Figure()
        for family, group in _families(runs):
            color = families.color(family)
            for tier, g in _tiers(group, kind):
                style = TIER_STYLE[tier]
                fig.add_trace(go.Scatter(
                    x=g[x], y=g[y], mode="markers", text=_hover(g), hoverinfo="text", legendgroup=family,
                    name=f"{family}, {style['label']}", showlegend=False,
                    marker=dict(size=style["size"], color=color, symbol=style["symbol"],
                                opacity=style["opacity"], line=dict(width=style["line"], color=color))))
            front = front_2d(group, x, y)
            fig.add_trace(go.Scatter(x=front[:, 0], y=front[:, 1], mode="lines", line_shape="hv",
                                     name=f"{family}, 2-D front", legendgroup=family, showlegend=False,
                                     hoverinfo="skip", line=dict(color=color, width=1, dash="dot")))
        front = front_2d(runs, x, y)
        fig.add_trace(go.Scatter(x=front[:, 0], y=front[:, 1], mode="lines", line_shape="hv",
                                 name="2-D front of this view (dotted: per family)",
                                 hoverinfo="skip", line=dict(color="black", width=1.5)))
        fig.add_traces(_family_keys(present))
        fig.add_trace(go.Scatter(x=[b[x]], y=[b[y]], mode="markers", name="baseline",
                                 marker=dict(size=12, color=families.color("baseline"), symbol="x")))
        fig.update_layout(title=dict(text=f"Figure 4({tag}), preset {found.preset}{over}",
                                     subtitle=dict(text=f"{heading(y)} vs {heading(x)}")),
                          xaxis_title=heading(x), yaxis_title=heading(y), height=480, template="plotly_white",
                          margin=dict(t=70))
        if rmse in (x, y):  # zoom on the usable region; the axes still pan to the rest
            top = USABLE_RMSE_FACTOR * float(b[rmse]) + 1.0
            usable = runs[runs[rmse] <= top]
            if len(usable):
                low = float(usable[rmse].min())
                other = x if y == rmse else y
                zoom = {rmse: [max(low - 0.2, 0.0), top], other: _usable_range(usable[other])}
                fig.update_xaxes(range=zoom[x])
                fig.update_yaxes(range=zoom[y])
        out.append((f"{found.preset}-figure-4{tag}-{kind}", fig))
    return out
