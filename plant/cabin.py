"""Cabin: a two-node (air + interior surfaces) thermal model with solar, shell, occupant and
supply-air loads, cabin humidity, and the engine-off soak that heats it before the cycle."""

from __future__ import annotations

import numpy as np
from numba import njit

from plant.parameters import Cabin
from plant.properties import AIR_SPECIFIC_HEAT_J_PER_KG_K, air_density_kg_per_m3


#: Entries of :attr:`CabinModel.parameters`, the array the compiled plant reads.
(CB_INTERIOR_AIR_UA, CB_BODY_UA, CB_AMBIENT_K, CB_OCCUPANT_HEAT_W, CB_SOLAR_TO_AIR_W,
 CB_SOLAR_TO_INTERIOR_W, CB_AIR_HEAT_CAPACITY, CB_INTERIOR_HEAT_CAPACITY, CB_AIR_MASS_KG) = range(9)


@njit(cache=True, error_model="numpy")
def cabin_rates(p, air_k, interior_k, humidity_ratio, supply_air_k, supply_mass_flow_kg_per_s,
                supply_humidity_in, condensed_kg_per_kg):
    """Cabin air and interior temperature rates [K/s] and humidity-ratio rate [1/s]: supply air
    at the evaporator outlet, interior surface node, shell, occupants, solar."""
    q_int_air = p[CB_INTERIOR_AIR_UA] * (interior_k - air_k)
    dt_air = (supply_mass_flow_kg_per_s * AIR_SPECIFIC_HEAT_J_PER_KG_K * (supply_air_k - air_k)
              + q_int_air + p[CB_BODY_UA] * (p[CB_AMBIENT_K] - air_k)
              + p[CB_OCCUPANT_HEAT_W] + p[CB_SOLAR_TO_AIR_W]) / p[CB_AIR_HEAT_CAPACITY]
    dt_int = (p[CB_SOLAR_TO_INTERIOR_W] - q_int_air) / p[CB_INTERIOR_HEAT_CAPACITY]
    # Cabin moisture: supply air leaves the coil drier by `condensed`; no occupant moisture.
    dw = supply_mass_flow_kg_per_s * (supply_humidity_in - condensed_kg_per_kg - humidity_ratio) \
        / p[CB_AIR_MASS_KG]
    return dt_air, dt_int, dw


class CabinModel:
    def __init__(self, config: Cabin, ambient_k: float, ambient_pressure_kpa: float,
                 solar_irradiance_w_per_m2: float):
        self.config = config
        self.ambient_k = ambient_k
        self.air_heat_capacity_j_per_k = (config.air_volume_m3
                                          * air_density_kg_per_m3(ambient_k, ambient_pressure_kpa)
                                          * AIR_SPECIFIC_HEAT_J_PER_KG_K)
        self.air_mass_kg = self.air_heat_capacity_j_per_k / AIR_SPECIFIC_HEAT_J_PER_KG_K
        self.solar_w = (solar_irradiance_w_per_m2 * config.glazing_area_m2
                        * config.solar_transmitted_fraction)
        self.solar_to_air_w = config.solar_fraction_to_air * self.solar_w
        self.solar_to_interior_w = (1.0 - config.solar_fraction_to_air) * self.solar_w
        self.occupant_heat_w = config.occupants * config.sensible_heat_per_occupant_w
        self.parameters = np.array([config.interior_air_ua_w_per_k, config.body_ua_w_per_k, ambient_k,
                                    self.occupant_heat_w, self.solar_to_air_w, self.solar_to_interior_w,
                                    self.air_heat_capacity_j_per_k, config.interior_heat_capacity_j_per_k,
                                    self.air_mass_kg], dtype=float)

    def soaked(self, start_k: float, duration_s: float) -> tuple[float, float]:
        """Cabin air and interior temperatures [K] after an engine-off soak (blower off)."""
        cab = self.config
        t_air = t_int = start_k
        for _ in range(int(round(duration_s))):  # 1-s Euler; slowest-fast mode ~17 s
            q_int_air = cab.interior_air_ua_w_per_k * (t_int - t_air)
            # Nobody is in the car during the soak: no occupant load.
            d_air = (q_int_air + cab.body_ua_w_per_k * (self.ambient_k - t_air)
                     + self.solar_to_air_w) / self.air_heat_capacity_j_per_k
            d_int = (self.solar_to_interior_w - q_int_air) / cab.interior_heat_capacity_j_per_k
            t_air += d_air
            t_int += d_int
        return t_air, t_int
