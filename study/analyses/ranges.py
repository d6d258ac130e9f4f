"""The paper's Section 4.1 sensitivity assessment (``acstudy ranges``): each studied weight is
raised on a log grid, the other two held, until the paper's criterion for it holds; the range
found is where the weight still changes what the closed loop does.

The paper's criteria (Section 4.1, for eq. 37), as measured here:

- K_dpi_c: raised "until no further significant change was observed in the clutch actuation
  frequency": its upper end is the smallest grid value from which on every larger value's clutch
  frequency is within the study's POI tolerance (``study.poi_tolerance_per_min``) of it.
- K_Tair: "values above this range provided no significant change to the air temperature's
  RMSE": the smallest value from which on every larger value's whole-cycle RMSE is within
  ``RMSE_TOLERANCE`` of it.
- K_W: "greater values caused the compressor to shut off completely for the entire cycle ...
  the RMSE reached extreme and unrealistic values": the largest value below the first at which
  the clutch never engages or the whole-cycle RMSE exceeds the report's reference
  (``study.hypervolume_reference_rmse_c``: beyond it the run is no longer air conditioning).

- K_dsetpoint (full-setpoint's move weight of the displacement set-point, beyond the paper, so
  no criterion of its own): raised as K_dpi_c is, the set-point being the actuator it prices,
  until the set-point's settled direction changes (``setpoint_reversals_per_min``) stop
  changing, within the same tolerance. It is assessed for full-setpoint only, with the paper's
  three weights at their centres; while they are swept, it stays at the configuration's
  ``weights.k_dsetpoint`` on the first pass (the ranges of the three are then the ones the
  assessment found before this fourth weight was studied).

Each end is then refined by ``REFINEMENTS`` bisections (in log) between the grid values that
bracket it. The lower ends stay the configuration's (the paper's 1: the procedure raises weights,
it does not lower them). The weights held while one is swept: the geometric centres of eq. 37's
ranges (:data:`study.paper.EQ37_RANGES`; the paper does not say which values it held; the centre
is the sample a range is built around), whatever the configuration samples, so the command
reproduces the default ranges it produced; one pass, as the paper's. More passes (``rounds``),
each held at the centres of the ranges just found, do not settle: scaling all three weights by
one factor scales the whole cost but the pressure slacks' penalty (the move weights follow K_W),
so the optimum follows their ratios and each end grows with the others' centres (measured with
the paper's rounding: a second pass moved K_W's end from 56.2 to 1778 and K_dpi_c's from
3.16 to 10). Scenarios: every SLMPC scenario of the study. The paper's two (clutch-only, full: the
weights of eq. 37 alone) share one range of each weight, the union over them, as eq. 37 serves
both (``[sampling.<weight>]``). A scenario with a weight beyond eq. 37 (full-setpoint) samples its
own ranges where they differ (``[sampling.<scenario>.<weight>]``, the same unit-cube draw over
its own range: study.weight_ranges), so its edges no longer widen the paper's scenarios' ranges:
on external, full-setpoint's clutch stops changing at K_dpi_c 422, where the others' stops at 7.5e4. Without a paper scenario the union is over the scenarios assessed.

The procedure calibrates the ranges, not the QP's signal scales: the scales carry a physical
meaning of their own (docs/controllers.md, "Weight scaling") and a range is what a user samples,
so the calibration is visible where it is used.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from study import families
from study.config import ResolvedConfig
from study.loop.build import run_one, score
from study.paper import EQ37_RANGES
from study.settings import PAPER_WEIGHTS, SAMPLED_WEIGHTS, SETPOINT_WEIGHT, studied_weights

#: The metric each frequency-type criterion watches.
FREQUENCY_METRIC = {"k_dpic": "clutch_changes_per_min", SETPOINT_WEIGHT: "setpoint_reversals_per_min"}
#: Grid: from the range's lower end in steps of 10^(1/2) up to the weight's own configuration
#: bound (:func:`grid_cap`: 1e6 for K_Tair, K_W and K_dpi_c, 1e8 for K_dsetpoint).
GRID_STEPS_PER_DECADE = 2
#: "No significant change" in RMSE: within 1 % (the study prints RMSEs to 0.01 K at ~4 K).
RMSE_TOLERANCE = 0.01
#: Bisections (in log) refining each end between its bracketing grid values.
REFINEMENTS = 2
#: The change of every high end (a factor) below which more rounds stop (half a grid step; the
#: refinement's resolution is a quarter).
SETTLED_RATIO = 10 ** (1 / (2 * GRID_STEPS_PER_DECADE))
#: A range whose high end is more than this many times its low end is sampled in log.
LOG_SCALE_SPAN = 10.0


@dataclass
class Sweep:
    """One weight's sweep for one scenario: the values run (ascending) and their metrics."""
    scenario: str
    weight: str
    held: dict[str, float]
    values: list[float] = field(default_factory=list)
    metrics: list[dict] = field(default_factory=list)
    high: float = math.nan
    reached_cap: bool = False


def grid_cap(weight: str) -> float:
    """The largest value the controller takes for ``weight`` (mpc.toml ``[weights]``)."""
    from mpc.parameters import Weights
    return next(f.metadata["hi"] for f in dataclasses.fields(Weights) if f.name == weight)


def grid(low: float, cap: float = 1e6) -> list[float]:
    """``low`` times 10^(i / GRID_STEPS_PER_DECADE) up to ``cap``."""
    values, i = [], 0
    while True:
        value = low * 10 ** (i / GRID_STEPS_PER_DECADE)
        if value > cap * (1 + 1e-9):
            return values
        values.append(float(value))
        i += 1


def steady_from(values: list[float], tolerance) -> int | None:
    """The first index i from which every later value is within ``tolerance(values[i])`` of
    values[i], or None if only the last is."""
    for i in range(len(values) - 1):
        if all(abs(v - values[i]) <= tolerance(values[i]) for v in values[i + 1:]):
            return i
    return None


def _off(m: dict, config: ResolvedConfig) -> bool:
    """The A/C is no longer air conditioning: the clutch never engages, or the RMSE is past the
    report's reference."""
    return m["clutch_engaged_fraction"] == 0.0 or m["rmse_c"] > config.study.hypervolume_reference_rmse_c


class Assessment:
    """Runs the sweeps: ``run(scenario, weights)`` gives a run's metrics (a parallel map over
    several weight sets with ``run_many``)."""

    def __init__(self, config: ResolvedConfig, workers: int = 1, progress=None):
        self.config = config
        self.workers = workers
        self.progress = progress

    def run_many(self, scenario: str, weight_sets: list[dict]) -> list[dict]:
        from joblib import Parallel, delayed
        config = self.config
        jobs = (delayed(_scored)(config, scenario, w) for w in weight_sets)
        results = Parallel(n_jobs=self.workers)(jobs) if self.workers > 1 else [_scored(config, scenario, w) for w in weight_sets]
        if self.progress is not None:
            self.progress(scenario, len(weight_sets))
        return results

    def sweep(self, scenario: str, weight: str, held: dict[str, float], low: float) -> Sweep:
        """The grid sweep of ``weight`` and its refined upper end."""
        s = Sweep(scenario, weight, held)
        values = grid(low, grid_cap(weight))
        metrics = self.run_many(scenario, [{**held, weight: v} for v in values])
        s.values, s.metrics = values, metrics
        tolerance = self.tolerance(weight)
        if weight == "k_w":
            off = [i for i, m in enumerate(metrics) if _off(m, self.config)]
            if not off:
                s.high, s.reached_cap = values[-1], True
                return s
            if off[0] == 0:
                s.high = values[0]
                return s
            on, above = values[off[0] - 1], values[off[0]]
            for _ in range(REFINEMENTS):
                middle = math.sqrt(on * above)
                m = self.run_many(scenario, [{**held, weight: middle}])[0]
                s.values.append(middle)
                s.metrics.append(m)
                on, above = (on, middle) if _off(m, self.config) else (middle, above)
            s.high = on
        else:
            key = FREQUENCY_METRIC.get(weight, "rmse_c")
            series = [m[key] for m in metrics]
            i = steady_from(series, tolerance)
            if i is None:
                s.high, s.reached_cap = values[-1], True
                return s
            if i == 0:
                s.high = values[0]
                return s
            changing, steady, target = values[i - 1], values[i], series[i:]
            for _ in range(REFINEMENTS):
                middle = math.sqrt(changing * steady)
                m = self.run_many(scenario, [{**held, weight: middle}])[0]
                s.values.append(middle)
                s.metrics.append(m)
                if all(abs(v - m[key]) <= tolerance(m[key]) for v in target):
                    steady = middle
                else:
                    changing = middle
            s.high = steady
        order = np.argsort(s.values)
        s.values = [s.values[i] for i in order]
        s.metrics = [s.metrics[i] for i in order]
        return s

    def tolerance(self, weight: str):
        if weight in FREQUENCY_METRIC:
            return lambda value: self.config.study.poi_tolerance_per_min
        return lambda value: RMSE_TOLERANCE * abs(value)


def _scored(config: ResolvedConfig, scenario: str, weights: dict) -> dict:
    return score(config, run_one(config, scenario, "relaxed", weights))


@dataclass
class RangeResult:
    """The sweeps and the ranges they give, each (low, high, scale): ``ranges`` the shared ones
    (the union over the ``shared_by`` scenarios), ``scenario_ranges`` each scenario's own."""
    sweeps: list[Sweep]                 # the last round's
    ranges: dict[str, tuple[float, float, str]]
    rounds: list[dict[str, float]]      # each round's shared high ends
    scenario_ranges: dict[str, dict[str, tuple[float, float, str]]] = field(default_factory=dict)
    shared_by: tuple[str, ...] = ()

    def own(self) -> dict[str, dict[str, tuple[float, float, str]]]:
        """The ranges of each scenario outside ``shared_by`` that differ from the shared ones (what
        its ``[sampling.<scenario>.<weight>]`` tables say): it samples up to its own edges."""
        return {scenario: differ for scenario, ranges in self.scenario_ranges.items() if scenario not in self.shared_by
                if (differ := {w: r for w, r in ranges.items() if not _same(r, self.ranges[w])})}

    def fragment(self, where: str = "this configuration") -> str:
        """The ``[sampling]`` tables for study.toml, or for a configuration directory's
        ``calibration/<preset>.toml`` (``where``: what was assessed, in words): the union's, then
        each scenario's own where it differs."""
        lines = [f"# acstudy ranges: the paper's 4.1 sensitivity assessment on {where}"]
        tables = [(weight, r) for weight, r in self.ranges.items()]
        tables += [(f"{scenario}.{weight}", r) for scenario, ranges in self.own().items() for weight, r in ranges.items()]
        for key, (low, high, scale) in tables:
            lines += ["", f"[sampling.{key}]", f"low = {low:.6g}", f"high = {high:.6g}", f'scale = "{scale}"']
        return "\n".join(lines) + "\n"


def _same(a: tuple[float, float, str], b: tuple[float, float, str]) -> bool:
    """Two ranges that print alike (6 significant digits, as the fragment writes them)."""
    return all(f"{x:.6g}" == f"{y:.6g}" for x, y in zip(a[:2], b[:2])) and a[2] == b[2]


def range_of(low: float, high: float) -> tuple[float, float, str]:
    """(low, high, scale) of a range: log where it spans more than ``LOG_SCALE_SPAN``."""
    return low, high, "log" if high > LOG_SCALE_SPAN * low else "linear"


def assess_ranges(config: ResolvedConfig, scenarios: list[str] | None = None, workers: int = 1,
                  rounds: int = 1, progress=None) -> RangeResult:
    """Section 4.1 for each SLMPC scenario of ``scenarios`` (default: the study's): one pass (the
    paper's), or ``rounds`` passes, each with the held weights at the centres of the ranges the
    last one found, stopping early once every high end moves by less than ``SETTLED_RATIO``
    (module docstring: they do not settle on this controller). The ranges are those of the
    weights some assessed scenario studies (K_dsetpoint only with full-setpoint)."""
    scenarios = scenarios or [s for s in config.study.scenarios if families.family(s).is_mpc]
    if not scenarios:
        raise ValueError("no SLMPC scenario to assess: name one of " + ", ".join(families.mpc_names()))
    sampling = config.study.sampling
    studied = {s: studied_weights(s) for s in scenarios}   # the paper's three; full-setpoint's K_dsetpoint too
    weights = [w for w in SAMPLED_WEIGHTS if any(w in studied[s] for s in scenarios)]
    lows = {w: getattr(sampling, w).low for w in weights}
    highs = {w: EQ37_RANGES[w][1] if w in EQ37_RANGES else getattr(sampling, w).high for w in weights}
    # The paper's scenarios share one range of each weight, as eq. 37 serves both of the
    # paper's; a scenario with a weight beyond eq. 37 (full-setpoint) has its own.
    shared_by = tuple(s for s in scenarios if set(studied[s]) <= set(PAPER_WEIGHTS)) or tuple(scenarios)

    def sharing(weight, own):   # the shared scenarios that study the weight
        return [s for s in shared_by if weight in own[s]]

    first = {w: math.sqrt(low * high) for w, (low, high) in EQ37_RANGES.items()}   # the first pass's
    centre = {s: first for s in scenarios}
    assessment = Assessment(config, workers, progress)
    sweeps, history, own = [], [], {}
    for round_ in range(rounds):
        sweeps = [assessment.sweep(scenario, weight, {w: v for w, v in centre[scenario].items() if w != weight and w in studied[scenario]},
                                   lows[weight])
                  for scenario in scenarios for weight in studied[scenario]]
        # a range, even if flat: at least one grid step
        own = {s.scenario: {} for s in sweeps}
        for s in sweeps:
            own[s.scenario][s.weight] = max(s.high, lows[s.weight] * 10 ** (1 / GRID_STEPS_PER_DECADE))
        new = {weight: max(own[s][weight] for s in (sharing(weight, own) or scenarios) if weight in own[s])
               for weight in weights}
        history.append(dict(new))
        settled = all(max(new[w], highs[w]) / min(new[w], highs[w]) <= SETTLED_RATIO for w in weights)
        highs = new
        # each scenario's next pass holds the others at the centres of the ranges it samples
        centre = {s: {w: math.sqrt(lows[w] * (highs[w] if s in shared_by else high)) for w, high in own[s].items()}
                  for s in scenarios}
        if settled and round_ > 0:
            break
    return RangeResult(sweeps, {w: range_of(lows[w], highs[w]) for w in weights}, history,
                       {s: {w: range_of(lows[w], high) for w, high in own[s].items()} for s in scenarios}, shared_by)
