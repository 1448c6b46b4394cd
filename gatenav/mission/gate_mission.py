"""The gate-to-gate mission: the paper's state machine, with search and failsafes.

Written against the HAL only: it reads the estimate and the AI-deck UART
(detections decoded by ``GateLinkReader``), and sends hover setpoints. The
states and what moves between them (checked in this order every tick):

================  ==========================================  ============
state             leaves when                                 to
================  ==========================================  ============
any airborne      estimate invalid ("estimate lost: <why>")   land
any airborne      no bytes from the GAP8 for link_lost_s      land
any airborne      airborne for duration_s, or battery low:    land
                  at the next standoff (IBVS error <
                  ibvs_done_px) or after land_defer_max_s
preflight         the estimate is valid                       takeoff
takeoff           at takeoff_height_m and settled             navigate
navigate          IBVS error < ibvs_done_px                   traverse
navigate          no fresh detection for detection_stale_s    hold
navigate, hold,   within backoff_within_m of where the gate   back_off
search            was last seen whole, and it is not now
back_off          seen whole again, backoff_to_m from where   navigate
                  it was, or backoff_max_s                    or hold
hold              a fresh detection of a gate                 navigate
hold              no gate for search_after_s                  search
search            a fresh detection of a gate                 navigate
search            no gate for search_timeout_s                land
traverse          traverse_distance_m flown (estimate)        turn
turn              turn_deg (+ the gate's yaw, align_turn)     navigate
                  turned (estimate)
land              below the cut height                        landed
================  ==========================================  ============

navigate: the IBVS body velocities and yaw rate, its vertical speed
integrated into the absolute height setpoint. hold: zero velocity at the
current height. search: turn in place, sweeping both ways (first towards
the side a gate is expected on: ``_search_side``), for at most
search_timeout_s. back_off: fly away from where the gate was last seen whole (the
way the drone came), facing it: too close, no yaw brings its corners back. Seen
"whole": four corners that keep the gate's known width (``Ibvs.width_error``);
four that break it (part of the gate beyond the crop, placed inside by the
network) give no sideways command, and farther away the drone first turns to
where it last saw the gate whole (``face_fix_within_deg``). With fewer corners
than the full law needs the IBVS gives its reduced command (``Ibvs._partial``),
never taken for a standoff. traverse and turn are the paper's open-loop "move
forward 1.0 m, then turn 180 deg", measured on the estimate (ours: traverse_distance_m from our standoff, and with
align_turn the turn adds the passed gate's yaw as its edges showed it at the
standoff). An invalid estimate (the SITL's estimator judges it on its own
evidence: flow, ToF, covariance) lands at once, the land reason saying why.

``build_gate_mission`` is its factory for ``mission.kind: gates``
(``mission/registry.py``); the flight log gets what it saw and decided each
tick (``VISION_LOG_COLUMNS``), the summary its landing reason, traversals and
turn corrections.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from gatenav.mission.config import MissionConfig
from gatenav.control.ibvs import Ibvs, IbvsCommand
from gatenav.hal.aideck.gate_link import GateLinkReader
from gatenav.hal.aideck.gate_protocol import GateDetection
from gatenav.hal.config_base import ConfigError
from gatenav.hal.types import HoverSetpoint, Setpoint, StateEstimate, StopSetpoint

from .base import VISION_LOG_COLUMNS
from .phases import PhaseMachine

if TYPE_CHECKING:
    from gatenav.config import GatenavConfig
    from gatenav.hal.interfaces import Hal

TRANSITIONS = (
    ("*", "estimate invalid (estimate lost: <why>)", "land"),
    ("*", "link lost", "land"),
    ("*", "mission time or battery low, at the next standoff", "land"),
    ("preflight", "estimate valid", "takeoff"),
    ("takeoff", "at height", "navigate"),
    ("navigate", "ibvs error < ibvs_done_px", "traverse"),
    ("navigate", "detection stale", "hold"),
    ("navigate", "too close to the gate, seen in part", "back_off"),
    ("hold", "too close to the gate", "back_off"),
    ("search", "too close to the gate", "back_off"),
    ("back_off", "seen whole, far enough or backoff_max_s, a fresh gate", "navigate"),
    ("back_off", "far enough or backoff_max_s, no gate", "hold"),
    ("hold", "fresh gate", "navigate"),
    ("hold", "no gate for search_after_s", "search"),
    ("search", "fresh gate", "navigate"),
    ("search", "no gate for search_timeout_s (no gate found)", "land"),
    ("traverse", "distance flown", "turn"),
    ("turn", "angle turned", "navigate"),
    ("land", "below cut height", "landed"),
)


# two gate positions (from standoffs) closer than this are the same gate
_GATE_MERGE_M = 1.0


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


@dataclass
class GateTick:
    """What the mission saw and decided in one tick (for the flight log)."""

    ibvs: IbvsCommand | None = None
    detection_age_s: float = math.inf
    n_visible: int = 0


class GateMission(PhaseMachine):
    log_columns = VISION_LOG_COLUMNS
    flies_gates = True

    def __init__(self, cfg: MissionConfig, ibvs: Ibvs, link: GateLinkReader, battery_low=None) -> None:
        super().__init__(cfg)
        self.g = cfg.gates
        self.ibvs = ibvs
        self.link = link
        self.battery_low = battery_low or (lambda: False)
        self.traversals = 0  # open-loop passes started (the judge counts real gate passages)
        self.tick = GateTick()
        self._airborne_since: float | None = None
        self._last_gate_t = -math.inf
        self._seen_seq: int | None = None
        self._cmd = None  # the IBVS command of the last detection, held until the next one
        self._start_xy = (0.0, 0.0)
        self._turned = 0.0
        self._yaw_prev = 0.0
        self._turn_target = cfg.gates.turn_deg  # signed, deg: this gate's turn (see _turn_for)
        self.turn_corrections_deg: list[float] = []  # per traversal, for the flight report
        self._link_bytes = 0
        self._link_heard_t = 0.0
        self._land_pending: tuple[str, float] | None = None
        self._last_side = 0.0
        # where each gate passed was, in the estimate's frame (its centre from the standoff), for the
        # search's side; the last one is the gate just passed
        self.gates_seen_xy: list[tuple[float, float]] = []
        self._search_legs: list[float] = []  # the search's sweep targets left (deg from its start, signed)
        self._search_turned = 0.0
        # the centre (x, y, estimate frame) of the gate the drone is servoing on, where a detection last
        # showed it whole; forgotten once the drone flies through it
        self.gate_fix_xy: tuple[float, float] | None = None

    # ------------------------------------------------------------------ what the runner asks
    def log_values(self) -> tuple[float, ...]:
        tick = self.tick
        c = tick.ibvs
        cmd = (c.error_px, c.vx, c.vy, c.vz, c.yaw_rate_dps) if c is not None else (math.nan,) * 5
        fix = self.gate_fix_xy if self.gate_fix_xy is not None else (math.nan, math.nan)
        return (tick.detection_age_s, float(tick.n_visible), *cmd, *fix)

    def summary_fields(self, summary: dict, report: dict) -> dict:
        gap8 = report.get("gap8") or {}
        return {
            "detector": gap8.get("detector"),
            "land_reason": self.land_reason,
            "traversals": self.traversals,
            "turn_corrections_deg": self.turn_corrections_deg,
            # gate passages need a ground-truth judge (the SITL's); on hardware the success is unknown here
            "mission_success": self.success(summary) if report.get("judge") is not None else None,
        }

    # the landings the mission plans; the others (estimate lost, link lost, no gate found) end it early
    PLANNED_LANDINGS = ("mission time", "battery low")

    def success(self, summary: dict) -> bool:
        """A flight flown to its end: landed on its own at a planned landing (mission time or battery
        low: not an estimate or link loss, not "no gate found"), no crash and no collision, and at least
        mission.gates.success_min_passages gate passages (the judge's)."""
        return bool(
            self.outcome == "landed" and self.land_reason in self.PLANNED_LANDINGS
            and not summary["crashed"] and summary.get("collisions", 0) == 0
            and summary.get("gates_passed", 0) >= self.g.success_min_passages
        )

    def latest_detection(self) -> GateDetection | None:
        return self.link.latest

    # ------------------------------------------------------------------ helpers
    def _fresh_gate(self, t: float):
        """The latest detection if it is new this tick... or recent, with a gate in it."""
        d = self.link.latest
        if d is None:
            return None
        age = self.link.age_s()
        self.tick.detection_age_s = age
        if age > self.g.detection_stale_s:
            return None
        if d.confidence < self.g.min_confidence or not any(d.visible):
            return None
        return d

    def _turn_for(self, d) -> float:
        """The turn after this gate (signed deg): turn_deg, plus with align_turn the gate's yaw as the
        standoff view measures it, so the drone ends facing back along the gate's axis instead of
        along the diagonal it came in on (from 45 deg the 8 px standoff leaves it ~20 deg off)."""
        g = self.g
        psi = self.ibvs.gate_yaw_rad(d.corners_px, d.visible) if g.align_turn else None
        corr = 0.0 if psi is None else max(-g.align_max_deg, min(g.align_max_deg, math.degrees(psi)))
        self.turn_corrections_deg.append(round(corr, 2))
        return g.turn_deg + corr

    def _remember_gate(self, est: StateEstimate) -> None:
        """At a standoff: the gate's centre is desired_distance_m ahead; a new one joins gates_seen_xy
        (one within merge distance moves to its end, the gate just passed)."""
        yaw = est.attitude[2]
        dist = self.ibvs.cfg.desired_distance_m
        xy = (est.position[0] + dist * math.cos(yaw), est.position[1] + dist * math.sin(yaw))
        self.gates_seen_xy = [p for p in self.gates_seen_xy if math.dist(p, xy) > _GATE_MERGE_M] + [xy]

    def _search_side(self, est: StateEstimate) -> float:
        """+1 (counter-clockwise) or -1: towards the nearest gate passed before the last one, where the
        mission has passed one (in a circuit the next gate is one already flown through); else the side
        the gate was last seen on; else counter-clockwise (the old, one-way search)."""
        x, y = est.position[0], est.position[1]
        others = [p for p in self.gates_seen_xy[:-1] if math.dist(p, (x, y)) > _GATE_MERGE_M]
        if others:
            gx, gy = min(others, key=lambda p: math.dist(p, (x, y)))
            bearing = _wrap_deg(math.degrees(math.atan2(gy - y, gx - x) - est.attitude[2]))
            return 1.0 if bearing >= 0 else -1.0
        return self._last_side if self._last_side != 0.0 else 1.0

    def _start_search(self, t: float, est: StateEstimate) -> None:
        """Sweep both ways from the heading the search starts on: search_sweep_deg to the expected side
        (``_search_side``), back past the start as far the other way, then +-180 deg (every bearing),
        and so on, until a gate comes in view or search_timeout_s ends it."""
        g = self.g
        side = self._search_side(est)
        a = min(180.0, g.search_sweep_deg)
        self._search_legs = [side * a, -side * a] + [side * 180.0, -side * 180.0] * 50
        self._search_turned = 0.0
        self._yaw_prev = math.degrees(est.attitude[2])
        self._enter("search", t)

    def _search_rate(self, est: StateEstimate) -> float:
        yaw = math.degrees(est.attitude[2])
        self._search_turned += _wrap_deg(yaw - self._yaw_prev)
        self._yaw_prev = yaw
        while self._search_legs and math.copysign(1.0, self._search_legs[0]) * (
                self._search_legs[0] - self._search_turned) <= 0.5:
            self._search_legs.pop(0)
        if not self._search_legs:
            return self.g.search_yaw_rate_dps
        return math.copysign(self.g.search_yaw_rate_dps, self._search_legs[0] - self._search_turned)

    def _fix_gate(self, d, est: StateEstimate) -> None:
        """Where the gate of this whole detection stands (the middle of its vertical edges, at the
        depths their lengths give), in the estimate's frame."""
        c = self.ibvs.gate_centre_body(d.corners_px, d.visible)
        if c is None:
            return
        x, y, yaw = est.position[0], est.position[1], est.attitude[2]
        cy, sy = math.cos(yaw), math.sin(yaw)
        self.gate_fix_xy = (x + cy * c[0] - sy * c[1], y + sy * c[0] + cy * c[1])

    def _too_close(self, est: StateEstimate) -> bool:
        f = self.gate_fix_xy
        return f is not None and math.dist(f, (est.position[0], est.position[1])) < self.g.backoff_within_m

    def _face_fix_rate(self, est: StateEstimate) -> tuple[float, float]:
        """(bearing of the gate's fix off the heading, deg; the yaw rate that turns to it, deg/s)."""
        fx, fy = self.gate_fix_xy
        bearing = _wrap_deg(math.degrees(math.atan2(fy - est.position[1], fx - est.position[0]) - est.attitude[2]))
        rate = max(-self.g.search_yaw_rate_dps, min(self.g.search_yaw_rate_dps, 2.0 * bearing))
        return bearing, rate

    def _update_cmd(self, d, est: StateEstimate) -> None:
        """One IBVS update per detection, held between them; a whole view with the gate's width
        fixes where the gate stands."""
        if d.seq == self._seen_seq:
            return
        self._seen_seq = d.seq
        self._cmd = self.ibvs.command(d.corners_px, d.visible)
        if self._whole(self._cmd):
            self._fix_gate(d, est)

    @staticmethod
    def _whole(cmd: IbvsCommand | None) -> bool:
        return cmd is not None and cmd.n_corners == 4 and not (cmd.partial or cmd.inconsistent)

    def _back_off(self, t: float, est: StateEstimate, d) -> Setpoint:
        """Away from the gate's fix at backoff_speed_mps (body frame), turning to face it; done when
        the gate is seen whole again (four corners with its width), at backoff_to_m from the fix, or
        after backoff_max_s."""
        g = self.g
        if d is not None:
            self._update_cmd(d, est)
        fx, fy = self.gate_fix_xy
        x, y, yaw = est.position[0], est.position[1], est.attitude[2]
        dist = math.hypot(x - fx, y - fy)
        seen_whole = d is not None and self._whole(self._cmd)
        if seen_whole or dist >= g.backoff_to_m or t - self.phase.start > g.backoff_max_s:
            if not seen_whole:
                self.ibvs.reset()
            self._enter("navigate" if d is not None else "hold", t)
            return self._hover(t)
        ax, ay = (x - fx) / max(dist, 1e-6), (y - fy) / max(dist, 1e-6)  # away from the gate, world frame
        cy, sy = math.cos(yaw), math.sin(yaw)
        vx, vy = g.backoff_speed_mps * (cy * ax + sy * ay), g.backoff_speed_mps * (-sy * ax + cy * ay)
        return self._hover(t, vx, vy, self._face_fix_rate(est)[1])

    def _hover(self, t: float, vx=0.0, vy=0.0, yaw_rate=0.0) -> HoverSetpoint:
        return HoverSetpoint(vx, vy, yaw_rate, self._z_sp, t)

    # ------------------------------------------------------------------ the machine
    def step(self, t: float, est: StateEstimate, dt: float) -> Setpoint | None:
        g = self.g
        self.tick = GateTick()
        if self.done:
            return StopSetpoint(t)
        self.link.poll()
        if self.link.bytes_read != self._link_bytes:
            self._link_bytes = self.link.bytes_read
            self._link_heard_t = t
        ph = self.phase.name
        airborne = ph not in ("preflight", "land")

        if ph == "preflight":
            sp = self._preflight(t, est)
            if self.phase.name == "preflight" or self.done:
                return sp
            self._link_heard_t = t
            ph = "takeoff"

        if airborne:
            if self._land_if_lost(t, est):
                pass  # landing now; the land reason says what the estimator lost
            elif t - self._link_heard_t > g.link_lost_s:
                self._land(t, "link lost")
            elif self._land_pending is None:
                if self._airborne_since is not None and t - self._airborne_since > g.duration_s:
                    self._land_pending = ("mission time", t)
                elif self.battery_low():
                    self._land_pending = ("battery low", t)
            if self._land_pending is not None and self.phase.name != "land":
                why, since = self._land_pending
                # a planned landing waits for the next standoff in front of a gate (below), so the
                # drone never comes down on a gate it is flying through; but not for ever
                if ph in ("hold", "search", "takeoff") or t - since > g.land_defer_max_s:
                    self._land(t, why)
            ph = self.phase.name

        d = self._fresh_gate(t)
        if d is not None:
            self._last_gate_t = t
            self.tick.n_visible = sum(d.visible)
            us = [u for (u, _v), vis in zip(d.corners_px, d.visible) if vis]
            off = sum(us) / len(us) - 0.5 * (d.image_size[0] - 1)
            # the side the gate was last seen on, where it was well off centre (+1 left, -1 right)
            self._last_side = 1.0 if off < -g.search_side_px else -1.0 if off > g.search_side_px else 0.0

        if ph == "takeoff":
            sp = self._takeoff(t, est)
            if sp is not None:
                return sp
            self._airborne_since = self.phase.start
            self._enter("navigate", t)
            ph = "navigate"

        if ph in ("hold", "search") and self._too_close(est):
            self._enter("back_off", t)
            ph = "back_off"

        if ph == "navigate":
            if d is None:
                self._enter("hold", t)
                return self._hover(t)
            self._update_cmd(d, est)
            cmd = self._cmd
            self.tick.ibvs = cmd
            if (cmd is None or cmd.partial or cmd.inconsistent) and self._too_close(est):
                self._enter("back_off", t)
                return self._back_off(t, est, d)
            if cmd is not None and cmd.inconsistent and self.gate_fix_xy is not None:
                # part of the gate out of view: the corners cannot say where; turn to where it stood
                # when last seen whole, and go on with the law once facing it
                bearing, rate = self._face_fix_rate(est)
                if abs(bearing) > g.face_fix_within_deg:
                    return self._hover(t, yaw_rate=rate)
            if cmd is None:
                # too few corners for the law: turn toward the ones in view until more come in
                us = [u for (u, _v), vis in zip(d.corners_px, d.visible) if vis]
                cx = 0.5 * (d.image_size[0] - 1)
                rate = -g.recentre_gain_dps_per_px * (sum(us) / len(us) - cx) if us else 0.0
                rate = max(-g.search_yaw_rate_dps, min(g.search_yaw_rate_dps, rate))
                return self._hover(t, yaw_rate=rate)
            standoff = cmd.error_px < g.ibvs_done_px and not (cmd.partial or cmd.inconsistent)
            if standoff and self._land_pending is not None:
                self._land(t, self._land_pending[0])  # at the standoff: clear of every gate
                return self._hover(t)
            if standoff:
                self._remember_gate(est)
                self._turn_target = self._turn_for(d)
                self._start_xy = (est.position[0], est.position[1])
                self.gate_fix_xy = None  # flown through next: no longer the gate to keep in view
                self.traversals += 1
                self._enter("traverse", t)
                return self._hover(t, vx=g.traverse_speed_mps)
            self._z_sp = min(g.max_height_m, max(g.min_height_m, self._z_sp + cmd.vz * dt))
            return self._hover(t, cmd.vx, cmd.vy, cmd.yaw_rate_dps)

        if ph == "hold":
            if d is not None:
                self.ibvs.reset()
                self._enter("navigate", t)
                return self._hover(t)
            if t - max(self._last_gate_t, self.phase.start) > g.search_after_s:
                self._start_search(t, est)
            return self._hover(t)

        if ph == "search":
            if d is not None:
                self.ibvs.reset()
                self._enter("navigate", t)
                return self._hover(t)
            if t - self.phase.start > g.search_timeout_s:  # turned round and round: nothing to fly to
                self._land(t, "no gate found")
                return self._hover(t)
            return self._hover(t, yaw_rate=self._search_rate(est))

        if ph == "back_off":
            return self._back_off(t, est, d)

        if ph == "traverse":
            dx = est.position[0] - self._start_xy[0]
            dy = est.position[1] - self._start_xy[1]
            if math.hypot(dx, dy) >= g.traverse_distance_m:
                self._turned = 0.0
                self._yaw_prev = math.degrees(est.attitude[2])
                self._enter("turn", t)
                return self._hover(t)
            return self._hover(t, vx=g.traverse_speed_mps)

        if ph == "turn":
            yaw = math.degrees(est.attitude[2])
            step = _wrap_deg(yaw - self._yaw_prev)
            self._turned += step
            self._yaw_prev = yaw
            sign = math.copysign(1.0, self._turn_target)
            remaining = abs(self._turn_target) - sign * self._turned
            if remaining <= 0.5:
                self.ibvs.reset()
                self._seen_seq = None
                self._cmd = None
                self._enter("navigate", t)
                return self._hover(t)
            # slow down over the last 15 deg, so the turn ends on its angle: 15 deg before where the yaw
            # would come to rest, for the vehicle goes on turning after the command drops (the yaw-rate
            # loop's lag: from 90 deg/s it coasted ~12 deg past the angle); 10 deg/s at least, so it ends
            coast = max(0.0, sign * step / dt) * g.turn_coast_s if dt > 0 else 0.0
            rate = min(g.turn_rate_dps, max(10.0, (remaining - coast) * 6.0))
            return self._hover(t, yaw_rate=math.copysign(rate, self._turn_target))

        if ph == "land":
            return self._landing(t, est, dt)
        return StopSetpoint(t)  # pragma: no cover


def build_gate_mission(config: GatenavConfig, hal: Hal) -> GateMission:
    """``mission.kind: gates``: the IBVS of ``control.*``, the detections off the HAL's AI-deck UART,
    and the battery's low flag where the HAL has a battery."""
    if hal.aideck_uart is None:
        raise ConfigError(f"mission.kind: gates needs the AI-deck UART, which backend {config.backend!r} does not have")
    try:
        ibvs = Ibvs(config.control.ibvs, config.control.camera)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    battery = hal.battery
    low = (lambda: battery.read().low) if battery is not None else None
    return GateMission(config.mission, ibvs, GateLinkReader(hal.aideck_uart, hal.clock.now), battery_low=low)
