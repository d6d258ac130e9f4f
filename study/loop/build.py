"""Build a plant and a controller from configuration and run one closed loop.

This is what every task of the study executes; it takes configuration values only, builds its
own objects (no shared mutable state with other workers) and returns a trajectory.

A controller is named by its family (``baseline``, the rule-based peers ``thermostat``,
``setpoint`` and ``thermostat-setpoint``, the SLMPC scenarios ``clutch-only``, ``full`` and
``full-setpoint``), a clutch treatment for the SLMPC, and a dict of the family's own parameters:
the studied weights for the SLMPC (``k_tair``, ``k_w``, ``k_dpic``; full-setpoint also ``k_dsetpoint``), ``upper_band_k``,
``lower_band_k``, ``min_on_s``, ``min_off_s``, ``centre_offset_k`` for the thermostat,
``setpoint_offset_k`` for the set-point shift, both sets for the combined peer. Parameters are
validated against their declared ranges whatever path they come by.
"""

from __future__ import annotations

import math
import numbers

from plant.configuration import ConfigError
from plant.fmu import FMUPlant
from plant.interface import Plant
from plant.properties import KELVIN
from plant.vehicle import VehiclePlant
from study import families
from study.config import ResolvedConfig, check_plant_runs
from study.schema import PARAMETERS
from study.loop.closed_loop import Trajectory, closed_loop, metrics

#: Every parameter column a study row can carry, in display order.
PARAMETER_COLUMNS = tuple(c.name for c in PARAMETERS)


def make_controller(config: ResolvedConfig, controller: str, clutch: str = "relaxed",
                    parameters: dict[str, float] | None = None, preset: str | None = None):
    """A controller by family name (:mod:`study.families`, or ``package.module:Class``) with its
    parameters (see the module docstring).

    Raises:
        ConfigError: unknown family or parameter, or a value outside its allowed range.
    """
    family = families.family(controller)
    parameters = {**config.controllers.get(controller, {}), **(parameters or {})}
    family.check(parameters)
    preset = preset or config.preset
    check_plant_runs(config, controller)
    try:
        return family.build(families.Setup(config, preset, clutch, config.plants[preset]), parameters)
    except ValueError as exc:  # ConfigError is one: the settings' own range messages
        message = str(exc)
        raise ConfigError(message if message.startswith("controller ") else f"controller {controller!r}: {message}") from None
    except TypeError as exc:  # a user class whose constructor refuses its parameters
        raise ConfigError(f"controller {controller!r}: {exc}") from None


def parameters_in_effect(config: ResolvedConfig, controller: str, parameters: dict[str, float] | None = None,
                         preset: str | None = None) -> dict[str, float]:
    """Every parameter of ``controller``'s family as a run uses it: ``parameters`` over the
    family's defaults (a peer's settings, the SLMPC's studied weights from ``mpc.toml``)."""
    family = families.family(controller)
    parameters = {**config.controllers.get(controller, {}), **(parameters or {})}
    defaults = family.defaults()
    if family.is_mpc:
        weights = config.mpc_for(preset).weights.for_scenario(controller)
        defaults = {name: getattr(weights, name) for name in family.parameters}
    return {name: (float(v) if isinstance(v, numbers.Real) else v)
            for name, v in {**defaults, **parameters}.items()}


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


_SETTLED_OFFSETS: dict[tuple[str, str], float] = {}


def settled_offset_k(config: ResolvedConfig, preset: str) -> float:
    """Where the baseline's outlet air settles on ``preset`` (its settled mean, scored from
    ``study.settled_from_s``) less T_ref [K]: one baseline run, remembered per configuration. A
    run too short to have a settled window gives 0 (T_ref itself)."""
    key = (config.hash(), preset)
    if key not in _SETTLED_OFFSETS:
        m = score(config, run_one(config, "baseline", preset=preset))
        reference_c = config.plants[preset].displacement_control.evaporator_air_reference_c
        settled = float(m["settled_air_mean_c"])
        _SETTLED_OFFSETS[key] = settled - reference_c if math.isfinite(settled) else 0.0
    return _SETTLED_OFFSETS[key]
