"""Latin Hypercube samples of the three MPC weights (paper 4.1, eq. 37).

One seeded draw of ``scipy.stats.qmc.LatinHypercube`` in the unit cube, stored twice: the
unit-cube coordinates and the weights scaled to their ranges (linear or log per weight).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.stats import qmc

from study.settings import Sampling, WeightRange

#: Weight order of the sample columns (the paper's eq. 37 order).
WEIGHTS = ("k_dpic", "k_tair", "k_w")


def scale(unit: np.ndarray, rng: WeightRange) -> np.ndarray:
    """Map unit-cube coordinates to a weight range, linearly or logarithmically."""
    if rng.scale == "log":
        return np.exp(np.log(rng.low) + unit * (np.log(rng.high) - np.log(rng.low)))
    return rng.low + unit * (rng.high - rng.low)


def draw_samples(sampling: Sampling) -> pd.DataFrame:
    """``n_samples`` LHS points: columns sample_id, unit_<w> and <w> for each weight."""
    sampler = qmc.LatinHypercube(d=len(WEIGHTS), rng=np.random.default_rng(sampling.seed))
    unit = sampler.random(sampling.n_samples)
    frame = pd.DataFrame({"sample_id": np.arange(sampling.n_samples)})
    for j, name in enumerate(WEIGHTS):
        frame[f"unit_{name}"] = unit[:, j]
        frame[name] = scale(unit[:, j], getattr(sampling, name))
    return frame
