"""Build a plant and a controller from configuration and run one closed loop.

This is what every task of the study executes; it takes configuration values only, builds its
own objects (no shared mutable state with other workers) and returns a trajectory.

A controller is named by its family (``baseline``, the rule-based peers ``thermostat`` and
``setpoint``, the SLMPC scenarios ``clutch-only``, ``full`` and ``full-setpoint``), a clutch treatment for the
SLMPC, and a dict of the family's own parameters: the three studied weights for the SLMPC
(``k_tair``, ``k_w``, ``k_dpic``), ``upper_band_k``, ``lower_band_k``, ``min_on_s``,
``min_off_s`` for the thermostat, ``setpoint_offset_k`` for the set-point shift. Parameters are
validated against their declared ranges whatever path they come by.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from plant.baseline import BaselineController
from plant.configuration import ConfigError, from_mapping
from plant.peers import SetpointController, SetpointSettings, ThermostatController, ThermostatSettings
from plant.fmu import FMUPlant
from plant.interface import Plant
from plant.properties import KELVIN
from plant.vehicle import VehiclePlant
from study.config import ResolvedConfig, check_plant_runs
from study.settings import MPC_SCENARIOS
from study.schema import PARAMETERS
from study.loop.closed_loop import Trajectory, closed_loop, metrics

CONTROLLERS = ("baseline", "thermostat", "setpoint") + MPC_SCENARIOS
#: Parameters each family accepts.
FAMILY_PARAMETERS = {
    "baseline": (),
    "thermostat": tuple(f.name for f in dataclasses.fields(ThermostatSettings)),
    "setpoint": tuple(f.name for f in dataclasses.fields(SetpointSettings)),
    "clutch-only": ("k_tair", "k_w", "k_dpic"),
    "full": ("k_tair", "k_w", "k_dpic"),
    "full-setpoint": ("k_tair", "k_w", "k_dpic"),
}
#: Every parameter column a study row can carry, in display order.
PARAMETER_COLUMNS = tuple(c.name for c in PARAMETERS)


def make_controller(config: ResolvedConfig, controller: str, clutch: str = "relaxed",
                    parameters: dict[str, float] | None = None, preset: str | None = None):
    """A controller by family name with its parameters (see the module docstring).

    Raises:
        ConfigError: unknown family or parameter, or a value outside its allowed range.
    """
    if controller not in CONTROLLERS:
        raise ConfigError(f"unknown controller {controller!r}; expected one of {', '.join(CONTROLLERS)}")
    parameters = dict(parameters or {})
    unknown = sorted(set(parameters) - set(FAMILY_PARAMETERS[controller]))
    if unknown:
        allowed = ", ".join(FAMILY_PARAMETERS[controller]) or "none"
        raise ConfigError(f"controller {controller!r}: unknown parameter {unknown[0]!r}; allowed: {allowed}")
    plant = config.plants[preset or config.preset]
    check_plant_runs(config, controller)
    if controller == "baseline":
        return BaselineController(plant.baseline)
    try:
        if controller == "thermostat":
            return ThermostatController(ThermostatSettings(**parameters), plant.baseline,
                                        plant.displacement_control.evaporator_air_reference_c)
        if controller == "setpoint":
            return SetpointController(SetpointSettings(**parameters), plant.baseline)
    except ValueError as exc:
        raise ConfigError(f"controller {controller!r}: {exc}") from None
    from mpc.controller import SLMPCController  # mpc is only needed for MPC runs

    mpc = config.mpc_for(preset)
    weights = from_mapping(type(mpc.weights), parameters, file="MPC weights", base=mpc.weights)
    try:
        return SLMPCController(
            dataclasses.replace(mpc, weights=weights), scenario=controller, clutch=clutch,
            reference_c=plant.displacement_control.evaporator_air_reference_c,
            refrigerant=plant.refrigerant.fluid, baseline_logic=plant.baseline,
            preview_speeds_mps=(np.array(config.cycle.per_second(int(round(config.run_length_s(preset)))))
                                if mpc.horizon.speed_preview else None))
    except ValueError as exc:
        raise ConfigError(f"controller {controller!r}: {exc}") from None


def parameters_in_effect(config: ResolvedConfig, controller: str, parameters: dict[str, float] | None = None,
                         preset: str | None = None) -> dict[str, float]:
    """Every parameter of ``controller``'s family as a run uses it: ``parameters`` over the
    family's defaults (a peer's settings, the SLMPC's studied weights from ``mpc.toml``)."""
    parameters = dict(parameters or {})
    if controller == "thermostat":
        return dataclasses.asdict(ThermostatSettings(**parameters))
    if controller == "setpoint":
        return dataclasses.asdict(SetpointSettings(**parameters))
    weights = config.mpc_for(preset).weights
    return {name: float(parameters.get(name, getattr(weights, name))) for name in FAMILY_PARAMETERS[controller]}


def make_plant(config: ResolvedConfig, preset: str | None = None) -> Plant:
    """The plant a run drives: the bundled plant of ``preset``, or the configuration's FMU."""
    plant_config = config.plants[preset or config.preset]
    if config.plant_source is None:
        return VehiclePlant(plant_config)
    return FMUPlant(config.plant_source, plant_config.displacement_control.evaporator_air_reference_c + KELVIN)


def run_one(config: ResolvedConfig, controller: str, clutch: str = "relaxed",
            parameters: dict[str, float] | None = None, preset: str | None = None) -> Trajectory:
    """Closed loop of one controller on the configured cycle and preset, over the run length."""
    preset = preset or config.preset
    ctl = make_controller(config, controller, clutch, parameters, preset)
    plant = make_plant(config, preset)
    try:
        return closed_loop(plant, ctl, config.cycle, config.run_length_s(preset))
    finally:
        getattr(plant, "close", lambda: None)()


def score(config: ResolvedConfig, trajectory: Trajectory) -> dict[str, float]:
    """The run's metrics under the study's settled-comfort rule."""
    return metrics(trajectory, settled_from_s=config.study.settled_from_s,
                   warm_band_k=config.study.warm_band_k)
