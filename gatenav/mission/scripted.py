"""A scripted flight: take off, fly a list of velocity segments, land.

An invalid estimate in the air cuts the script short and lands at once; the summary's
``land_reason`` then says why ("estimate lost: <why>"; absent when the script ran to its end).

Written against the HAL only (setpoints in, estimate out), so the same
script flies the SITL, a Crazyflie or a MAVLink vehicle. Each control tick
``step`` returns the setpoint to send; the runner owns the loop, the clock
and the logging. ``build_scripted_flight`` is its factory for
``mission.kind: scripted`` (``mission/registry.py``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from gatenav.mission.config import MissionConfig
from gatenav.hal.types import HoverSetpoint, Setpoint, StateEstimate, StopSetpoint

from .phases import PhaseMachine, smooth_step

if TYPE_CHECKING:
    from gatenav.config import GatenavConfig
    from gatenav.hal.interfaces import Hal


class ScriptedFlight(PhaseMachine):
    """Preflight -> takeoff -> segments -> land -> done (or aborted); an invalid estimate in the air lands."""

    def __init__(self, cfg: MissionConfig) -> None:
        super().__init__(cfg)
        self._seg_index = -1
        self._seg_z0 = 0.0

    def step(self, t: float, est: StateEstimate, dt: float) -> Setpoint | None:
        """The setpoint for this tick (None: send nothing)."""
        c = self.cfg
        ph = self.phase
        if self.done:
            return StopSetpoint(t)
        if ph.name == "preflight":
            sp = self._preflight(t, est)
            if self.phase.name == "preflight" or self.done:
                return sp
        elif ph.name != "land" and self._land_if_lost(t, est):
            self._seg_index = -1  # the rest of the script is not flown
            return self._landing(t, est, dt)
        if self.phase.name == "takeoff":
            sp = self._takeoff(t, est)
            if sp is None:
                self._next_segment(t)
                return self.step(t, est, dt)
            return sp
        if self._seg_index >= 0:
            seg = c.script[self._seg_index]
            elapsed = t - self.phase.start
            if elapsed >= seg.duration_s - 1e-9:
                self._z_sp = self._seg_z0 + seg.climb_m
                self._next_segment(t)
                return self.step(t, est, dt)
            self._z_sp = self._seg_z0 + seg.climb_m * smooth_step(elapsed / seg.duration_s)
            return HoverSetpoint(seg.vx, seg.vy, seg.yaw_rate_dps, self._z_sp, t)
        if self.phase.name == "land":
            return self._landing(t, est, dt)
        return StopSetpoint(t)  # pragma: no cover

    def summary_fields(self, summary: dict, report: dict) -> dict:
        # only a landing that cut the script short has a reason worth a field
        return {"land_reason": self.land_reason} if self.land_reason is not None else {}

    def _next_segment(self, t: float) -> None:
        self._seg_index += 1
        if self._seg_index >= len(self.cfg.script):
            self._seg_index = -1
            self._enter("land", t)
            return
        self._seg_z0 = self._z_sp
        self._enter(self.cfg.script[self._seg_index].name, t)


def build_scripted_flight(config: GatenavConfig, hal: Hal) -> ScriptedFlight:
    """``mission.kind: scripted``: it needs nothing beyond the setpoints and the estimate every HAL has."""
    return ScriptedFlight(config.mission)
