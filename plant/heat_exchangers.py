"""Condenser and evaporator: lumped two-phase volumes with a wall node and an epsilon-NTU air side.

Each volume's states are its pressure and refrigerant mass (the evaporator's mass is the charge
less the condenser's), so the void fraction moves and the outlet state follows the liquid
inventory: a flooded condenser subcools and loses condensing area, a starved one passes two-phase;
a starved evaporator superheats and loses wetted area, a flooded one carries liquid over.
``saturation`` arguments are rows of :meth:`plant.properties.RefrigerantTables.saturation_row`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from plant.errors import NonPhysicalStateError
from plant.parameters import Condenser, Evaporator
from plant.properties import (AIR_SPECIFIC_HEAT_J_PER_KG_K, PA_PER_KPA,
                              WATER_AIR_MOLAR_RATIO,
                              WATER_LATENT_HEAT_J_PER_KG, air_density_kg_per_m3,
                              water_saturation_pressure_kpa)
from plant.results import make_result

LITRE_M3 = 1e-3


def void_fraction(rho_liquid: float, rho_vapour: float, mass_kg: float, volume_m3: float,
                  name: str) -> float:
    """Mean void fraction gamma of a two-phase volume holding ``mass_kg``; outside (0, 1) the
    exchanger has left the two-phase region its model covers."""
    gamma = (rho_liquid - mass_kg / volume_m3) / (rho_liquid - rho_vapour)
    if not 0.0 < gamma < 1.0:
        raise NonPhysicalStateError(f"{name} left the two-phase region: void fraction {gamma:.3f}")
    return gamma


def two_phase_pressure_rate_kpa_per_s(energy_rate_w: float, mass_rate_kg_per_s: float,
                                      void_fraction: float, saturation: tuple,
                                      volume_m3: float) -> float:
    """dp/dt [kPa/s] of a lumped two-phase volume from dU/dt [W] and dM/dt [kg/s].

    U(p, M) = V [gamma rho_g h_g + (1 - gamma) rho_l h_l - P] with
    gamma = (rho_l - M/V) / (rho_l - rho_g); cf. the paper's eq. (6) denominator, here with
    the void fraction free to move because mass is a state.
    """
    _, rl, rg, hl, hg, _, drl, drg, drhl, drhg, _, _ = saturation
    gamma = void_fraction
    dgamma_dp = (drl - gamma * (drl - drg)) / (rl - rg)
    du_dp = volume_m3 * (gamma * drhg + (1.0 - gamma) * drhl - PA_PER_KPA
                         + (rg * hg - rl * hl) * dgamma_dp)
    du_dm = (rl * hl - rg * hg) / (rl - rg)
    return (energy_rate_w - du_dm * mass_rate_kg_per_s) / du_dp


def stored_energy_j(saturation: tuple, pressure_kpa: float, mass_kg: float,
                    volume_m3: float) -> float:
    """Internal energy U [J] of a two-phase volume holding ``mass_kg`` at ``pressure_kpa``."""
    _, rl, rg, hl, hg = saturation[:5]
    gamma = (rl - mass_kg / volume_m3) / (rl - rg)
    return volume_m3 * (gamma * rg * hg + (1.0 - gamma) * rl * hl - PA_PER_KPA * pressure_kpa)


class CondenserState(NamedTuple):
    """Condenser outlet, heats and wall rate at one instant (heats positive as they flow)."""
    void_fraction: float
    outlet_enthalpy_j_per_kg: float
    outlet_density_kg_per_m3: float  # what the expansion device sees
    subcooling_k: float
    refrigerant_to_wall_w: float
    air_heat_w: float  # wall -> cooling air, the heat the condenser rejects
    wall_rate_k_per_s: float


class CondenserModel:
    """Condenser: liquid inventory sets outlet state and condensing area; eq. (7) air flow."""

    def __init__(self, config: Condenser, ambient_k: float, ambient_pressure_kpa: float):
        core = config.core
        self.config = config
        self.volume_m3 = core.refrigerant_volume_l * LITRE_M3
        self.wall_heat_capacity_j_per_k = core.wall_mass_kg * core.wall_specific_heat_j_per_kg_k
        self.ambient_k = ambient_k
        self.ambient_pressure_kpa = ambient_pressure_kpa
        self.subcooling_span = (config.liquid_fraction_full_subcooling
                                - config.liquid_fraction_saturated_outlet)

    def air_in_k(self, speed_mps: float) -> float:
        """Air temperature at the condenser face: ambient plus hot-air recirculation at low speed."""
        cd = self.config
        return self.ambient_k + cd.underhood_recirculation_rise_k / (
            1.0 + speed_mps / cd.recirculation_reference_speed_mps)

    def air_in_density_kg_per_m3(self, air_in_k: float) -> float:
        return air_density_kg_per_m3(air_in_k, self.ambient_pressure_kpa)

    def state(self, saturation: tuple, mass_kg: float, wall_k: float, air_in_k: float,
              air_flow_m3_per_s: float, air_density: float) -> CondenserState:
        cd = self.config
        core = cd.core
        tc, rl, rg, hl, hg = saturation[:5]
        gamma = void_fraction(rl, rg, mass_kg, self.volume_m3, "condenser")
        liquid = 1.0 - gamma
        if liquid < cd.liquid_fraction_saturated_outlet:
            x_out = 1.0 - liquid / cd.liquid_fraction_saturated_outlet
            h_out = hl + x_out * (hg - hl)
            rho_out = 1.0 / ((1.0 - x_out) / rl + x_out / rg)
            subcool = 0.0
            flooded = 0.0
        else:
            flooded = min((liquid - cd.liquid_fraction_saturated_outlet) / self.subcooling_span, 1.0)
            subcool = min(cd.max_subcooling_k * flooded, max(tc - air_in_k, 0.0))
            h_out = hl - saturation[10] * subcool
            rho_out = rl
        ua_ref = core.refrigerant_side_ua_w_per_k * (1.0 - cd.flooded_area_loss * flooded)
        q_ref_wall = ua_ref * (tc - wall_k)
        # Air side: epsilon-NTU on the eq. (7) flow, natural convection when it stops.
        q_air = core.natural_convection_ua_w_per_k * (wall_k - air_in_k)
        if air_flow_m3_per_s > 0.0:
            mdot_air = air_density * air_flow_m3_per_s
            ua_air = core.air_side_ua_w_per_k * (
                air_flow_m3_per_s / core.air_reference_flow_m3_per_s) ** core.air_side_flow_exponent
            eff = 1.0 - math.exp(-ua_air / (mdot_air * AIR_SPECIFIC_HEAT_J_PER_KG_K))
            q_air += eff * mdot_air * AIR_SPECIFIC_HEAT_J_PER_KG_K * (wall_k - air_in_k)
        return make_result(CondenserState, (
            gamma, h_out, rho_out, subcool, q_ref_wall, q_air,
            (q_ref_wall - q_air) / self.wall_heat_capacity_j_per_k))


class EvaporatorState(NamedTuple):
    """Evaporator outlet, air side and wall rate at one instant."""
    void_fraction: float
    superheat_k: float
    suction_temperature_k: float
    outlet_enthalpy_j_per_kg: float
    suction_density_kg_per_m3: float
    wall_to_refrigerant_w: float
    air_heat_w: float  # sensible + latent heat taken from the air
    air_in_k: float
    air_out_k: float
    air_mass_flow_kg_per_s: float
    air_in_humidity_ratio: float
    condensed_water_kg_per_kg_air: float
    wall_rate_k_per_s: float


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

    def air_in_k(self, cabin_air_k: float) -> float:
        """Evaporator inlet air: recirculated cabin air mixed with ambient air (T_air,in,e)."""
        r = self.recirculation_fraction
        return r * cabin_air_k + (1.0 - r) * self.ambient_k

    def state(self, saturation: tuple, mass_kg: float, wall_k: float, cabin_air_k: float,
              cabin_humidity_ratio: float) -> EvaporatorState:
        ev = self.config
        te, rl, rg, hl, hg = saturation[:5]
        gamma = void_fraction(rl, rg, mass_kg, self.volume_m3, "evaporator")
        liquid = 1.0 - gamma
        if liquid < ev.liquid_fraction_dry_out:
            # Vapour cannot leave hotter than the wall that superheats it.
            superheat = min(ev.max_superheat_k * (1.0 - liquid / ev.liquid_fraction_dry_out),
                            max(wall_k - te, 0.0))
            h_out = hg + saturation[11] * superheat
            rho_suction = rg * te / (te + superheat)  # ideal-gas correction for superheat
        elif liquid > ev.liquid_fraction_wet_outlet:
            superheat = 0.0
            x_suc = 1.0 - ev.max_wet_quality_loss * min(
                (liquid - ev.liquid_fraction_wet_outlet) / self.wet_outlet_span, 1.0)
            h_out = hl + x_suc * (hg - hl)
            rho_suction = 1.0 / ((1.0 - x_suc) / rl + x_suc / rg)
        else:
            superheat = 0.0
            h_out = hg
            rho_suction = rg
        # Boiling needs wetted wall: below the dry-out inventory the dry share of the area only
        # superheats vapour, with a far lower coefficient. Without this a starved evaporator
        # would keep boiling and could never pull its pressure down.
        wetted = min(liquid / ev.liquid_fraction_dry_out, 1.0)
        ua_ref = ev.core.refrigerant_side_ua_w_per_k * (
            wetted + (1.0 - wetted) * ev.dry_area_heat_transfer_ratio)
        q_wall_ref = ua_ref * (wall_k - te)
        # Air side: blower flow, recirculation mix, sensible + latent (bypass-factor model).
        cp_air = AIR_SPECIFIC_HEAT_J_PER_KG_K
        ti = self.air_in_k(cabin_air_k)
        mdot_air = air_density_kg_per_m3(ti, self.ambient_pressure_kpa) * self.air_flow_m3_per_s
        eff = 1.0 - math.exp(-self.air_side_ua_w_per_k / (mdot_air * cp_air))
        q_sens = eff * mdot_air * cp_air * (ti - wall_k)
        t_out = ti - q_sens / (mdot_air * cp_air)
        w_in = self.recirculation_fraction * cabin_humidity_ratio + self.fresh_air_humidity
        pv_wall = water_saturation_pressure_kpa(wall_k)
        w_wall = WATER_AIR_MOLAR_RATIO * pv_wall / (self.ambient_pressure_kpa - pv_wall)
        condensed = eff * (w_in - w_wall) if w_in > w_wall else 0.0
        q_air = q_sens + mdot_air * condensed * WATER_LATENT_HEAT_J_PER_KG
        return make_result(EvaporatorState, (
            gamma, superheat, te + superheat, h_out, rho_suction, q_wall_ref, q_air, ti, t_out,
            mdot_air, w_in, condensed, (q_air - q_wall_ref) / self.wall_heat_capacity_j_per_k))
