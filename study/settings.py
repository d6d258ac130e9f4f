"""Weight-tuning study configuration (paper Section 4.1, eq. 37), its rule-based peers and the
settled-comfort metric rule."""

from __future__ import annotations

import re


import numpy as np

from plant.configuration import ConfigError, configuration, did_you_mean, param, section, tables
from plant.drive_cycle import BUNDLED_CYCLES
from plant.presets import DEFAULT_PRESET, PRESETS
from mpc.parameters import CLUTCH_TREATMENTS
from study import families

#: The study's default scenarios: every registered family but the baseline (which every study
#: runs once per preset): the SLMPC scenarios (paper 3.4.5 and, beyond it, full control that also
#: commands the displacement set-point; LHS samples of their weights, per clutch treatment)
#: and the rule-based peers (a grid of their own parameters each). Declared in study.families.
SCENARIOS = families.mpc_names() + tuple(n for n in families.names() if n != "baseline" and n not in families.mpc_names())
#: Default settled-comfort rule: scored from this time on [s] (the pull-down from the soaked
#: cabin fills the first minute whatever the controller: 93 % of the baseline's squared error).
SETTLED_FROM_S = 60.0
#: Default comfort band above T_ref [K] for "seconds warm" after pull-down.
WARM_BAND_K = 2.0
#: Default held-out cycles: every bundled cycle but the default study's SC03.
HELD_OUT_CYCLES = ("udds", "hwfet", "us06")
#: A study name is one folder under outputs/: no separator, no '..', not hidden, not empty.
STUDY_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")


#: The three weights of eq. 37, in the paper's order; full-setpoint's fourth; every weight a
#: study may sample, in that order.
PAPER_WEIGHTS = ("k_dpic", "k_tair", "k_w")
SETPOINT_WEIGHT = "k_dsetpoint"
SAMPLED_WEIGHTS = PAPER_WEIGHTS + (SETPOINT_WEIGHT,)


def studied_weights(scenario: str) -> tuple[str, ...]:
    """The sampled weights an SLMPC scenario reads: those among its family's parameters
    (study.families: the paper's three, and full-setpoint's K_dsetpoint); none for a peer."""
    family = families.family(scenario)
    return tuple(w for w in SAMPLED_WEIGHTS if w in family.parameters) if family.is_mpc else ()


@configuration
class WeightRange:
    """A studied weight's sampled range. The defaults (:class:`Sampling`) are what `acstudy
    ranges`, the paper's Section 4.1 assessment, finds on the default configuration (docs/study.md
    "Weight ranges"); configs/paper samples eq. 37's ranges linearly, as the paper."""
    low: float = param(1.0, "-", lo=0, hi=1e9, source="lower end: eq. 37's 1 (the 4.1 assessment raises weights from it)")
    high: float = param(50.0, "-", lo=0, hi=1e9, source="upper end: where the 4.1 criterion holds on this controller (acstudy ranges); eq. 37: 50 (K_Tair, K_W), 1000 (K_dpi_c)")
    scale: str = param("linear", "-", choices=("linear", "log"), source="'log' where the range spans more than a decade (acstudy ranges); the paper samples linearly")

    def __post_init__(self):
        if self.high <= self.low:
            raise ValueError(f"a weight range needs high > low (got low = {self.low}, high = {self.high})")
        if self.scale == "log" and self.low <= 0:
            raise ValueError("a 'log' weight range needs low > 0")


@configuration
class ScenarioRange:
    """One SLMPC scenario's own range of one weight (``[sampling.<scenario>.<weight>]`` in
    study.toml and the calibration files): the paper's 4.1 assessment finds each scenario's edges
    apart (``acstudy ranges``), so a scenario samples the same unit-cube draw over its own range."""
    scenario: str = param("full", "-", source="an SLMPC scenario of the study")
    weight: str = param("k_w", "-", choices=SAMPLED_WEIGHTS, source="the weight this range is of")
    low: float = param(1.0, "-", lo=0, hi=1e9, source="as [sampling.<weight>] low")
    high: float = param(50.0, "-", lo=0, hi=1e9, source="as [sampling.<weight>] high")
    scale: str = param("linear", "-", choices=("linear", "log"), source="as [sampling.<weight>] scale")

    def __post_init__(self):
        key = f"key 'sampling.{self.scenario}.{self.weight}'"
        try:
            self.weight_range()   # high > low, a log range above 0
            studied = studied_weights(self.scenario)
        except ValueError as exc:   # ConfigError too
            raise ConfigError(f"{key}: {exc}") from None
        if self.weight not in studied:
            raise ConfigError(f"{key}: {self.scenario!r} samples no {self.weight}; " + (
                f"it samples {', '.join(studied)}" if studied else
                f"it is not an SLMPC scenario ({', '.join(families.mpc_names())} or package.module:Class)"))

    def weight_range(self) -> "WeightRange":
        return WeightRange(self.low, self.high, self.scale)


@configuration
class Sampling:
    n_samples: int = param(300, "-", lo=1, hi=100000, source="paper 4.1: 300 LHS samples")
    seed: int = param(20240613, "-", lo=0, hi=2**32 - 1, source="fixed seed: same samples every run")
    # A study samples its first preset's calibration (study/calibration/<preset>.toml, see
    # study.weight_ranges) where study.toml names no range; these defaults are external's.
    # acstudy ranges on the default configuration (SC03, external; the union over clutch-only and
    # full; the clutch rounded with memory): the clutch frequency falls along K_dpi_c until 7.5e4,
    # K_Tair's RMSE stops changing at 1e5 (clutch-only: 42.2), the compressor no longer
    # air-conditions beyond K_W 75 (all three scenarios).
    k_dpic: WeightRange = section(lambda: WeightRange(1.0, 74989.4, "log"))
    k_tair: WeightRange = section(lambda: WeightRange(1.0, 100000.0, "log"))
    k_w: WeightRange = section(lambda: WeightRange(1.0, 74.9894, "log"))
    # full-setpoint's fourth weight, the set-point's move weight (beyond the paper), raised as
    # K_dpi_c is: until the set-point's settled direction changes stop changing (at eq. 37's
    # centres: within 0.35 a minute from 1.33e6 on). Drawn as a column of its own (study.batch.sampling).
    k_dsetpoint: WeightRange = section(lambda: WeightRange(1.0, 1.33352e6, "log"))
    # The ranges above are those the paper's two scenarios share (the union over them, as eq. 37
    # serves both); full-setpoint samples its own where its edges differ (on external its clutch
    # frequency stops changing at K_dpi_c 422): [sampling.<scenario>.<weight>].
    scenario_ranges: tuple[ScenarioRange, ...] = tables(ScenarioRange, (ScenarioRange("full-setpoint", "k_dpic", 1.0, 421.697, "log"),), source="an SLMPC scenario's own range of a weight, [sampling.<scenario>.<weight>] (acstudy ranges writes one where a scenario beyond eq. 37, full-setpoint, has an edge of its own); a weight no table names for a scenario takes [sampling.<weight>]")

    def __post_init__(self):
        seen = set()
        for r in self.scenario_ranges:   # each checked itself (ScenarioRange)
            if (r.scenario, r.weight) in seen:
                raise ConfigError(f"key 'sampling.{r.scenario}.{r.weight}' is given twice")
            seen.add((r.scenario, r.weight))

    def range_for(self, scenario: str, weight: str) -> WeightRange:
        """The range ``scenario`` samples ``weight`` over: its own, else the shared one."""
        for r in self.scenario_ranges:
            if r.scenario == scenario and r.weight == weight:
                return r.weight_range()
        return getattr(self, weight)


@configuration
class ThermostatGrid:
    """Grid of the thermostat peer: every (upper, lower) band pair, fixed minimum times."""
    upper_band_k: tuple[float, ...] = param((0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0), "K", lo=0, hi=20, source="engage above T_ref + upper; 0.25-4 K spans production thermostat hysteresis (~1-3 K) both ways")
    lower_band_k: tuple[float, ...] = param((0.0, 0.25, 0.5, 1.0, 2.0, 3.0), "K", lo=0, hi=20, source="release below T_ref - lower")
    min_on_s: float = param(0.0, "s", lo=0, hi=600, source="minimum clutch on time (0 = none)")
    min_off_s: float = param(0.0, "s", lo=0, hi=600, source="minimum clutch off time (0 = none)")

    def __post_init__(self):
        for key in ("upper_band_k", "lower_band_k"):
            if not getattr(self, key):
                raise ValueError(f"key 'peers.thermostat.{key}' is empty: the thermostat peer would have no "
                                 "runs; give at least one band [K]")
        if not self.points():
            raise ValueError(f"keys 'peers.thermostat.upper_band_k' {list(self.upper_band_k)} and "
                             f"'lower_band_k' {list(self.lower_band_k)} make no band wider than 0 K (upper + "
                             "lower > 0), so the thermostat peer would have no runs; give a band above 0")

    def points(self) -> list[dict[str, float]]:
        return [{"upper_band_k": up, "lower_band_k": lo, "min_on_s": self.min_on_s,
                 "min_off_s": self.min_off_s, "centre_offset_k": 0.0}
                for up in self.upper_band_k for lo in self.lower_band_k if up + lo > 0]


@configuration
class SetpointGrid:
    """Evenly spaced shifts of the built-in displacement controller's set-point."""
    offset_min_k: float = param(0.0, "K", lo=-4, hi=12, source="no shift: the baseline")
    offset_max_k: float = param(9.0, "K", lo=-4, hi=12, source="13 degC air out: well past every comfort budget of the report")
    points_count: int = param(37, "-", lo=1, hi=1000, source="0.25-K steps over 0-9 K")

    def __post_init__(self):
        if self.offset_max_k < self.offset_min_k:
            raise ValueError("key 'peers.setpoint.offset_max_k' must be >= 'offset_min_k'")

    def points(self) -> list[dict[str, float]]:
        return [{"setpoint_offset_k": float(round(v, 9))}
                for v in np.linspace(self.offset_min_k, self.offset_max_k, self.points_count)]


@configuration
class PeerSampling:
    """Latin Hypercube ranges [low, high] of the rule-based peers' own parameters, each family
    drawn ``sampling.n_samples`` times (the budget of an SLMPC scenario): the thermostat and the
    set-point shift with ``peers.sampling = "lhs"`` (with ``"grid+lhs"``, the default, after their
    grid, up to that many runs), the combined thermostat-setpoint peer always (it has no grid). The thermostat band's centre is drawn relative to where the preset's air
    settles: the settled outlet-air mean of its baseline run, measured when the study is planned."""
    upper_band_k: tuple[float, ...] = param((0.25, 4.0), "K", lo=0, hi=20, source="the thermostat grid's span: 0.25-4 K, production hysteresis (~1-3 K) both ways")
    lower_band_k: tuple[float, ...] = param((0.0, 3.0), "K", lo=0, hi=20, source="the thermostat grid's span")
    centre_from_settled_k: tuple[float, ...] = param((-1.0, 1.0), "K", lo=-20, hi=20, source="band centre within 1 K of the preset's settled baseline air (external 4.3 degC, mechanical 7.0 degC): the band sits where the air is, on either compressor control")
    min_on_s: tuple[float, ...] = param((0.0, 0.0), "s", lo=0, hi=600, source="none: drawing [0, 30] s as well (SC03, external, 300 samples) left the thermostat's best at the baseline's comfort at 0.0 % instead of -2.3 %, and worse at every budget; give a range to draw one")
    min_off_s: tuple[float, ...] = param((0.0, 0.0), "s", lo=0, hi=600, source="as min_on_s")
    setpoint_offset_k: tuple[float, ...] = param((0.0, 9.0), "K", lo=-4, hi=12, source="the set-point grid's span")

    def __post_init__(self):
        for key in ("upper_band_k", "lower_band_k", "centre_from_settled_k", "min_on_s", "min_off_s",
                    "setpoint_offset_k"):
            pair = getattr(self, key)
            if len(pair) != 2 or pair[1] < pair[0]:
                raise ValueError(f"key 'peers.lhs.{key}' = {list(pair)}: expected [low, high] with low <= high")

    def ranges(self, names) -> dict[str, tuple[float, float]]:
        return {name: tuple(getattr(self, name)) for name in names}


@configuration
class Peers:
    sampling: str = param("grid+lhs", "-", choices=("grid", "lhs", "grid+lhs"), source="'grid+lhs': each family's grid below, then Latin Hypercube samples of its own parameters ([peers.lhs]) up to sampling.n_samples runs, the budget of an SLMPC scenario, with the grid's corners (the 0.25/0.25-K band at T_ref) that draws rarely reach; 'grid': the grids alone; 'lhs': n_samples draws alone")
    thermostat: ThermostatGrid = section(ThermostatGrid)
    setpoint: SetpointGrid = section(SetpointGrid)
    lhs: PeerSampling = section(PeerSampling)


@configuration
class StudyConfig:
    name: str = param("default", "-", source="output folder name under outputs/")
    scenarios: tuple[str, ...] = param(SCENARIOS, "-", source="each a controller family of study/families.py but the baseline (which every study runs), or package.module:Class: paper 3.4.5 (clutch-only, full), full control that also commands the displacement set-point (full-setpoint, beyond the paper) and the rule-based peers beside them")
    presets: tuple[str, ...] = param((DEFAULT_PRESET,), "-", choices=tuple(PRESETS), source="plant presets the study runs on (--preset overrides)")
    cycle: str = param("sc03", "-", source="drive cycle: a bundled name (sc03, udds, hwfet, us06) or a CSV path (--cycle overrides)")
    held_out_cycles: tuple[str, ...] = param(HELD_OUT_CYCLES, "-", choices=tuple(BUNDLED_CYCLES), source="held-out scoring: each family's equal-comfort winners, chosen on the study's cycle, run again on these bundled cycles (the study's own is skipped); [] for none")
    settled_from_s: float = param(SETTLED_FROM_S, "s", lo=0, hi=1e5, source="settled comfort is scored from this fixed time on (the first minute is the pull-down)")
    warm_band_k: float = param(WARM_BAND_K, "K", lo=0, hi=50, source="'seconds warm' counts settled samples above T_ref + this")
    clutch_treatments: tuple[str, ...] = param(("relaxed",), "-", choices=CLUTCH_TREATMENTS, source="the relaxed QP's clutch, rounded as solver.clutch_rounding says (with memory by default; configs/paper rounds it at 0.5 each step, as the paper does); 'exact' enumerates clutch patterns over the moves; 'patterns' prices a few clutch patterns over the horizon by nonlinear rollouts (mpc.clutch_patterns)")
    workers: int = param(2, "-", lo=1, hi=512, source="joblib workers (this machine has 2 cores)")
    poi_clutch_frequencies_per_min: tuple[float, ...] = param((0.0, 0.2, 1.01, 2.03, 10.7, 16.2), "1/min", lo=0, hi=1000, source="paper Table 2")
    poi_tolerance_per_min: float = param(0.35, "1/min", lo=0, hi=100, source="a run is 'at' a POI frequency within this (about 3 clutch changes in 596 s)")
    hypervolume_reference_rmse_c: float = param(10.0, "degC", lo=0, hi=100, source="reference point: an RMSE beyond 10 degC is no longer air conditioning")
    hypervolume_reference_clutch_per_min: float = param(20.0, "1/min", lo=0, hi=1000, source="reference point: above the paper's highest frequency (16.2/min)")
    sampling: Sampling = section(Sampling)
    peers: Peers = section(Peers)

    def __post_init__(self):
        if not STUDY_NAME.fullmatch(self.name):
            raise ValueError(f"key 'name': {self.name!r} is not a plain folder name; use 1-100 letters, "
                             "digits, '.', '_' or '-', starting with a letter or digit (it names "
                             "outputs/<name>/; --out takes any path)")
        for key in ("scenarios", "clutch_treatments", "presets", "held_out_cycles"):
            values = getattr(self, key)
            if not values and key != "held_out_cycles":
                raise ValueError(f"key '{key}' must name at least one entry")
            if len(set(values)) != len(values):
                raise ValueError(f"key '{key}' lists an entry twice: {list(values)}")
        for i, scenario in enumerate(self.scenarios):  # a registered family, or package.module:Class
            allowed = ", ".join(repr(n) for n in SCENARIOS)
            if scenario == "baseline":
                raise ConfigError(f"key 'scenarios[{i}]': 'baseline' runs once per preset in every study; "
                                  f"list the others: {allowed} or package.module:Class")
            if scenario in families.FAMILIES:
                continue
            if ":" not in scenario:
                raise ConfigError(f"key 'scenarios[{i}]': {scenario!r} is not one of {allowed} or "
                                  f"package.module:Class{did_you_mean(scenario, SCENARIOS)}")
            try:
                families.family(scenario)
            except ConfigError as exc:
                raise ConfigError(f"key 'scenarios[{i}]': {exc}") from None

    def sampled_weights(self) -> tuple[str, ...]:
        """The weights the study samples: eq. 37's three, and full-setpoint's own K_dsetpoint if
        a scenario reads it (:func:`studied_weights`; a study without one neither draws nor
        hashes that range)."""
        read = {w for s in self.scenarios for w in studied_weights(s)}
        return tuple(w for w in SAMPLED_WEIGHTS if w in PAPER_WEIGHTS or w in read)

    def result_defining(self) -> dict:
        """The part of the study configuration that changes results (not name or workers)."""
        from plant.configuration import to_dict
        d = to_dict(self)
        if SETPOINT_WEIGHT not in self.sampled_weights():
            d["sampling"].pop(SETPOINT_WEIGHT)   # a range no task reads
        # A scenario's own ranges count where the study runs that scenario (the calibration
        # names all three SLMPCs'); none at all keeps the identity of a study from before them.
        d["sampling"]["scenario_ranges"] = [r for r in d["sampling"]["scenario_ranges"] if r["scenario"] in self.scenarios]
        if not d["sampling"]["scenario_ranges"]:
            d["sampling"].pop("scenario_ranges")
        d.pop("name")
        d.pop("workers")
        d.pop("cycle")  # the resolved cycle's content hash stands in the identity instead
        # Held-out runs are tasks of their own, each row naming its cycle's content hash
        # (study.batch.held_out): changing the list adds or drops those tasks, not the others.
        d.pop("held_out_cycles")
        d.pop("poi_clutch_frequencies_per_min")
        d.pop("poi_tolerance_per_min")
        d.pop("hypervolume_reference_rmse_c")
        d.pop("hypervolume_reference_clutch_per_min")
        return d
