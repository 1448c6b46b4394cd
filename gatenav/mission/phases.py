"""What every mission shares: named phases with their start times, abort, the landing on a lost
estimate, and the flight constants of taking off and landing. Written against the HAL only, like the
missions. ``Phase`` and the ``Mission`` contract this implements are ``mission.base``'s."""

from __future__ import annotations

import math

from gatenav.mission.config import MissionConfig
from gatenav.hal.types import HoverSetpoint, Setpoint, StateEstimate, StopSetpoint, VelocityWorldSetpoint

from .base import Mission, Phase

# Below this estimated height the landing is finished and the motors stop; the Crazyflie's own
# landing examples cut the motors a few centimetres above the floor for the same reason (the
# z loop cannot push a resting drone lower and would only heat the motors).
LAND_CUT_HEIGHT_M = 0.06
PREFLIGHT_TIMEOUT_S = 10.0
TAKEOFF_KP = 2.0  # 1/s, the firmware's posCtlPid zKp (platform_defaults_cf2.h)
# An invalid estimate whose timestamp (the time its data was measured) is older than this when a
# landing ends means the vehicle went silent: the outcome says "link lost", not "landed". The hardware
# backends' default link timeout (crazyflie.link_timeout_s); the SITL's estimate is always current.
LINK_SILENT_S = 0.5


def estimate_lost_reason(est: StateEstimate) -> str:
    """The land reason for an invalid estimate: ``estimate lost: <why>`` where the backend says why
    (the SITL's estimator does: "flow lost: ...", "height lost: ..."), else ``estimate invalid``."""
    return f"estimate lost: {est.invalid_reason}" if est.invalid_reason else "estimate invalid"


def smooth_step(s: float) -> float:
    """0 -> 1 with zero slope at both ends (half a cosine)."""
    return 0.5 - 0.5 * math.cos(math.pi * min(1.0, max(0.0, s)))


class PhaseMachine(Mission):
    """The :class:`Mission` state (the current phase, the ones before it, how the mission ended),
    ``abort``, the take-off and landing profiles every mission flies, and the landing on a lost
    estimate (:meth:`_land_if_lost`). ``_z_sp`` is the absolute height setpoint; ``land_reason`` says
    why the mission went to land (None until it does). A subclass writes ``step``."""

    def __init__(self, cfg: MissionConfig) -> None:
        self.cfg = cfg
        self.phase = Phase("preflight", 0.0)
        self.history: list[Phase] = []
        self.done = False
        self.outcome = "running"
        self._z_sp = 0.0
        self._takeoff_z0 = 0.0
        self.land_reason: str | None = None

    def _preflight(self, t: float, est: StateEstimate) -> Setpoint | None:
        """In preflight: take off once the estimate is valid (then ``phase`` is takeoff and this returns
        None), or abort after PREFLIGHT_TIMEOUT_S; None while waiting."""
        if est.valid:
            self._z_sp = self._takeoff_z0 = est.position[2]
            self._enter("takeoff", t)
            return None
        if t - self.phase.start > PREFLIGHT_TIMEOUT_S:
            return self.abort(t, "estimator never became valid")
        return None

    def _takeoff(self, t: float, est: StateEstimate) -> Setpoint | None:
        """The take-off setpoint for this tick; None once at takeoff_height_m and settled.

        A smooth (cosine) height profile, as the high-level commander's takeoff: a linear ramp winds
        up the firmware's z integrators and overshoots by several centimetres. It is followed in
        velocity mode (its slope plus a P term on the estimate): in position mode the firmware's z
        integrator (posCtlPid zKi) winds up on the lag while the drone still sits on the floor, and
        the drone then overshoots by ~7 cm and takes seconds to come back (measured on the SITL).
        Position mode takes over at the top."""
        c = self.cfg
        rise = c.takeoff_height_m - self._takeoff_z0
        ramp_s = 1.5 * rise / c.takeoff_speed_mps
        el = t - self.phase.start
        s = min(1.0, el / ramp_s) if ramp_s > 0 else 1.0
        self._z_sp = self._takeoff_z0 + rise * smooth_step(s)
        if el >= ramp_s + c.takeoff_settle_s:
            return None
        if el < ramp_s:
            slope = rise * 0.5 * math.pi * math.sin(math.pi * s) / ramp_s if ramp_s > 0 else 0.0
            return VelocityWorldSetpoint(0.0, 0.0, slope + TAKEOFF_KP * (self._z_sp - est.position[2]), 0.0, t)
        return HoverSetpoint(0.0, 0.0, 0.0, self._z_sp, t)

    def _landing(self, t: float, est: StateEstimate, dt: float) -> Setpoint:
        """In land: descend at land_speed_mps; below LAND_CUT_HEIGHT_M (or 10 s after the setpoint
        reached the floor) stop the motors, and the mission is done: outcome "landed", or "link lost:
        ..." with the last height heard where the estimate had gone stale (LINK_SILENT_S)."""
        self._z_sp = max(0.0, self._z_sp - self.cfg.land_speed_mps * dt)
        if est.position[2] < LAND_CUT_HEIGHT_M or (self._z_sp <= 0.0 and t - self.phase.start > 10.0):
            self._enter("landed", t)
            self.done = True
            self.outcome = "landed"
            if not est.valid and t - est.timestamp > LINK_SILENT_S:
                # nothing heard from the vehicle lately (the estimate is its last word): the landing ended
                # on the timeout or a stale height, and where the vehicle is is not known here
                self.outcome = (f"link lost: landing not seen (last heard at {est.timestamp:.2f} s, "
                                f"z {est.position[2]:.2f} m)")
            return StopSetpoint(t)
        return HoverSetpoint(0.0, 0.0, 0.0, self._z_sp, t)

    def _land(self, t: float, why: str) -> None:
        self.land_reason = why
        self._enter("land", t)

    def _land_if_lost(self, t: float, est: StateEstimate) -> bool:
        """In the air: an invalid estimate lands now (True), the land reason saying why. Where only the
        lateral estimate is lost (no flow) the height is still measured (``est.height_m`` finite) and the
        landing is a controlled descent on it; where the height is lost too, the same descent flies on
        the dead-reckoned height (and the ToF re-anchors it once the floor is back in its range).
        Either way the horizontal velocity setpoint is zero."""
        if est.valid:
            return False
        self._land(t, estimate_lost_reason(est))
        return True

    def _enter(self, name: str, t: float) -> None:
        self.history.append(self.phase)
        self.phase = Phase(name, t)

    def abort(self, t: float, why: str) -> Setpoint:
        self._enter("aborted", t)
        self.done = True
        self.outcome = f"aborted: {why}"
        return StopSetpoint(t)
