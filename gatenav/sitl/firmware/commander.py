"""Setpoints as the firmware's commander holds them, and its watchdog.

The HAL's setpoints become one internal ``ControlSetpoint`` with per-axis
modes, as ``setpoint_t`` in the firmware. ``Commander.current(now)``
applies the watchdog of ``commander.c``/``supervisor.c``: a setpoint older
than ``watchdog_level_s`` (500 ms) is replaced by "level out, no yaw rate,
keep height"; older than ``watchdog_shutdown_s`` (2 s) by the null
setpoint, which stops the motors.

Setpoints carry the priority of ``commander.c``: a source at or above the
current priority replaces the setpoint; the high-level commander's
(``PRIORITY_HIGHLEVEL``) is ignored while a low-level stream (CRTP, the
HAL: ``PRIORITY_CRTP``) holds it, and a low-level setpoint stops the
high-level planner (``on_takeover``). :meth:`Commander.relax_priority`
(cflib's ``send_notify_setpoint_stop``) hands it back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from gatenav.hal.types import HoverSetpoint, Setpoint, StopSetpoint, VelocityWorldSetpoint

ABS, VELOCITY, DISABLE = "abs", "velocity", "disable"
RATE = "rate"  # mode_yaw: follow yaw_rate_dps (the generic commander's hover/velocity packets)


@dataclass(slots=True)
class ControlSetpoint:
    mode_xy: str = DISABLE  # ABS (position), VELOCITY, DISABLE (attitude given directly)
    mode_z: str = DISABLE  # ABS (height), VELOCITY, DISABLE (motors off: thrust 0)
    velocity_body: bool = True  # xy velocity is yaw-aligned body frame (hover) or world
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    roll_deg: float = 0.0  # used when mode_xy is DISABLE
    pitch_deg: float = 0.0
    yaw_rate_dps: float = 0.0
    mode_yaw: str = RATE  # RATE (yaw_rate_dps) or ABS (hold yaw_deg, world frame, CCW positive)
    yaw_deg: float = 0.0
    timestamp: float = -math.inf


NULL_SETPOINT = ControlSetpoint()

# commander.h COMMANDER_PRIORITY_*: DISABLE at boot; LOWEST and HIGHLEVEL are the same level
PRIORITY_DISABLE, PRIORITY_LOWEST, PRIORITY_HIGHLEVEL, PRIORITY_CRTP, PRIORITY_EXTRX = 0, 1, 1, 2, 3


class Commander:
    """Holds the newest setpoint and judges its age (the commander watchdog)."""

    def __init__(self, level_s: float = 0.5, shutdown_s: float = 2.0) -> None:
        self.level_s = level_s
        self.shutdown_s = shutdown_s
        self._sp = NULL_SETPOINT
        self._received_any = False
        self.state = "idle"  # idle | active | levelled | shutdown
        self.priority = PRIORITY_DISABLE
        # called when a setpoint above PRIORITY_HIGHLEVEL is taken: commanderSetSetpoint stops the planner
        self.on_takeover: Callable[[], None] | None = None

    def _accept(self, priority: int) -> bool:
        """``commanderSetSetpoint``: a source below the current priority is ignored."""
        if priority < self.priority:
            return False
        self.priority = priority
        if priority > PRIORITY_HIGHLEVEL and self.on_takeover is not None:
            self.on_takeover()
        return True

    def relax_priority(self) -> None:
        """``commanderRelaxPriority``: the next setpoint of any source is taken (the high-level
        commander's again, after a low-level stream ends with notify-setpoint-stop)."""
        self.priority = PRIORITY_LOWEST

    def setpoint_age(self, now: float) -> float:
        """Seconds since the held setpoint was taken (inf before the first): the supervisor's watchdog input."""
        return now - self._sp.timestamp

    def submit(self, sp: Setpoint, now: float, priority: int = PRIORITY_CRTP) -> None:
        if not self._accept(priority):
            return
        if isinstance(sp, HoverSetpoint):
            self._sp = ControlSetpoint(
                mode_xy=VELOCITY, mode_z=ABS, velocity_body=True, vx=sp.vx, vy=sp.vy, z=sp.z,
                yaw_rate_dps=sp.yaw_rate_dps, timestamp=now,
            )
        elif isinstance(sp, VelocityWorldSetpoint):
            self._sp = ControlSetpoint(
                mode_xy=VELOCITY, mode_z=VELOCITY, velocity_body=False, vx=sp.vx, vy=sp.vy, vz=sp.vz,
                yaw_rate_dps=sp.yaw_rate_dps, timestamp=now,
            )
        elif isinstance(sp, StopSetpoint):
            self._sp = ControlSetpoint(timestamp=now)
        else:  # pragma: no cover - the HAL only builds the three kinds above
            raise TypeError(f"not a setpoint: {sp!r}")
        self._received_any = True

    def submit_control(self, sp: ControlSetpoint, now: float, priority: int = PRIORITY_CRTP) -> None:
        """A setpoint already in the firmware's per-axis form (position, absolute yaw: the high-level
        commander, MAVLink position targets), stamped ``now`` for the watchdog."""
        if not self._accept(priority):
            return
        self._sp = ControlSetpoint(**{k: getattr(sp, k) for k in ControlSetpoint.__slots__ if k != "timestamp"},
                                   timestamp=now)
        self._received_any = True

    def current(self, now: float) -> ControlSetpoint:
        sp = self._sp
        if not self._received_any:
            self.state = "idle"
            return NULL_SETPOINT
        age = now - sp.timestamp
        if age > self.shutdown_s:
            self.state = "shutdown"
            return NULL_SETPOINT
        if age > self.level_s:
            self.state = "levelled"
            # Level out and keep height. The firmware keeps a stale vz too; we zero it so that a
            # dead link in velocity mode cannot climb into the ceiling.
            return ControlSetpoint(
                mode_xy=DISABLE, mode_z=sp.mode_z, velocity_body=sp.velocity_body, vz=0.0, z=sp.z,
                roll_deg=0.0, pitch_deg=0.0, yaw_rate_dps=0.0, timestamp=sp.timestamp,
            )
        self.state = "active" if sp.mode_z != DISABLE else "stopped"
        return sp
