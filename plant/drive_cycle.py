"""Drive cycles: a speed trace v(t) loaded from CSV, sampled at the 1-s control period.

Four EPA schedules ship with acstudy (``plant/data/``, provenance in its README): SC03 (the
paper's A/C test), UDDS, HWFET and US06. :func:`resolve_cycle` takes a bundled name or a CSV
path. A cycle carries its own run length (SC03 and US06: the published 596 s, although their
files run to 600 s; UDDS and HWFET: the file's last time stamp) and a content hash, both part of
a study's identity.

CSV format: a header row with ``time_s`` and exactly one of ``speed_mph``, ``speed_kph`` or
``speed_mps``; then one row per sample, time starting at 0 s and strictly increasing (any step;
the loop reads the speed at each whole second by linear interpolation), speeds finite, >= 0 and
at most ``MAX_SPEED_MPS`` (150 m/s). UTF-8 (a byte-order mark is accepted); other columns are ignored.
"""

from __future__ import annotations

import csv
import hashlib
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from plant.configuration import did_you_mean

MPH_TO_MPS = 0.44704  # exact, by definition of the international mile
KPH_TO_MPS = 1.0 / 3.6

#: Recognised speed columns and their conversion to m/s.
SPEED_COLUMNS = {"speed_mph": MPH_TO_MPS, "speed_kph": KPH_TO_MPS, "speed_mps": 1.0}
#: Highest speed a cycle may hold [m/s] (540 km/h, 336 mph): above the fastest production road car
#: with A/C, the Bugatti Chiron Super Sport 300+ (490.48 km/h = 136.2 m/s, Ehra-Lessien, 2019). A
#: faster value is a unit or typing error and would drive the plant far outside its physics.
MAX_SPEED_MPS = 150.0


#: The closed loop's control step [s]: the controller acts and the speed is read once a second
#: (the paper's T_s = 1 s); a run shorter than one step has nothing to simulate.
CONTROL_STEP_S = 1.0


class DriveCycleError(ValueError):
    """A drive-cycle file is missing, malformed or physically impossible."""


@dataclass(frozen=True, eq=False)
class DriveCycle:
    """Vehicle speed trace.

    Attributes:
        name: label for reports.
        time_s: sample times [s], strictly increasing, starting at 0.
        speed_mps: vehicle speed v [m/s] at each sample, finite, in [0, MAX_SPEED_MPS].
    """
    name: str
    time_s: np.ndarray
    speed_mps: np.ndarray
    declared_length_s: float | None = None

    @property
    def duration_s(self) -> float:
        """Time of the last sample [s]."""
        return float(self.time_s[-1])

    @property
    def length_s(self) -> float:
        """The cycle's own run length [s]: its declared length, else its last time stamp."""
        return self.declared_length_s if self.declared_length_s is not None else self.duration_s

    @property
    def sha256(self) -> str:
        """Content hash (16 hex digits) of the time and speed samples and the run length."""
        digest = hashlib.sha256(np.ascontiguousarray(self.time_s, dtype=float).tobytes())
        digest.update(np.ascontiguousarray(self.speed_mps, dtype=float).tobytes())
        digest.update(repr(self.length_s).encode())
        return digest.hexdigest()[:16]

    def __eq__(self, other) -> bool:
        return isinstance(other, DriveCycle) and self.identity() == other.identity()

    def __hash__(self) -> int:
        return hash(self.sha256)

    def identity(self) -> dict:
        """What identifies the cycle in a study: name, content hash and run length."""
        return {"name": self.name, "sha256": self.sha256, "length_s": self.length_s}

    def run_length_s(self, configured_s: float = 0.0) -> float:
        """Seconds to simulate: ``configured_s``, or the cycle's own length when it is 0.

        Raises:
            DriveCycleError: if ``configured_s`` runs past the cycle's last sample.
        """
        if configured_s == 0.0:
            if self.length_s < CONTROL_STEP_S:
                raise DriveCycleError(
                    f"cycle {self.name} lasts {self.length_s:g} s, shorter than one {CONTROL_STEP_S:g}-s "
                    "control step: nothing to simulate; give a cycle of at least 1 s")
            return self.length_s
        if configured_s < CONTROL_STEP_S:
            raise DriveCycleError(
                f"simulation.run_length_s = {configured_s:g} s is shorter than one {CONTROL_STEP_S:g}-s "
                "control step; use at least 1 s, or 0 for the cycle's own length")
        if configured_s > self.duration_s:
            raise DriveCycleError(
                f"simulation.run_length_s = {configured_s:g} s runs past the end of cycle "
                f"{self.name} ({self.duration_s:g} s); use at most {self.duration_s:g} s, or 0 "
                "for the cycle's own length")
        return configured_s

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
        text = path.read_bytes().decode("utf-8-sig")
    except OSError as exc:
        raise DriveCycleError(f"{path}: cannot read drive cycle: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise DriveCycleError(f"{path}: not a UTF-8 text file (byte {exc.start}); expected a CSV "
                              "with a header 'time_s,speed_mph'") from None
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
    if len(speed_cols) > 1 or header.count("time_s") > 1:
        raise DriveCycleError(f"{path}: ambiguous header {header}; expected one 'time_s' and "
                              f"exactly one of {', '.join(SPEED_COLUMNS)}")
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
        if v * factor > MAX_SPEED_MPS:
            raise DriveCycleError(f"{path}: line {n}: speed {v:g} in '{speed_cols[0]}' is {v * factor:.4g} m/s, "
                                  f"faster than any road vehicle; expected at most {MAX_SPEED_MPS:g} m/s "
                                  f"({MAX_SPEED_MPS / factor:.4g} in '{speed_cols[0]}')")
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


@dataclass(frozen=True)
class BundledCycle:
    file: str
    label: str
    declared_length_s: float | None
    source: str


#: The schedules shipped in ``plant/data/`` (see its README for provenance and cross-checks).
BUNDLED_CYCLES = {
    "sc03": BundledCycle("sc03.csv", "SC03", 596.0, "EPA SC03 (40 CFR 86 App. I(h)); 596 s as published summaries and the paper's Table 2 frequencies state"),
    "udds": BundledCycle("udds.csv", "UDDS", None, "EPA Urban Dynamometer Driving Schedule (FTP-72), 1369 s"),
    "hwfet": BundledCycle("hwfet.csv", "HWFET", None, "EPA Highway Fuel Economy Test, 765 s"),
    "us06": BundledCycle("us06.csv", "US06", 596.0, "EPA US06 (SFTP aggressive driving), published length 596 s"),
}


def bundled_cycle(name: str) -> DriveCycle:
    """A bundled schedule by name (``sc03``, ``udds``, ``hwfet``, ``us06``)."""
    entry = BUNDLED_CYCLES[name]
    with resources.as_file(resources.files("plant") / "data" / entry.file) as p:
        cycle = load_drive_cycle(p)
    return DriveCycle(entry.label, cycle.time_s, cycle.speed_mps, entry.declared_length_s)


def resolve_cycle(spec: str | Path | None, named_by: str | None = None) -> DriveCycle:
    """A bundled cycle by name (case-insensitive), a CSV file by path, or SC03 for None.

    ``named_by`` is where ``spec`` came from, for the error of one that is neither (e.g.
    "study.toml: key 'cycle'"); by default the ``--cycle`` option."""
    if spec is None:
        return bundled_cycle("sc03")
    text = str(spec)
    if text.lower() in BUNDLED_CYCLES:
        return bundled_cycle(text.lower())
    path = Path(text)
    if not path.is_file():
        what = f"--cycle {text!r}:" if named_by is None else f"{named_by}: {text!r} is"
        raise DriveCycleError(f"{what} neither a bundled cycle ({', '.join(BUNDLED_CYCLES)}) "
                              "nor an existing CSV file" + did_you_mean(text, BUNDLED_CYCLES))
    return load_drive_cycle(path)


def sc03() -> DriveCycle:
    """The EPA SC03 schedule bundled with acstudy (see ``plant/data/README.md``)."""
    return bundled_cycle("sc03")
