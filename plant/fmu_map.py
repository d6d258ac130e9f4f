"""A plant exported as an FMI 2.0 co-simulation FMU (GT-Suite, Dymola, AMESim, Simulink...): its
plant map and the checks made before anything runs. The plant itself is :mod:`plant.fmu`.

A plant map (TOML) names, for each signal of the interface, the FMU variable that carries it
and the unit it is in:

    [inputs]         the commands (pi_c, N_hat, X, optionally the set-point offset) and the
                     drive cycle's speed, FMU variables of causality "input"
    [measurements]   y, x and theta of eq. (8), FMU variables of causality "output"
    [signals]        the step signals the metrics use (powers, heats, actuator positions)

Each entry is ``{ variable = "NAME", unit = "UNIT" }``, ``{ sum = ["A", "B"], unit = "UNIT" }``
(a signal computed as the sum of FMU outputs, e.g. a total power), or ``"unavailable"``. Every
measurement must be mapped or declared unavailable; a controller that needs an unavailable one
refuses with its name (the study asks :meth:`FMUSource.unavailable`). Signals left out are NaN in
the trajectory (the applied clutch defaults to the command). Units are converted to the interface's (kPa, K,
W, kg/s, J/kg, m/s); an FMU variable that declares a unit must declare the map's.

The FMU's model identifier, GUID and file hash, and the map's content, are part of the study's
identity (:meth:`FMUSource.identity`).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from plant.configuration import ConfigError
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

#: The measurements that make up theta of eq. (8), which a prediction model reads.
THETA_MEASUREMENTS = ("total_power", "refrigerant_flow", "evaporator_air_flow", "condenser_air_in",
                      "evaporator_air_in", "condenser_inlet_enthalpy", "compressor_inlet_enthalpy")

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

    def unavailable(self, measurements) -> list[str]:
        """Those of ``measurements`` that the map declares unavailable, in the order given."""
        return [name for name in measurements if name in self.plant_map.unavailable]

    def takes_input(self, name: str) -> bool:
        """Whether the map maps the command ``name`` (e.g. ``setpoint_offset``) to an FMU input."""
        return name in self.plant_map.inputs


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
