"""Expansion device: a thermostatic expansion valve (TXV) or a fixed orifice tube."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from plant.parameters import ExpansionValve
from plant.properties import PA_PER_KPA

MM_M = 1e-3
MM2_M2 = 1e-6


#: Entries of :attr:`ExpansionValveModel.parameters`, the array the compiled plant reads.
(VX_IS_TXV, VX_TXV_AREA_M2, VX_ORIFICE_AREA_M2, VX_STATIC_SUPERHEAT_K, VX_OPENING_SPAN_K,
 VX_MIN_OPENING, VX_DISCHARGE_COEFFICIENT) = range(7)


class ValveFlow(NamedTuple):
    opening: float  # fraction of the TXV port; 1 for an orifice tube
    flow_kg_per_s: float


@njit(cache=True, error_model="numpy")
def valve_flow(p, inlet_kpa, outlet_kpa, outlet_saturation_k, bulb_k, inlet_density):
    """Opening (fraction of the TXV port; 1 for an orifice tube) and flow [kg/s]: orifice flow
    C_d A sqrt(2 rho dp), a TXV's area in proportion to bulb superheat."""
    dp_pa = max(inlet_kpa - outlet_kpa, 0.0) * PA_PER_KPA
    if p[VX_IS_TXV] != 0.0:
        # The diaphragm sees the bulb temperature (lagged) against the evaporator
        # saturation temperature (immediate): a falling suction pressure opens the valve.
        opening = (bulb_k - outlet_saturation_k - p[VX_STATIC_SUPERHEAT_K]) / p[VX_OPENING_SPAN_K]
        opening = min(max(opening, p[VX_MIN_OPENING]), 1.0)
        area = opening * p[VX_TXV_AREA_M2]
    else:
        opening = 1.0
        area = p[VX_ORIFICE_AREA_M2]
    return ValveFlow(opening, p[VX_DISCHARGE_COEFFICIENT] * area * math.sqrt(2.0 * inlet_density * dp_pa))


class ExpansionValveModel:
    """A TXV or an orifice tube: its :attr:`parameters` for :func:`valve_flow`."""

    def __init__(self, config: ExpansionValve):
        self.config = config
        self.is_txv = config.kind == "txv"
        self.txv_area_m2 = config.txv_max_flow_area_mm2 * MM2_M2
        self.orifice_area_m2 = math.pi * (config.orifice_diameter_mm * MM_M) ** 2 / 4.0
        self.parameters = np.array([1.0 if self.is_txv else 0.0, self.txv_area_m2, self.orifice_area_m2,
                                    config.txv_static_superheat_k, config.txv_opening_superheat_span_k,
                                    config.txv_min_opening, config.discharge_coefficient], dtype=float)
