"""The estimator's IMU front end, compiled (numba): what every filter does with each 500 Hz sample
once the gyro is calibrated.

Why: in Python the step (bias and scale correction, the sums for the prediction and the flow update,
the attitude feedback, the quaternion integration) was ~5 us a tick, and the roll/pitch/yaw read-out
for the attitude loop ~1.5 us more; here both are one call. What it computes is the plain-float code
it replaced, operation for operation and in the same order (``tests/test_imu_kernel.py`` keeps that
code as the reference and compares both, bit for bit).

``fe`` is the front end's float64 state, indexed by the constants below; the filters' Python code
reads and writes the same array (``OnboardEstimator._fe``). Feedback kinds: ``FEEDBACK_NONE`` (the
gyro itself, the kalman filter: its attitude error is an EKF state) and ``FEEDBACK_MAHONY``
(``sensfusion6.c``'s PI feedback towards the accelerometer's gravity direction). A filter with another
feedback keeps it in Python (``OnboardEstimator._feedback_kind`` None) and does not use this kernel.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# the attitude (x, y, z, w; body -> world) and its (roll, pitch, yaw), rad, pitch positive nose down
QX, QY, QZ, QW = 0, 1, 2, 3
ROLL, PITCH, YAW = 4, 5, 6
# the latest bias-corrected gyro (p, q, r), rad/s
RATE_P, RATE_Q, RATE_R = 7, 8, 9
ACC_SUM, ACC_N = 10, 13  # 3 sums of the corrected accelerometer since the last prediction, their count
PG_SUM = 14  # 3: gyro sums for the prediction (counted by ACC_N)
FG_SUM, FG_N = 17, 20  # 3: gyro sums for the flow update, their count
BIAS = 21  # 3: the gyro bias from the calibration
ACC_SCALE = 24
IMU_DT = 25
T = 26  # the latest sample's time
TWO_KP, TWO_KI = 27, 28  # mahony: 2 kp, 2 ki
INTEG = 29  # 3: mahony's integral feedback
FEEDBACK = 32
N_FE = 33

FEEDBACK_NONE, FEEDBACK_MAHONY = 0.0, 1.0

OK, DROPPED = 0, 1  # what on_imu did with a sample


@njit(cache=True)
def rpy_into(fe):
    """(roll, pitch, yaw) of the quaternion into fe[ROLL:YAW + 1] (``attitude_rpy``'s convention)."""
    qx, qy, qz, qw = fe[QX], fe[QY], fe[QZ], fe[QW]
    gx = 2.0 * (qx * qz - qw * qy)
    gy = 2.0 * (qw * qx + qy * qz)
    gz = qw * qw - qx * qx - qy * qy + qz * qz
    if gx > 1.0:
        gx = 1.0
    elif gx < -1.0:
        gx = -1.0
    fe[ROLL] = math.atan2(gy, gz)
    fe[PITCH] = -math.asin(gx)
    fe[YAW] = math.atan2(2.0 * (qw * qz + qx * qy), qw * qw + qx * qx - qy * qy - qz * qz)



@njit(cache=True)
def to_world(fe, vx, vy, vz):
    """R v for the attitude's R (body -> world): hal.geometry.to_world(rowmajor_from_quat(q), v), its
    products and sums in its order (the kalman filter's body velocity in the world frame)."""
    qx, qy, qz, qw = fe[QX], fe[QY], fe[QZ], fe[QW]
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    r00, r01, r02 = 1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)
    r10, r11, r12 = 2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)
    r20, r21, r22 = 2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)
    return (r00 * vx + r01 * vy + r02 * vz, r10 * vx + r11 * vy + r12 * vz, r20 * vx + r21 * vy + r22 * vz)

@njit(cache=True)
def _mahony_feedback(fe, gx, gy, gz, ax, ay, az):
    nrm2 = ax * ax + ay * ay + az * az
    if nrm2 > 0.0:
        qx, qy, qz, qw = fe[QX], fe[QY], fe[QZ], fe[QW]
        rn = 1.0 / math.sqrt(nrm2)
        ax *= rn
        ay *= rn
        az *= rn
        # half the estimated gravity direction in the body frame
        hvx = qx * qz - qw * qy
        hvy = qw * qx + qy * qz
        hvz = qw * qw - 0.5 + qz * qz
        ex = ay * hvz - az * hvy
        ey = az * hvx - ax * hvz
        ez = ax * hvy - ay * hvx
        tki = fe[TWO_KI]
        if tki > 0.0:
            kd = tki * fe[IMU_DT]
            fe[INTEG] += kd * ex
            fe[INTEG + 1] += kd * ey
            fe[INTEG + 2] += kd * ez
            gx += fe[INTEG]
            gy += fe[INTEG + 1]
            gz += fe[INTEG + 2]
        else:
            fe[INTEG] = fe[INTEG + 1] = fe[INTEG + 2] = 0.0
        tkp = fe[TWO_KP]
        gx += tkp * ex
        gy += tkp * ey
        gz += tkp * ez
    return gx, gy, gz


@njit(cache=True)
def correct_and_sum(fe, t, gx, gy, gz, ax, ay, az):
    """A calibrated sample's first half: its time, the bias and scale taken off, the rates and the sums for
    the prediction and the flow update; returns the corrected gyro and accelerometer."""
    fe[T] = t
    gx -= fe[BIAS]
    gy -= fe[BIAS + 1]
    gz -= fe[BIAS + 2]
    k = fe[ACC_SCALE]
    ax *= k
    ay *= k
    az *= k
    fe[RATE_P] = gx
    fe[RATE_Q] = gy
    fe[RATE_R] = gz
    # accumulate for the EKF prediction and the flow update
    fe[ACC_SUM] += ax
    fe[ACC_SUM + 1] += ay
    fe[ACC_SUM + 2] += az
    fe[ACC_N] += 1.0
    fe[PG_SUM] += gx
    fe[PG_SUM + 1] += gy
    fe[PG_SUM + 2] += gz
    fe[FG_SUM] += gx
    fe[FG_SUM + 1] += gy
    fe[FG_SUM + 2] += gz
    fe[FG_N] += 1.0
    return gx, gy, gz, ax, ay, az


@njit(cache=True)
def integrate(fe, gx, gy, gz):
    """A sample's second half: the attitude turned by the fed-back rate over one IMU step, and its
    roll/pitch/yaw. q <- q (x) (1, omega dt / 2), normalised (kalman: the nominal attitude between
    predictions)."""
    qx, qy, qz, qw = fe[QX], fe[QY], fe[QZ], fe[QW]
    hd = 0.5 * fe[IMU_DT]
    gx *= hd
    gy *= hd
    gz *= hd
    nw = qw - qx * gx - qy * gy - qz * gz
    nx = qx + qw * gx + qy * gz - qz * gy
    ny = qy + qw * gy - qx * gz + qz * gx
    nz = qz + qw * gz + qx * gy - qy * gx
    rn = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    fe[QX] = nx * rn
    fe[QY] = ny * rn
    fe[QZ] = nz * rn
    fe[QW] = nw * rn
    rpy_into(fe)


@njit(cache=True)
def on_imu(fe, t, gx, gy, gz, ax, ay, az):
    """One calibrated IMU sample (gyro rad/s, accelerometer m/s^2, body frame) into the front end: its
    correction and sums, the feedback ``fe[FEEDBACK]`` names, the attitude and its read-out. DROPPED
    (nothing changed) for a NaN or inf in it."""
    chk = gx + gy + gz + ax + ay + az
    if chk - chk != 0.0:  # NaN or inf somewhere
        return DROPPED
    gx, gy, gz, ax, ay, az = correct_and_sum(fe, t, gx, gy, gz, ax, ay, az)
    if fe[FEEDBACK] == FEEDBACK_MAHONY:
        gx, gy, gz = _mahony_feedback(fe, gx, gy, gz, ax, ay, az)
    integrate(fe, gx, gy, gz)
    return OK


@njit(cache=True)
def take_prediction_sums(fe):
    """The prediction's sums since the last one: (count, accelerometer x3, gyro x3), cleared when there were any."""
    n = fe[ACC_N]
    out = (n, fe[ACC_SUM], fe[ACC_SUM + 1], fe[ACC_SUM + 2], fe[PG_SUM], fe[PG_SUM + 1], fe[PG_SUM + 2])
    if n > 0.0:
        for i in range(ACC_SUM, PG_SUM + 3):
            fe[i] = 0.0
    return out


@njit(cache=True)
def take_flow_sums(fe):
    """The flow update's gyro sums since the last one: (count, x, y), cleared when there were any, and the
    latest rates p, q (the flow's rates when there were none)."""
    n = fe[FG_N]
    out = (n, fe[FG_SUM], fe[FG_SUM + 1], fe[RATE_P], fe[RATE_Q])
    if n > 0.0:
        for i in range(FG_SUM, FG_N + 1):
            fe[i] = 0.0
    return out

@njit(cache=True)
def on_imu_array(fe, t, s):
    """:func:`on_imu` with the sample as an array (gyro x3, accelerometer x3): the simulation's path."""
    return on_imu(fe, t, s[0], s[1], s[2], s[3], s[4], s[5])


_warm = False


def warm_up() -> None:
    """Load (or compile) the kernels once, in a simulation's set-up."""
    global _warm
    if _warm:
        return
    fe = np.zeros(N_FE)
    fe[QW] = fe[ACC_SCALE] = 1.0
    fe[IMU_DT] = 0.002
    for kind in (FEEDBACK_NONE, FEEDBACK_MAHONY):
        fe[FEEDBACK] = kind
        fe[TWO_KI] = 0.002
        on_imu(fe, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 9.81)
        on_imu_array(fe, 0.0, np.zeros(6))
    rpy_into(fe)
    to_world(fe, 0.0, 0.0, 0.0)
    integrate(fe, *correct_and_sum(fe, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 9.81)[:3])
    take_prediction_sums(fe)
    take_flow_sums(fe)
    _warm = True
