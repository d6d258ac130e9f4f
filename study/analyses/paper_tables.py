"""The paper's tables on this plant: Table 1 (the baseline on every preset) and its Table 3
weight sets replayed beside its Table 2 (``acstudy table1``, ``table2``, and the weight sets of
``sweep``), with their plain-text layout for the terminal."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from joblib import Parallel, delayed

from study.config import ResolvedConfig
from study.loop.build import run_one, score
from study.paper import BASELINE, POINTS_OF_INTEREST, table3_weight_sets

SUMMARY_METRICS = ("rmse_c", "rmse_settled_c", "seconds_warm_s", "energy_total_kj",
                   "clutch_changes_per_min", "energy_compressor_kj",
                   "energy_fan_kj", "energy_drag_kj", "clutch_engaged_fraction", "qp_failures",
                   "slack_steps")


#: What a weight set's run also reports (``acstudy sweep`` prints them for a set-point family).
SETPOINT_METRICS = ("setpoint_offset_mean_k", "setpoint_reversals_per_min")


def _task(config, controller, clutch, parameters):
    m = score(config, run_one(config, controller, clutch, parameters))
    return {k: m[k] for k in SUMMARY_METRICS + SETPOINT_METRICS}


def run_weight_sets(config: ResolvedConfig, jobs: list[tuple[str, str, dict | None]],
                    workers: int) -> list[dict]:
    """Metrics of (controller, clutch, parameters) jobs, in parallel, in the order given."""
    return Parallel(n_jobs=min(workers, len(jobs)))(
        delayed(_task)(config, c, k, w) for c, k, w in jobs)


def table2(config: ResolvedConfig, clutch: str = "relaxed", workers: int = 2) -> pd.DataFrame:
    """Our metrics at the paper's Table 3 weights (both scenarios) beside the paper's Table 2."""
    sets = table3_weight_sets()
    jobs = [("baseline", "relaxed", None)] + [(scenario, clutch, w) for _, scenario, w in sets]
    results = run_weight_sets(config, jobs, workers)
    base = results[0]
    rows = [{"poi": "baseline", "scenario": "baseline", "k_tair": np.nan, "k_w": np.nan,
             "k_dpic": np.nan, **{f"ours_{k}": base[k] for k in SUMMARY_METRICS},
             **{f"paper_{k}": BASELINE[k] for k in ("rmse_c", "energy_total_kj", "clutch_changes_per_min")}}]
    for (poi, scenario, w), res in zip(sets, results[1:]):
        paper = POINTS_OF_INTEREST[poi][scenario]
        rows.append({"poi": poi, "scenario": scenario, **w,
                     **{f"ours_{k}": res[k] for k in SUMMARY_METRICS},
                     **{f"paper_{k}": paper[k] for k in ("rmse_c", "energy_total_kj", "clutch_changes_per_min")}})
    frame = pd.DataFrame(rows)
    frame["ours_energy_vs_baseline_pct"] = 100.0 * (frame.ours_energy_total_kj / base["energy_total_kj"] - 1.0)
    frame["paper_energy_vs_baseline_pct"] = 100.0 * (frame.paper_energy_total_kj / BASELINE["energy_total_kj"] - 1.0)
    return frame


TABLE1_METRICS = ("rmse_c", "rmse_settled_c", "energy_total_kj", "energy_compressor_kj", "energy_fan_kj",
                  "energy_drag_kj", "clutch_changes_per_min", "settled_air_mean_c", "settled_air_min_c",
                  "settled_air_max_c", "settled_min_condenser_pressure_kpa", "settled_max_condenser_pressure_kpa",
                  "settled_min_evaporator_pressure_kpa", "settled_max_evaporator_pressure_kpa",
                  "energy_closure_error")


def preset_baselines(configs: dict[str, ResolvedConfig]) -> pd.DataFrame:
    """Table 1 for every preset: the baseline's metrics on each, beside the paper's GT-Suite."""
    rows = [{"model": "paper: baseline GT-Suite (SC03)", **{k: BASELINE.get(k, np.nan) for k in TABLE1_METRICS}}]
    for preset, config in configs.items():
        m = score(config, run_one(config, "baseline"))
        rows.append({"model": f"ours: baseline, preset {preset} ({config.cycle.name})",
                     **{k: m[k] for k in TABLE1_METRICS}})
    return pd.DataFrame(rows)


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
