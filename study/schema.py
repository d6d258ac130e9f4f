"""Every metric and parameter column of a study row, declared once: name, label, unit, format.

The CLI's metric listing, the report's table headers and axis titles, and the CSV headers are
all derived from these declarations. CSVs keep the machine names (``rmse_c``); people read the
headings (``T_eao RMSE, whole run [°C]``). A ``paper_`` prefix names the paper's value of a
declared column (``paper_rmse_c``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Column:
    name: str
    label: str   # human name, paper symbol where there is one
    unit: str    # "" for dimensionless counts and fractions
    fmt: str     # format spec for one value
    missing: str = "–"  # shown for a missing value (None or NaN)

    @property
    def heading(self) -> str:
        """Label with unit, e.g. 'T_eao RMSE [°C]'."""
        return f"{self.label} [{self.unit}]" if self.unit else self.label

    def format(self, value) -> str:
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return self.missing
        if self.fmt == "s":
            return str(value)
        if self.fmt.endswith("d"):
            value = int(value)
        return format(value, self.fmt)


METRICS = (
    Column("rmse_c", "T_eao RMSE, whole run", "°C", ".2f"),
    Column("rmse_settled_c", "T_eao RMSE, settled", "°C", ".2f"),
    Column("seconds_warm_s", "settled time above T_ref + band", "s", ".0f"),
    Column("settled_air_mean_c", "settled T_eao mean", "°C", ".2f"),
    Column("settled_air_min_c", "settled T_eao min", "°C", ".2f"),
    Column("settled_air_max_c", "settled T_eao max", "°C", ".2f"),
    Column("energy_total_kj", "W_T", "kJ", ".1f"),
    Column("energy_compressor_kj", "compressor energy", "kJ", ".1f"),
    Column("energy_fan_kj", "fan energy", "kJ", ".1f"),
    Column("energy_drag_kj", "drag energy", "kJ", ".1f"),
    Column("clutch_changes", "clutch changes", "", "d"),
    Column("clutch_changes_per_min", "n_Δπc", "1/min", ".2f"),
    Column("clutch_engaged_fraction", "clutch engaged, share of run", "", ".2f"),
    Column("high_pressure_cutouts", "high-pressure cut-outs", "", "d"),
    Column("frost_cutouts", "frost-switch releases", "", "d"),
    Column("fan_travel", "fan command travel", "", ".1f"),
    Column("fan_reversals_per_min", "fan direction changes, settled", "1/min", ".2f"),
    Column("ags_travel", "AGS command travel", "", ".1f"),
    Column("setpoint_offset_mean_k", "displacement set-point offset, mean", "K", ".2f"),
    Column("setpoint_reversals_per_min", "set-point direction changes, settled", "1/min", ".2f"),
    Column("ags_reversals_per_min", "AGS direction changes, settled", "1/min", ".2f"),
    Column("qp_failures", "QP failures", "", "d"),
    Column("slack_steps", "steps using pressure slack", "", "d"),
    Column("max_slack_kpa", "max slack", "kPa", ".2f"),
    Column("min_condenser_pressure_kpa", "p_c min", "kPa", ".0f"),
    Column("max_condenser_pressure_kpa", "p_c max", "kPa", ".0f"),
    Column("min_evaporator_pressure_kpa", "p_e min", "kPa", ".0f"),
    Column("max_evaporator_pressure_kpa", "p_e max", "kPa", ".0f"),
    Column("settled_min_condenser_pressure_kpa", "settled p_c min", "kPa", ".0f"),
    Column("settled_max_condenser_pressure_kpa", "settled p_c max", "kPa", ".0f"),
    Column("settled_min_evaporator_pressure_kpa", "settled p_e min", "kPa", ".0f"),
    Column("settled_max_evaporator_pressure_kpa", "settled p_e max", "kPa", ".0f"),
    Column("pulldown_time_s", "within 3 K of T_ref at", "s", ".0f", missing="never"),
    Column("energy_closure_error", "energy closure error", "", ".2e"),
    Column("controller_time_median_ms", "controller median", "ms/step", ".3f"),
    Column("controller_time_p95_ms", "controller p95", "ms/step", ".3f"),
    Column("wall_time_s", "wall time", "s", ".3f"),
    Column("run_length_s", "run length", "s", ".0f"),
)

PARAMETERS = (
    Column("k_tair", "K_Tair", "", ".1f"),
    Column("k_w", "K_W", "", ".1f"),
    Column("k_dpic", "K_Δπc", "", ".1f"),
    Column("k_dsetpoint", "K_Δs", "", ".1f"),
    Column("upper_band_k", "thermostat upper band", "K", ".2f"),
    Column("lower_band_k", "thermostat lower band", "K", ".2f"),
    Column("min_on_s", "thermostat min on", "s", ".0f"),
    Column("min_off_s", "thermostat min off", "s", ".0f"),
    Column("centre_offset_k", "thermostat band centre above T_ref", "K", ".2f"),
    Column("setpoint_offset_k", "set-point offset", "K", ".2f"),
)

#: Columns of the report's derived tables (points of interest, fronts, run log, fuel reading).
TABLE_COLUMNS = (
    Column("preset", "preset", "", "s"),
    Column("model", "model", "", "s"),
    Column("metric", "metric", "", "s"),
    Column("family", "controller family", "", "s"),
    Column("scenario", "scenario", "", "s"),
    Column("task_id", "task", "", "s"),
    Column("poi", "POI", "", "d"),
    Column("target_per_min", "target n_Δπc", "1/min", ".2f"),
    Column("candidates", "runs within tolerance", "", "d"),
    Column("energy_vs_baseline_pct", "ΔW_T vs baseline", "%", "+.1f"),
    Column("rmse_vs_baseline_pct", "ΔRMSE vs baseline", "%", "+.1f"),
    Column("rmse", "RMSE over", "", "s"),
    Column("budget_k", "comfort budget", "K", ".2f"),
    Column("rmse_limit_c", "RMSE limit", "°C", ".2f"),
    Column("saving_pct", "W_T saving", "%", ".1f"),
    Column("runs", "runs", "", "d"),
    Column("front_points", "distinct front points", "", "d"),
    Column("hypervolume_share", "hypervolume, share of box", "", ".4f"),
    Column("same_as_baseline_pct", "within 0.1 kJ of the baseline", "%", ".1f"),
    Column("energy_iqr_pct", "W_T interquartile range, share of baseline", "%", ".2f"),
    Column("clutch_cycling_pct", "change the clutch at least once", "%", ".1f"),
    Column("off_edge_pct", "beyond the compressor-off edge (RMSE > 10 °C)", "%", ".1f"),
    Column("scored_on", "scored on", "", "s"),
    Column("search", "search (acstudy tune)", "", "s"),
    Column("study_sampling", "the study's sampling", "", "s"),
    Column("study_runs", "the study's runs", "", "d"),
    Column("study_hypervolume_share", "the study's hypervolume, all runs", "", ".4f"),
    Column("study_at_same_runs", "the study's hypervolume at the search's closed loops", "", ".4f"),
    Column("closed_loops", "closed loops", "", "d"),
    Column("source", "source", "", "s"),
    Column("cycle", "cycle", "", "s"),
    Column("rmse_vs_baseline_k", "ΔRMSE vs baseline", "K", "+.2f"),
    Column("within_budget", "within the budget", "", "s"),
    Column("finished_at", "finished at", "", "s"),
    Column("tasks_run", "tasks run", "", "d"),
    Column("failed", "failed", "", "d"),
    Column("workers", "workers", "", "d"),
    Column("backend", "backend", "", "s"),
    Column("error", "error", "", "s"),
    Column("case", "case", "", "s"),
    Column("ac_energy_saving_pct", "A/C energy saving", "%", ".1f"),
    Column("fuel_l_per_100km", "fuel use with A/C", "L/100 km", ".2f"),
)

COLUMNS = {c.name: c for c in METRICS + PARAMETERS + TABLE_COLUMNS}
#: Metrics only an SLMPC run has (left out of rule-based controllers' listings).
MPC_ONLY = ("qp_failures", "slack_steps", "max_slack_kpa", "controller_time_median_ms",
            "controller_time_p95_ms")


PAPER_PREFIX = "paper_"


def column(name: str) -> Column | None:
    """The declaration of ``name``; ``paper_<name>`` is the paper's value of ``<name>``."""
    if name in COLUMNS:
        return COLUMNS[name]
    if name.startswith(PAPER_PREFIX) and name[len(PAPER_PREFIX):] in COLUMNS:
        own = COLUMNS[name[len(PAPER_PREFIX):]]
        return Column(name, f"paper: {own.label}", own.unit, own.fmt, own.missing)
    return None


def heading(name: str) -> str:
    """Heading of a declared column (its name if undeclared)."""
    declared = column(name)
    return declared.heading if declared else name
