"""BMI088 IMU model: white noise, a turn-on bias and a slow gyro bias random walk.

The caller gives the true body rates (rad/s) and the true specific force in the
body frame (m/s^2, +g on z at rest); :meth:`ImuModel.sample` returns what the
firmware's sensor task would read (:meth:`ImuModel.sample_into` writes it into an
array). The per-sample math is ``imu_kernel``'s, compiled; the Gaussian noise is
pre-drawn in blocks from the given generator.
"""

from __future__ import annotations

import math

import numpy as np

from . import imu_kernel
from .config import ImuConfig
from gatenav.hal.geometry import GRAVITY
from gatenav.hal.types import ImuSample, Vec3

NOISE_BLOCK = 4096  # rows of pre-drawn noise per rng call
_DEG = math.pi / 180.0
_sample = imu_kernel.sample
_sample_motion = imu_kernel.sample_motion


class ImuModel:
    """Simulated BMI088 (gyro + accelerometer) of the Crazyflie 2.1; the arithmetic is ``imu_kernel``'s."""

    __slots__ = ("cfg", "rng", "_st", "_rows", "_spent", "_out", "_motion")

    def __init__(self, cfg: ImuConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        K = imu_kernel
        st = self._st = np.zeros(K.N_ST)
        st[K.GSTD] = cfg.gyro_noise_std_dps * _DEG
        st[K.ASTD] = cfg.acc_noise_std_mps2
        st[K.WALK] = cfg.gyro_bias_walk_dps_sqrt_s * _DEG  # rad/s per sqrt(s)
        st[K.DEFAULT_DT] = 1.0 / cfg.rate_hz
        # turn-on biases, drawn once (first draw from the rng, then the noise blocks)
        b = rng.standard_normal(6).tolist()
        gb = cfg.gyro_bias_std_dps * _DEG
        ab = cfg.acc_bias_std_mps2
        st[K.BGX], st[K.BGY], st[K.BGZ] = b[0] * gb, b[1] * gb, b[2] * gb
        st[K.BAX], st[K.BAY], st[K.BAZ] = b[3] * ab, b[4] * ab, b[5] * ab
        self._rows = rng.standard_normal((NOISE_BLOCK, 9))
        self._spent = False  # the block is used up: the next sample draws the next one first
        self._out = np.zeros(6)
        K.warm_up()
        self._motion = _sample_motion  # use_direct_calls: its compiled entry

    @property
    def gyro_bias(self) -> Vec3:
        """The current true gyro bias, rad/s (for tests and logs; the firmware cannot see it)."""
        K = imu_kernel
        return tuple(self._st[K.BGX:K.BGZ + 1].tolist())

    @gyro_bias.setter
    def gyro_bias(self, value: Vec3) -> None:
        K = imu_kernel
        self._st[K.BGX:K.BGZ + 1] = (float(value[0]), float(value[1]), float(value[2]))

    @property
    def acc_bias(self) -> Vec3:
        K = imu_kernel
        return tuple(self._st[K.BAX:K.BAZ + 1].tolist())

    @acc_bias.setter
    def acc_bias(self, value: Vec3) -> None:
        K = imu_kernel
        self._st[K.BAX:K.BAZ + 1] = (float(value[0]), float(value[1]), float(value[2]))

    def sample_into(self, t: float, wx: float, wy: float, wz: float, fx: float, fy: float, fz: float,
                    out: np.ndarray) -> None:
        """:meth:`sample` written into ``out`` (6 float64: gyro, accelerometer), no objects made."""
        if self._spent:
            self._next_block()
        self._spent = _sample(self._st, self._rows, t, wx, wy, wz, fx, fy, fz, out)

    def use_direct_calls(self, direct) -> None:
        """Call the kernel of ``sample_motion`` through ``direct`` (the simulation's ``kernels.direct``):
        its vectors must then be float tuples (PyBullet's) and ``out`` a C-contiguous float64 array of six."""
        self._motion = direct(_sample_motion, self._st, self._rows, 0.0, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, 1.0,
                              GRAVITY, (0.0,) * 9, self._out)

    def sample_motion(self, t: float, w_body: Vec3, vel: Vec3, v_prev: Vec3, inv_dt: float, R: tuple,
                      out: np.ndarray) -> None:
        """:meth:`sample_into` of the motion over the last physics step (``imu_kernel.sample_motion``): body
        rates ``w_body``, the specific force from the world velocity's change (``vel`` - ``v_prev``) x
        ``inv_dt`` plus gravity, in the body frame of ``R`` (row-major, body -> world): the simulation's 500 Hz
        path."""
        if self._spent:
            self._next_block()
        self._spent = self._motion(self._st, self._rows, t, w_body, vel, v_prev, inv_dt, GRAVITY, R, out)

    def _next_block(self) -> None:
        """The next block of noise rows, drawn when the last one is used up (as late as the Python model drew it)."""
        self._rows = self.rng.standard_normal((NOISE_BLOCK, 9))
        self._st[imu_kernel.I] = 0.0

    def sample(self, t: float, gyro_true: Vec3, acc_true: Vec3) -> ImuSample:
        """What the sensor reads at ``t`` for true body rates (rad/s) and specific force (m/s^2, body)."""
        out = self._out
        self.sample_into(t, float(gyro_true[0]), float(gyro_true[1]), float(gyro_true[2]),
                         float(acc_true[0]), float(acc_true[1]), float(acc_true[2]), out)
        v = out.tolist()
        return ImuSample(t, (v[0], v[1], v[2]), (v[3], v[4], v[5]))
