"""A toy controller family, registered in one place (the test of study.families and
docs/own-plant-or-controller.md's "Add a family"): a bang-bang clutch on the outlet air with a
fixed fan, two grid points in a study."""

from plant.interface import NO_SOLVE, Commands, Measurements
from plant.properties import KELVIN
from study.families import Family, ParameterRange, Setup, register


class BangBang:
    """Clutch engaged above T_ref + band, released below T_ref; fan fixed, grille open."""

    name = "toy-bangbang"

    def __init__(self, reference_c: float, band_k: float, fan: float):
        self.engage_above_k = reference_c + KELVIN + band_k
        self.release_below_k = reference_c + KELVIN
        self.fan = fan
        self.reset()

    def reset(self) -> None:
        self.engaged = 1

    def step(self, m: Measurements):
        if m.evaporator_air_out_k > self.engage_above_k:
            self.engaged = 1
        elif m.evaporator_air_out_k < self.release_below_k:
            self.engaged = 0
        return Commands(self.engaged, self.fan, 1.0), NO_SOLVE


def build(setup: Setup, parameters: dict) -> BangBang:
    return BangBang(setup.reference_c, **{"band_k": 1.0, "fan": 0.5, **parameters})


FAMILY = register(Family(
    "toy-bangbang", build, inputs=("clutch_command", "fan_speed_command", "ags_command"),
    parameters={"band_k": ParameterRange(1.0, 0.1, 5.0, "K"), "fan": ParameterRange(0.5, 0.0, 1.0)},
    color="#123456", points=lambda config, preset: [{"band_k": 0.5, "fan": 0.4}, {"band_k": 2.0, "fan": 0.6}],
    module=__name__, summary="a toy bang-bang clutch"))
