"""Plotly figures of trajectories (the paper's Figures 5-6 style)."""

from __future__ import annotations

import pandas as pd
import plotly.graph_objects as go
from plotly.subplots import make_subplots

PANELS = ("Vehicle speed [m/s]", "Evaporator air out [°C]",
          "Pressures [kPa]: p_c solid, p_e dotted", "Clutch π_c [-]",
          "Fan N̂ solid, AGS X dotted [-]", "Power W_total [kW]")
PALETTE = ["#444444", "#1f77b4", "#d62728", "#2ca02c", "#9467bd"]


def timeseries_figure(runs: dict[str, pd.DataFrame], reference_c: float, title: str,
                      colors: dict[str, str] | None = None) -> go.Figure:
    """One column of stacked panels comparing named runs (label -> trajectory frame); ``colors``
    maps a label to its colour (default: a fixed palette in order)."""
    fig = make_subplots(rows=len(PANELS), cols=1, shared_xaxes=True, vertical_spacing=0.035,
                        subplot_titles=PANELS)
    first = next(iter(runs.values()))
    fig.add_trace(go.Scatter(x=first["time_s"], y=first["vehicle_speed_mps"], name="vehicle speed",
                             showlegend=False, line=dict(color="#888888", width=1.2)), 1, 1)
    for i, (label, df) in enumerate(runs.items()):
        color = (colors or {}).get(label, PALETTE[i % len(PALETTE)])
        t = df["time_s"]
        common = dict(legendgroup=label, line=dict(color=color, width=1.3))
        fig.add_trace(go.Scatter(x=t, y=df["evaporator_air_out_c"], name=label, **common), 2, 1)
        fig.add_trace(go.Scatter(x=t, y=df["condenser_pressure_kpa"], name=f"{label} p_c",
                                 showlegend=False, **common), 3, 1)
        fig.add_trace(go.Scatter(x=t, y=df["evaporator_pressure_kpa"], name=f"{label} p_e",
                                 showlegend=False, legendgroup=label,
                                 line=dict(color=color, width=1.3, dash="dot")), 3, 1)
        fig.add_trace(go.Scatter(x=t, y=df["clutch_command"], name=f"{label} π_c",
                                 showlegend=False, line_shape="hv", **common), 4, 1)
        fig.add_trace(go.Scatter(x=t, y=df["fan_speed_command"], name=f"{label} N̂",
                                 showlegend=False, **common), 5, 1)
        fig.add_trace(go.Scatter(x=t, y=df["ags_command"], name=f"{label} X", showlegend=False,
                                 legendgroup=label, line=dict(color=color, width=1.3, dash="dot")), 5, 1)
        fig.add_trace(go.Scatter(x=t, y=df["total_power_w"] / 1000.0, name=f"{label} W_total",
                                 showlegend=False, **common), 6, 1)
    fig.add_trace(go.Scatter(x=first["time_s"], y=[reference_c] * len(first), name="T_ref",
                             line=dict(color="black", dash="dash", width=1)), 2, 1)
    fig.update_yaxes(range=[-0.05, 1.05], row=4, col=1)
    fig.update_yaxes(range=[-0.05, 1.05], row=5, col=1)
    fig.update_xaxes(title_text="time [s]", row=len(PANELS), col=1)
    fig.update_layout(title=title, height=1250, template="plotly_white", margin=dict(t=120),
                      legend=dict(orientation="h", yanchor="bottom", y=1.02))
    return fig


def write_html(fig: go.Figure, path) -> None:
    """Self-contained HTML (plotly.js embedded, opens offline)."""
    fig.write_html(str(path), include_plotlyjs=True, full_html=True)
