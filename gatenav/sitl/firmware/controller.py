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

from typing import TYPE_CHECKING

import numpy as np

from . import pid_kernel
from .commander import ABS, DISABLE, ControlSetpoint
from .config import FirmwareConfig
from .pid import Pid

_attitude_step = pid_kernel.attitude_step
_attitude_step_arrays = pid_kernel.attitude_step_arrays
_position_step = pid_kernel.position_step

if TYPE_CHECKING:
    from .log_table import LogVariable
    from .parameters import Parameter

_UINT16_MAX = 65535.0


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


def mix_legacy(thrust: float, roll: float, pitch: float, yaw: float) -> tuple[int, int, int, int]:
    """Thrust plus FLU torque commands to four motor PWMs (0..65535): ``m1 = T - r/2 - p/2 - y``,
    ``m2 = T - r/2 + p/2 + y``, ``m3 = T + r/2 + p/2 - y``, ``m4 = T + r/2 - p/2 + y``, each clamped
    and truncated (the compiled mixer the attitude step calls)."""
    return pid_kernel.mix_legacy(float(thrust), float(roll), float(pitch), float(yaw))


def _scalar(k: int, doc: str) -> property:
    def get(self) -> float:
        return float(self._c[k])

    def put(self, v: float) -> None:
        self._c[k] = v

    return property(get, put, doc=doc)


def _triple(k: int, doc: str) -> property:
    def get(self) -> tuple[float, float, float]:
        c = self._c
        return (float(c[k]), float(c[k + 1]), float(c[k + 2]))

    return property(get, doc=doc)


class PidCascade:
    """``controller_pid.c``: position/velocity -> attitude -> rate -> mixer."""

    thrust = _scalar(pid_kernel.C_THRUST, "the velocity loop's thrust command, PWM units")
    roll_des = _scalar(pid_kernel.C_ROLL_DES, "desired roll, deg (FLU)")
    pitch_des = _scalar(pid_kernel.C_PITCH_DES, "desired pitch, deg (FLU: nose down positive)")
    yaw_des = _scalar(pid_kernel.C_YAW_DES, "desired yaw, deg")
    rate_des = _triple(pid_kernel.C_RATE_DES, "the attitude loops' desired rates, deg/s")
    output = _triple(pid_kernel.C_OUTPUT, "the rate loops' commands, int16 range")
    rates_rad = _triple(pid_kernel.C_RATES, "the last attitude step's gyro, rad/s (controller.r_*)")

    def __init__(self, fw: FirmwareConfig, thrust_base: float) -> None:
        self.fw = fw
        dt_att = 1.0 / fw.attitude_rate_hz
        dt_pos = 1.0 / fw.position_rate_hz
        self.dt_att = dt_att
        vel_lim = fw.vel_max_mps * fw.vel_max_overhead
        rp_lim = fw.roll_pitch_limit_deg * fw.rp_limit_overhead
        # the twelve loops are rows of one bank, in pid_kernel's order; the compiled attitude step and
        # these Pid views (the parameter and log tables) read and write the same arrays
        self._bank = bank = pid_kernel.new_bank(pid_kernel.N_CASCADE)
        self._c = np.zeros(pid_kernel.N_C)
        self._c[pid_kernel.C_DT_ATT] = dt_att
        K = pid_kernel
        self.pid_x = Pid(fw.pos_xy, dt_pos, vel_lim, bank=bank, row=K.X)
        self.pid_y = Pid(fw.pos_xy, dt_pos, vel_lim, bank=bank, row=K.Y)
        self.pid_z = Pid(fw.pos_z, dt_pos, max(fw.vel_max_mps, 0.5) * fw.vel_max_overhead, bank=bank, row=K.Z)
        self.pid_vx = Pid(fw.vel_xy, dt_pos, rp_lim, bank=bank, row=K.VX)
        self.pid_vy = Pid(fw.vel_xy, dt_pos, rp_lim, bank=bank, row=K.VY)
        self.pid_vz = Pid(fw.vel_z, dt_pos, _UINT16_MAX / 2.0 / fw.thrust_scale, bank=bank, row=K.VZ)
        self.pid_roll = Pid(fw.roll, dt_att, bank=bank, row=K.ROLL)
        self.pid_pitch = Pid(fw.pitch, dt_att, bank=bank, row=K.PITCH)
        self.pid_yaw = Pid(fw.yaw, dt_att, wrap_deg=True, bank=bank, row=K.YAW)
        self.pid_roll_rate = Pid(fw.roll_rate, dt_att, bank=bank, row=K.ROLL_RATE)
        self.pid_pitch_rate = Pid(fw.pitch_rate, dt_att, bank=bank, row=K.PITCH_RATE)
        self.pid_yaw_rate = Pid(fw.yaw_rate, dt_att, bank=bank, row=K.YAW_RATE)
        pid_kernel.warm_up()
        self._attitude_arrays = _attitude_step_arrays  # use_direct_calls: its compiled entry
        self._position = _position_step  # the same
        self.thrust_base = thrust_base
        # posCtlPid.thrustMin, rLimit/pLimit, x/y/zVelMax: live values the loops read, as the firmware's
        self.thrust_min = fw.thrust_min
        self.r_limit = self.p_limit = fw.roll_pitch_limit_deg
        self.vel_max = [fw.vel_max_mps] * 3
        self.body = (0.0, 0.0, 0.0, 0.0)  # the last position step's body-frame x, y, vx, vy (posCtl.body*)

    def reset(self, yaw_deg: float) -> None:
        self._bank[:, pid_kernel.INTEG:] = 0.0
        self.thrust = 0.0
        self.roll_des = self.pitch_des = 0.0
        self.yaw_des = yaw_deg

    # ------------------------------------------------------------------ 100 Hz
    def position_step(
        self, sp: ControlSetpoint, pos: tuple[float, float, float], vel: tuple[float, float, float], yaw_rad: float
    ) -> None:
        """``positionController`` + ``velocityController``: writes roll/pitch/thrust desired
        (``pid_kernel.position_step``)."""
        if sp.mode_z == DISABLE:
            self.thrust = 0.0
            return
        mode_xy = sp.mode_xy
        self.body = self._position(
            self._bank, self._c, mode_xy == ABS, mode_xy == DISABLE, bool(sp.velocity_body), sp.mode_z == ABS,
            float(sp.x), float(sp.y), float(sp.z), float(sp.vx), float(sp.vy), float(sp.vz),
            float(sp.roll_deg), float(sp.pitch_deg), float(pos[0]), float(pos[1]), float(pos[2]),
            float(vel[0]), float(vel[1]), float(vel[2]), float(yaw_rad), float(self.p_limit), float(self.r_limit),
            float(self.fw.thrust_scale), float(self.thrust_base), float(self.thrust_min))

    # ------------------------------------------------------------------ 500 Hz
    def attitude_step(
        self, sp: ControlSetpoint, rpy_rad: tuple[float, float, float], rates_rad: tuple[float, float, float]
    ) -> tuple[int, int, int, int]:
        """Attitude and rate PIDs and the mixer (``pid_kernel.attitude_step``); returns the four motor PWMs."""
        return _attitude_step(self._bank, self._c, sp.mode_z == DISABLE, sp.mode_xy == DISABLE, sp.mode_yaw == ABS,
                              sp.roll_deg, sp.pitch_deg, sp.yaw_deg, sp.yaw_rate_dps,
                              rpy_rad[0], rpy_rad[1], rpy_rad[2], rates_rad[0], rates_rad[1], rates_rad[2])

    def use_direct_calls(self, direct) -> None:
        """Call the attitude step and the position loops through ``direct`` (the simulation's
        ``kernels.direct``): the mode flags as bools, the setpoint as floats, and ``attitude_step_arrays``'
        arrays C-contiguous float64 of three (the estimator's views)."""
        self._attitude_arrays = direct(_attitude_step_arrays, self._bank, self._c, False, False, False, 0.0, 0.0,
                                       0.0, 0.0, np.zeros(3), np.zeros(3))
        # the position loops: their four mode flags as bools, every number through float() (position_step)
        self._position = direct(_position_step, self._bank, self._c, False, False, False, False, *([0.0] * 20))

    def attitude_step_arrays(self, sp: ControlSetpoint, rpy_rad: np.ndarray, rates_rad: np.ndarray) -> tuple[int, int, int, int]:
        """:meth:`attitude_step` with the attitude and the rates in float64 arrays of three (the
        estimator's views: the simulation's 500 Hz path)."""
        return self._attitude_arrays(self._bank, self._c, sp.mode_z == DISABLE, sp.mode_xy == DISABLE,
                                     sp.mode_yaw == ABS, sp.roll_deg, sp.pitch_deg, sp.yaw_deg, sp.yaw_rate_dps,
                                     rpy_rad, rates_rad)

    # ------------------------------------------------------------------ the firmware's tables
    def parameters(self) -> list[Parameter]:
        """``attitude_pid_controller.c``'s ``pid_rate`` / ``pid_attitude`` and ``position_controller_pid.c``'s
        ``posCtlPid`` / ``velCtlPid`` groups (float gains, ``PARAM_PERSISTENT`` there), writing the live loops."""
        from .parameters import Parameter, ParameterError

        out: list[Parameter] = []
        for group, loops in (("pid_rate", (self.pid_roll_rate, self.pid_pitch_rate, self.pid_yaw_rate)),
                             ("pid_attitude", (self.pid_roll, self.pid_pitch, self.pid_yaw))):
            for axis, pid in zip(("roll", "pitch", "yaw"), loops):
                out += pid.gain_parameters(group, (f"{axis}_kp", f"{axis}_ki", f"{axis}_kd", f"{axis}_kff"))

        def fixed(group: str, name: str, ctype: str, value: float, why: str) -> Parameter:
            def refuse(v: float) -> None:
                if v != value:
                    raise ParameterError(f"{group}.{name}: only {value:g} is simulated ({why})")
            return Parameter(group, name, ctype, lambda: value, refuse, why)

        def stored(group: str, name: str, value: float, why: str) -> Parameter:
            box = [value]
            return Parameter(group, name, "float", lambda: box[0], lambda v: box.__setitem__(0, v), why)

        # the firmware's attitude and rate filters are off on a CF2 (platform_defaults.h); the SITL has none
        out += [
            fixed("pid_rate", "rateFiltEn", "int8_t", 0, "ATTITUDE_RATE_LPF_ENABLE false; no rate filter here"),
            stored("pid_rate", "omxFiltCut", 30.0, "ATTITUDE_ROLL_RATE_LPF_CUTOFF_FREQ; unused with the filter off"),
            stored("pid_rate", "omyFiltCut", 30.0, "ATTITUDE_PITCH_RATE_LPF_CUTOFF_FREQ; unused with the filter off"),
            stored("pid_rate", "omzFiltCut", 30.0, "ATTITUDE_YAW_RATE_LPF_CUTOFF_FREQ; unused with the filter off"),
            fixed("pid_attitude", "yawMaxDelta", "float", 0.0, "YAW_MAX_DELTA 0: the yaw target is not capped"),
            fixed("pid_attitude", "attFiltEn", "int8_t", 0, "ATTITUDE_LPF_ENABLE false; no attitude filter here"),
            stored("pid_attitude", "attFiltCut", 15.0, "ATTITUDE_LPF_CUTOFF_FREQ; unused with the filter off"),
        ]
        for group, loops in (("posCtlPid", (("x", self.pid_x), ("y", self.pid_y), ("z", self.pid_z))),
                             ("velCtlPid", (("vx", self.pid_vx), ("vy", self.pid_vy), ("vz", self.pid_vz)))):
            for axis, pid in loops:
                ff = "KFF" if group == "velCtlPid" else "Kff"  # the firmware spells them so
                out += pid.gain_parameters(group, (f"{axis}Kp", f"{axis}Ki", f"{axis}Kd", f"{axis}{ff}"))
        fw = self.fw

        def attr(name: str):
            return lambda v: setattr(self, name, float(v))

        def p_limit(v: float) -> None:  # position_controller_pid.c: outputLimit = pLimit * rpLimitOverhead
            self.p_limit = float(v)
            self.pid_vx.output_limit = self.p_limit * fw.rp_limit_overhead

        def r_limit(v: float) -> None:
            self.r_limit = float(v)
            self.pid_vy.output_limit = self.r_limit * fw.rp_limit_overhead

        def vel_max(k: int, pid: Pid):
            def write(v: float) -> None:  # outputLimit = xVelMax * velMaxOverhead (z: at least 0.5 m/s)
                self.vel_max[k] = float(v)
                pid.output_limit = (max(float(v), 0.5) if k == 2 else float(v)) * fw.vel_max_overhead
            return write

        out += [
            Parameter("posCtlPid", "thrustBase", "uint16_t", lambda: self.thrust_base, attr("thrust_base"),
                      "hover PWM the velocity loop adds to"),
            Parameter("posCtlPid", "thrustMin", "uint16_t", lambda: self.thrust_min, attr("thrust_min")),
            Parameter("posCtlPid", "rLimit", "float", lambda: self.r_limit, r_limit, "roll limit, deg"),
            Parameter("posCtlPid", "pLimit", "float", lambda: self.p_limit, p_limit, "pitch limit, deg"),
        ]
        out += [Parameter("posCtlPid", f"{a}VelMax", "float", (lambda k=k: self.vel_max[k]), vel_max(k, pid), "m/s")
                for k, (a, pid) in enumerate((("x", self.pid_x), ("y", self.pid_y), ("z", self.pid_z)))]
        return out

    def log_variables(self) -> list[LogVariable]:
        """``controller_pid.c``'s ``controller`` group, ``position_controller_pid.c``'s ``posCtl`` and the
        P/I/D/FF terms of ``attitude_pid_controller.c``, in the firmware's signs (pitch nose-up positive, the
        yaw command negated) and units (deg, deg/s, rad/s for ``r_*``, the int16 command range)."""
        from .log_table import LogVariable

        L = LogVariable
        out = [
            L("controller", "cmd_thrust", "float", lambda: self.thrust),
            L("controller", "cmd_roll", "float", lambda: self.output[0]),
            L("controller", "cmd_pitch", "float", lambda: -self.output[1]),
            L("controller", "cmd_yaw", "float", lambda: -self.output[2]),
            L("controller", "r_roll", "float", lambda: self.rates_rad[0]),
            L("controller", "r_pitch", "float", lambda: -self.rates_rad[1]),
            L("controller", "r_yaw", "float", lambda: self.rates_rad[2]),
            L("controller", "actuatorThrust", "float", lambda: self.thrust),
            L("controller", "roll", "float", lambda: self.roll_des),
            L("controller", "pitch", "float", lambda: -self.pitch_des),
            L("controller", "yaw", "float", lambda: self.yaw_des),
            L("controller", "rollRate", "float", lambda: self.rate_des[0]),
            L("controller", "pitchRate", "float", lambda: -self.rate_des[1]),
            L("controller", "yawRate", "float", lambda: self.rate_des[2]),
            L("controller", "ctr_yaw", "int16_t", lambda: -self.output[2]),  # stabilizer.c: control.yaw
        ]
        for name, pid in (("VX", self.pid_vx), ("VY", self.pid_vy), ("VZ", self.pid_vz),
                          ("X", self.pid_x), ("Y", self.pid_y), ("Z", self.pid_z)):
            out.append(L("posCtl", f"target{name}", "float", (lambda pid=pid: pid.desired)))
        for k, name in enumerate(("bodyX", "bodyY", "bodyVX", "bodyVY")):
            out.append(L("posCtl", name, "float", (lambda k=k: self.body[k])))
        for name, pid in (("X", self.pid_x), ("Y", self.pid_y), ("Z", self.pid_z),
                          ("VX", self.pid_vx), ("VY", self.pid_vy), ("VZ", self.pid_vz)):
            out += pid.output_log_variables("posCtl", (f"{name}p", f"{name}i", f"{name}d", f"{name}ff"))
        for group, loops in (("pid_attitude", (self.pid_roll, self.pid_pitch, self.pid_yaw)),
                             ("pid_rate", (self.pid_roll_rate, self.pid_pitch_rate, self.pid_yaw_rate))):
            for axis, pid in zip(("roll", "pitch", "yaw"), loops):
                names = (f"{axis}_outP", f"{axis}_outI", f"{axis}_outD", f"{axis}_outFF")
                out += pid.output_log_variables(group, names, -1.0 if axis == "pitch" else 1.0)
        return out
