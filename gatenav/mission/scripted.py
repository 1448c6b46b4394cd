"""A scripted flight: take off, fly a list of velocity segments, land.

Written against the HAL only (setpoints in, estimate out), so the same
script flies the SITL, a Crazyflie or a MAVLink vehicle. Each control tick
``step`` returns the phase name and the setpoint to send; the runner owns
the loop, the clock and the logging.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gatenav.config import MissionConfig
from gatenav.hal.types import HoverSetpoint, Setpoint, StateEstimate, StopSetpoint, VelocityWorldSetpoint

# Below this estimated height the landing is finished and the motors stop; the Crazyflie's own
# landing examples cut the motors a few centimetres above the floor for the same reason (the
# z loop cannot push a resting drone lower and would only heat the motors).
_LAND_CUT_HEIGHT_M = 0.06
_PREFLIGHT_TIMEOUT_S = 10.0
_TAKEOFF_KP = 2.0  # 1/s, the firmware's posCtlPid zKp (platform_defaults_cf2.h)


def _smooth(s: float) -> float:
    """0 -> 1 with zero slope at both ends (half a cosine)."""
    return 0.5 - 0.5 * math.cos(math.pi * min(1.0, max(0.0, s)))


@dataclass
class Phase:
    name: str
    start: float


class ScriptedFlight:
    """Preflight -> takeoff -> segments -> land -> done (or aborted)."""

    def __init__(self, cfg: MissionConfig) -> None:
        self.cfg = cfg
        self.phase = Phase("preflight", 0.0)
        self.history: list[Phase] = []
        self.done = False
        self.outcome = "running"
        self._z_sp = 0.0
        self._takeoff_z0 = 0.0
        self._seg_index = -1
        self._seg_z0 = 0.0

    def _enter(self, name: str, t: float) -> None:
        self.history.append(self.phase)
        self.phase = Phase(name, t)

    def abort(self, t: float, why: str) -> Setpoint:
        self._enter("aborted", t)
        self.done = True
        self.outcome = f"aborted: {why}"
        return StopSetpoint(t)

    def step(self, t: float, est: StateEstimate, dt: float) -> Setpoint | None:
        """The setpoint for this tick (None: send nothing)."""
        c = self.cfg
        ph = self.phase
        if self.done:
            return StopSetpoint(t)
        if ph.name == "preflight":
            if est.valid:
                self._z_sp = self._takeoff_z0 = est.position[2]
                self._enter("takeoff", t)
            elif t - ph.start > _PREFLIGHT_TIMEOUT_S:
                return self.abort(t, "estimator never became valid")
            else:
                return None
        if self.phase.name == "takeoff":
            # a smooth (cosine) height profile, as the high-level commander's takeoff: a linear ramp
            # winds up the firmware's z integrators and overshoots by several centimetres
            rise = c.takeoff_height_m - self._takeoff_z0
            ramp_s = 1.5 * rise / c.takeoff_speed_mps
            el = t - self.phase.start
            s = min(1.0, el / ramp_s) if ramp_s > 0 else 1.0
            self._z_sp = self._takeoff_z0 + rise * _smooth(s)
            if el >= ramp_s + c.takeoff_settle_s:
                self._next_segment(t)
                return self.step(t, est, dt)
            if el < ramp_s:
                # Follow the profile in velocity mode (its slope plus a P term on the estimate): in
                # position mode the firmware's z integrator (posCtlPid zKi) winds up on the lag while
                # the drone still sits on the floor, and the drone then overshoots by ~7 cm and takes
                # seconds to come back (measured on the SITL). Position mode takes over at the top.
                slope = rise * 0.5 * math.pi * math.sin(math.pi * s) / ramp_s if ramp_s > 0 else 0.0
                vz = slope + _TAKEOFF_KP * (self._z_sp - est.position[2])
                return VelocityWorldSetpoint(0.0, 0.0, vz, 0.0, t)
            return HoverSetpoint(0.0, 0.0, 0.0, self._z_sp, t)
        if self._seg_index >= 0:
            seg = c.script[self._seg_index]
            elapsed = t - self.phase.start
            if elapsed >= seg.duration_s - 1e-9:
                self._z_sp = self._seg_z0 + seg.climb_m
                self._next_segment(t)
                return self.step(t, est, dt)
            self._z_sp = self._seg_z0 + seg.climb_m * _smooth(elapsed / seg.duration_s)
            return HoverSetpoint(seg.vx, seg.vy, seg.yaw_rate_dps, self._z_sp, t)
        if self.phase.name == "land":
            self._z_sp = max(0.0, self._z_sp - c.land_speed_mps * dt)
            if est.position[2] < _LAND_CUT_HEIGHT_M or (self._z_sp <= 0.0 and t - self.phase.start > 10.0):
                self._enter("landed", t)
                self.done = True
                self.outcome = "landed"
                return StopSetpoint(t)
            return HoverSetpoint(0.0, 0.0, 0.0, self._z_sp, t)
        return StopSetpoint(t)  # pragma: no cover

    def _next_segment(self, t: float) -> None:
        self._seg_index += 1
        if self._seg_index >= len(self.cfg.script):
            self._seg_index = -1
            self._enter("land", t)
            return
        self._seg_z0 = self._z_sp
        self._enter(self.cfg.script[self._seg_index].name, t)
