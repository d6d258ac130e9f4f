"""Latin Hypercube samples of the three MPC weights (paper 4.1, eq. 37), and of the set-point's
move weight that only full-setpoint studies.

One seeded draw of ``scipy.stats.qmc.LatinHypercube`` in the unit cube of the paper's three
weights, and one of its own for ``k_dsetpoint`` (seed + :data:`SETPOINT_WEIGHT_SEED_OFFSET`): the
four columns are still a Latin Hypercube (each column one point per stratum, in an independent
random order), and the paper's three are the same draw whether or not a study runs full-setpoint.
Each is stored twice: the unit-cube coordinates and the weight scaled to its shared range
(``[sampling.<weight>]``, linear or log). A scenario with a range of its own
(``[sampling.<scenario>.<weight>]``, :mod:`study.weight_ranges`) maps the same unit-cube
coordinates onto it when the study plans its tasks (``study.batch.run.plan_tasks``), so every
task row holds the weights it ran with.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import pandas as pd
from scipy.stats import qmc

from study.settings import PAPER_WEIGHTS, SAMPLED_WEIGHTS, SETPOINT_WEIGHT, Sampling, WeightRange

#: Weight order of the sample columns (the paper's eq. 37 order); SAMPLED_WEIGHTS adds the weight
#: drawn on its own after them (full-setpoint's fourth).
WEIGHTS = PAPER_WEIGHTS
#: Added to ``sampling.seed`` for the ``k_dsetpoint`` column's draw (the peers take 1-3).
SETPOINT_WEIGHT_SEED_OFFSET = 4


def scale(unit: np.ndarray, rng: WeightRange) -> np.ndarray:
    """Map unit-cube coordinates to a weight range, linearly or logarithmically."""
    if rng.scale == "log":
        return np.exp(np.log(rng.low) + unit * (np.log(rng.high) - np.log(rng.low)))
    return rng.low + unit * (rng.high - rng.low)


def draw_samples(sampling: Sampling, weights: tuple[str, ...] = SAMPLED_WEIGHTS) -> pd.DataFrame:
    """``n_samples`` LHS points: columns sample_id, unit_<w> and <w> for each of ``weights`` (the
    paper's three, and ``k_dsetpoint`` where the study samples it: StudyConfig.sampled_weights)."""
    paper = qmc.LatinHypercube(d=len(WEIGHTS), rng=np.random.default_rng(sampling.seed)).random(sampling.n_samples)
    unit = paper
    if SETPOINT_WEIGHT in weights:
        own = qmc.LatinHypercube(d=1, rng=np.random.default_rng(sampling.seed + SETPOINT_WEIGHT_SEED_OFFSET))
        unit = np.column_stack([paper, own.random(sampling.n_samples)])
    frame = pd.DataFrame({"sample_id": np.arange(sampling.n_samples)})
    for j, name in enumerate(SAMPLED_WEIGHTS[:unit.shape[1]]):
        frame[f"unit_{name}"] = unit[:, j]
        frame[name] = scale(unit[:, j], getattr(sampling, name))
    return frame


#: Added to ``sampling.seed`` for each peer family's own Latin Hypercube, so no two families (and
#: not the SLMPC weights) share one draw.
PEER_SEED_OFFSETS = {"thermostat": 1, "setpoint": 2, "thermostat-setpoint": 3}
#: A thermostat's parameters in a peer family's draw, then the set-point offset's.
THERMOSTAT_DRAWN = ("upper_band_k", "lower_band_k", "centre_from_settled_k", "min_on_s", "min_off_s")
SETPOINT_DRAWN = ("setpoint_offset_k",)


def drawn_names(family: str) -> tuple[str, ...]:
    """The parameters a rule-based family's draw (or search) sets, in draw order."""
    return {"thermostat": THERMOSTAT_DRAWN, "setpoint": SETPOINT_DRAWN,
            "thermostat-setpoint": THERMOSTAT_DRAWN + SETPOINT_DRAWN}[family]


def peer_point(drawn: dict[str, float], settled_offset_k: Callable[[], float] | None) -> dict[str, float]:
    """A rule-based family's parameters from drawn values: a thermostat band's
    ``centre_offset_k`` is where the preset's baseline air settles, less T_ref
    (``settled_offset_k()``), plus the drawn ``centre_from_settled_k`` (plus the set-point
    offset for the combined peer, whose air settles that much warmer). Rounded to 9 digits."""
    drawn = dict(drawn)
    if "centre_from_settled_k" in drawn:
        drawn["centre_offset_k"] = (settled_offset_k() + drawn.pop("centre_from_settled_k")
                                    + drawn.get("setpoint_offset_k", 0.0))
    return {name: float(round(value, 9)) for name, value in drawn.items()}


def draw_peer_points(config, family: str, settled_offset_k: Callable[[], float],
                     count: int | None = None) -> list[dict[str, float]]:
    """``count`` (default ``sampling.n_samples``, the budget of an SLMPC scenario) LHS points of a
    rule-based family's own parameters over ``[peers.lhs]``, made into parameters by
    :func:`peer_point`; ``settled_offset_k()`` is asked once, only by a family with a band."""
    study = config.study
    names = drawn_names(family)
    ranges = study.peers.lhs.ranges(names)
    sampler = qmc.LatinHypercube(d=len(names), rng=np.random.default_rng(study.sampling.seed + PEER_SEED_OFFSETS[family]))
    unit = sampler.random(study.sampling.n_samples if count is None else count)
    settled = settled_offset_k() if "centre_from_settled_k" in names else 0.0
    return [peer_point({name: float(lo + u * (hi - lo)) for name, (lo, hi), u in zip(names, ranges.values(), row)},
                       lambda: settled)
            for row in unit]
