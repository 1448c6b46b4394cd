"""The Crazyflie PID cascade (``controller_pid.c``) and the legacy mixer.

Position/velocity loops run at 100 Hz and write desired roll, pitch and
thrust; attitude and rate loops run at 500 Hz and write roll/pitch/yaw
commands in the firmware's int16 units, which the mixer adds to the thrust.

Angles are FLU right-handed (see ``gatenav.hal.types``). The firmware's
legacy code negates pitch (nose up positive) and the yaw output; with FLU
angles throughout those sign flips disappear, and the mixer below is the
legacy one written for FLU: ``m1 = T - r - p - y`` etc., with r = roll/2,
p = pitch/2, motors M1 front-right (CCW prop), M2 back-right (CW), M3
back-left (CCW), M4 front-left (CW). Check against ``power_distribution``:
the firmware's pitch command is our -pitch and its yaw command our -yaw.
"""

from __future__ import annotations

import math

from .config import FirmwareConfig

from .commander import ABS, DISABLE, VELOCITY, ControlSetpoint
from .pid import Pid

_INT16_MAX = 32767.0
_UINT16_MAX = 65535.0


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


def mix_legacy(thrust: float, roll: float, pitch: float, yaw: float) -> tuple[int, int, int, int]:
    """Thrust plus FLU torque commands to four motor PWMs (0..65535)."""
    r = roll / 2.0
    p = pitch / 2.0
    m1 = thrust - r - p - yaw
    m2 = thrust - r + p + yaw
    m3 = thrust + r + p - yaw
    m4 = thrust + r - p + yaw
    return (
        int(_clamp(m1, 0.0, _UINT16_MAX)),
        int(_clamp(m2, 0.0, _UINT16_MAX)),
        int(_clamp(m3, 0.0, _UINT16_MAX)),
        int(_clamp(m4, 0.0, _UINT16_MAX)),
    )


class PidCascade:
    """``controller_pid.c``: position/velocity -> attitude -> rate -> mixer."""

    def __init__(self, fw: FirmwareConfig, thrust_base: float) -> None:
        self.fw = fw
        dt_att = 1.0 / fw.attitude_rate_hz
        dt_pos = 1.0 / fw.position_rate_hz
        self.dt_att = dt_att
        vel_lim = fw.vel_max_mps * fw.vel_max_overhead
        rp_lim = fw.roll_pitch_limit_deg * fw.rp_limit_overhead
        self.pid_x = Pid(fw.pos_xy, dt_pos, vel_lim)
        self.pid_y = Pid(fw.pos_xy, dt_pos, vel_lim)
        self.pid_z = Pid(fw.pos_z, dt_pos, max(fw.vel_max_mps, 0.5) * fw.vel_max_overhead)
        self.pid_vx = Pid(fw.vel_xy, dt_pos, rp_lim)
        self.pid_vy = Pid(fw.vel_xy, dt_pos, rp_lim)
        self.pid_vz = Pid(fw.vel_z, dt_pos, _UINT16_MAX / 2.0 / fw.thrust_scale)
        self.pid_roll = Pid(fw.roll, dt_att)
        self.pid_pitch = Pid(fw.pitch, dt_att)
        self.pid_yaw = Pid(fw.yaw, dt_att, wrap_deg=True)
        self.pid_roll_rate = Pid(fw.roll_rate, dt_att)
        self.pid_pitch_rate = Pid(fw.pitch_rate, dt_att)
        self.pid_yaw_rate = Pid(fw.yaw_rate, dt_att)
        self.thrust_base = thrust_base
        self.thrust = 0.0
        self.roll_des = 0.0  # deg
        self.pitch_des = 0.0
        self.yaw_des = 0.0
        self.rate_des = (0.0, 0.0, 0.0)
        self.output = (0.0, 0.0, 0.0)
        self._all = [v for v in vars(self).values() if isinstance(v, Pid)]

    def reset(self, yaw_deg: float) -> None:
        for pid in self._all:
            pid.reset()
        self.thrust = 0.0
        self.roll_des = self.pitch_des = 0.0
        self.yaw_des = yaw_deg

    # ------------------------------------------------------------------ 100 Hz
    def position_step(
        self, sp: ControlSetpoint, pos: tuple[float, float, float], vel: tuple[float, float, float], yaw_rad: float
    ) -> None:
        """``positionController`` + ``velocityController``: writes roll/pitch/thrust desired."""
        if sp.mode_z == DISABLE:
            self.thrust = 0.0
            return
        cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
        # desired velocity, yaw-aligned body frame
        if sp.mode_xy == ABS:
            bx_sp = sp.x * cy + sp.y * sy
            by_sp = -sp.x * sy + sp.y * cy
            bx = pos[0] * cy + pos[1] * sy
            by = -pos[0] * sy + pos[1] * cy
            vbx_sp = self.pid_x.update(bx_sp, bx)
            vby_sp = self.pid_y.update(by_sp, by)
        elif sp.velocity_body:
            vbx_sp, vby_sp = sp.vx, sp.vy
        else:
            vbx_sp = sp.vx * cy + sp.vy * sy
            vby_sp = -sp.vx * sy + sp.vy * cy
        vz_sp = self.pid_z.update(sp.z, pos[2]) if sp.mode_z == ABS else sp.vz

        vbx = vel[0] * cy + vel[1] * sy
        vby = -vel[0] * sy + vel[1] * cy
        lim = self.fw.roll_pitch_limit_deg
        if sp.mode_xy != DISABLE:
            # forward needs nose down (positive FLU pitch); left needs right side up (negative roll)
            self.pitch_des = _clamp(self.pid_vx.update(vbx_sp, vbx), -lim, lim)
            self.roll_des = _clamp(-self.pid_vy.update(vby_sp, vby), -lim, lim)
        else:
            self.roll_des, self.pitch_des = sp.roll_deg, sp.pitch_deg
        thrust = self.pid_vz.update(vz_sp, vel[2]) * self.fw.thrust_scale + self.thrust_base
        self.thrust = _clamp(max(thrust, self.fw.thrust_min), 0.0, _UINT16_MAX)

    # ------------------------------------------------------------------ 500 Hz
    def attitude_step(
        self, sp: ControlSetpoint, rpy_rad: tuple[float, float, float], rates_rad: tuple[float, float, float]
    ) -> tuple[int, int, int, int]:
        """Attitude and rate PIDs and the mixer; returns the four motor PWMs."""
        roll = math.degrees(rpy_rad[0])
        pitch = math.degrees(rpy_rad[1])
        yaw = math.degrees(rpy_rad[2])
        if sp.mode_z == DISABLE or self.thrust == 0.0:
            # controller_pid.c: with zero thrust everything resets and the yaw target follows the vehicle
            self.reset(yaw)
            self.output = (0.0, 0.0, 0.0)
            return (0, 0, 0, 0)
        if sp.mode_yaw == ABS:  # controller_pid.c: attitudeDesired.yaw = setpoint->attitude.yaw
            self.yaw_des = (sp.yaw_deg + 180.0) % 360.0 - 180.0
        else:
            self.yaw_des = (self.yaw_des + sp.yaw_rate_dps * self.dt_att + 180.0) % 360.0 - 180.0
        if sp.mode_xy == DISABLE:
            self.roll_des, self.pitch_des = sp.roll_deg, sp.pitch_deg
        roll_rate_des = self.pid_roll.update(self.roll_des, roll)
        pitch_rate_des = self.pid_pitch.update(self.pitch_des, pitch)
        yaw_rate_des = self.pid_yaw.update(self.yaw_des, yaw)
        self.rate_des = (roll_rate_des, pitch_rate_des, yaw_rate_des)
        p = math.degrees(rates_rad[0])
        q = math.degrees(rates_rad[1])
        r = math.degrees(rates_rad[2])
        lim = _INT16_MAX
        out_r = _clamp(self.pid_roll_rate.update(roll_rate_des, p), -lim, lim)
        out_p = _clamp(self.pid_pitch_rate.update(pitch_rate_des, q), -lim, lim)
        out_y = _clamp(self.pid_yaw_rate.update(yaw_rate_des, r), -lim, lim)
        self.output = (out_r, out_p, out_y)
        return mix_legacy(self.thrust, out_r, out_p, out_y)
