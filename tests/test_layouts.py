"""The gate mission on layouts it was not tuned for (issue 12): offset_gates and gate_track.

The lock: after the turn on offset_gates the gate's corners left the crop and came back farther than
max_jump_px from where they were last seen; the IBVS kept their old positions and rejected them for
ever, and with two corners it gave no command while the recentring saw the gate centred.
"""

from __future__ import annotations

import csv
import math
from types import SimpleNamespace

import numpy as np
import pytest

from gatenav.config import load_config
from gatenav.control.config import FlightCameraConfig, IbvsConfig
from gatenav.control.ibvs import Ibvs, desired_features
from gatenav.mission.config import MissionConfig
from gatenav.mission.gate_mission import GateMission
from gatenav.mission.runner import run_mission
from gatenav.sitl.world.loading import load_world

ORACLE = {
    "mission.kind": "gates",
    "sitl.sensors.camera.enabled": True,
    "sitl.sensors.camera.render": False,  # the oracle does not look at pixels
    "sitl.gap8.detector": "oracle",
}


def _bearing_deg(frm, to, heading_deg: float) -> float:
    b = math.degrees(math.atan2(to[1] - frm[1], to[0] - frm[0])) - heading_deg
    return (b + 180.0) % 360.0 - 180.0


def test_the_new_layouts_load_and_start_in_front_of_gate_a():
    for name in ("offset_gates", "gate_track"):
        w = load_world(name)
        a = w.gate("gate_a")
        # the sitl.start defaults, (0, 0) facing +x: gate_a 1.5 m ahead, well inside the ~51 deg crop
        assert math.dist((0.0, 0.0), a.position_m) < 2.0
        assert abs(_bearing_deg((0.0, 0.0), a.position_m, 0.0)) < 10.0
    b = load_world("offset_gates").gate("gate_b")
    assert 0.8 <= abs(b.position_m[1]) <= 1.0 and 15.0 <= abs(b.yaw_deg - 180.0) <= 20.0


def test_gate_track_each_turn_faces_the_next_gate_and_not_the_one_before():
    gates = load_world("gate_track").gates
    assert len(gates) in (3, 4)
    for prev, g, nxt in zip(gates, gates[1:], gates[2:]):
        after_turn = g.yaw_deg + 180.0  # the mission passes along yaw_deg and turns 180 deg
        assert abs(_bearing_deg(g.position_m, nxt.position_m, after_turn)) < 5.0
        # the gate before stays outside the crop's half view (~25.6 deg) plus its own half width
        assert abs(_bearing_deg(g.position_m, prev.position_m, after_turn)) > 32.0


def test_a_corner_that_left_the_crop_is_taken_again_where_it_comes_back():
    cam, cfg = FlightCameraConfig(), IbvsConfig()
    ib = Ibvs(cfg, cam)
    p = desired_features(cam, cfg) + np.array([50.0, 0.0])  # the gate right of centre
    assert ib.command(p, np.ones(4, bool)).n_corners == 4
    # the right edge (BR, TR) leaves the crop while the drone turns ...
    ib.command(p, np.array([True, True, False, False]))
    # ... and comes back 80 px from where it was last seen (the drone moved meanwhile)
    back = p.copy()
    back[2:] -= np.array([80.0, 0.0])
    back[:2] -= np.array([10.0, 0.0])
    for _ in range(5):
        c = ib.command(back, np.ones(4, bool))
        assert c.n_corners == 4 and not c.partial  # not rejected as outliers (it was, for ever)


def test_a_corner_rejected_again_and_again_is_taken_after_outlier_reset_after():
    cam, cfg = FlightCameraConfig(), IbvsConfig()
    ib = Ibvs(cfg, cam)
    p = desired_features(cam, cfg)
    ib.command(p, np.ones(4, bool))
    moved = p.copy()
    moved[0] += 90.0
    seen = [ib.command(moved, np.ones(4, bool)).n_corners for _ in range(cfg.outlier_reset_after + 2)]
    assert seen[: cfg.outlier_reset_after - 1] == [3] * (cfg.outlier_reset_after - 1)
    assert seen[-1] == 4 and ib.outliers == cfg.outlier_reset_after - 1


def test_two_corners_steer_towards_the_rest_of_the_gate():
    cam, cfg = FlightCameraConfig(), IbvsConfig()
    ib = Ibvs(cfg, cam)
    p = desired_features(cam, cfg)
    # the gate's left edge (TL, BL) at the image centre, its right edge out of view on the right: the
    # gate is to the right. The old law gave no command and the recentring held this view still
    p = p + np.array([79.5 - p[0, 0], 0.0])
    c = ib.command(p, np.array([True, True, False, False]))
    assert c is not None and c.partial and c.n_corners == 2 and c.vy == 0.0
    assert c.yaw_rate_dps < -5.0  # clockwise: towards the side the gate extends to


def _mission(**gates) -> GateMission:
    cfg = MissionConfig(kind="gates", gates=gates)
    return GateMission(cfg, Ibvs(IbvsConfig(), FlightCameraConfig()), link=None)


def _est(x, y, yaw_deg):
    return SimpleNamespace(position=(x, y, 1.0), attitude=(0.0, 0.0, math.radians(yaw_deg)))


def test_search_starts_towards_the_gate_passed_before_and_sweeps_both_ways():
    m = _mission(search_sweep_deg=90.0)
    # offset_gates after gate_b: gate_a (passed first) lies ~29 deg to the right of the heading
    m.gates_seen_xy = [(1.5, 0.0), (-2.5, 0.9)]
    est = _est(-2.8, 0.8, 18.0)
    assert m._search_side(est) == -1.0
    m._start_search(0.0, est)
    yaw, rates = 18.0, []
    for _ in range(2000):  # 20 s at 100 Hz, the yaw following the rate exactly
        r = m._search_rate(_est(-2.8, 0.8, yaw))
        rates.append(r)
        yaw += r * 0.01
    turned = np.cumsum(rates) * 0.01
    assert rates[0] < 0  # clockwise first: towards gate_a
    # back past the start as far the other way, then round to 180 deg on the expected side
    assert turned.max() > 85.0 and turned.min() < -175.0
    assert np.argmax(turned) < np.argmin(turned)
    # with no gate passed before, the side the gate was last seen on; with neither, counter-clockwise
    m2 = _mission()
    m2._last_side = -1.0
    assert m2._search_side(_est(0, 0, 0)) == -1.0
    assert _mission()._search_side(_est(0, 0, 0)) == 1.0


def test_mission_success_needs_a_planned_landing_no_collision_and_enough_passages():
    m = _mission(success_min_passages=2)
    m.outcome, m.land_reason = "landed", "mission time"
    ok = {"crashed": False, "collisions": 0, "gates_passed": 2}
    assert m.success(ok)
    assert not m.success({**ok, "gates_passed": 1})  # one gate is not a mission
    assert not m.success({**ok, "collisions": 1})
    m.land_reason = "no gate found"
    assert not m.success(ok)


def test_offset_gates_oracle_does_not_lock_after_the_turn():
    # before issue 12's fix this flight passed gate_a and then hovered after the turn until the end
    cfg = load_config(None, {**ORACLE, "sitl.world": "offset_gates", "seed": 1, "mission.gates.duration_s": 30.0})
    s = run_mission(cfg, out=None)
    assert s["collisions"] == 0 and not s["crashed"], s["backend_report"]["collisions"]
    gates = {p["gate"] for p in s["backend_report"]["judge"]["passages"]}
    assert s["gates_passed"] >= 3 and gates == {"gate_a", "gate_b"}, s["backend_report"]["judge"]
    assert s["outcome"] == "landed" and s["mission_success"] is True


def test_gate_track_oracle_goes_on_from_gate_c_to_gate_d(tmp_path):
    """Each turn used to slow down on its angle alone: the yaw-rate loop lags the command, so the turn
    ended with the vehicle still at ~65 deg/s and it coasted ~12 deg past the heading aimed for. After
    gate_c that put gate_b (6 cm nearer than gate_d, 37 deg to the left of the aimed heading) at the
    crop's edge; the oracle reports the nearest gate with a corner in view, and the mission flew to
    gate_b: a, b, c, b, c, b, ... and gate_d never. Any layout with a gate ~35 deg beside the next one,
    on the turn's side, is hit the same way."""
    log = tmp_path / "flightlog.csv"
    cfg = load_config(None, {**ORACLE, "sitl.world": "gate_track", "mission.gates.duration_s": 50.0})
    s = run_mission(cfg, out=None, log_csv=log)
    assert s["collisions"] == 0 and not s["crashed"]
    forward = [p["gate"] for p in s["backend_report"]["judge"]["passages"] if p["direction"] == "forward"]
    assert forward[:4] == ["gate_a", "gate_b", "gate_c", "gate_d"], s["backend_report"]["judge"]["passages"]
    # and each turn comes to rest where it ended, not ~12 deg past it
    rows = list(csv.DictReader(open(log)))
    ends = [i for i in range(1, len(rows)) if rows[i - 1]["phase"] == "turn" and rows[i]["phase"] != "turn"]
    assert len(ends) >= 3
    for i in ends:
        yaw_end = math.degrees(float(rows[i]["true_yaw"]))
        coast = [(math.degrees(float(r["true_yaw"])) - yaw_end + 180.0) % 360.0 - 180.0 for r in rows[i:i + 40]]
        assert max(map(abs, coast)) < 6.0, (rows[i]["t"], coast)


def _projected_detection(cam: FlightCameraConfig, gate_xy, drone_xy, yaw_deg: float):
    """The true corners of a 0.8 m gate at gate_xy (facing +x, centre 1 m high) seen from a level drone
    1 m high at drone_xy with yaw_deg, as a detection with every corner visible."""
    yaw = math.radians(yaw_deg)
    c, s = math.cos(yaw), math.sin(yaw)
    world = np.array([[gate_xy[0], gate_xy[1] + dy, 1.0 + dz] for dy, dz in
                      ((0.4, 0.4), (0.4, -0.4), (-0.4, -0.4), (-0.4, 0.4))])  # TL, BL, BR, TR
    rel = world - np.array([drone_xy[0], drone_xy[1], 1.0])
    body = np.column_stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]])
    uv = cam.camera_model().project_body(body)
    return SimpleNamespace(corners_px=[tuple(p) for p in uv], visible=[True] * 4)


def test_the_gate_fix_is_where_the_gate_stands():
    m = _mission()
    d = _projected_detection(FlightCameraConfig(), (1.5, 0.2), (-0.3, 0.1), 8.0)
    m._fix_gate(d, _est(-0.3, 0.1, 8.0))
    assert math.dist(m.gate_fix_xy, (1.5, 0.2)) < 0.03, m.gate_fix_xy


def test_too_close_to_see_the_gate_whole_the_drone_backs_away_facing_it():
    # moving gates: a gate carried towards the drone at its standoff left it 0.7 m away and 40 deg off,
    # one or two corners in view; it turned in place there (hold, search, navigate) for 200 s
    m = _mission()
    m.gate_fix_xy = (-2.4, 0.0)
    x, y, yaw = -1.72, 0.27, -138.0
    assert m._too_close(_est(x, y, yaw))
    m._enter("back_off", 0.0)
    t = 0.0
    while m.phase.name == "back_off" and t < 10.0:
        sp = m._back_off(t, _est(x, y, yaw), None)
        if m.phase.name != "back_off":
            break
        c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
        wx, wy = c * sp.vx - s * sp.vy, s * sp.vx + c * sp.vy  # the body velocity in the world frame
        away = np.array([x + 2.4, y]) / math.hypot(x + 2.4, y)
        assert np.dot([wx, wy], away) > 0.99 * m.g.backoff_speed_mps  # straight away from the gate
        x, y, yaw, t = x + wx * 0.01, y + wy * 0.01, yaw + sp.yaw_rate_dps * 0.01, t + 0.01
    assert m.phase.name == "hold" and t < m.g.backoff_max_s  # no detection: hold (then search) from there
    assert math.hypot(x + 2.4, y) == pytest.approx(m.g.backoff_to_m, abs=0.01)
    bearing = math.degrees(math.atan2(-y, -2.4 - x)) - yaw
    assert abs((bearing + 180) % 360 - 180) < 3.0  # facing the gate: its corners in the crop again


def test_back_off_ends_when_the_gate_is_seen_whole_and_only_then():
    m = _mission()
    m.gate_fix_xy = (1.5, 0.2)
    m._enter("back_off", 0.0)
    est = _est(0.5, 0.1, 5.0)
    # the CNN's corners of a gate partly beyond the crop (test_ibvs): four, but not the gate's width
    cut = SimpleNamespace(seq=1, corners_px=[(46.9, 21.0), (47.6, 136.0), (110.7, 130.7), (113.4, 26.3)],
                          visible=[True] * 4)
    sp = m._back_off(0.1, est, cut)
    assert m.phase.name == "back_off" and sp.vx < 0  # still backing away
    whole = _projected_detection(FlightCameraConfig(), (1.5, 0.2), (0.5, 0.1), 5.0)
    whole.seq = 2
    m._back_off(0.2, est, whole)
    assert m.phase.name == "navigate"
    assert math.dist(m.gate_fix_xy, (1.5, 0.2)) < 0.03  # and the whole view fixed the gate again


def test_turning_to_the_gates_fix_takes_the_short_way():
    m = _mission()
    m.gate_fix_xy = (-2.5, 0.0)
    bearing, rate = m._face_fix_rate(_est(-1.4, 0.2, -159.0))
    assert bearing == pytest.approx(-10.7, abs=0.1) and rate < 0  # 10.7 deg to the right: clockwise
    bearing, rate = m._face_fix_rate(_est(-1.4, 0.2, 170.0))
    assert bearing == pytest.approx(20.3, abs=0.1) and rate > 0  # across +-180 deg: 20 deg left, not 340 right
