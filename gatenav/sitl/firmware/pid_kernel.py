"""The PID arithmetic of the firmware's cascade, compiled (numba), on one array of PID rows.

Why: the attitude and rate loops run on every 500 Hz tick; in Python, six ``Pid.update`` calls, the
unit conversions and the mixer cost ~14 us a tick (the largest single device after PyBullet). Here a
tick's attitude step is one call into machine code.

What it computes is the plain-float code it replaced, operation for operation and in the same order
(``pid.c``'s PID, ``controller_pid.c``'s attitude step, the legacy mixer): a flight is bit for bit the
one the Python loops flew (``tests/test_pid_kernel.py`` compares both on random inputs, bit for bit).

Layout: a PID is one row of a float64 bank, columns below; a cascade's scalar state (thrust, the
desired attitude, the last commands) is a float64 array indexed by the ``C_*`` constants. The
``Pid`` and ``PidCascade`` objects are views on those arrays, so a parameter write through cflib
(``pid_rate.roll_kp``) reaches the compiled loop on its next step.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# one PID's row in the bank
KP, KI, KD, KFF, I_LIMIT, OUT_LIMIT, DT, WRAP, INTEG, PREV, PRIMED, DESIRED, OUT_P, OUT_I, OUT_D, OUT_FF = range(16)
ROW = 16
_STATE = slice(INTEG, ROW)  # what reset() clears

# the cascade's rows, in PidCascade's order
X, Y, Z, VX, VY, VZ, ROLL, PITCH, YAW, ROLL_RATE, PITCH_RATE, YAW_RATE = range(12)
N_CASCADE = 12

# the cascade's scalar state
C_THRUST, C_ROLL_DES, C_PITCH_DES, C_YAW_DES = 0, 1, 2, 3
C_RATE_DES = 4  # 3: roll, pitch, yaw rate desired, deg/s
C_OUTPUT = 7  # 3: the rate loops' int16-range commands
C_RATES = 10  # 3: the last attitude step's gyro, rad/s
C_DT_ATT = 13
N_C = 14

_INT16_MAX = 32767.0
_UINT16_MAX = 65535.0
_RAD2DEG = 180.0 / math.pi  # CPython's math.degrees: x * (180 / pi)


@njit(cache=True)
def _degrees(x):
    return x * _RAD2DEG


@njit(cache=True)
def pid_update(bank, i, desired, measured):
    """``Pid.update`` on row ``i``: the firmware's PID (pid.c), returns the output."""
    g = bank[i]
    g[DESIRED] = desired
    error = desired - measured
    wrap = g[WRAP] != 0.0
    if wrap:
        error = (error + 180.0) % 360.0 - 180.0
    out = g[KP] * error
    g[OUT_P] = out
    kd = g[KD]
    if kd != 0.0:
        if g[PRIMED] != 0.0:
            delta = measured - g[PREV]
            if wrap:
                delta = (delta + 180.0) % 360.0 - 180.0
            d = kd * delta / g[DT]
            g[OUT_D] = -d
            out -= d
    g[PREV] = measured
    g[PRIMED] = 1.0
    ki = g[KI]
    if ki != 0.0:
        integ = g[INTEG] + error * g[DT]
        lim = g[I_LIMIT]
        if lim != 0.0:
            integ = lim if integ > lim else (-lim if integ < -lim else integ)
        g[INTEG] = integ
        ii = ki * integ
        g[OUT_I] = ii
        out += ii
    kff = g[KFF]
    if kff != 0.0:
        ff = kff * desired
        g[OUT_FF] = ff
        out += ff
    lim = g[OUT_LIMIT]
    if lim != 0.0:
        out = lim if out > lim else (-lim if out < -lim else out)
    return out


@njit(cache=True)
def pid_reset(bank, i):
    for k in range(INTEG, ROW):
        bank[i, k] = 0.0


@njit(cache=True)
def _clamp(x, lo, hi):
    return lo if x < lo else (hi if x > hi else x)


@njit(cache=True)
def mix_legacy(thrust, roll, pitch, yaw):
    """Thrust plus FLU torque commands to four motor PWMs (0..65535); see ``controller.mix_legacy``."""
    r = roll / 2.0
    p = pitch / 2.0
    m1 = thrust - r - p - yaw
    m2 = thrust - r + p + yaw
    m3 = thrust + r + p - yaw
    m4 = thrust + r - p + yaw
    return (int(_clamp(m1, 0.0, _UINT16_MAX)), int(_clamp(m2, 0.0, _UINT16_MAX)),
            int(_clamp(m3, 0.0, _UINT16_MAX)), int(_clamp(m4, 0.0, _UINT16_MAX)))


@njit(cache=True)
def attitude_step(bank, c, z_disabled, xy_disabled, yaw_abs, sp_roll, sp_pitch, sp_yaw, sp_yaw_rate,
                  roll_rad, pitch_rad, yaw_rad, p_rad, q_rad, r_rad):
    """``controller_pid.c``'s attitude and rate loops and the mixer, on the cascade ``bank`` / ``c``:
    the four PWMs."""
    roll = _degrees(roll_rad)
    pitch = _degrees(pitch_rad)
    yaw = _degrees(yaw_rad)
    if z_disabled or c[C_THRUST] == 0.0:
        # controller_pid.c: with zero thrust everything resets and the yaw target follows the vehicle
        for i in range(bank.shape[0]):
            pid_reset(bank, i)
        c[C_THRUST] = 0.0
        c[C_ROLL_DES] = 0.0
        c[C_PITCH_DES] = 0.0
        c[C_YAW_DES] = yaw
        c[C_OUTPUT] = c[C_OUTPUT + 1] = c[C_OUTPUT + 2] = 0.0
        return (0, 0, 0, 0)
    if yaw_abs:  # controller_pid.c: attitudeDesired.yaw = setpoint->attitude.yaw
        c[C_YAW_DES] = (sp_yaw + 180.0) % 360.0 - 180.0
    else:
        c[C_YAW_DES] = (c[C_YAW_DES] + sp_yaw_rate * c[C_DT_ATT] + 180.0) % 360.0 - 180.0
    if xy_disabled:
        c[C_ROLL_DES] = sp_roll
        c[C_PITCH_DES] = sp_pitch
    roll_rate_des = pid_update(bank, ROLL, c[C_ROLL_DES], roll)
    pitch_rate_des = pid_update(bank, PITCH, c[C_PITCH_DES], pitch)
    yaw_rate_des = pid_update(bank, YAW, c[C_YAW_DES], yaw)
    c[C_RATE_DES] = roll_rate_des
    c[C_RATE_DES + 1] = pitch_rate_des
    c[C_RATE_DES + 2] = yaw_rate_des
    c[C_RATES] = p_rad
    c[C_RATES + 1] = q_rad
    c[C_RATES + 2] = r_rad
    lim = _INT16_MAX
    out_r = _clamp(pid_update(bank, ROLL_RATE, roll_rate_des, _degrees(p_rad)), -lim, lim)
    out_p = _clamp(pid_update(bank, PITCH_RATE, pitch_rate_des, _degrees(q_rad)), -lim, lim)
    out_y = _clamp(pid_update(bank, YAW_RATE, yaw_rate_des, _degrees(r_rad)), -lim, lim)
    c[C_OUTPUT] = out_r
    c[C_OUTPUT + 1] = out_p
    c[C_OUTPUT + 2] = out_y
    return mix_legacy(c[C_THRUST], out_r, out_p, out_y)




@njit(cache=True)
def position_step(bank, c, xy_abs, xy_disabled, velocity_body, z_abs, sp_x, sp_y, sp_z, sp_vx, sp_vy, sp_vz,
                  sp_roll, sp_pitch, px, py, pz, vx, vy, vz, yaw_rad, p_limit, r_limit, thrust_scale, thrust_base,
                  thrust_min):
    """``position_controller_pid.c``'s positionController + velocityController (the motors on: the caller
    handles a disabled z): roll, pitch and thrust desired into ``c``; returns the body-frame x, y, vx, vy
    (posCtl.bodyX...)."""
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    # desired velocity, yaw-aligned body frame
    bx = px * cy + py * sy
    by = -px * sy + py * cy
    if xy_abs:
        bx_sp = sp_x * cy + sp_y * sy
        by_sp = -sp_x * sy + sp_y * cy
        vbx_sp = pid_update(bank, X, bx_sp, bx)
        vby_sp = pid_update(bank, Y, by_sp, by)
    elif velocity_body:
        vbx_sp, vby_sp = sp_vx, sp_vy
    else:
        vbx_sp = sp_vx * cy + sp_vy * sy
        vby_sp = -sp_vx * sy + sp_vy * cy
    vz_sp = pid_update(bank, Z, sp_z, pz) if z_abs else sp_vz
    vbx = vx * cy + vy * sy
    vby = -vx * sy + vy * cy
    if not xy_disabled:
        # forward needs nose down (positive FLU pitch); left needs right side up (negative roll)
        c[C_PITCH_DES] = _clamp(pid_update(bank, VX, vbx_sp, vbx), -p_limit, p_limit)
        c[C_ROLL_DES] = _clamp(-pid_update(bank, VY, vby_sp, vby), -r_limit, r_limit)
    else:
        c[C_ROLL_DES] = sp_roll
        c[C_PITCH_DES] = sp_pitch
    thrust = pid_update(bank, VZ, vz_sp, vz) * thrust_scale + thrust_base
    if thrust_min > thrust:  # Python's max(thrust, thrust_min)
        thrust = thrust_min
    c[C_THRUST] = _clamp(thrust, 0.0, _UINT16_MAX)
    return bx, by, vbx, vby

@njit(cache=True)
def attitude_step_arrays(bank, c, z_disabled, xy_disabled, yaw_abs, sp_roll, sp_pitch, sp_yaw, sp_yaw_rate, rpy, rates):
    """:func:`attitude_step` with the attitude (roll, pitch, yaw, rad) and the rates (p, q, r, rad/s) read
    from arrays: the estimator's own (``OnboardEstimator.rpy_view`` / ``rates_view``), no copies."""
    return attitude_step(bank, c, z_disabled, xy_disabled, yaw_abs, sp_roll, sp_pitch, sp_yaw, sp_yaw_rate,
                         rpy[0], rpy[1], rpy[2], rates[0], rates[1], rates[2])

def new_bank(rows: int) -> np.ndarray:
    return np.zeros((rows, ROW))


_warm = False


def warm_up() -> None:
    """Load (or compile) the kernels once, on throwaway arrays (a simulation's set-up, not its first
    simulated second: ~0.1 s from numba's cache, a few seconds of compiling on a fresh checkout)."""
    global _warm
    if _warm:
        return
    bank = new_bank(N_CASCADE)
    bank[:, KP] = 1.0
    bank[:, DT] = 0.002
    c = np.zeros(N_C)
    c[C_DT_ATT] = 0.002
    pid_update(bank, 0, 1.0, 0.0)
    c[C_THRUST] = 30000.0
    attitude_step(bank, c, False, False, True, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    attitude_step(bank, c, True, True, False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for flags in ((True, False, True, True), (False, False, True, False), (False, True, False, True)):
        position_step(bank, c, *flags, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0,
                      20.0, 20.0, 1000.0, 36000.0, 20000.0)
    attitude_step_arrays(bank, c, False, False, True, 0.0, 0.0, 0.0, 0.0, np.zeros(6)[0:3], np.zeros(6)[3:6])
    mix_legacy(30000.0, 0.0, 0.0, 0.0)
    _warm = True
