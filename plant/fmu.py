"""A plant exported as an FMI 2.0 co-simulation FMU (GT-Suite, Dymola, AMESim, Simulink...), run
with FMPy behind the :class:`plant.interface.Plant` protocol.

A plant map (TOML) names, for each signal of the interface, the FMU variable that carries it
and the unit it is in:

    [inputs]         the commands (pi_c, N_hat, X, optionally the set-point offset) and the
                     drive cycle's speed, FMU variables of causality "input"
    [measurements]   y, x and theta of eq. (8), FMU variables of causality "output"
    [signals]        the step signals the metrics use (powers, heats, actuator positions)

Each entry is ``{ variable = "NAME", unit = "UNIT" }``, ``{ sum = ["A", "B"], unit = "UNIT" }``
(a signal computed as the sum of FMU outputs, e.g. a total power), or ``"unavailable"``. Every
measurement must be mapped or declared unavailable; a controller that needs an unavailable one
refuses with its name (:data:`CONTROLLER_NEEDS`). Signals left out are NaN in the trajectory
(the applied clutch defaults to the command). Units are converted to the interface's (kPa, K,
W, kg/s, J/kg, m/s); an FMU variable that declares a unit must declare the map's.

The communication step is 1 s, the control step. Each :meth:`FMUPlant.reset` instantiates the
FMU afresh (a run starts from the FMU's own initial state), so parallel workers never share an
instance. A failing FMI call raises :class:`FMUError` (a failed task row in a study, exit 2 in
``simulate``). The mapped values of a run's first communication points are checked against
physical ranges (:data:`PLAUSIBLE`): one outside them means the map's unit is not the FMU's, a
:class:`~plant.configuration.ConfigError`. The FMU's model identifier, GUID and file hash, and the map's content, are part of
the study's identity.
"""

from __future__ import annotations

import atexit
import hashlib
import math
import shutil
import tempfile
import tomllib
import weakref
import zipfile
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

from plant.configuration import ConfigError
from plant.interface import Commands, Measurements, StepRecord
from plant.properties import KELVIN

#: The communication step [s]: the 1-s control step.
COMMUNICATION_STEP_S = 1.0

#: Accepted units per quantity: (scale, offset) from the unit to the interface's unit.
UNITS = {
    "temperature": {"K": (1.0, 0.0), "degC": (1.0, KELVIN)},
    "temperature_difference": {"K": (1.0, 0.0)},
    "pressure": {"kPa": (1.0, 0.0), "Pa": (1e-3, 0.0), "bar": (100.0, 0.0), "MPa": (1000.0, 0.0)},
    "power": {"W": (1.0, 0.0), "kW": (1000.0, 0.0)},
    "mass_flow": {"kg/s": (1.0, 0.0), "g/s": (1e-3, 0.0)},
    "volume_flow": {"m3/s": (1.0, 0.0), "l/s": (1e-3, 0.0), "m3/h": (1.0 / 3600.0, 0.0)},
    "specific_enthalpy": {"J/kg": (1.0, 0.0), "kJ/kg": (1000.0, 0.0)},
    "speed": {"m/s": (1.0, 0.0), "km/h": (1.0 / 3.6, 0.0)},
    "fraction": {"1": (1.0, 0.0)},
    "energy": {"J": (1.0, 0.0), "kJ": (1000.0, 0.0)},
}

#: [inputs]: name -> (quantity, required).
INPUTS = {"clutch_command": ("fraction", True), "fan_speed_command": ("fraction", True),
          "ags_command": ("fraction", True), "vehicle_speed": ("speed", True),
          "setpoint_offset": ("temperature_difference", False)}
#: [measurements]: name -> quantity (every one mapped or declared "unavailable").
MEASUREMENTS = {"evaporator_air_out": "temperature", "total_power": "power",
                "condenser_pressure": "pressure", "evaporator_pressure": "pressure",
                "refrigerant_flow": "mass_flow", "evaporator_air_flow": "volume_flow",
                "condenser_air_in": "temperature", "evaporator_air_in": "temperature",
                "condenser_inlet_enthalpy": "specific_enthalpy",
                "compressor_inlet_enthalpy": "specific_enthalpy"}
#: Measurements no controller can do without.
REQUIRED_MEASUREMENTS = ("evaporator_air_out", "condenser_pressure", "evaporator_pressure")
#: [signals]: name -> (quantity, required); ``stored_energy`` closes the energy balance.
SIGNALS = {"compressor_power": ("power", True), "fan_power": ("power", True), "drag_power": ("power", True),
           "condenser_heat": ("power", False), "evaporator_heat": ("power", False),
           "refrigerant_work": ("power", False), "compressor_flow": ("mass_flow", False),
           "valve_flow": ("mass_flow", False), "evaporator_air_out_true": ("temperature", False),
           "clutch_applied": ("fraction", False), "clutch_engagement": ("fraction", False),
           "fan_speed": ("fraction", False), "ags_opening": ("fraction", False),
           "displacement_fraction": ("fraction", False), "cabin_air": ("temperature", False),
           "high_pressure_cutout_open": ("fraction", False), "frost_cutout_open": ("fraction", False),
           "stored_energy": ("energy", False)}

#: What each controller family reads of the measurements, beyond the required ones.
_THETA = ("total_power", "refrigerant_flow", "evaporator_air_flow", "condenser_air_in",
          "evaporator_air_in", "condenser_inlet_enthalpy", "compressor_inlet_enthalpy")
CONTROLLER_NEEDS = {"baseline": (), "thermostat": (), "setpoint": (), "clutch-only": _THETA,
                    "full": _THETA, "full-setpoint": _THETA}

# Physically plausible values of the mapped signals, in the interface's units. A map that gives a
# wrong unit (kPa for an output in bar, K for one in degC, J/kg for kJ/kg) reads values off by a
# factor of 100 or 1000, or by 273.15 K, far outside these; they are checked at the first
# PLAUSIBILITY_POINTS communication points of each run.

#: Absolute refrigerant pressure of an R134a or R1234yf A/C circuit [kPa]: above the fluids'
#: saturation pressure at -40 degC (51.2 and 62.2 kPa; a charged circuit at rest sits at the
#: saturation pressure of the air around it, a running evaporator above its 0-degC frost limit),
#: below R134a's critical pressure (4059 kPa; R1234yf's is 3384 kPa): the cycle is subcritical,
#: and the high-pressure switch opens at 3.0-3.2 MPa.
REFRIGERANT_PRESSURE_KPA = (50.0, 4100.0)
#: Air an A/C moves or a cabin holds [K]: -40 to +85 degC, the operating range vehicle components
#: are specified for (ISO 16750-4); a sun-soaked cabin reaches about 70-80 degC.
AIR_TEMPERATURE_K = (KELVIN - 40.0, KELVIN + 85.0)
#: Specific enthalpy of the refrigerant vapour at the compressor's inlet and outlet [J/kg]: R134a
#: and R1234yf vapour from -40 degC saturated (337-374 kJ/kg, IIR reference h = 200 kJ/kg for
#: saturated liquid at 0 degC) to discharge at 3 MPa and 150 degC (492-519 kJ/kg); the ASHRAE
#: reference (h = 0 for saturated liquid at -40 degC) puts them about 150 kJ/kg lower.
REFRIGERANT_VAPOUR_ENTHALPY_J_PER_KG = (100e3, 700e3)
#: Signal -> (plausible range, the interface's unit, what it is).
PLAUSIBLE = {
    "condenser_pressure": (REFRIGERANT_PRESSURE_KPA, "kPa", "an R134a/R1234yf circuit's absolute pressure"),
    "evaporator_pressure": (REFRIGERANT_PRESSURE_KPA, "kPa", "an R134a/R1234yf circuit's absolute pressure"),
    "evaporator_air_out": (AIR_TEMPERATURE_K, "K", "air temperature"),
    "condenser_air_in": (AIR_TEMPERATURE_K, "K", "air temperature"),
    "evaporator_air_in": (AIR_TEMPERATURE_K, "K", "air temperature"),
    "evaporator_air_out_true": (AIR_TEMPERATURE_K, "K", "air temperature"),
    "cabin_air": (AIR_TEMPERATURE_K, "K", "air temperature"),
    "condenser_inlet_enthalpy": (REFRIGERANT_VAPOUR_ENTHALPY_J_PER_KG, "J/kg", "refrigerant vapour enthalpy"),
    "compressor_inlet_enthalpy": (REFRIGERANT_VAPOUR_ENTHALPY_J_PER_KG, "J/kg", "refrigerant vapour enthalpy"),
}
#: Communication points checked against PLAUSIBLE after each reset (the measurements at t = 0, 1,
#: 2 s and the first three steps' signals): a wrong unit shows at once, and later excursions of a
#: real model are its own (only a pressure or outlet air that is not positive stops a run then).
PLAUSIBILITY_POINTS = 3


class FMUError(RuntimeError):
    """An FMI call failed while running (instantiate, doStep, get/set)."""


@dataclass(frozen=True)
class Signal:
    """One mapped interface signal: FMU variables summed, then converted to the interface unit."""
    name: str
    variables: tuple[str, ...]
    unit: str
    scale: float
    offset: float


@dataclass(frozen=True)
class PlantMap:
    """A validated plant map (see the module docstring)."""
    path: str
    inputs: dict[str, Signal]
    measurements: dict[str, Signal]
    unavailable: tuple[str, ...]
    signals: dict[str, Signal]
    text: str = field(repr=False)


@dataclass(frozen=True)
class FMUSource:
    """An FMU and its map, checked against each other; ``identity`` enters the study's hash."""
    fmu_path: str
    plant_map: PlantMap
    model_identifier: str
    guid: str
    sha256: str

    def identity(self) -> dict:
        return {"kind": "fmu", "model_identifier": self.model_identifier, "guid": self.guid,
                "sha256": self.sha256, "plant_map": self.plant_map.text}

    def check_controller(self, controller: str) -> None:
        """Refuse a controller that needs a measurement the map declares unavailable."""
        missing = [name for name in CONTROLLER_NEEDS.get(controller, ()) if name in self.plant_map.unavailable]
        if missing:
            raise ConfigError(f"controller {controller!r} needs the measurement '{missing[0]}', which the plant "
                              f"map {self.plant_map.path} declares unavailable (the SLMPC predicts with theta "
                              "of eq. 8); map it to an FMU output, or run baseline, thermostat or setpoint")
        if controller in ("setpoint", "full-setpoint") and "setpoint_offset" not in self.plant_map.inputs:
            raise ConfigError(f"controller {controller!r} commands the displacement set-point, but the plant map "
                              f"{self.plant_map.path} maps no [inputs] setpoint_offset")

    def check_model_data(self, command: str) -> None:
        """Refuse a command that fits or scores the MPC's model, which reads theta (eq. 8)."""
        missing = [name for name in _THETA if name in self.plant_map.unavailable]
        if missing:
            raise ConfigError(f"{command} fits or scores the MPC's prediction model on theta (eq. 8), but the "
                              f"plant map {self.plant_map.path} declares '{missing[0]}' unavailable")


def _signal(where: str, name: str, entry, quantity: str) -> Signal:
    units = UNITS[quantity]
    if not isinstance(entry, dict):
        raise ConfigError(f"{where}: key '{name}' must be {{ variable = \"NAME\", unit = \"UNIT\" }} or "
                          f"{{ sum = [\"A\", \"B\"], unit = \"UNIT\" }}" + ('' if where.endswith("[inputs]") else
                                                                          ' or "unavailable"'))
    unknown = sorted(set(entry) - {"variable", "sum", "unit"})
    if unknown:
        raise ConfigError(f"{where}: key '{name}.{unknown[0]}' is not allowed; expected variable or sum, and unit")
    if ("variable" in entry) == ("sum" in entry):
        raise ConfigError(f"{where}: key '{name}' needs exactly one of 'variable' and 'sum'")
    if "variable" in entry:
        variables = (entry["variable"],)
    else:
        variables = tuple(entry["sum"]) if isinstance(entry["sum"], list) else ()
        if where.endswith("[inputs]"):
            raise ConfigError(f"{where}: key '{name}' is an input: it takes one 'variable', not a 'sum'")
        if quantity in ("temperature", "fraction"):
            raise ConfigError(f"{where}: key '{name}' is a {quantity}: a sum of them means nothing; map one 'variable'")
    if not variables or not all(isinstance(v, str) and v for v in variables):
        raise ConfigError(f"{where}: key '{name}' must name FMU variables as non-empty strings")
    unit = entry.get("unit")
    if not isinstance(unit, str) or unit not in units:
        raise ConfigError(f"{where}: key '{name}.unit' is {unit!r}; a {quantity.replace('_', ' ')} takes one of "
                          f"{', '.join(repr(u) for u in units)}")
    scale, offset = units[unit]
    return Signal(name, variables, unit, scale, offset)


def load_plant_map(path: Path) -> PlantMap:
    """Parse and check a plant map file (not yet against an FMU)."""
    where = str(path)
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ConfigError(f"{where}: cannot read the plant map: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: not valid TOML: {exc}") from None
    extra = sorted(set(data) - {"inputs", "measurements", "signals"})
    if extra:
        raise ConfigError(f"{where}: table [{extra[0]}] is not allowed; expected [inputs], [measurements], [signals]")
    tables = {k: data.get(k, {}) for k in ("inputs", "measurements", "signals")}
    for key, table in tables.items():
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: [{key}] must be a table")
    for key, allowed in (("inputs", INPUTS), ("measurements", MEASUREMENTS), ("signals", SIGNALS)):
        unknown = sorted(set(tables[key]) - set(allowed))
        if unknown:
            raise ConfigError(f"{where} [{key}]: unknown key '{unknown[0]}'; allowed: {', '.join(allowed)}")
    inputs = {}
    for name, (quantity, required) in INPUTS.items():
        if name not in tables["inputs"]:
            if required:
                raise ConfigError(f"{where} [inputs]: key '{name}' is missing (the plant needs every command "
                                  "and the vehicle speed)")
            continue
        inputs[name] = _signal(f"{where} [inputs]", name, tables["inputs"][name], quantity)
    measurements, unavailable = {}, []
    for name, quantity in MEASUREMENTS.items():
        entry = tables["measurements"].get(name)
        if entry is None:
            raise ConfigError(f"{where} [measurements]: key '{name}' is missing; map it to an FMU output or "
                              "declare it \"unavailable\"")
        if entry == "unavailable":
            if name in REQUIRED_MEASUREMENTS:
                raise ConfigError(f"{where} [measurements]: key '{name}' cannot be unavailable: every "
                                  "controller reads it")
            unavailable.append(name)
            continue
        measurements[name] = _signal(f"{where} [measurements]", name, entry, quantity)
    signals = {}
    for name, (quantity, required) in SIGNALS.items():
        entry = tables["signals"].get(name)
        if entry is None or entry == "unavailable":
            if required:
                raise ConfigError(f"{where} [signals]: key '{name}' is missing (the energy metrics need "
                                  "compressor, fan and drag power)")
            continue
        signals[name] = _signal(f"{where} [signals]", name, entry, quantity)
    return PlantMap(where, inputs, measurements, tuple(unavailable), signals, text)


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
