"""Expansion device: a thermostatic expansion valve (TXV) or a fixed orifice tube."""

from __future__ import annotations

import math
from typing import NamedTuple

from plant.parameters import ExpansionValve
from plant.properties import PA_PER_KPA
from plant.results import make_result

MM_M = 1e-3
MM2_M2 = 1e-6


class ValveFlow(NamedTuple):
    opening: float  # fraction of the TXV port (1 for an orifice tube)
    flow_kg_per_s: float


class ExpansionValveModel:
    """Orifice flow C_d A sqrt(2 rho dp); a TXV opens in proportion to bulb superheat."""

    def __init__(self, config: ExpansionValve):
        self.config = config
        self.is_txv = config.kind == "txv"
        self.txv_area_m2 = config.txv_max_flow_area_mm2 * MM2_M2
        self.orifice_area_m2 = math.pi * (config.orifice_diameter_mm * MM_M) ** 2 / 4.0

    def flow(self, inlet_kpa: float, outlet_kpa: float, outlet_saturation_k: float,
             bulb_k: float, inlet_density: float) -> ValveFlow:
        vx = self.config
        dp_pa = max(inlet_kpa - outlet_kpa, 0.0) * PA_PER_KPA
        if self.is_txv:
            # The diaphragm sees the bulb temperature (lagged) against the evaporator
            # saturation temperature (immediate): a falling suction pressure opens the valve.
            opening = (bulb_k - outlet_saturation_k - vx.txv_static_superheat_k) \
                / vx.txv_opening_superheat_span_k
            opening = min(max(opening, vx.txv_min_opening), 1.0)
            area = opening * self.txv_area_m2
        else:
            opening = 1.0
            area = self.orifice_area_m2
        flow = vx.discharge_coefficient * area * math.sqrt(2.0 * inlet_density * dp_pa)
        return make_result(ValveFlow, (opening, flow))
