"""The vehicle's per-tick arithmetic, compiled (numba): motor lag, thrust with ground effect, rotor drag,
the wrench in the world frame.

Why: at 500 Hz these few dozen float operations cost ~15 us a tick in Python, as calls and tuples;
here they are two calls into machine code. What they compute is ``Vehicle``'s model, operation for
operation in the order the Python methods used (a flight stays bit for bit the one they flew):
the motors' exact first-order step towards ``pwm2rpm`` (gym-pybullet-drones' PWM map), thrust
``kf rpm^2`` per motor, the ground effect of BaseAviary._groundEffect (Shi et al. 2019) per prop
height, BaseAviary._drag's rotor drag, yaw torque ``km rpm^2`` with the props' spin signs.

``prm`` is a float64 array indexed by the constants below; ``rpm`` the four motors' speeds, updated
in place. ``R`` is PyBullet's row-major 9-tuple (body -> world).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

ALPHA, PWM_SCALE, PWM_CONST, KF, KM, ARM, GE_ON, GE_CLIP, GE_COEFF, PROP_RADIUS, DRAG_ON, DRAG_XY, DRAG_Z = range(13)
N_PRM = 13

_RPM_TO_RAD_S = 2.0 * math.pi / 60.0


@njit(cache=True)
def pwm_to_rpm(prm, pwm):
    """gym-pybullet-drones' PWM map: 0 at PWM 0, then linear."""
    if pwm <= 0:
        return 0.0
    return prm[PWM_SCALE] * pwm + prm[PWM_CONST]


@njit(cache=True)
def step_motors(prm, rpm, pwm0, pwm1, pwm2, pwm3):
    """One tick of each motor's first-order lag towards its PWM's rpm (exact discretisation)."""
    a = prm[ALPHA]
    rpm[0] += a * (pwm_to_rpm(prm, pwm0) - rpm[0])
    rpm[1] += a * (pwm_to_rpm(prm, pwm1) - rpm[1])
    rpm[2] += a * (pwm_to_rpm(prm, pwm2) - rpm[2])
    rpm[3] += a * (pwm_to_rpm(prm, pwm3) - rpm[3])


@njit(cache=True)
def _ge_gain(prm, h):
    h = max(h, prm[GE_CLIP])
    return 1.0 + prm[GE_COEFF] * (prm[PROP_RADIUS] / (4.0 * h)) ** 2


@njit(cache=True)
def thrusts(prm, rpm, R, z):
    """Each motor's thrust, N: ``kf rpm^2``, times the ground effect at its prop's height when on and
    the body is within 60 deg of level (where the model applies)."""
    kf = prm[KF]
    r0, r1, r2, r3 = rpm[0], rpm[1], rpm[2], rpm[3]
    f0, f1, f2, f3 = kf * r0 * r0, kf * r1 * r1, kf * r2 * r2, kf * r3 * r3
    if prm[GE_ON] != 0.0 and not R[8] < 0.5:
        arm = prm[ARM]
        # prop height: z + row 3 of R times the motor's offset (M1 (+,-), M2 (-,-), M3 (-,+), M4 (+,+) arms)
        a6 = R[6] * arm
        a7 = R[7] * arm
        f0 *= _ge_gain(prm, z + 1.0 * a6 + -1.0 * a7)
        f1 *= _ge_gain(prm, z + -1.0 * a6 + -1.0 * a7)
        f2 *= _ge_gain(prm, z + -1.0 * a6 + 1.0 * a7)
        f3 *= _ge_gain(prm, z + 1.0 * a6 + 1.0 * a7)
    return f0, f1, f2, f3


@njit(cache=True)
def wrench_body(prm, rpm, R, z, vbx, vby, vbz):
    """Total force and torque in the body frame: (fx, fy, fz, tx, ty, tz)."""
    f0, f1, f2, f3 = thrusts(prm, rpm, R, z)
    arm = prm[ARM]
    tx = arm * (-f0 - f1 + f2 + f3)
    ty = arm * (-f0 + f1 + f2 - f3)
    km = prm[KM]
    tz = km * (-rpm[0] * rpm[0] + rpm[1] * rpm[1] - rpm[2] * rpm[2] + rpm[3] * rpm[3])
    fz = f0 + f1 + f2 + f3
    if prm[DRAG_ON] != 0.0:
        # rotor drag, proportional to total prop speed and body velocity (BaseAviary._drag)
        w = _RPM_TO_RAD_S * (rpm[0] + rpm[1] + rpm[2] + rpm[3])
        cxy, cz = prm[DRAG_XY], prm[DRAG_Z]
        dx, dy, dz = -cxy * w * vbx, -cxy * w * vby, -cz * w * vbz
    else:
        dx = dy = dz = 0.0
    return dx, dy, fz + dz, tx, ty, tz


@njit(cache=True)
def wrench_world(prm, rpm, R, z, vbx, vby, vbz):
    """The wrench rotated into the world frame, as PyBullet takes it: ((Fx, Fy, Fz), (Tx, Ty, Tz))."""
    fx, fy, fz, tx, ty, tz = wrench_body(prm, rpm, R, z, vbx, vby, vbz)
    force = (R[0] * fx + R[1] * fy + R[2] * fz, R[3] * fx + R[4] * fy + R[5] * fz, R[6] * fx + R[7] * fy + R[8] * fz)
    torque = (R[0] * tx + R[1] * ty + R[2] * tz, R[3] * tx + R[4] * ty + R[5] * tz, R[6] * tx + R[7] * ty + R[8] * tz)
    return force, torque


@njit(cache=True)
def actuate(prm, rpm, pwm0, pwm1, pwm2, pwm3, draw, dt, R, z, vbx, vby, vbz):
    """One tick's motors, battery draw and wrench in one call (a call from Python costs more than
    any of them): :func:`step_motors`, then ``draw[0] += dt sum(rpm^3)`` where ``draw`` holds the
    battery's charge used (length 0: no battery), then :func:`wrench_world`."""
    step_motors(prm, rpm, pwm0, pwm1, pwm2, pwm3)
    if draw.shape[0] != 0:
        # math.pow, as Python's float ** 3 computes it (numba's ** 3 would multiply: another last bit)
        draw[0] += dt * (math.pow(rpm[0], 3.0) + math.pow(rpm[1], 3.0) + math.pow(rpm[2], 3.0)
                         + math.pow(rpm[3], 3.0))
    return wrench_world(prm, rpm, R, z, vbx, vby, vbz)



@njit(cache=True)
def actuate_tuples(prm, rpm, pwm, draw, dt, R, pos, v_body):
    """:func:`actuate` with the PWMs, the position and the body velocity as the tuples the simulation holds
    (one call from Python without unpacking them there)."""
    return actuate(prm, rpm, pwm[0], pwm[1], pwm[2], pwm[3], draw, dt, R, pos[2], v_body[0], v_body[1], v_body[2])


@njit(cache=True)
def body_frame(R, vel, omega):
    """(R^T vel, R^T omega): the world velocity and angular velocity in the body frame (R row-major, body ->
    world; hal.geometry.to_body's products, summed in its order)."""
    return ((R[0] * vel[0] + R[3] * vel[1] + R[6] * vel[2], R[1] * vel[0] + R[4] * vel[1] + R[7] * vel[2],
             R[2] * vel[0] + R[5] * vel[1] + R[8] * vel[2]),
            (R[0] * omega[0] + R[3] * omega[1] + R[6] * omega[2], R[1] * omega[0] + R[4] * omega[1] + R[7] * omega[2],
             R[2] * omega[0] + R[5] * omega[1] + R[8] * omega[2]))


_warm = False


def warm_up() -> None:
    """Load (or compile) the kernels once, in a simulation's set-up."""
    global _warm
    if _warm:
        return
    prm = np.zeros(N_PRM)
    prm[GE_ON] = prm[DRAG_ON] = 1.0
    prm[GE_CLIP] = 0.01
    rpm = np.zeros(4)
    R = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    step_motors(prm, rpm, 0, 0, 0, 0)
    thrusts(prm, rpm, R, 0.1)
    wrench_body(prm, rpm, R, 0.1, 0.0, 0.0, 0.0)
    wrench_world(prm, rpm, R, 0.1, 0.0, 0.0, 0.0)
    for draw in (np.zeros(0), np.zeros(1)):
        actuate(prm, rpm, 0, 0, 0, 0, draw, 0.002, R, 0.1, 0.0, 0.0, 0.0)
        actuate_tuples(prm, rpm, (0, 0, 0, 0), draw, 0.002, R, (0.0, 0.0, 0.1), (0.0, 0.0, 0.0))
    body_frame(R, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    _warm = True
