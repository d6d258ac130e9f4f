"""Drive cycles: a speed trace v(t) loaded from CSV, sampled at the 1-s control period."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

MPH_TO_MPS = 0.44704  # exact, by definition of the international mile
KPH_TO_MPS = 1.0 / 3.6

#: Recognised speed columns and their conversion to m/s.
SPEED_COLUMNS = {"speed_mph": MPH_TO_MPS, "speed_kph": KPH_TO_MPS, "speed_mps": 1.0}


class DriveCycleError(ValueError):
    """A drive-cycle file is missing, malformed or physically impossible."""


@dataclass(frozen=True)
class DriveCycle:
    """Vehicle speed trace.

    Attributes:
        name: label for reports.
        time_s: sample times [s], strictly increasing, starting at 0.
        speed_mps: vehicle speed v [m/s] at each sample, finite and >= 0.
    """
    name: str
    time_s: np.ndarray
    speed_mps: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1])

    def speed_at(self, t_s: float) -> float:
        """Speed [m/s] at ``t_s`` by linear interpolation (held at the ends)."""
        return float(np.interp(t_s, self.time_s, self.speed_mps))

    def per_second(self, n_steps: int) -> list[float]:
        """Speeds at t = 0, 1, ..., n_steps-1 s as plain floats (the control-step grid)."""
        return [float(v) for v in np.interp(np.arange(n_steps, dtype=float), self.time_s, self.speed_mps)]


def load_drive_cycle(path: str | Path) -> DriveCycle:
    """Load a cycle from a CSV with a ``time_s`` column and one of ``speed_mph``,
    ``speed_kph`` or ``speed_mps``.

    Raises:
        DriveCycleError: naming the file, the row and what is wrong.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise DriveCycleError(f"{path}: cannot read drive cycle: {exc.strerror}") from exc
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        raise DriveCycleError(f"{path}: empty file; expected a header 'time_s,speed_mph'")
    header = [h.strip() for h in rows[0]]
    if "time_s" not in header:
        raise DriveCycleError(f"{path}: missing column 'time_s' (header is {header})")
    speed_cols = [c for c in header if c in SPEED_COLUMNS]
    if not speed_cols:
        raise DriveCycleError(f"{path}: missing speed column; expected one of "
                              f"{', '.join(SPEED_COLUMNS)} (header is {header})")
    ti, si = header.index("time_s"), header.index(speed_cols[0])
    factor = SPEED_COLUMNS[speed_cols[0]]
    times, speeds = [], []
    for n, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        try:
            t, v = float(row[ti]), float(row[si])
        except (ValueError, IndexError):
            raise DriveCycleError(f"{path}: line {n}: not a number in 'time_s' or "
                                  f"'{speed_cols[0]}': {row}") from None
        if not (math.isfinite(t) and math.isfinite(v)):
            raise DriveCycleError(f"{path}: line {n}: non-finite value {row}")
        if v < 0:
            raise DriveCycleError(f"{path}: line {n}: negative speed {v} in '{speed_cols[0]}'")
        if times and t <= times[-1]:
            raise DriveCycleError(f"{path}: line {n}: time {t} s does not increase "
                                  f"(previous {times[-1]} s); time must be strictly increasing")
        times.append(t)
        speeds.append(v * factor)
    if len(times) < 2:
        raise DriveCycleError(f"{path}: needs at least two samples, found {len(times)}")
    if times[0] != 0.0:
        raise DriveCycleError(f"{path}: time must start at 0 s, starts at {times[0]} s")
    return DriveCycle(path.stem, np.array(times), np.array(speeds))


def sc03() -> DriveCycle:
    """The EPA SC03 schedule bundled with acstudy (see ``plant/data/README.md``)."""
    with resources.as_file(resources.files("plant") / "data" / "sc03.csv") as p:
        cycle = load_drive_cycle(p)
    return DriveCycle("SC03", cycle.time_s, cycle.speed_mps)
