"""VL53L1x (Flow-deck ToF) model: range along the beam with the firmware's noise law.

The caller ray-casts along the body -z axis and passes the true range (or None
when nothing is hit). The noise std grows with range as the firmware's driver
models it (``zranger2.c``): std = a * (1 + exp(k (d - d0))), k = ln(0.2/0.0025)/1.5;
the sample reports that (unscaled) std in ``std_m`` as the driver does.
"""

from __future__ import annotations

import math

import numpy as np

from .config import ToFConfig
from gatenav.hal.types import RangeSample

NOISE_BLOCK = 4096
# zranger2.c: expCoeff = ln(expStdB / expStdA) / (expPointB - expPointA), 0.2 m at 4 m vs 0.0025 m at 2.5 m
TOF_EXP_K = math.log(0.2 / 0.0025) / 1.5
# The VL53L1x reports whole millimetres (zranger2.c reads a uint16 in mm). Not in ToFConfig: 0 disables.
TOF_RESOLUTION_M = 0.001
_NAN = float("nan")


def tof_std_m(cfg: ToFConfig, d: float) -> float:
    """The firmware's range std at distance ``d`` (m), unscaled by ``cfg.noise_scale``."""
    return cfg.noise_a_m * (1.0 + math.exp(TOF_EXP_K * (d - cfg.noise_d0_m)))


class ToFModel:
    __slots__ = ("cfg", "rng", "_a", "_d0", "_scale", "_max", "_rows", "_i")

    def __init__(self, cfg: ToFConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self._a = cfg.noise_a_m
        self._d0 = cfg.noise_d0_m
        self._scale = cfg.noise_scale
        self._max = cfg.max_range_m
        self._rows: list = rng.standard_normal(NOISE_BLOCK).tolist()
        self._i = 0

    def _noise(self) -> float:
        i = self._i
        if i >= NOISE_BLOCK:
            self._rows = self.rng.standard_normal(NOISE_BLOCK).tolist()
            i = 0
        self._i = i + 1
        return self._rows[i]

    def sample(self, t: float, true_range_m: float | None) -> RangeSample:
        n = self._noise()  # drawn every call, so the noise stream does not depend on the geometry
        d = true_range_m
        if d is None or not (d <= self._max):  # None, NaN, inf, beyond the range
            return RangeSample(t, _NAN, False, 0.0)
        if d < 0.0:
            d = 0.0
        a = self._a
        std = a * (1.0 + math.exp(TOF_EXP_K * (d - self._d0)))
        r = d + self._scale * std * n
        if TOF_RESOLUTION_M > 0.0:
            r = round(r / TOF_RESOLUTION_M) * TOF_RESOLUTION_M
        if r < 0.0:
            r = 0.0
        if r > self._max:
            return RangeSample(t, _NAN, False, 0.0)
        # the driver evaluates its std at the distance it measured
        return RangeSample(t, r, True, a * (1.0 + math.exp(TOF_EXP_K * (r - self._d0))))
