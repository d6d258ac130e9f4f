"""Plotly figures of trajectories (the paper's Figures 5-6 style)."""

from __future__ import annotations

import pandas as pd
import plotly.graph_objects as go
from plotly.subplots import make_subplots

PANELS = ("Evaporator air out [°C]", "Pressures [kPa]", "Clutch π_c [-]",
          "Fan N̂ and AGS X [-]", "Power [kW]")


def timeseries_figure(runs: dict[str, pd.DataFrame], reference_c: float, title: str) -> go.Figure:
    """One column of stacked panels comparing named runs (label -> trajectory frame)."""
    fig = make_subplots(rows=len(PANELS), cols=1, shared_xaxes=True, vertical_spacing=0.03,
                        subplot_titles=PANELS)
    palette = ["#444444", "#1f77b4", "#d62728", "#2ca02c", "#9467bd"]
    for i, (label, df) in enumerate(runs.items()):
        color = palette[i % len(palette)]
        t = df["time_s"]
        common = dict(legendgroup=label, line=dict(color=color, width=1.3))
        fig.add_trace(go.Scatter(x=t, y=df["evaporator_air_out_c"], name=label, **common), 1, 1)
        fig.add_trace(go.Scatter(x=t, y=df["condenser_pressure_kpa"], name=f"{label} p_c",
                                 showlegend=False, **common), 2, 1)
        fig.add_trace(go.Scatter(x=t, y=df["evaporator_pressure_kpa"], name=f"{label} p_e",
                                 showlegend=False, legendgroup=label,
                                 line=dict(color=color, width=1.3, dash="dot")), 2, 1)
        fig.add_trace(go.Scatter(x=t, y=df["clutch_command"], name=f"{label} π_c",
                                 showlegend=False, line_shape="hv", **common), 3, 1)
        fig.add_trace(go.Scatter(x=t, y=df["fan_speed_command"], name=f"{label} N̂",
                                 showlegend=False, **common), 4, 1)
        fig.add_trace(go.Scatter(x=t, y=df["ags_command"], name=f"{label} X", showlegend=False,
                                 legendgroup=label, line=dict(color=color, width=1.3, dash="dot")), 4, 1)
        fig.add_trace(go.Scatter(x=t, y=df["total_power_w"] / 1000.0, name=f"{label} W_total",
                                 showlegend=False, **common), 5, 1)
    first = next(iter(runs.values()))
    fig.add_trace(go.Scatter(x=first["time_s"], y=[reference_c] * len(first), name="T_ref",
                             line=dict(color="black", dash="dash", width=1)), 1, 1)
    fig.update_xaxes(title_text="time [s]", row=len(PANELS), col=1)
    fig.update_layout(title=title, height=1100, template="plotly_white",
                      legend=dict(orientation="h", y=1.04))
    return fig


def write_html(fig: go.Figure, path) -> None:
    """Self-contained HTML (plotly.js embedded, opens offline)."""
    fig.write_html(str(path), include_plotlyjs=True, full_html=True)
