"""A LiPo cell that empties with the rotor power, so a mission lands when the battery says so.

The mechanical power of a propeller goes with rpm^3; the cell's charge is
drawn in proportion to sum(rpm^3), scaled so that hovering this vehicle for
``hover_endurance_s`` takes the cell from full to the low flag (~5 % left).
Climbing and fast flight cost more, sitting on the floor with motors off
nothing. The open-circuit voltage follows a typical LiPo discharge curve
(table below); load sag is not modelled.
"""

from __future__ import annotations

import bisect

import numpy as np

from gatenav.sitl.config import BatteryConfig
from gatenav.hal.types import BatteryState

# remaining charge -> open-circuit voltage of one LiPo cell (typical curve; 4.2 V full, 3.0 V empty)
_SOC = np.array([0.0, 0.05, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0])
_OCV = np.array([3.0, 3.3, 3.45, 3.6, 3.72, 3.82, 3.97, 4.2])
_SOC_LIST, _OCV_LIST = _SOC.tolist(), _OCV.tolist()


def ocv(soc: float) -> float:
    """``np.interp(soc, _SOC, _OCV)`` for one float, bit for bit (numpy's compiled_interp: the interval by
    binary search, ``slope * (x - xp[j]) + fp[j]``, the ends held), without numpy's ~5 us per call: the
    mission reads the battery at 100 Hz."""
    xp, fp = _SOC_LIST, _OCV_LIST
    if soc != soc:
        return soc
    if soc < xp[0]:
        return fp[0]
    if soc > xp[-1]:
        return fp[-1]
    j = bisect.bisect_right(xp, soc) - 1
    if j >= len(xp) - 1 or xp[j] == soc:
        return fp[j]
    return (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]) * (soc - xp[j]) + fp[j]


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
        v = ocv(r)
        return BatteryState(self.t, v, r, v < self.cfg.low_voltage)
