"""Plant parameters: a mid-size ICE sedan's A/C, cabin, front end and drag on SC03.

Every default is a typical value for a mid-size sedan and its source or reason is stated. The
numbers are not any one vehicle's; they are chosen so that the plant lands in the public typical
bands (high side 1.0-2.2 MPa, low side 0.2-0.45 MPa, compressor 0.5-4 kW, baseline SC03 A/C
energy 0.6-2 MJ).
"""

from __future__ import annotations

from plant.configuration import configuration, param, section


@configuration
class Ambient:
    temperature_c: float = param(35.0, "degC", lo=-20, hi=55, source="SC03: 95 degF, 40 CFR 86.160-00(a)")
    relative_humidity: float = param(0.40, "-", lo=0, hi=1, source="SC03: 100 grains/lb dry air ~ 40 % RH")
    solar_irradiance_w_per_m2: float = param(850.0, "W/m2", lo=0, hi=1400, source="SC03 solar load, 40 CFR 86.161-00")
    pressure_kpa: float = param(101.325, "kPa", lo=60, hi=110, source="sea-level standard atmosphere")


@configuration
class Soak:
    duration_s: float = param(600.0, "s", lo=0, hi=7200, source="SC03: 10-minute engine-off soak before the schedule")
    presoak_cabin_temperature_c: float = param(35.0, "degC", lo=-20, hi=80, source="cabin at ambient after the preconditioning drive (assumption)")
    refrigerant_temperature_c: float = param(38.0, "degC", lo=-10, hi=70, source="front-end refrigerant a few K above ambient after engine-off heat soak (assumption)")


@configuration
class Powertrain:
    idle_speed_rpm: float = param(750.0, "rpm", lo=400, hi=1500, source="typical warm idle of a 2.0-2.5 L gasoline engine")
    wheel_radius_m: float = param(0.32, "m", lo=0.2, hi=0.5, source="215/55 R17 rolling radius")
    final_drive_ratio: float = param(3.9, "-", lo=2, hi=6, source="typical front-drive sedan final drive")
    gear_ratios: tuple[float, ...] = param((3.5, 2.0, 1.4, 1.0, 0.8, 0.65), "-", lo=0.3, hi=6, source="typical 6-speed automatic")
    shift_speeds_mps: tuple[float, ...] = param((4.5, 8.5, 13.0, 18.0, 23.0), "m/s", lo=0, hi=60, source="upshift speeds of a light-throttle schedule (assumption)")
    compressor_pulley_ratio: float = param(1.3, "-", lo=0.5, hi=2.5, source="typical crank-to-compressor pulley ratio")

    def __post_init__(self):
        if len(self.shift_speeds_mps) != len(self.gear_ratios) - 1:
            raise ValueError("key 'powertrain.shift_speeds_mps' must have one entry fewer than "
                             f"'powertrain.gear_ratios' ({len(self.gear_ratios) - 1} expected)")
        if list(self.shift_speeds_mps) != sorted(self.shift_speeds_mps):
            raise ValueError("key 'powertrain.shift_speeds_mps' must be increasing")


@configuration
class Compressor:
    max_displacement_cm3: float = param(135.0, "cm3/rev", lo=50, hi=300, source="typical 6-7 cylinder variable swash-plate compressor (120-170 cm3)")
    min_displacement_fraction: float = param(0.05, "-", lo=0, hi=0.5, source="minimum stroke of a variable compressor (~5 %)")
    volumetric_efficiency_at_unit_ratio: float = param(0.92, "-", lo=0.3, hi=1, source="clearance/leakage loss at pressure ratio 1, typical")
    volumetric_efficiency_drop_per_ratio: float = param(0.025, "-", lo=0, hi=0.2, source="re-expansion loss per unit pressure ratio, typical")
    isentropic_efficiency: float = param(0.65, "-", lo=0.2, hi=1, source="typical automotive piston compressor")
    min_stroke_drag_torque_n_m: float = param(1.5, "N m", lo=0, hi=10, source="friction torque at minimum stroke, typical 1-3 N m; why declutching saves energy")
    clutch_coil_power_w: float = param(40.0, "W", lo=0, hi=200, source="electromagnetic clutch coil, ~3.5 A at 12 V")
    clutch_time_constant_s: float = param(0.3, "s", lo=0.01, hi=5, source="clutch engagement/slip, a few tenths of a second")
    displacement_time_constant_s: float = param(2.0, "s", lo=0.1, hi=30, source="swash-plate angle response through the control valve")
    high_pressure_cutout_kpa: float = param(3100.0, "kPa", lo=1000, hi=3800, source="high-pressure safety switch opens the clutch (typ. 3.0-3.2 MPa)")
    high_pressure_reset_kpa: float = param(2500.0, "kPa", lo=500, hi=3800, source="switch closes again below this (hysteresis)")

    def __post_init__(self):
        if self.high_pressure_reset_kpa >= self.high_pressure_cutout_kpa:
            raise ValueError("key 'compressor.high_pressure_reset_kpa' must be below 'compressor.high_pressure_cutout_kpa'")


@configuration
class DisplacementControl:
    """Built-in compressor displacement controller (the vehicle's own, always active, cf. paper 4.2).

    ``regulated`` says what it holds: an externally controlled compressor (electronic control
    valve) holds the evaporator outlet air at T_ref; a mechanically controlled one (bellows
    control valve) holds the suction pressure, and the outlet air floats with the load.
    """
    regulated: str = param("outlet_air", "-", choices=("outlet_air", "suction_pressure"), source="outlet_air: externally controlled compressor (ECV on the air sensor); suction_pressure: mechanically controlled (bellows valve on suction pressure)")
    evaporator_air_reference_c: float = param(4.0, "degC", lo=-5, hi=20, source="T_ref, the paper's 5 set-point for evaporator air out")
    proportional_gain_per_k: float = param(0.10, "1/K", lo=0, hi=5, source="tuned: full stroke at 10 K error")
    integral_gain_per_k_s: float = param(0.02, "1/(K s)", lo=0, hi=5, source="tuned: ~10 s integral time on the plant")
    suction_pressure_setpoint_kpa: float = param(300.0, "kPa", lo=100, hi=700, source="absolute; production R134a bellows control valves (e.g. Delphi/Harrison V5) hold suction near 29 psig = 200 kPa gauge = 300 kPa abs")
    suction_proportional_gain_per_kpa: float = param(0.02, "1/kPa", lo=0, hi=1, source="bellows valve: minimum to full stroke over ~50 kPa of suction error (typical control-valve span of a few tens of kPa)")
    suction_integral_gain_per_kpa_s: float = param(0.002, "1/(kPa s)", lo=0, hi=1, source="crankcase pressure integrates the control-valve bleed: ~10 s integral time, like the outlet-air loop (assumption)")


@configuration
class FrostProtection:
    """Evaporator frost switch: releases the clutch when the coil gets near freezing."""
    enabled: bool = param(False, "-", source="production systems with a fin thermistor (or thermal switch) on the evaporator; off: the displacement control alone")
    release_below_c: float = param(1.0, "degC", lo=-10, hi=10, source="typical evaporator fin-thermistor threshold: clutch released at 0-1 degC fin temperature")
    engage_above_c: float = param(3.0, "degC", lo=-10, hi=15, source="typical re-engage threshold ~3 degC (a few K of hysteresis against short cycling)")

    def __post_init__(self):
        if self.engage_above_c <= self.release_below_c:
            raise ValueError("key 'frost_protection.engage_above_c' must exceed 'frost_protection.release_below_c'")


@configuration
class HeatExchanger:
    refrigerant_volume_l: float = param(1.0, "L", lo=0.05, hi=10, source="internal volume incl. adjoining line")
    wall_mass_kg: float = param(4.0, "kg", lo=0.1, hi=30, source="aluminium core mass")
    wall_specific_heat_j_per_kg_k: float = param(900.0, "J/(kg K)", lo=100, hi=2000, source="aluminium")
    air_side_ua_w_per_k: float = param(700.0, "W/K", lo=1, hi=1e5, source="air-side UA at the reference air flow")
    air_reference_flow_m3_per_s: float = param(0.4, "m3/s", lo=0.01, hi=10, source="flow at which air_side_ua applies")
    air_side_flow_exponent: float = param(0.8, "-", lo=0, hi=1, source="Nusselt ~ Re^0.8 (Dittus-Boelter form)")
    refrigerant_side_ua_w_per_k: float = param(1800.0, "W/K", lo=1, hi=1e5, source="two-phase refrigerant-side UA, typical")
    natural_convection_ua_w_per_k: float = param(15.0, "W/K", lo=0, hi=500, source="residual air-side UA with no forced flow")


@configuration
class Condenser:
    core: HeatExchanger = section(lambda: HeatExchanger(refrigerant_volume_l=0.9, wall_mass_kg=4.0, air_side_ua_w_per_k=1000.0, air_reference_flow_m3_per_s=0.4))
    liquid_fraction_saturated_outlet: float = param(0.15, "-", lo=0.01, hi=0.9, source="liquid volume fraction below which the outlet turns two-phase (assumption)")
    liquid_fraction_full_subcooling: float = param(0.6, "-", lo=0.02, hi=1.0, source="liquid volume fraction at which subcooling reaches its maximum (assumption)")
    max_subcooling_k: float = param(10.0, "K", lo=0, hi=30, source="typical subcooling of a flooded condenser")
    flooded_area_loss: float = param(0.8, "-", lo=0, hi=1, source="share of UA lost where liquid floods the core (subcooled zone does not condense)")
    underhood_recirculation_rise_k: float = param(5.0, "K", lo=0, hi=30, source="hot-air recirculation to the condenser face at idle")
    recirculation_reference_speed_mps: float = param(5.0, "m/s", lo=0.1, hi=50, source="speed at which recirculation rise halves")

    def __post_init__(self):
        if self.liquid_fraction_full_subcooling <= self.liquid_fraction_saturated_outlet:
            raise ValueError("key 'condenser.liquid_fraction_full_subcooling' must exceed "
                             "'condenser.liquid_fraction_saturated_outlet'")


@configuration
class Evaporator:
    core: HeatExchanger = section(lambda: HeatExchanger(refrigerant_volume_l=1.4, wall_mass_kg=2.5, air_side_ua_w_per_k=420.0, air_reference_flow_m3_per_s=0.11))
    liquid_fraction_dry_out: float = param(0.25, "-", lo=0.01, hi=0.9, source="liquid volume fraction below which the outlet superheats (assumption)")
    max_superheat_k: float = param(25.0, "K", lo=1, hi=60, source="superheat of a nearly dry evaporator")
    liquid_fraction_wet_outlet: float = param(0.5, "-", lo=0.02, hi=1.0, source="liquid volume fraction above which liquid carries over (assumption)")
    max_wet_quality_loss: float = param(0.15, "-", lo=0, hi=0.5, source="lowest outlet quality 0.85 when flooded (assumption)")
    dry_area_heat_transfer_ratio: float = param(0.1, "-", lo=0, hi=1, source="vapour-side over boiling heat-transfer coefficient, ~0.1")

    def __post_init__(self):
        if self.liquid_fraction_wet_outlet <= self.liquid_fraction_dry_out:
            raise ValueError("key 'evaporator.liquid_fraction_wet_outlet' must exceed "
                             "'evaporator.liquid_fraction_dry_out'")


@configuration
class ExpansionValve:
    kind: str = param("txv", "-", choices=("txv", "orifice"), source="thermostatic expansion valve (TXV) or fixed orifice tube")
    discharge_coefficient: float = param(0.7, "-", lo=0.1, hi=1, source="sharp-edged orifice")
    txv_max_flow_area_mm2: float = param(2.2, "mm2", lo=0.1, hi=20, source="TXV port, sized for full-load flow")
    txv_static_superheat_k: float = param(3.0, "K", lo=0, hi=20, source="typical TXV static superheat")
    txv_opening_superheat_span_k: float = param(8.0, "K", lo=0.5, hi=30, source="superheat above static for full opening, typical")
    txv_min_opening: float = param(0.04, "-", lo=0, hi=1, source="bleed/leakage of a closed TXV")
    txv_bulb_time_constant_s: float = param(8.0, "s", lo=0.1, hi=120, source="sensing-bulb thermal lag, typical 5-20 s")
    orifice_diameter_mm: float = param(1.45, "mm", lo=0.5, hi=3, source="typical orifice tube (1.2-1.7 mm)")


@configuration
class Refrigerant:
    fluid: str = param("R134a", "-", choices=("R134a", "R1234yf"), source="R134a as in the paper's era; R1234yf selectable")
    charge_kg: float = param(0.60, "kg", lo=0.1, hi=3, source="typical sedan charge 0.5-0.8 kg")


@configuration
class FrontEnd:
    frontal_area_m2: float = param(2.2, "m2", lo=1, hi=5, source="mid-size sedan frontal area")
    momentum_loss_fraction: float = param(1.0, "-", lo=0, hi=1, source="share of the extra cooling flow's ram momentum lost (1 = full ram drag, upper estimate)")
    ags_rate_per_s: float = param(0.5, "1/s", lo=0.01, hi=100, source="AGS motor: full travel in ~2 s")


@configuration
class Fan:
    max_total_pressure_pa: float = param(400.0, "Pa", lo=10, hi=3000, source="condenser fan total pressure rise at full speed")
    efficiency: float = param(0.35, "-", lo=0.05, hi=1, source="electric fan + motor, typical 0.3-0.4")
    time_constant_s: float = param(1.5, "s", lo=0.01, hi=20, source="fan spin-up")


@configuration
class Blower:
    air_flow_m3_per_s: float = param(0.11, "m3/s", lo=0.01, hi=0.5, source="max A/C blower, ~230 cfm")
    recirculation_fraction: float = param(0.8, "-", lo=0, hi=1, source="max A/C selects recirculation; some fresh air leaks in")


@configuration
class Cabin:
    air_volume_m3: float = param(3.0, "m3", lo=0.5, hi=10, source="mid-size sedan cabin")
    interior_heat_capacity_j_per_k: float = param(25000.0, "J/K", lo=1000, hi=1e6, source="seats/dash surface layer that heats in a soak")
    interior_air_ua_w_per_k: float = param(150.0, "W/K", lo=1, hi=5000, source="interior surfaces to cabin air")
    body_ua_w_per_k: float = param(60.0, "W/K", lo=0, hi=1000, source="cabin shell to ambient")
    glazing_area_m2: float = param(2.8, "m2", lo=0, hi=10, source="windscreen + side + rear glass")
    solar_transmitted_fraction: float = param(0.45, "-", lo=0, hi=1, source="projected area x glass transmittance")
    solar_fraction_to_air: float = param(0.2, "-", lo=0, hi=1, source="share of transmitted solar that heats air directly")
    occupants: int = param(1, "-", lo=0, hi=8, source="SC03: driver only")
    sensible_heat_per_occupant_w: float = param(80.0, "W", lo=0, hi=200, source="seated adult, sensible part")


@configuration
class Sensor:
    evaporator_air_time_constant_s: float = param(1.0, "s", lo=0.01, hi=20, source="thermistor in the evaporator air stream")


@configuration
class BaselineLogic:
    """Production-style fan and AGS logic the paper describes for GT-Suite (over-cools the condenser)."""
    fan_minimum_when_on: float = param(0.3, "-", lo=0, hi=1, source="fan runs whenever A/C is on")
    fan_pressure_start_kpa: float = param(1100.0, "kPa", lo=300, hi=3000, source="high side at which the fan starts ramping")
    fan_pressure_full_kpa: float = param(1700.0, "kPa", lo=400, hi=3500, source="high side at which the fan is at full speed")
    fan_low_speed_threshold_mps: float = param(8.0, "m/s", lo=0, hi=40, source="below this the fan ramps up to full at standstill")
    ags_open_fraction: float = param(1.0, "-", lo=0, hi=1, source="AGS held fully open with A/C on")

    def __post_init__(self):
        if self.fan_pressure_full_kpa <= self.fan_pressure_start_kpa:
            raise ValueError("key 'baseline.fan_pressure_full_kpa' must exceed 'baseline.fan_pressure_start_kpa'")


@configuration
class Simulation:
    substeps_per_second: int = param(10, "1/s", lo=2, hi=1000, source="explicit sub-steps per 1-s control step (stable to ~4)")
    run_length_s: float = param(0.0, "s", lo=0, hi=1e5, source="0 = the drive cycle's own length (SC03: the published 596 s, which the paper's Table 2 frequencies divide by); else at most the cycle's last time stamp")


@configuration
class PlantConfig:
    ambient: Ambient = section(Ambient)
    soak: Soak = section(Soak)
    powertrain: Powertrain = section(Powertrain)
    compressor: Compressor = section(Compressor)
    displacement_control: DisplacementControl = section(DisplacementControl)
    frost_protection: FrostProtection = section(FrostProtection)
    condenser: Condenser = section(Condenser)
    evaporator: Evaporator = section(Evaporator)
    expansion_valve: ExpansionValve = section(ExpansionValve)
    refrigerant: Refrigerant = section(Refrigerant)
    front_end: FrontEnd = section(FrontEnd)
    fan: Fan = section(Fan)
    blower: Blower = section(Blower)
    cabin: Cabin = section(Cabin)
    sensor: Sensor = section(Sensor)
    baseline: BaselineLogic = section(BaselineLogic)
    simulation: Simulation = section(Simulation)
