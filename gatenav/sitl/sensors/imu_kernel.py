"""The BMI088 model's per-sample arithmetic, compiled (numba).

Why: at 500 Hz the sample was ~3 us of Python a tick (a noise row unpacked, the bias walk, two tuples
and an ``ImuSample``); here it is one call that writes six floats into an array. What it computes is
the plain-float code it replaced, operation for operation and in the same order (a flight stays bit
for bit the one it flew; ``tests/test_imu_kernel.py`` keeps that code as the reference).

The R^T v sums in :func:`sample_motion` are hal.geometry.to_body's, written out here: a kernel calls only
kernels of its own file (``gatenav/sitl/kernels.py`` says why).

``st`` is a float64 array indexed by the constants below; ``rows`` the (NOISE_BLOCK, 9) block of
standard normal draws (gyro x3, accelerometer x3, gyro bias walk x3), refilled by the caller when
:func:`sample` says the block is used up.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# st: the next noise row, the previous sample's time (HAS_T 0: none yet), the true biases, the model's numbers
I, T_LAST, HAS_T, BGX, BGY, BGZ, BAX, BAY, BAZ, GSTD, ASTD, WALK, DEFAULT_DT = range(13)
N_ST = 13


@njit(cache=True)
def sample(st, rows, t, wx, wy, wz, fx, fy, fz, out):
    """One sample at time ``t`` of true body rates ``w`` (rad/s) and specific force ``f`` (m/s^2, body):
    out[0:3] the gyro, out[3:6] the accelerometer. Returns True when the noise block is used up (the
    caller draws the next one before the next sample)."""
    i = int(st[I])
    n = rows[i]
    st[I] = i + 1
    # gyro bias random walk over the time since the previous sample
    dt = st[DEFAULT_DT] if st[HAS_T] == 0.0 else t - st[T_LAST]
    st[T_LAST] = t
    st[HAS_T] = 1.0
    if dt > 0.0:
        if dt > 1.0:
            dt = 1.0
        w = st[WALK] * math.sqrt(dt)
        st[BGX] += w * n[6]
        st[BGY] += w * n[7]
        st[BGZ] += w * n[8]
    gs = st[GSTD]
    as_ = st[ASTD]
    out[0] = wx + st[BGX] + gs * n[0]
    out[1] = wy + st[BGY] + gs * n[1]
    out[2] = wz + st[BGZ] + gs * n[2]
    out[3] = fx + st[BAX] + as_ * n[3]
    out[4] = fy + st[BAY] + as_ * n[4]
    out[5] = fz + st[BAZ] + as_ * n[5]
    return i + 1 >= rows.shape[0]



@njit(cache=True)
def sample_motion(st, rows, t, w, vel, v_prev, inv_dt, g, R, out):
    """:func:`sample` of the motion over the last physics step: body rates ``w`` (rad/s, body), the specific
    force from the world velocity's change ``(vel - v_prev) inv_dt`` plus gravity ``g`` on z, turned into the
    body frame by ``R`` (row-major, body -> world; hal.geometry.to_body's sums)."""
    ax = (vel[0] - v_prev[0]) * inv_dt
    ay = (vel[1] - v_prev[1]) * inv_dt
    az = (vel[2] - v_prev[2]) * inv_dt + g
    return sample(st, rows, t, w[0], w[1], w[2], R[0] * ax + R[3] * ay + R[6] * az,
                  R[1] * ax + R[4] * ay + R[7] * az, R[2] * ax + R[5] * ay + R[8] * az, out)


_warm = False


def warm_up() -> None:
    """Load (or compile) the kernel once, in a simulation's set-up."""
    global _warm
    if _warm:
        return
    st = np.zeros(N_ST)
    sample(st, np.zeros((2, 9)), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 9.81, np.zeros(6))
    sample_motion(st, np.zeros((2, 9)), 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 500.0, 9.81,
                  (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), np.zeros(6))
    _warm = True
