"""A LiPo cell that empties with the rotor power, so a mission lands when the battery says so.

The mechanical power of a propeller goes with rpm^3; the cell's charge is
drawn in proportion to sum(rpm^3), scaled so that hovering this vehicle for
``hover_endurance_s`` takes the cell from full to the low flag (~5 % left).
Climbing and fast flight cost more, sitting on the floor with motors off
nothing. The open-circuit voltage follows a typical LiPo discharge curve
(table below); load sag is not modelled.
"""

from __future__ import annotations

import numpy as np

from gatenav.sitl.config import BatteryConfig
from gatenav.hal.types import BatteryState

# remaining charge -> open-circuit voltage of one LiPo cell (typical curve; 4.2 V full, 3.0 V empty)
_SOC = np.array([0.0, 0.05, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0])
_OCV = np.array([3.0, 3.3, 3.45, 3.6, 3.72, 3.82, 3.97, 4.2])


class BatteryModel:
    def __init__(self, cfg: BatteryConfig, hover_rpm: float) -> None:
        self.cfg = cfg
        soc_low = float(np.interp(cfg.low_voltage, _OCV, _SOC))
        # charge units: (rpm^3 summed over 4 motors) x seconds
        self.capacity = 4.0 * hover_rpm**3 * cfg.hover_endurance_s / (1.0 - soc_low)
        # the charge used, in an array: the simulator's compiled tick (vehicle_kernel.actuate) adds each
        # tick's draw to it in place, with this ``step``'s arithmetic
        self.draw = np.zeros(1)
        self.t = 0.0

    @property
    def used(self) -> float:
        return float(self.draw[0])

    def step(self, t: float, dt: float, rpm) -> None:
        r = rpm.tolist() if hasattr(rpm, "tolist") else rpm
        self.draw[0] += dt * (r[0] ** 3 + r[1] ** 3 + r[2] ** 3 + r[3] ** 3)
        self.t = t

    @property
    def remaining(self) -> float:
        return max(0.0, 1.0 - self.used / self.capacity)

    def read(self) -> BatteryState:
        r = self.remaining
        v = float(np.interp(r, _SOC, _OCV))
        return BatteryState(self.t, v, r, v < self.cfg.low_voltage)
