"""The bundled plant as an FMI 2.0 co-simulation slave (pythonfmu), for testing the FMU path.

Built by the test suite (``pythonfmu build -f tests/fmu/acstudy_vehicle_plant.py``) and run
through acstudy's FMU adapter, it must give the direct run's results. Its variables are named and
unit-ed the way a vehicle model's export might be (degC, bar, kJ/kg, kW), so the adapter's unit
conversions are exercised; ``configs/fmu/bundled-plant.toml`` maps them.

Measured outputs follow the inputs at the present communication point (the sensors read the
state the last step left, at the speed just set); the step outputs are the last step's means.
``ACSTUDY_TEST_FMU_FAIL_AT_S`` (environment) makes doStep fail from that time on, and
``ACSTUDY_TEST_FMU_CRASH_AT_S`` kills the process there (as a segmentation fault in an FMU's
binary would), so the suite can check how a failing FMU is reported.
"""

import os

from pythonfmu import Fmi2Causality, Fmi2Slave, Real

KELVIN = 273.15

#: FMU output -> (Measurements field, scale from the interface unit to the output's unit, offset)
MEASURED = {"T_evap_air_out_sensed": ("evaporator_air_out_k", 1.0, -KELVIN),
            "p_cond": ("condenser_pressure_kpa", 0.01, 0.0),
            "p_evap": ("evaporator_pressure_kpa", 0.01, 0.0),
            "m_dot_ref_engaged": ("refrigerant_flow_kg_per_s", 1.0, 0.0),
            "Q_evap_air": ("evaporator_air_flow_m3_per_s", 1.0, 0.0),
            "T_cond_air_in": ("condenser_air_in_k", 1.0, -KELVIN),
            "T_evap_air_in": ("evaporator_air_in_k", 1.0, -KELVIN),
            "h_cond_in": ("condenser_inlet_enthalpy_j_per_kg", 1e-3, 0.0),
            "h_comp_in": ("compressor_inlet_enthalpy_j_per_kg", 1e-3, 0.0)}
#: FMU output -> StepRecord field (interface units: W, kg/s, K, fractions)
STEP = {"P_compressor_mean": "compressor_power_w", "P_fan_mean": "fan_power_w", "P_drag_mean": "drag_power_w",
        "Q_condenser_mean": "condenser_heat_w", "Q_evaporator_mean": "evaporator_heat_w",
        "W_refrigerant_mean": "refrigerant_work_w", "m_dot_compressor_mean": "compressor_flow_kg_per_s",
        "m_dot_valve_mean": "valve_flow_kg_per_s", "T_evap_air_out": "evaporator_air_out_k",
        "clutch_applied": "clutch_applied", "clutch_engagement": "clutch_engagement",
        "fan_speed": "fan_speed", "ags_opening": "ags_opening",
        "displacement_fraction": "displacement_fraction", "T_cabin_air": "cabin_air_k",
        "hp_cutout_open": "high_pressure_cutout_open", "frost_cutout_open": "frost_cutout_open"}


class AcstudyVehiclePlant(Fmi2Slave):
    author = "acstudy"
    description = "acstudy's bundled vehicle A/C plant (preset 'external') as a co-simulation FMU"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        from plant.presets import preset_config
        from plant.vehicle import VehiclePlant
        self.plant = VehiclePlant(preset_config("external"))
        self.plant.reset()
        self.compressor_clutch = 0.0
        self.fan_command = 0.0
        self.ags_command = 0.0
        self.vehicle_speed = 0.0
        self.setpoint_offset = 0.0
        self.record = None
        self.fail_at_s = float(os.environ.get("ACSTUDY_TEST_FMU_FAIL_AT_S", "inf"))
        self.crash_at_s = float(os.environ.get("ACSTUDY_TEST_FMU_CRASH_AT_S", "inf"))
        for name in ("compressor_clutch", "fan_command", "ags_command", "vehicle_speed", "setpoint_offset"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name, (field, scale, offset) in MEASURED.items():
            self.register_variable(Real(name, causality=Fmi2Causality.output,
                                        getter=lambda f=field, a=scale, b=offset: getattr(self._measured(), f) * a + b))
        for name in ("P_compressor_now", "P_fan_now", "P_drag_now"):
            self.register_variable(Real(name, causality=Fmi2Causality.output,
                                        getter=lambda n=name: self._powers_now()[n]))
        for name, field in STEP.items():
            self.register_variable(Real(name, causality=Fmi2Causality.output,
                                        getter=lambda f=field: getattr(self.record, f) if self.record else 0.0))
        self.register_variable(Real("E_stored", causality=Fmi2Causality.output,
                                    getter=lambda: self.plant.stored_energy_j() * 1e-3))

    def _measured(self):
        return self.plant.measure(self.vehicle_speed)

    def _powers_now(self):
        d = self.plant.diagnostics(self.vehicle_speed)
        return {"P_compressor_now": d["compressor_power_w"], "P_fan_now": d["fan_power_w"],
                "P_drag_now": d["drag_power_w"]}

    def do_step(self, current_time, step_size):
        if current_time + step_size > self.fail_at_s:
            return False
        if current_time + step_size > self.crash_at_s:
            os.kill(os.getpid(), 9)
        from plant.interface import Commands
        commands = Commands(int(self.compressor_clutch >= 0.5), self.fan_command, self.ags_command,
                            self.setpoint_offset)
        self.record = self.plant.advance(commands, self.vehicle_speed)
        return True
