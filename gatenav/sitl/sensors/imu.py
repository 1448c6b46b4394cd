"""BMI088 IMU model: white noise, a turn-on bias and a slow gyro bias random walk.

The caller gives the true body rates (rad/s) and the true specific force in the
body frame (m/s^2, +g on z at rest); :meth:`ImuModel.sample` returns what the
firmware's sensor task would read. Per-sample math is plain Python floats, and
the Gaussian noise is pre-drawn in blocks from the given generator.
"""

from __future__ import annotations

import math

import numpy as np

from .config import ImuConfig
from gatenav.hal.types import ImuSample, Vec3

NOISE_BLOCK = 4096  # rows of pre-drawn noise per rng call
_DEG = math.pi / 180.0


class ImuModel:
    """Simulated BMI088 (gyro + accelerometer) of the Crazyflie 2.1."""

    __slots__ = (
        "cfg",
        "rng",
        "_gstd",
        "_astd",
        "_walk",
        "_default_dt",
        "_bgx",
        "_bgy",
        "_bgz",
        "_bax",
        "_bay",
        "_baz",
        "_rows",
        "_i",
        "_t_last",
    )

    def __init__(self, cfg: ImuConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self._gstd = cfg.gyro_noise_std_dps * _DEG
        self._astd = cfg.acc_noise_std_mps2
        self._walk = cfg.gyro_bias_walk_dps_sqrt_s * _DEG  # rad/s per sqrt(s)
        self._default_dt = 1.0 / cfg.rate_hz
        # turn-on biases, drawn once (first draw from the rng, then the noise blocks)
        b = rng.standard_normal(6).tolist()
        gb = cfg.gyro_bias_std_dps * _DEG
        ab = cfg.acc_bias_std_mps2
        self._bgx, self._bgy, self._bgz = b[0] * gb, b[1] * gb, b[2] * gb
        self._bax, self._bay, self._baz = b[3] * ab, b[4] * ab, b[5] * ab
        self._rows: list = rng.standard_normal((NOISE_BLOCK, 9)).tolist()
        self._i = 0
        self._t_last: float | None = None

    @property
    def gyro_bias(self) -> Vec3:
        """The current true gyro bias, rad/s (for tests and logs; the firmware cannot see it)."""
        return (self._bgx, self._bgy, self._bgz)

    @gyro_bias.setter
    def gyro_bias(self, value: Vec3) -> None:
        self._bgx, self._bgy, self._bgz = (float(value[0]), float(value[1]), float(value[2]))

    @property
    def acc_bias(self) -> Vec3:
        return (self._bax, self._bay, self._baz)

    @acc_bias.setter
    def acc_bias(self, value: Vec3) -> None:
        self._bax, self._bay, self._baz = (float(value[0]), float(value[1]), float(value[2]))

    def sample(self, t: float, gyro_true: Vec3, acc_true: Vec3) -> ImuSample:
        i = self._i
        if i >= NOISE_BLOCK:
            self._rows = self.rng.standard_normal((NOISE_BLOCK, 9)).tolist()
            i = 0
        n0, n1, n2, n3, n4, n5, n6, n7, n8 = self._rows[i]
        self._i = i + 1

        # gyro bias random walk over the time since the previous sample
        tl = self._t_last
        self._t_last = t
        dt = self._default_dt if tl is None else t - tl
        if dt > 0.0:
            if dt > 1.0:
                dt = 1.0
            w = self._walk * math.sqrt(dt)
            self._bgx += w * n6
            self._bgy += w * n7
            self._bgz += w * n8

        gs = self._gstd
        as_ = self._astd
        return ImuSample(
            t,
            (gyro_true[0] + self._bgx + gs * n0, gyro_true[1] + self._bgy + gs * n1, gyro_true[2] + self._bgz + gs * n2),
            (acc_true[0] + self._bax + as_ * n3, acc_true[1] + self._bay + as_ * n4, acc_true[2] + self._baz + as_ * n5),
        )
