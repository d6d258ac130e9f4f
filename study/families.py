"""The controller families, declared once: every command, the task planner, the FMU signal check,
the report's order and colours read this registry.

A :class:`Family` holds what the rest of acstudy needs to know of one kind of controller: its
name, the inputs it commands, whether it is an SLMPC (LHS samples of its weights, clutch
treatments, the QP's diagnostics), its tunable parameters with their ranges, the plant signals it
reads beyond the required three, its colour (order is registration order) and how to build it.

Adding a family is one :func:`register` call beside its class. A controller class of your own
runs without one, by its import path: ``--controller package.module:Class`` (see
:func:`from_class` and docs/own-plant-or-controller.md).
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import math
import numbers
from typing import Any, Callable, Mapping, NamedTuple

from plant.configuration import ConfigError, did_you_mean, plain
from plant.fmu_map import THETA_MEASUREMENTS

#: The command each FMU plant map must map for a family that sends it (``[inputs]`` key), beyond
#: clutch, fan and AGS, which every plant takes.
OPTIONAL_INPUTS = {"displacement_setpoint_offset_k": "setpoint_offset"}
#: Commands every family sends (plant.interface.Commands).
BASE_INPUTS = ("clutch_command", "fan_speed_command", "ags_command")
#: Colours of families that declare none, by registration order.
PALETTE = ("#8c564b", "#e377c2", "#17becf", "#7f7f7f", "#aec7e8", "#c49c94")   # not a built-in's
#: Suffix of an SLMPC family run with the exact clutch enumeration, in the report, and with the
#: clutch priced by rollout patterns.
EXACT = " (exact)"
PATTERNS = " (patterns)"
#: The report's label suffix of each clutch treatment but the relaxed one.
CLUTCH_SUFFIX = {"exact": EXACT, "patterns": PATTERNS}


class ParameterRange(NamedTuple):
    """A tunable parameter: its default and inclusive range, in ``unit``."""
    default: float
    lo: float
    hi: float
    unit: str = ""


class Setup(NamedTuple):
    """What a builder gets besides the parameters: the resolved configuration (a
    ``study.config.ResolvedConfig``), the plant preset, the clutch treatment (SLMPC) and the
    preset's plant configuration (``plant.parameters.PlantConfig``)."""
    config: Any
    preset: str
    clutch: str
    plant: Any

    @property
    def reference_c(self) -> float:
        """T_ref, the outlet-air reference of the preset's built-in displacement control [degC]."""
        return self.plant.displacement_control.evaporator_air_reference_c


@dataclasses.dataclass(frozen=True)
class Family:
    name: str
    #: (setup, parameters) -> a controller (plant.interface.Controller); parameters are checked
    #: against :attr:`parameters` before the call.
    build: Callable[[Setup, dict], Any]
    #: The commands (plant.interface.Commands fields) it decides; the rest follow the vehicle's
    #: built-in logic (baseline fan and AGS, displacement control, no set-point shift).
    inputs: tuple[str, ...] = BASE_INPUTS
    is_mpc: bool = False
    #: name -> range; an SLMPC's defaults come from mpc.toml instead (:func:`parameters_in_effect`).
    parameters: Mapping[str, ParameterRange] = dataclasses.field(default_factory=dict)
    #: plant.fmu_map measurement keys read beyond the required three.
    measurements: tuple[str, ...] = ()
    color: str = ""
    exact_color: str = ""
    patterns_color: str = ""
    #: The study's runs of a rule-based family: (config, preset) -> parameter dicts (default: one
    #: run at the defaults and controllers.toml's table). An SLMPC family runs the study's LHS samples.
    points: Callable[[Any, str], list[dict]] | None = None
    #: A rule-based family the study can also draw by Latin Hypercube (its name in
    #: ``study.batch.sampling.draw_peer_points``): with ``[peers] sampling = "lhs"``, or always
    #: when it has no :attr:`points` (study.batch.run.plan_tasks decides).
    drawn: str = ""
    #: Module a worker process imports to have this family registered ("" for the built-ins).
    module: str = ""
    summary: str = ""
    #: The builder checks the ranges itself, with its settings' own messages (the built-ins);
    #: otherwise :meth:`check` does, from :attr:`parameters`.
    builder_checks_ranges: bool = False

    @property
    def commands_setpoint(self) -> bool:
        """Whether it commands the displacement set-point (full-setpoint, the set-point peers)."""
        return "displacement_setpoint_offset_k" in self.inputs

    def study_points(self, config, preset: str) -> list[dict]:
        return self.points(config, preset) if self.points is not None else [dict(config.controllers.get(self.name, {}))]

    def defaults(self) -> dict[str, float]:
        return {name: r.default for name, r in self.parameters.items()}

    def check(self, parameters: Mapping[str, Any]) -> None:
        """Refuse (ConfigError) a parameter the family does not have, or one outside its range."""
        unknown = sorted(set(parameters) - set(self.parameters))
        if unknown:
            allowed = ", ".join(self.parameters) or "none"
            raise ConfigError(f"controller {self.name!r}: unknown parameter {unknown[0]!r}"
                              f"{did_you_mean(unknown[0], self.parameters)}; allowed: {allowed}")
        if self.builder_checks_ranges:
            return
        for name, value in parameters.items():
            r = self.parameters[name]
            if (isinstance(value, bool) or not isinstance(value, numbers.Real)
                    or not math.isfinite(float(value)) or not r.lo <= float(value) <= r.hi):
                raise ConfigError(f"controller {self.name!r}: parameter {name!r} = {plain(value)}: expected a "
                                  f"number in [{r.lo:g}, {r.hi:g}]{' ' + r.unit if r.unit else ''}")


FAMILIES: dict[str, Family] = {}


def register(family: Family) -> Family:
    """Add ``family`` (the colour defaults to the palette's next); a name registered twice is refused."""
    if family.name in FAMILIES and FAMILIES[family.name] != family:
        raise ValueError(f"controller family {family.name!r} is registered already")
    if not family.color:
        family = dataclasses.replace(family, color=PALETTE[len(FAMILIES) % len(PALETTE)])
    FAMILIES[family.name] = family
    return family


def family(name: str, module: str = "") -> Family:
    """The family ``name``; a ``package.module:Class`` name is imported and registered on first
    use (:func:`from_class`), and ``module`` is imported first if the name is not registered (a
    worker process meeting a family its parent registered)."""
    if name not in FAMILIES and module:
        importlib.import_module(module)
    if name not in FAMILIES and ":" in name:
        register(from_class(name))
    if name not in FAMILIES:
        raise ConfigError(f"unknown controller {name!r}{did_you_mean(name, FAMILIES)}; expected one of "
                          f"{', '.join(FAMILIES)} or package.module:Class")
    return FAMILIES[name]


def names() -> tuple[str, ...]:
    return tuple(FAMILIES)


def mpc_names() -> tuple[str, ...]:
    return tuple(n for n, f in FAMILIES.items() if f.is_mpc)


def label(scenario: str, clutch: str) -> str:
    """The report's label of a run: the family, with its clutch treatment but the relaxed one."""
    return scenario + CLUTCH_SUFFIX.get(clutch, "")


def _base(label_: str) -> str:
    for suffix in CLUTCH_SUFFIX.values():
        label_ = label_.removesuffix(suffix)
    return label_


def labels() -> tuple[str, ...]:
    """Every family label of the report in display order: an SLMPC's exact and pattern variants
    follow it."""
    out = []
    for name, f in FAMILIES.items():
        out += [name, name + EXACT, name + PATTERNS] if f.is_mpc else [name]
    return tuple(out)


def color(label_: str) -> str | None:
    """The report colour of a family label (``full (exact)`` too), None if no family has it."""
    f = FAMILIES.get(_base(label_))
    if f is None:
        return None
    if label_.endswith(EXACT):
        return f.exact_color or f.color
    if label_.endswith(PATTERNS):
        return f.patterns_color or f.exact_color or f.color
    return f.color


def is_peer(label_: str) -> bool:
    """A rule-based family (the baseline included): what the report sets the SLMPC against."""
    f = FAMILIES.get(_base(label_))
    return f is not None and not f.is_mpc


def fmu_needs(name: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(measurements, plant-map input keys) that family ``name`` needs beyond every plant's."""
    f = family(name)
    return f.measurements, tuple(OPTIONAL_INPUTS[i] for i in f.inputs if i in OPTIONAL_INPUTS)


def from_class(spec: str) -> Family:
    """The family of a user's controller class, named by its import path ``package.module:Class``.

    The class may declare ``parameters`` (name -> ``(default, lo, hi)`` or ``(default, lo, hi,
    unit)``), ``inputs`` (commands it sends beyond clutch, fan and AGS, e.g.
    ``("displacement_setpoint_offset_k",)``), ``measurements`` (plant signals it reads beyond the
    required three, plant.fmu_map keys) and ``color``. It is built as ``Class(**parameters)``,
    with ``setup=`` (:class:`Setup`) too if its constructor takes a ``setup`` argument.
    """
    module_name, _, class_name = spec.partition(":")
    if not module_name or not class_name:
        raise ConfigError(f"controller {spec!r}: expected package.module:Class")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ConfigError(f"controller {spec!r}: cannot import {module_name!r} ({exc}); is it on "
                          "PYTHONPATH or installed?") from None
    cls = getattr(module, class_name, None)
    if cls is None:
        public = [n for n in vars(module) if not n.startswith("_")]
        raise ConfigError(f"controller {spec!r}: module {module_name!r} has no {class_name!r}"
                          f"{did_you_mean(class_name, public)}")
    if not callable(getattr(cls, "step", None)) or not callable(getattr(cls, "reset", None)):
        raise ConfigError(f"controller {spec!r}: {class_name} is not a controller: it needs reset() and "
                          "step(measurements) -> (Commands, StepStatus) (plant.interface.Controller)")
    declared = getattr(cls, "parameters", {}) or {}
    try:
        ranges = {str(k): ParameterRange(*map(float, v[:3]), *v[3:]) for k, v in dict(declared).items()}
    except (TypeError, ValueError):
        raise ConfigError(f"controller {spec!r}: {class_name}.parameters must map each name to "
                          "(default, lo, hi) or (default, lo, hi, unit)") from None
    takes_setup = "setup" in inspect.signature(cls).parameters
    extra = tuple(getattr(cls, "inputs", ()))
    unknown = [i for i in extra if i not in OPTIONAL_INPUTS]
    if unknown:
        raise ConfigError(f"controller {spec!r}: {class_name}.inputs names {unknown[0]!r}; the optional "
                          f"commands are {', '.join(OPTIONAL_INPUTS)}")

    def build(setup: Setup, parameters: dict):
        return cls(**parameters, setup=setup) if takes_setup else cls(**parameters)

    return Family(spec, build, inputs=BASE_INPUTS + extra, parameters=ranges,
                  points=lambda config, preset: [dict(config.controllers.get(spec, {}))],
                  measurements=tuple(getattr(cls, "measurements", ())), color=getattr(cls, "color", ""),
                  module=module_name, summary=(inspect.getdoc(cls) or "").split("\n")[0])


# The built-in families. -------------------------------------------------------------------------

def _build_baseline(setup: Setup, parameters: dict):
    from plant.baseline import BaselineController
    return BaselineController(setup.plant.baseline)


def _build_thermostat(setup: Setup, parameters: dict):
    from plant.peers import ThermostatController, ThermostatSettings
    return ThermostatController(ThermostatSettings(**parameters), setup.plant.baseline, setup.reference_c)


def _build_setpoint(setup: Setup, parameters: dict):
    from plant.peers import SetpointController, SetpointSettings
    return SetpointController(SetpointSettings(**parameters), setup.plant.baseline)


def _build_thermostat_setpoint(setup: Setup, parameters: dict):
    from plant.peers import SetpointSettings, ThermostatSetpointController, ThermostatSettings
    parameters = dict(parameters)
    offset = SetpointSettings(parameters.pop("setpoint_offset_k", SetpointSettings().setpoint_offset_k))
    return ThermostatSetpointController(ThermostatSettings(**parameters), offset, setup.plant.baseline,
                                        setup.reference_c)


def _build_slmpc(name: str) -> Callable[[Setup, dict], Any]:
    def build(setup: Setup, parameters: dict):
        import numpy as np

        from mpc.controller import SLMPCController  # mpc is only needed for MPC runs
        from plant.configuration import from_mapping

        config = setup.config
        mpc = config.mpc_for(setup.preset)
        weights = from_mapping(type(mpc.weights), parameters, file="MPC weights", base=mpc.weights.for_scenario(name))
        preview = (np.array(config.cycle.per_second(int(round(config.run_length_s(setup.preset)))))
                   if mpc.horizon.speed_preview else None)
        return SLMPCController(dataclasses.replace(mpc, weights=weights), scenario=name, clutch=setup.clutch,
                               reference_c=setup.reference_c, refrigerant=setup.plant.refrigerant.fluid,
                               baseline_logic=setup.plant.baseline, preview_speeds_mps=preview)
    return build


def _slmpc_weights(names=("k_tair", "k_w", "k_dpic")) -> dict[str, ParameterRange]:
    """Studied weights with their declared ranges (mpc.parameters.Weights): the three of eq. 37,
    and for full-setpoint also the set-point's move weight ``k_dsetpoint``."""
    from mpc.parameters import Weights
    fields = {f.name: f for f in dataclasses.fields(Weights)}
    return {name: ParameterRange(fields[name].default, fields[name].metadata["lo"], fields[name].metadata["hi"])
            for name in names}


def _peer_ranges() -> tuple[dict[str, ParameterRange], dict[str, ParameterRange]]:
    from plant.peers import MAX_BAND_K, MAX_MIN_TIME_S, SETPOINT_OFFSET_RANGE_K, SetpointSettings, ThermostatSettings
    t, s = ThermostatSettings(), SetpointSettings()
    thermostat = {"upper_band_k": ParameterRange(t.upper_band_k, 0.0, MAX_BAND_K, "K"),
                  "lower_band_k": ParameterRange(t.lower_band_k, 0.0, MAX_BAND_K, "K"),
                  "min_on_s": ParameterRange(t.min_on_s, 0.0, MAX_MIN_TIME_S, "s"),
                  "min_off_s": ParameterRange(t.min_off_s, 0.0, MAX_MIN_TIME_S, "s"),
                  "centre_offset_k": ParameterRange(t.centre_offset_k, -MAX_BAND_K, MAX_BAND_K, "K")}
    return thermostat, {"setpoint_offset_k": ParameterRange(s.setpoint_offset_k, *SETPOINT_OFFSET_RANGE_K, "K")}


def _register_builtins() -> None:
    thermostat, setpoint = _peer_ranges()
    weights = _slmpc_weights()
    offset = BASE_INPUTS + ("displacement_setpoint_offset_k",)
    register(Family("baseline", _build_baseline, inputs=(), color="#222222", builder_checks_ranges=True,
                    summary="the vehicle's built-in control (fully engaged clutch, displacement control)"))
    register(Family("thermostat", _build_thermostat, inputs=("clutch_command",), parameters=thermostat, color="#2ca02c", builder_checks_ranges=True,
                    points=lambda config, preset: config.study.peers.thermostat.points(), drawn="thermostat",
                    summary="clutch cycling with hysteresis on the outlet air"))
    register(Family("setpoint", _build_setpoint, inputs=("displacement_setpoint_offset_k",), parameters=setpoint, color="#ff7f0e", builder_checks_ranges=True,
                    points=lambda config, preset: config.study.peers.setpoint.points(), drawn="setpoint",
                    summary="a shift of the displacement set-point"))
    register(Family("thermostat-setpoint", _build_thermostat_setpoint,
                    inputs=("clutch_command", "displacement_setpoint_offset_k"), parameters={**thermostat, **setpoint},
                    color="#bcbd22", builder_checks_ranges=True, drawn="thermostat-setpoint",
                    summary="the thermostat's clutch cycling on a shifted displacement set-point"))
    for name, inputs, colors, summary in (
            ("clutch-only", ("clutch_command",), ("#1f77b4", "#0b3d6b", "#6baed6"), "SLMPC commanding the clutch (paper 3.4.5)"),
            ("full", BASE_INPUTS, ("#d62728", "#7a1010", "#fc8d59"), "SLMPC commanding clutch, fan and AGS (paper 3.4.5)"),
            ("full-setpoint", offset, ("#9467bd", "#4b2a6b", "#c2a5cf"), "full control and the displacement set-point")):
        studied = {**weights, **_slmpc_weights(("k_dsetpoint",))} if name == "full-setpoint" else weights
        register(Family(name, _build_slmpc(name), inputs=inputs, is_mpc=True, parameters=studied,
                        measurements=THETA_MEASUREMENTS, color=colors[0], exact_color=colors[1],
                        patterns_color=colors[2], summary=summary,
                        builder_checks_ranges=True))


_register_builtins()
