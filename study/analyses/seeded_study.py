"""The seeded bound from every run of one family in a finished study (``acstudy bound --seed F
--seed-sample all``): a search from one seed is evidence from one start, so this runs it from
each of the study's distinct runs of that family and reports the best, with the spread.

Runs whose metrics are equal to the last digit (for example the clutch-only samples that never
declutch and run as the baseline does) are one seed: the search is deterministic, so it is run
once for them and the others are listed with it. With ``comfort="baseline"`` a run outside the
baseline's comfort level (plus the budget) cannot start the search and is counted, not searched.

Each seed's outcome is kept, atomically, in ``seeded/<key>.json`` of the study folder, ``key``
the SHA-256 of the configuration's hash and every option that changes a search: a killed sweep
run again with the same options searches only the seeds it had not finished.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import pandas as pd

from study import families
from study.batch.files import write_file
from study.config import ResolvedConfig
from study.loop.build import PARAMETER_COLUMNS
from study.report.findings import within_comfort

#: The metrics that identify a run (equal to the last digit: the same run).
RUN_IDENTITY = ("energy_total_kj", "rmse_c", "rmse_settled_c", "clutch_changes")
#: The folder of a study that keeps the sweeps' outcomes.
SEEDED_FOLDER = "seeded"


@dataclass
class Seed:
    """One distinct run of the family: its sample, the samples with the same run, its parameters."""
    sample_id: int
    same_as: list[int]
    parameters: dict[str, float]
    clutch: str
    energy_kj: float
    clutch_changes_per_min: float


@dataclass
class SeedOutcome:
    """A seed's search: per cap met, its energy [kJ], RMSEs [°C] and clutch rate [1/min]; the
    message of the cap it could not meet (None: every cap met)."""
    sample_id: int
    same_as: list[int]
    seed_energy_kj: float
    seed_changes_per_min: float
    caps: list[dict] = field(default_factory=list)
    not_met: str | None = None
    wall_time_s: float = 0.0

    def final_energy_kj(self) -> float:
        """The energy at the last cap asked for, or inf if a cap was not met."""
        return self.caps[-1]["energy_kj"] if self.caps and self.not_met is None else math.inf


def study_seeds(rows: pd.DataFrame, controller: str, limits_c: tuple[float, float] | None):
    """The distinct ok runs of ``controller`` in ``rows`` (one cycle and preset), in sample order,
    and how many distinct runs lie outside ``limits_c`` (None: no limit)."""
    runs = rows[(rows["scenario"] == controller) & (rows["status"] == "ok")].sort_values("sample_id")
    names = [n for n in families.family(controller).parameters if n in PARAMETER_COLUMNS]
    seeds, outside, seen = [], 0, {}
    for _, row in runs.iterrows():
        identity = tuple(float(row[c]) for c in RUN_IDENTITY)
        if identity in seen:   # the same run: listed with its seed (None: outside the comfort)
            if seen[identity] is not None:
                seen[identity].same_as.append(int(row["sample_id"]))
            continue
        if limits_c is not None and not within_comfort(float(row["rmse_c"]), float(row["rmse_settled_c"]), limits_c):
            outside += 1
            seen[identity] = None
            continue
        parameters = {n: float(row[n]) for n in names if not math.isnan(float(row[n]))}
        seed = Seed(int(row["sample_id"]), [], parameters, str(row.get("clutch", "") or "relaxed"),
                    float(row["energy_total_kj"]), float(row["clutch_changes_per_min"]))
        seen[identity] = seed
        seeds.append(seed)
    return seeds, outside


def sweep_key(config: ResolvedConfig, controller: str, options: dict) -> str:
    """The name of a sweep's outcome file: what changes a search, hashed."""
    text = json.dumps({"config": config.hash(), "controller": controller, **options}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def outcome_path(study_root: Path, key: str) -> Path:
    return Path(study_root) / SEEDED_FOLDER / f"{key}.json"


def load_outcomes(path: Path) -> dict[int, SeedOutcome]:
    """The outcomes a sweep kept, by sample; a file that is not a sweep's is ignored (the sweep
    starts over and writes it anew)."""
    try:
        kept = json.loads(path.read_text())
        return {int(o["sample_id"]): SeedOutcome(**o) for o in kept["outcomes"]}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def save_outcomes(path: Path, outcomes: dict[int, SeedOutcome], options: dict) -> None:
    """Keep every outcome so far, atomically (a kill leaves the last complete file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    body = {"options": options, "outcomes": [asdict(o) for _, o in sorted(outcomes.items())]}
    write_file(path, (json.dumps(body, indent=1, default=str) + "\n").encode())


def search_seed(config: ResolvedConfig, controller: str, seed: Seed, options: dict) -> SeedOutcome:
    """One seed's :func:`study.analyses.seeded_bound.clutch_rate_frontier` (``options`` its keywords),
    as a :class:`SeedOutcome` (a worker's job: no output)."""
    from study.analyses.seeded_bound import CapNotMet, clutch_rate_frontier

    started = time.perf_counter()
    outcome = SeedOutcome(seed.sample_id, seed.same_as, seed.energy_kj, seed.clutch_changes_per_min)
    try:
        results = clutch_rate_frontier(config, controller, seed.parameters, seed.clutch, **options)
    except CapNotMet as exc:
        results, outcome.not_met = exc.results, str(exc)
    outcome.caps = [{"cap": r.rate_cap, "energy_kj": r.metrics["energy_total_kj"], "rmse_c": r.metrics["rmse_c"],
                     "rmse_settled_c": r.metrics["rmse_settled_c"],
                     "clutch_changes_per_min": r.metrics["clutch_changes_per_min"]} for r in results]
    outcome.wall_time_s = time.perf_counter() - started
    return outcome


def outcomes_frame(outcomes: list[SeedOutcome], baseline_kj: float) -> pd.DataFrame:
    """One row per seed: its samples, the seed's energy and rate, and per cap the energy, saving
    against ``baseline_kj`` [%], RMSEs and rate; sorted by the last cap's energy (unmet last)."""
    rows = []
    for o in sorted(outcomes, key=lambda o: (o.final_energy_kj(), o.sample_id)):
        row = {"sample_id": o.sample_id, "same_as": " ".join(map(str, o.same_as)), "seed_energy_kj": o.seed_energy_kj,
               "seed_saving_pct": 100 * (1 - o.seed_energy_kj / baseline_kj),
               "seed_clutch_changes_per_min": o.seed_changes_per_min}
        for cap in o.caps:
            label = "bound" if cap["cap"] is None else f"cap_{cap['cap']:g}"
            row |= {f"{label}_energy_kj": cap["energy_kj"], f"{label}_saving_pct": 100 * (1 - cap["energy_kj"] / baseline_kj),
                    f"{label}_rmse_c": cap["rmse_c"], f"{label}_rmse_settled_c": cap["rmse_settled_c"],
                    f"{label}_clutch_changes_per_min": cap["clutch_changes_per_min"]}
        row["not_met"] = o.not_met or ""
        rows.append(row)
    return pd.DataFrame(rows)
