"""Build a plant and a controller from configuration and run one closed loop.

This is what every task of the study executes; it takes configuration values only, builds its
own objects (no shared mutable state with other workers) and returns a trajectory.
"""

from __future__ import annotations

from dataclasses import replace

from plant.baseline import BaselineController
from plant.drive_cycle import DriveCycle
from plant.vehicle import VehiclePlant
from study.config import ResolvedConfig
from study.simulation import Trajectory, closed_loop

CONTROLLERS = ("baseline", "clutch-only", "full")


def make_controller(config: ResolvedConfig, controller: str, clutch: str = "relaxed",
                    weights: dict[str, float] | None = None):
    """A controller by name: ``baseline``, ``clutch-only`` or ``full`` (SLMPC)."""
    if controller == "baseline":
        return BaselineController(config.plant.baseline)
    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; expected one of {', '.join(CONTROLLERS)}")
    from mpc.controller import SLMPCController  # mpc is only needed for MPC runs

    mpc_config = config.mpc
    if weights:
        mpc_config = replace(mpc_config, weights=replace(mpc_config.weights, **weights))
    return SLMPCController(
        mpc_config, scenario=controller, clutch=clutch,
        reference_c=config.plant.displacement_control.evaporator_air_reference_c,
        refrigerant=config.plant.refrigerant.fluid, baseline_logic=config.plant.baseline)


def run_one(config: ResolvedConfig, cycle: DriveCycle, controller: str, clutch: str = "relaxed",
            weights: dict[str, float] | None = None) -> Trajectory:
    """Closed loop of one controller on ``cycle`` over the configured run length."""
    plant = VehiclePlant(config.plant)
    ctl = make_controller(config, controller, clutch, weights)
    return closed_loop(plant, ctl, cycle, config.plant.simulation.run_length_s)
