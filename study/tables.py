"""Plain-text tables for the terminal (the report renders the same frames as HTML)."""

from __future__ import annotations

import math

import pandas as pd


def _num(value, fmt):
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return fmt.format(value)


def format_table2(frame: pd.DataFrame, config) -> str:
    """The paper's Table 3 weight sets replayed on our plant (``acstudy table2``): per POI and
    scenario, ours beside the paper's Table 2 results (SC03, GT-Suite). Not the report's Table 2,
    which picks its POIs from the study's own samples by clutch frequency."""
    lines = [f"The paper's Table 3 weights replayed - ours (acstudy plant, preset {config.preset}, "
             f"{config.cycle.name}, clutch changes per minute over {config.run_length_s():.0f} s) "
             "vs the paper's Table 2 (GT-Suite, SC03)",
             f"{'POI':<9}{'scenario':<13}{'K_Tair':>7}{'K_W':>7}{'K_dpic':>8} | "
             f"{'RMSE':>6}{'W_T kJ':>9}{'n/min':>7}{'dE %':>7} | {'RMSE':>6}{'W_T kJ':>9}{'n/min':>7}{'dE %':>7}"]
    for _, r in frame.iterrows():
        lines.append(
            f"{str(r.poi):<9}{r.scenario:<13}{_num(r.k_tair, '{:.1f}'):>7}{_num(r.k_w, '{:.1f}'):>7}"
            f"{_num(r.k_dpic, '{:.1f}'):>8} | {r.ours_rmse_c:>6.2f}{r.ours_energy_total_kj:>9.1f}"
            f"{r.ours_clutch_changes_per_min:>7.2f}{r.ours_energy_vs_baseline_pct:>7.1f} | "
            f"{r.paper_rmse_c:>6.2f}{r.paper_energy_total_kj:>9.1f}{r.paper_clutch_changes_per_min:>7.2f}"
            f"{r.paper_energy_vs_baseline_pct:>7.1f}")
    return "\n".join(lines)
