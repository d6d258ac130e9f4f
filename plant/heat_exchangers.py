"""Condenser and evaporator: lumped two-phase volumes with a wall node and an epsilon-NTU air side.

Each volume's states are its pressure and refrigerant mass (the evaporator's mass is the charge
less the condenser's), so the void fraction moves and the outlet state follows the liquid
inventory: a flooded condenser subcools and loses condensing area, a starved one passes two-phase;
a starved evaporator superheats and loses wetted area, a flooded one carries liquid over.
``saturation`` arguments are :class:`plant.properties.SaturationState` rows
(:func:`plant.properties.saturation_row`). The physics are
compiled functions (numba) on each model's ``parameters`` array, which the plant's compiled
sub-step loop (:mod:`plant.kernel`) calls.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from plant.parameters import Condenser, Evaporator
from plant.properties import (AIR_SPECIFIC_HEAT_J_PER_KG_K, PA_PER_KPA, WATER_AIR_MOLAR_RATIO, SaturationState,
                              WATER_LATENT_HEAT_J_PER_KG, air_density_kg_per_m3,
                              water_saturation_pressure_kpa)

LITRE_M3 = 1e-3


@njit(cache=True, error_model="numpy")
def void_fraction(rho_liquid, rho_vapour, mass_kg, volume_m3):
    """Mean void fraction gamma of a two-phase volume holding ``mass_kg``; outside (0, 1) the
    exchanger has left the two-phase region its model covers (the plant reports it)."""
    return (rho_liquid - mass_kg / volume_m3) / (rho_liquid - rho_vapour)


@njit(cache=True, error_model="numpy")
def two_phase_pressure_rate_kpa_per_s(energy_rate_w: float, mass_rate_kg_per_s: float,
                                      void_fraction: float, saturation: SaturationState,
                                      volume_m3: float) -> float:
    """dp/dt [kPa/s] of a lumped two-phase volume from dU/dt [W] and dM/dt [kg/s].

    U(p, M) = V [gamma rho_g h_g + (1 - gamma) rho_l h_l - P] with
    gamma = (rho_l - M/V) / (rho_l - rho_g); cf. the paper's eq. (6) denominator, here with
    the void fraction free to move because mass is a state.
    """
    rl, rg, hl, hg = saturation.rho_l, saturation.rho_g, saturation.h_l, saturation.h_g
    drl, drg, drhl, drhg = saturation.drho_l_dp, saturation.drho_g_dp, saturation.drhoh_l_dp, saturation.drhoh_g_dp
    gamma = void_fraction
    dgamma_dp = (drl - gamma * (drl - drg)) / (rl - rg)
    du_dp = volume_m3 * (gamma * drhg + (1.0 - gamma) * drhl - PA_PER_KPA
                         + (rg * hg - rl * hl) * dgamma_dp)
    du_dm = (rl * hl - rg * hg) / (rl - rg)
    return (energy_rate_w - du_dm * mass_rate_kg_per_s) / du_dp


def stored_energy_j(saturation: SaturationState, pressure_kpa: float, mass_kg: float,
                    volume_m3: float) -> float:
    """Internal energy U [J] of a two-phase volume holding ``mass_kg`` at ``pressure_kpa``."""
    rl, rg, hl, hg = saturation.rho_l, saturation.rho_g, saturation.h_l, saturation.h_g
    gamma = (rl - mass_kg / volume_m3) / (rl - rg)
    return volume_m3 * (gamma * rg * hg + (1.0 - gamma) * rl * hl - PA_PER_KPA * pressure_kpa)


#: Entries of :attr:`CondenserModel.parameters`, the array the compiled plant reads.
(CD_VOLUME_M3, CD_WALL_HEAT_CAPACITY, CD_LIQUID_SATURATED_OUTLET, CD_SUBCOOLING_SPAN,
 CD_MAX_SUBCOOLING_K, CD_REFRIGERANT_UA, CD_FLOODED_AREA_LOSS, CD_NATURAL_CONVECTION_UA,
 CD_AIR_UA, CD_AIR_REFERENCE_FLOW, CD_AIR_FLOW_EXPONENT) = range(11)
class CondenserState(NamedTuple):
    """What :func:`condenser_state` returns (heats positive as they flow)."""
    void_fraction: float
    outlet_enthalpy_j_per_kg: float
    outlet_density_kg_per_m3: float
    subcooling_k: float
    refrigerant_to_wall_w: float
    air_heat_w: float
    wall_rate_k_per_s: float


@njit(cache=True, error_model="numpy")
def condenser_state(p, saturation, mass_kg, wall_k, air_in_k, air_flow_m3_per_s, air_density):
    """The condenser at one instant, a :class:`CondenserState`: the outlet density is what the
    expansion device sees, the air heat (wall -> cooling air) what the condenser rejects. The
    caller checks that its void fraction lies in (0, 1)."""
    tc, rl, rg, hl, hg = saturation.t_sat_k, saturation.rho_l, saturation.rho_g, saturation.h_l, saturation.h_g
    gamma = void_fraction(rl, rg, mass_kg, p[CD_VOLUME_M3])
    liquid = 1.0 - gamma
    saturated_outlet = p[CD_LIQUID_SATURATED_OUTLET]
    if liquid < saturated_outlet:
        x_out = 1.0 - liquid / saturated_outlet
        h_out = hl + x_out * (hg - hl)
        rho_out = 1.0 / ((1.0 - x_out) / rl + x_out / rg)
        subcool = 0.0
        flooded = 0.0
    else:
        flooded = min((liquid - saturated_outlet) / p[CD_SUBCOOLING_SPAN], 1.0)
        subcool = min(p[CD_MAX_SUBCOOLING_K] * flooded, max(tc - air_in_k, 0.0))
        h_out = hl - saturation.cp_l * subcool
        rho_out = rl
    ua_ref = p[CD_REFRIGERANT_UA] * (1.0 - p[CD_FLOODED_AREA_LOSS] * flooded)
    q_ref_wall = ua_ref * (tc - wall_k)
    # Air side: epsilon-NTU on the eq. (7) flow, natural convection when it stops.
    q_air = p[CD_NATURAL_CONVECTION_UA] * (wall_k - air_in_k)
    if air_flow_m3_per_s > 0.0:
        mdot_air = air_density * air_flow_m3_per_s
        ua_air = p[CD_AIR_UA] * (air_flow_m3_per_s / p[CD_AIR_REFERENCE_FLOW]) ** p[CD_AIR_FLOW_EXPONENT]
        eff = 1.0 - math.exp(-ua_air / (mdot_air * AIR_SPECIFIC_HEAT_J_PER_KG_K))
        q_air += eff * mdot_air * AIR_SPECIFIC_HEAT_J_PER_KG_K * (wall_k - air_in_k)
    return CondenserState(gamma, h_out, rho_out, subcool, q_ref_wall, q_air,
                          (q_ref_wall - q_air) / p[CD_WALL_HEAT_CAPACITY])


class CondenserModel:
    """Condenser: liquid inventory sets outlet state and condensing area; eq. (7) air flow."""

    def __init__(self, config: Condenser):
        core = config.core
        self.volume_m3 = core.refrigerant_volume_l * LITRE_M3
        self.wall_heat_capacity_j_per_k = core.wall_mass_kg * core.wall_specific_heat_j_per_kg_k
        self.subcooling_span = (config.liquid_fraction_full_subcooling
                                - config.liquid_fraction_saturated_outlet)
        self.parameters = np.array([
            self.volume_m3, self.wall_heat_capacity_j_per_k, config.liquid_fraction_saturated_outlet,
            self.subcooling_span, config.max_subcooling_k, core.refrigerant_side_ua_w_per_k,
            config.flooded_area_loss, core.natural_convection_ua_w_per_k, core.air_side_ua_w_per_k,
            core.air_reference_flow_m3_per_s, core.air_side_flow_exponent], dtype=float)


#: Entries of :attr:`EvaporatorModel.parameters`, the array the compiled plant reads.
(EV_VOLUME_M3, EV_WALL_HEAT_CAPACITY, EV_LIQUID_DRY_OUT, EV_MAX_SUPERHEAT_K, EV_LIQUID_WET_OUTLET,
 EV_WET_OUTLET_SPAN, EV_MAX_WET_QUALITY_LOSS, EV_REFRIGERANT_UA, EV_DRY_AREA_RATIO, EV_AIR_UA,
 EV_RECIRCULATION, EV_AMBIENT_K, EV_FRESH_AIR_HUMIDITY, EV_AMBIENT_PRESSURE_KPA, EV_AIR_FLOW) = range(15)
class EvaporatorState(NamedTuple):
    """What :func:`evaporator_state` returns (air heat: sensible + latent heat taken from the air)."""
    void_fraction: float
    superheat_k: float
    suction_temperature_k: float
    outlet_enthalpy_j_per_kg: float
    suction_density_kg_per_m3: float
    wall_to_refrigerant_w: float
    air_heat_w: float
    air_in_k: float
    air_out_k: float
    air_mass_flow_kg_per_s: float
    air_in_humidity_ratio: float
    condensed_water_kg_per_kg_air: float
    wall_rate_k_per_s: float


@njit(cache=True, error_model="numpy")
def evaporator_state(p, saturation, mass_kg, wall_k, cabin_air_k, cabin_humidity_ratio):
    """The evaporator at one instant, an :class:`EvaporatorState`; the caller checks that its
    void fraction lies in (0, 1)."""
    te, rl, rg, hl, hg = saturation.t_sat_k, saturation.rho_l, saturation.rho_g, saturation.h_l, saturation.h_g
    gamma = void_fraction(rl, rg, mass_kg, p[EV_VOLUME_M3])
    liquid = 1.0 - gamma
    dry_out = p[EV_LIQUID_DRY_OUT]
    if liquid < dry_out:
        # Vapour cannot leave hotter than the wall that superheats it.
        superheat = min(p[EV_MAX_SUPERHEAT_K] * (1.0 - liquid / dry_out), max(wall_k - te, 0.0))
        h_out = hg + saturation.cp_g * superheat
        rho_suction = rg * te / (te + superheat)  # ideal-gas correction for superheat
    elif liquid > p[EV_LIQUID_WET_OUTLET]:
        superheat = 0.0
        x_suc = 1.0 - p[EV_MAX_WET_QUALITY_LOSS] * min(
            (liquid - p[EV_LIQUID_WET_OUTLET]) / p[EV_WET_OUTLET_SPAN], 1.0)
        h_out = hl + x_suc * (hg - hl)
        rho_suction = 1.0 / ((1.0 - x_suc) / rl + x_suc / rg)
    else:
        superheat = 0.0
        h_out = hg
        rho_suction = rg
    # Boiling needs wetted wall: below the dry-out inventory the dry share of the area only
    # superheats vapour, with a far lower coefficient. Without this a starved evaporator
    # would keep boiling and could never pull its pressure down.
    wetted = min(liquid / dry_out, 1.0)
    ua_ref = p[EV_REFRIGERANT_UA] * (wetted + (1.0 - wetted) * p[EV_DRY_AREA_RATIO])
    q_wall_ref = ua_ref * (wall_k - te)
    # Air side: blower flow, recirculation mix, sensible + latent (bypass-factor model).
    cp_air = AIR_SPECIFIC_HEAT_J_PER_KG_K
    r = p[EV_RECIRCULATION]
    ti = r * cabin_air_k + (1.0 - r) * p[EV_AMBIENT_K]
    pressure_kpa = p[EV_AMBIENT_PRESSURE_KPA]
    mdot_air = air_density_kg_per_m3(ti, pressure_kpa) * p[EV_AIR_FLOW]
    eff = 1.0 - math.exp(-p[EV_AIR_UA] / (mdot_air * cp_air))
    q_sens = eff * mdot_air * cp_air * (ti - wall_k)
    t_out = ti - q_sens / (mdot_air * cp_air)
    w_in = r * cabin_humidity_ratio + p[EV_FRESH_AIR_HUMIDITY]
    pv_wall = water_saturation_pressure_kpa(wall_k)
    w_wall = WATER_AIR_MOLAR_RATIO * pv_wall / (pressure_kpa - pv_wall)
    condensed = eff * (w_in - w_wall) if w_in > w_wall else 0.0
    q_air = q_sens + mdot_air * condensed * WATER_LATENT_HEAT_J_PER_KG
    return EvaporatorState(gamma, superheat, te + superheat, h_out, rho_suction, q_wall_ref, q_air, ti, t_out,
                           mdot_air, w_in, condensed, (q_air - q_wall_ref) / p[EV_WALL_HEAT_CAPACITY])


class EvaporatorModel:
    """Evaporator with blower air (recirculation mix), wet-coil dehumidification and wall node."""

    def __init__(self, config: Evaporator, air_flow_m3_per_s: float, recirculation_fraction: float,
                 ambient_k: float, ambient_humidity_ratio: float, ambient_pressure_kpa: float):
        core = config.core
        self.config = config
        self.volume_m3 = core.refrigerant_volume_l * LITRE_M3
        self.wall_heat_capacity_j_per_k = core.wall_mass_kg * core.wall_specific_heat_j_per_kg_k
        self.air_flow_m3_per_s = air_flow_m3_per_s
        self.recirculation_fraction = recirculation_fraction
        self.ambient_k = ambient_k
        self.fresh_air_humidity = (1.0 - recirculation_fraction) * ambient_humidity_ratio
        self.ambient_pressure_kpa = ambient_pressure_kpa
        # The blower flow is fixed, so is the air-side UA.
        self.air_side_ua_w_per_k = core.air_side_ua_w_per_k * (
            air_flow_m3_per_s / core.air_reference_flow_m3_per_s) ** core.air_side_flow_exponent
        self.wet_outlet_span = 1.0 - config.liquid_fraction_wet_outlet
        self.parameters = np.array([
            self.volume_m3, self.wall_heat_capacity_j_per_k, config.liquid_fraction_dry_out,
            config.max_superheat_k, config.liquid_fraction_wet_outlet, self.wet_outlet_span,
            config.max_wet_quality_loss, core.refrigerant_side_ua_w_per_k, config.dry_area_heat_transfer_ratio,
            self.air_side_ua_w_per_k, recirculation_fraction, ambient_k, self.fresh_air_humidity,
            ambient_pressure_kpa, air_flow_m3_per_s], dtype=float)

    def air_in_k(self, cabin_air_k: float) -> float:
        """Evaporator inlet air: recirculated cabin air mixed with ambient air (T_air,in,e)."""
        r = self.recirculation_fraction
        return r * cabin_air_k + (1.0 - r) * self.ambient_k
