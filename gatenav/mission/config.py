"""The missions' config section (``mission.*``): the scripted flight and the gate-to-gate state machine."""

from __future__ import annotations

from pydantic import Field, field_validator, model_validator

from gatenav.hal.config_base import FieldError
from gatenav.hal.config_base import Section as _Section
from gatenav.hal.config_base import registered

from .registry import mission_kinds


# --------------------------------------------------------------------------- mission


class ScriptSegment(_Section):
    name: str
    duration_s: float = Field(gt=0)
    vx: float = 0.0  # m/s, yaw-aligned body frame
    vy: float = 0.0
    climb_m: float = 0.0  # height change spread over the segment
    yaw_rate_dps: float = 0.0


def _default_script() -> tuple[ScriptSegment, ...]:
    return (
        ScriptSegment(name="hover", duration_s=3.0),
        ScriptSegment(name="forward", duration_s=4.0, vx=0.5),
        ScriptSegment(name="hover", duration_s=1.5),
        ScriptSegment(name="sideways", duration_s=2.0, vy=0.5),
        ScriptSegment(name="hover", duration_s=1.5),
        ScriptSegment(name="up", duration_s=2.0, climb_m=0.3),
        ScriptSegment(name="yaw", duration_s=1.0, yaw_rate_dps=90.0),
        ScriptSegment(name="hover", duration_s=2.0),
    )


class GateMissionConfig(_Section):
    """The paper's gate-to-gate state machine (Sec. IV-B), plus search, failsafes and a time limit."""

    # land after this long in the air (the battery usually ends it first; .inf: only the battery)
    duration_s: float = Field(600.0, gt=0, allow_inf_nan=True)
    ibvs_done_px: float = Field(8.0, gt=0)  # paper: servo until the IBVS error is under 8 px
    # open-loop "move forward, then turn" (paper: 1.0 m from its 0.5 m standoff, i.e. 0.5 m past the
    # gate). Ours: 1.4 m from the 1.1 m standoff, 0.3 m past: after the turn the passed gate's corners
    # stay out of the crop up to 0.27 m off its axis (0.17 m from 0.5 m past), and from 45 deg the drone
    # is up to ~0.3 m off when it turns (docs/ibvs.md, "The two-gate circuit")
    traverse_distance_m: float = Field(1.4, gt=0)
    traverse_speed_mps: float = Field(0.5, gt=0)
    turn_deg: float = Field(180.0, ge=-360, le=360)  # paper; signed (negative: clockwise seen from above)
    # add the passed gate's yaw (measured from its edges at the standoff) to the turn, so the drone
    # ends facing back along the gate's axis; at most align_max_deg. Off: the paper's fixed turn
    align_turn: bool = True
    align_max_deg: float = Field(30.0, ge=0)
    turn_rate_dps: float = Field(90.0, gt=0)
    # the turn slows down for where the yaw would come to rest: this many seconds' worth of the
    # estimate's yaw rate beyond its angle. The yaw-rate loop lags the command: in the SITL a turn
    # slowed on the angle alone ended with the vehicle still at ~65 deg/s and coasted ~12 deg past it
    # (0.18 s of it). 0: slow down on the angle alone
    turn_coast_s: float = Field(0.18, ge=0)
    min_confidence: float = Field(0.5, ge=0, le=1)  # a detection below this is "no gate"
    detection_stale_s: float = Field(0.3, gt=0)  # no detection for this long: hover in place
    search_after_s: float = Field(1.5, gt=0)  # no gate for this long: turn in place to look for one
    search_yaw_rate_dps: float = Field(30.0, gt=0)
    # the search sweeps both ways: this far to the expected side (towards a gate passed before, else the
    # side the gate was last seen on), as far the other way, then +-180 deg (gate_mission._start_search)
    search_sweep_deg: float = Field(90.0, gt=0, le=180)
    # the gate's corners this far (px) off the image centre in its last detection tell the search's side
    search_side_px: float = Field(20.0, ge=0)
    # no gate after this long searching: land ("no gate found"). At 30 deg/s the sweeps (+-90, then to
    # 180 on the expected side) have turned the camera's ~51 deg view past every bearing after ~17 s,
    # the bearings within 115 deg of the start already after 9 s; .inf: search until the battery ends it
    search_timeout_s: float = Field(20.0, gt=0, allow_inf_nan=True)
    # mission_success needs at least this many gate passages (the judge's), a planned landing and no
    # collision (GateMission.success); 2: each gate of the two-gate circuit once
    success_min_passages: int = Field(2, ge=0)
    # too few corners for the IBVS (one in view): yaw toward it at this many deg/s per px off centre
    recentre_gain_dps_per_px: float = Field(0.5, gt=0)
    # Too close to see the gate whole (its 0.8 m opening fills the 160 px crop from 0.83 m, and an
    # off-centre gate leaves it from farther): yawing or hovering cannot bring its corners back, so with
    # the gate seen in part, not at all, or its corners breaking its width (control.ibvs.max_width_error)
    # within backoff_within_m of where the drone last saw it whole, it backs away from there (the way
    # it came), facing it, to backoff_to_m. Moving gates: a gate carried towards a drone at its standoff
    # left it 0.7 m away with one or two corners in view, and it turned there, in and out of hold and
    # search, for 200 s. A standoff sees the gate whole, so it never backs off there
    backoff_within_m: float = Field(1.3, ge=0)  # 0: never back off
    backoff_to_m: float = Field(1.6, gt=0)
    backoff_speed_mps: float = Field(0.3, gt=0)
    backoff_max_s: float = Field(5.0, gt=0)  # then hold and search as before, wherever it is
    # with the gate's corners breaking its width farther away, the drone first turns (in place) to
    # within this of where it last saw the gate whole, then follows the law's approach and yaw
    face_fix_within_deg: float = Field(3.0, gt=0)
    link_lost_s: float = Field(2.0, gt=0)  # no bytes at all from the GAP8 for this long: land
    # a planned landing (mission time, battery) waits for the next standoff in front of a gate, so the
    # drone does not land on a gate it is passing through (it did, on gate_b's bottom bar); at most this
    # long (the battery's low flag leaves ~5 %, ~12 s of hover)
    land_defer_max_s: float = Field(10.0, ge=0)
    min_height_m: float = Field(0.4, gt=0)  # IBVS height commands are kept within these
    max_height_m: float = Field(1.8, gt=0)

    @model_validator(mode="after")
    def _height_band(self) -> "GateMissionConfig":
        # equal bounds are a band of zero width: the IBVS then holds the height it flies at
        if self.max_height_m < self.min_height_m:
            raise FieldError("min_height_m", f"{self.min_height_m} m is above max_height_m ({self.max_height_m} m)")
        if self.backoff_within_m > 0 and self.backoff_to_m <= self.backoff_within_m:
            raise FieldError("backoff_to_m", f"{self.backoff_to_m} m must be beyond backoff_within_m "
                             f"({self.backoff_within_m} m), or the drone would back off again at once")
        return self


class MissionConfig(_Section):
    kind: str = "scripted"  # a kind of the mission registry (gatenav/mission/registry.py)
    control_rate_hz: float = Field(100.0, gt=0)
    takeoff_height_m: float = Field(1.0, gt=0)
    takeoff_speed_mps: float = Field(0.5, gt=0)
    takeoff_settle_s: float = Field(1.0, ge=0)
    land_speed_mps: float = Field(0.3, gt=0)
    script: tuple[ScriptSegment, ...] = Field(default_factory=_default_script)
    gates: GateMissionConfig = GateMissionConfig()
    progress_every_s: float = Field(1.0, gt=0)

    @field_validator("kind")
    @classmethod
    def _registered_kind(cls, kind: str) -> str:
        return registered(kind, mission_kinds(), "mission kind")

    @model_validator(mode="after")
    def _heights_make_sense(self) -> "MissionConfig":
        g = self.gates
        if self.kind == "gates" and not g.min_height_m <= self.takeoff_height_m <= g.max_height_m:
            # the first IBVS command would jump the setpoint into the band
            raise FieldError("takeoff_height_m", f"{self.takeoff_height_m} m is outside the gate mission's height "
                             f"band, gates.min_height_m..max_height_m ({g.min_height_m}..{g.max_height_m} m)")
        if self.kind == "scripted":
            z = self.takeoff_height_m
            for i, seg in enumerate(self.script):
                z += seg.climb_m
                if z <= 0:
                    raise FieldError(f"script.{i}.climb_m", f"{seg.climb_m} m takes the drone to z = {z:.2f} m, "
                                     "into the floor (the climbs add up from takeoff_height_m)")
        return self
