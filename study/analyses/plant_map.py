"""The plant's steady operating points at constant speed (``acstudy plant-map``)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from plant.drive_cycle import DriveCycle
from plant.fmu_map import FMUError
from plant.interface import NO_SOLVE, Commands
from plant.vehicle import NonPhysicalStateError
from study.config import ResolvedConfig
from study.loop.build import make_plant
from study.loop.closed_loop import closed_loop


class HoldCommands:
    """A controller holding fixed commands: open-loop operating points of the plant."""
    name = "hold"

    def __init__(self, clutch: int, fan: float, ags: float):
        self.commands = Commands(clutch, fan, ags)

    def reset(self) -> None:
        pass

    def step(self, measurements):
        return self.commands, NO_SOLVE


def plant_map(config: ResolvedConfig, speeds_mps, fans, ags_values, settle_s: float = 400.0,
              average_s: float = 60.0) -> pd.DataFrame:
    """Steady operating points of the plant at constant speed, clutch engaged, the built-in
    displacement controller holding T_ref: powers and pressures per (speed, fan, AGS)."""
    rows = []
    n = int(settle_s)
    for v in speeds_mps:
        t = np.arange(n + 1, dtype=float)
        cycle = DriveCycle(f"constant {v} m/s", t, np.full_like(t, float(v)))
        for fan in fans:
            for ags in ags_values:
                row = {"speed_mps": v, "fan": fan, "ags": ags}
                try:
                    traj = closed_loop(make_plant(config), HoldCommands(1, fan, ags), cycle, n)
                    tail = traj.to_frame().iloc[-int(average_s):].mean(numeric_only=True)
                    row.update({k: float(tail[k]) for k in (
                        "total_power_w", "compressor_power_w", "fan_power_w", "drag_power_w",
                        "condenser_pressure_kpa", "evaporator_pressure_kpa", "evaporator_air_out_c",
                        "displacement_fraction", "clutch_applied")})
                except (NonPhysicalStateError, FMUError) as exc:
                    row["error"] = str(exc)
                rows.append(row)
    return pd.DataFrame(rows)
