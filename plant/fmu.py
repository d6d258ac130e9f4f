"""An FMI 2.0 co-simulation FMU run with FMPy behind the :class:`plant.interface.Plant` protocol,
as its plant map (:mod:`plant.fmu_map`) says.

The communication step is 1 s, the control step. Each :meth:`FMUPlant.reset` instantiates the
FMU afresh (a run starts from the FMU's own initial state), so parallel workers never share an
instance. A failing FMI call raises :class:`~plant.fmu_map.FMUError` (a failed task row in a
study, exit 2 in ``simulate``). The mapped values of a run's first communication points are
checked against physical ranges (:data:`~plant.fmu_map.PLAUSIBLE`): one outside them means the
map's unit is not the FMU's, a :class:`~plant.configuration.ConfigError`.
"""

from __future__ import annotations

import atexit
import hashlib
import math
import shutil
import tempfile
import weakref
import zipfile
from functools import lru_cache
from pathlib import Path

from plant.configuration import ConfigError
from plant.fmu_map import (COMMUNICATION_STEP_S, PLAUSIBILITY_POINTS, PLAUSIBLE, FMUError, FMUSource, PlantMap,
                            load_plant_map)
from plant.interface import Commands, Measurements, StepRecord
from plant.properties import KELVIN


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def load_fmu_source(spec: str, map_path: Path | None) -> FMUSource:
    """``--plant fmu:PATH`` and ``--plant-map MAP``: the FMU read, its platform binary found, and
    every mapped variable checked for existence, type, causality and unit."""
    import fmpy
    from fmpy import platform as host_platform

    if not spec.startswith("fmu:") or len(spec) == 4:
        raise ConfigError(f"--plant {spec!r}: expected fmu:PATH.fmu (the bundled plant needs no --plant)")
    if map_path is None:
        raise ConfigError("--plant fmu:... needs --plant-map MAP.toml (which FMU variable is which signal)")
    path = Path(spec[4:])
    if not path.is_file():
        raise ConfigError(f"--plant {spec!r}: {path}: no such file")
    plant_map = load_plant_map(map_path)
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
        description = fmpy.read_model_description(str(path), validate=False)
    except Exception as exc:  # noqa: BLE001  (zipfile, lxml and fmpy raise many kinds)
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"{path}: not a readable FMU (corrupt, or not a zip holding modelDescription.xml): "
                          f"{reason}") from None
    if description.fmiVersion != "2.0":
        raise ConfigError(f"{path}: FMI version {description.fmiVersion}; acstudy runs FMI 2.0 co-simulation FMUs")
    if description.coSimulation is None:
        raise ConfigError(f"{path}: not a co-simulation FMU (model exchange only); export it for co-simulation")
    identifier = description.coSimulation.modelIdentifier
    suffix = {"linux64": ".so", "darwin64": ".dylib", "win64": ".dll"}.get(host_platform, ".so")
    binary = f"binaries/{host_platform}/{identifier}{suffix}"
    if binary not in names:
        present = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2})
        raise ConfigError(f"{path}: no binary for this platform ({binary} is missing; the FMU has binaries for "
                          f"{', '.join(present) or 'no platform'}): export it for {host_platform}")
    variables = {v.name: v for v in description.modelVariables}
    for section, table, causality in (("inputs", plant_map.inputs, "input"),
                                      ("measurements", plant_map.measurements, "output"),
                                      ("signals", plant_map.signals, "output")):
        for signal in table.values():
            for name in signal.variables:
                where = f"{plant_map.path} [{section}] {signal.name}"
                variable = variables.get(name)
                if variable is None:
                    close = [v for v in variables if v.lower() == name.lower()]
                    hint = f" (did you mean {close[0]!r}?)" if close else ""
                    raise ConfigError(f"{where}: the FMU {path.name} has no variable {name!r}{hint}")
                if variable.type != "Real":
                    raise ConfigError(f"{where}: FMU variable {name!r} is of type {variable.type}; expected Real")
                if variable.causality != causality:
                    raise ConfigError(f"{where}: FMU variable {name!r} has causality {variable.causality!r}; "
                                      f"expected {causality!r}")
                declared = variable.unit or (variable.declaredType.unit if variable.declaredType else None)
                if declared and declared != signal.unit:
                    raise ConfigError(f"{where}: unit mismatch: the FMU declares {declared!r} for {name!r}, "
                                      f"the map says {signal.unit!r}")
    _check_inputs_distinct(plant_map)
    source = FMUSource(str(path.resolve()), plant_map, identifier, description.guid, _sha256(path))
    try:
        _loaded(source.fmu_path, source.sha256)
    except Exception as exc:  # noqa: BLE001  (fmpy, ctypes: a missing runtime, a wrong architecture)
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"{path}: its binary {binary} cannot be loaded ({reason}): a runtime it needs "
                          "is missing, or it was built for another machine") from None
    return source


def _check_inputs_distinct(plant_map: PlantMap) -> None:
    """Two commands on one FMU input would overwrite each other."""
    seen: dict[str, str] = {}
    for name, signal in plant_map.inputs.items():
        variable = signal.variables[0]
        if variable in seen:
            raise ConfigError(f"{plant_map.path} [inputs]: keys '{seen[variable]}' and '{name}' both map FMU "
                              f"variable {variable!r}; each input needs its own")
        seen[variable] = name


def _extract_once(fmu_path: str, sha256: str) -> Path:
    """The FMU extracted into the acstudy cache (``fmu/<sha256>``, shared by every process and
    kept, so a killed worker leaves nothing behind); extracted atomically the first time."""
    import fmpy
    from plant.property_cache import cache_dir
    target = cache_dir() / "fmu" / sha256
    if (target / "modelDescription.xml").is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{sha256[:12]}-", dir=target.parent))
    fmpy.extract(fmu_path, str(staging))
    try:
        staging.rename(target)
    except OSError:  # another process extracted it first
        shutil.rmtree(staging, ignore_errors=True)
    return target


@lru_cache(maxsize=8)
def _loaded(fmu_path: str, sha256: str):
    """The FMU's model description and its binary loaded, once per process: instances are
    created and freed per run. The library stays loaded to the end (dlclose() could not unload
    pythonfmu's binary anyway: glibc keeps a library with STB_GNU_UNIQUE symbols loaded); at
    interpreter exit :func:`_release_at_exit` frees what is left open and lets the binary's
    runtime release its state while the process is intact."""
    import fmpy
    from fmpy.fmi2 import FMU2Slave
    directory = _extract_once(fmu_path, sha256)
    description = fmpy.read_model_description(str(directory), validate=False)
    slave = FMU2Slave(guid=description.guid, unzipDirectory=str(directory),
                      modelIdentifier=description.coSimulation.modelIdentifier, instanceName="acstudy")
    atexit.register(_release_at_exit, slave)
    return description, slave


#: The symbol of the unload hook that pythonfmu's FMU binaries export (measured with pythonfmu 0.7.0).
PYTHONFMU_RELEASE = "finalizePythonInterpreter"


def _release_at_exit(slave) -> None:
    """At interpreter exit, before the C runtime's exit handlers: free the FMU instances still
    open, then, for an FMU exported by pythonfmu, run its unload hook now.

    Why (measured with valgrind, gdb and a core dump): pythonfmu keeps its interpreter state in a
    static ``std::shared_ptr``. ``exit()`` destroys it with the other C++ statics (its 128-byte
    block is freed), and afterwards ``_dl_fini`` calls the binary's ``__attribute__((destructor))``,
    which runs ``finalizePythonInterpreter`` (``pyState = nullptr``) on the destroyed pointer: it
    decrements the use count inside the freed block, 8 bytes in, where glibc keeps the ``bk`` link
    of a free chunk. A later free that consolidates that chunk (libgfortran's unit buffers, freed at
    exit) aborts with "corrupted double-linked list", exit 134, in some runs: whether it does
    depends on the heap's layout. Run here, the hook releases the state once and leaves an empty
    pointer, which the static destructor and the exit-time hook then leave alone."""
    for plant in list(_open_plants):
        plant.close()
    release = getattr(slave.dll, PYTHONFMU_RELEASE, None)
    if release is not None:
        release.argtypes, release.restype = [], None
        release()


#: FMU plants with an instance open (closed at exit before the binary's runtime is released).
_open_plants: "weakref.WeakSet[FMUPlant]" = weakref.WeakSet()


class FMUPlant:
    """An FMU behind the :class:`plant.interface.Plant` protocol (one FMU instance per run)."""

    def __init__(self, source: FMUSource, reference_k: float):
        self.source = source
        self.reference_k = reference_k
        description, self._slave = _loaded(source.fmu_path, source.sha256)
        refs = {v.name: v.valueReference for v in description.modelVariables}
        pm = source.plant_map
        self._inputs = {name: (refs[s.variables[0]], s) for name, s in pm.inputs.items()}
        outputs = list(pm.measurements.values()) + list(pm.signals.values())
        names = sorted({v for s in outputs for v in s.variables})
        self._output_refs = [refs[n] for n in names]
        index = {n: i for i, n in enumerate(names)}
        # Each mapped signal: its name, the positions of its FMU outputs in one getReal, its unit.
        self._outputs = [(s.name, tuple(index[v] for v in s.variables), s.scale, s.offset) for s in outputs]
        self._fmu = None
        self.time_s = 0.0
        self._checks_left = {"measurements": 0, "signals": 0}

    # --- FMI calls -------------------------------------------------------------------------------

    def _call(self, what: str, fn, *args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001  (fmpy raises its FMICallException, ctypes errors...)
            raise FMUError(f"FMU {self.source.model_identifier}: {what} failed at t = {self.time_s:.0f} s "
                           f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})") from None

    def _set_inputs(self, values: dict[str, float]) -> None:
        refs, converted = [], []
        for name, value in values.items():
            if name in self._inputs:
                ref, s = self._inputs[name]
                refs.append(ref)
                converted.append((value - s.offset) / s.scale)
        self._call("fmi2SetReal", self._fmu.setReal, refs, converted)

    def _read(self, section: str | None = None) -> dict[str, float]:
        """The mapped outputs in the interface's units; in a run's first PLAUSIBILITY_POINTS reads
        for ``section`` ("measurements" before a step, "signals" after one), its mapped signals
        checked against :data:`PLAUSIBLE`."""
        raw = self._call("fmi2GetReal", self._fmu.getReal, self._output_refs)
        values = {name: sum(raw[i] for i in positions) * scale + offset
                  for name, positions, scale, offset in self._outputs}
        if section is not None and self._checks_left[section] > 0:
            self._checks_left[section] -= 1
            self._check_plausible(section, values)
        return values

    def _check_plausible(self, section: str, values: dict[str, float]) -> None:
        """Refuse a value no A/C produces: the FMU's output is not in the unit the map gives."""
        pm = self.source.plant_map
        for name, signal in (pm.measurements if section == "measurements" else pm.signals).items():
            if name not in PLAUSIBLE:
                continue
            (lo, hi), unit, what = PLAUSIBLE[name]
            value = values[name]
            if lo <= value <= hi:   # NaN fails too
                continue
            read = (value - signal.offset) / signal.scale
            if unit == "K":
                shown, span = f"{value - KELVIN:.4g} degC", f"{lo - KELVIN:g} to {hi - KELVIN:g} degC"
            elif unit == "J/kg":
                shown, span = f"{value / 1e3:.4g} kJ/kg", f"{lo / 1e3:g}-{hi / 1e3:g} kJ/kg"
            else:
                shown, span = f"{value:.4g} {unit}", f"{lo:g}-{hi:g} {unit}"
            variables = " + ".join(repr(v) for v in signal.variables)
            converted = "" if shown == f"{read:.4g} {signal.unit}" else f", i.e. {shown}"
            raise ConfigError(f"{pm.path} [{section}] {name}: FMU variable {variables} read {read:.4g} "
                              f"{signal.unit!r} at t = {self.time_s:.0f} s{converted}, outside {span} "
                              f"({what}): is {signal.unit!r} the FMU's unit?")

    # --- the Plant protocol ------------------------------------------------------------------------

    def reset(self) -> None:
        self.close()
        self.time_s = 0.0
        self._checks_left = {"measurements": PLAUSIBILITY_POINTS, "signals": PLAUSIBILITY_POINTS}
        fmu = self._slave
        self._call("fmi2Instantiate", fmu.instantiate)
        self._fmu = fmu
        _open_plants.add(self)
        self._call("fmi2SetupExperiment", fmu.setupExperiment, startTime=0.0)
        self._call("fmi2EnterInitializationMode", fmu.enterInitializationMode)
        self._call("fmi2ExitInitializationMode", fmu.exitInitializationMode)

    def close(self) -> None:
        """Terminate and free the FMU instance (a new run instantiates a new one); the library
        stays loaded for the next."""
        if self._fmu is not None:
            fmu, self._fmu = self._fmu, None
            _open_plants.discard(self)
            try:
                fmu.terminate()
            except Exception:  # noqa: BLE001  (an FMU that failed may refuse to terminate)
                pass
            try:
                fmu.fmi2FreeInstance(fmu.component)
            except Exception:  # noqa: BLE001
                pass

    def __del__(self):
        self.close()

    def measure(self, speed_mps: float) -> Measurements:
        self._set_inputs({"vehicle_speed": speed_mps})
        v = self._read("measurements")
        for name in ("condenser_pressure", "evaporator_pressure", "evaporator_air_out"):
            if not v[name] > 0.0:   # also NaN
                unit = "kPa" if name.endswith("pressure") else "K"
                raise FMUError(f"FMU {self.source.model_identifier}: {name} = {v[name]:g} {unit} at t = "
                               f"{self.time_s:.0f} s; expected a positive absolute value (is the map's unit "
                               "right, or does the FMU report gauge pressure?)")
        nan = math.nan
        return Measurements(
            time_s=self.time_s, evaporator_air_out_k=v["evaporator_air_out"],
            total_power_w=v.get("total_power", nan),
            condenser_pressure_kpa=v["condenser_pressure"], evaporator_pressure_kpa=v["evaporator_pressure"],
            refrigerant_flow_kg_per_s=v.get("refrigerant_flow", nan),
            evaporator_air_flow_m3_per_s=v.get("evaporator_air_flow", nan),
            condenser_air_in_k=v.get("condenser_air_in", nan), evaporator_air_in_k=v.get("evaporator_air_in", nan),
            condenser_inlet_enthalpy_j_per_kg=v.get("condenser_inlet_enthalpy", nan),
            vehicle_speed_mps=speed_mps,
            compressor_inlet_enthalpy_j_per_kg=v.get("compressor_inlet_enthalpy", nan))

    def advance(self, commands: Commands, speed_mps: float) -> StepRecord:
        clutch = 1.0 if commands.clutch_command else 0.0
        self._set_inputs({"clutch_command": clutch,
                          "fan_speed_command": min(max(commands.fan_speed_command, 0.0), 1.0),
                          "ags_command": min(max(commands.ags_command, 0.0), 1.0),
                          "vehicle_speed": speed_mps,
                          "setpoint_offset": commands.displacement_setpoint_offset_k})
        self._call("fmi2DoStep", self._fmu.doStep, currentCommunicationPoint=self.time_s,
                   communicationStepSize=COMMUNICATION_STEP_S)
        self.time_s += COMMUNICATION_STEP_S
        v = self._read("signals")
        nan = math.nan
        g = v.get
        return StepRecord(g("compressor_power"), g("fan_power"), g("drag_power"), g("condenser_heat", nan),
                          g("evaporator_heat", nan), g("refrigerant_work", nan), g("compressor_flow", nan),
                          g("valve_flow", nan), g("evaporator_air_out_true", v["evaporator_air_out"]),
                          g("clutch_applied", clutch), g("clutch_engagement", nan), g("fan_speed", nan),
                          g("ags_opening", nan), g("displacement_fraction", nan), g("cabin_air", nan),
                          g("high_pressure_cutout_open", nan), g("frost_cutout_open", nan))

    def stored_energy_j(self) -> float:
        if "stored_energy" not in self.source.plant_map.signals:
            return math.nan
        if self._fmu is None:
            self.reset()
        return self._read()["stored_energy"]
