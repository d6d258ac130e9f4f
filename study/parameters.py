"""Weight-tuning study configuration (paper Section 4.1, eq. 37)."""

from __future__ import annotations

from dataclasses import dataclass

from plant.configuration import param, section

SCENARIOS = ("clutch-only", "full")
CLUTCH_TREATMENTS = ("relaxed", "exact")


@dataclass(frozen=True)
class WeightRange:
    low: float = param(1.0, "-", lo=0, hi=1e7, source="eq. 37 lower bound")
    high: float = param(50.0, "-", lo=0, hi=1e7, source="eq. 37 upper bound")
    scale: str = param("linear", "-", choices=("linear", "log"), source="paper samples linearly")

    def __post_init__(self):
        if self.high <= self.low:
            raise ValueError(f"a weight range needs high > low (got low = {self.low}, high = {self.high})")
        if self.scale == "log" and self.low <= 0:
            raise ValueError("a 'log' weight range needs low > 0")


@dataclass(frozen=True)
class Sampling:
    n_samples: int = param(300, "-", lo=1, hi=100000, source="paper 4.1: 300 LHS samples")
    seed: int = param(20240613, "-", lo=0, hi=2**32 - 1, source="fixed seed: same samples every run")
    k_dpic: WeightRange = section(lambda: WeightRange(1.0, 1000.0))
    k_tair: WeightRange = section(lambda: WeightRange(1.0, 50.0))
    k_w: WeightRange = section(lambda: WeightRange(1.0, 50.0))


@dataclass(frozen=True)
class StudyConfig:
    name: str = param("default", "-", source="output folder name under outputs/")
    scenarios: tuple[str, ...] = param(SCENARIOS, "-", choices=SCENARIOS, source="paper 3.4.5")
    clutch_treatments: tuple[str, ...] = param(("relaxed",), "-", choices=CLUTCH_TREATMENTS, source="the paper's relaxed-and-rounded clutch; 'exact' enumerates clutch patterns")
    workers: int = param(2, "-", lo=1, hi=512, source="joblib workers (this machine has 2 cores)")
    poi_clutch_frequencies_per_min: tuple[float, ...] = param((0.0, 0.2, 1.01, 2.03, 10.7, 16.2), "1/min", lo=0, hi=1000, source="paper Table 2")
    poi_tolerance_per_min: float = param(0.35, "1/min", lo=0, hi=100, source="a run is 'at' a POI frequency within this (about 3 clutch changes in 596 s)")
    hypervolume_reference_rmse_c: float = param(10.0, "degC", lo=0, hi=100, source="reference point: an RMSE beyond 10 degC is no longer air conditioning")
    hypervolume_reference_clutch_per_min: float = param(20.0, "1/min", lo=0, hi=1000, source="reference point: above the paper's highest frequency (16.2/min)")
    sampling: Sampling = section(Sampling)

    def __post_init__(self):
        if not self.scenarios:
            raise ValueError("key 'scenarios' must name at least one scenario")
        if not self.clutch_treatments:
            raise ValueError("key 'clutch_treatments' must name at least one treatment")

    def result_defining(self) -> dict:
        """The part of the study configuration that changes results (not name or workers)."""
        from plant.configuration import to_dict
        d = to_dict(self)
        d.pop("name")
        d.pop("workers")
        d.pop("poi_clutch_frequencies_per_min")
        d.pop("poi_tolerance_per_min")
        d.pop("hypervolume_reference_rmse_c")
        d.pop("hypervolume_reference_clutch_per_min")
        return d
