"""Moving gates (issue 12): the tracks, the world checks, and every part of the SITL following them:
physics bodies (a collision with a moving gate counts), the judge (a passage through a moving gate
counts, one through where it used to be does not), the oracle, the renderer and the render worker.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest
import yaml

from gatenav.config import load_config
from gatenav.hal.camera_model import project_points
from gatenav.mission.runner import run_mission
from gatenav.sitl.judge import GateJudge
from gatenav.sitl.world import WorldError, build_world, gate_geometry, load_world, world_from_dict
from gatenav.sitl.world.layout import place_gate
from gatenav.sitl.world.motion import SMOOTHSTEP_PEAK, WorldMotion, gate_tracks

ROOM = {"size_m": [8.0, 6.0, 3.0]}


def _world(motion: dict | None, position=(1.5, 0.0), yaw=0.0, **extra) -> dict:
    gate = {"name": "g", "position_m": list(position), "yaw_deg": yaw}
    if motion is not None:
        gate["motion"] = motion
    return {"room": ROOM, "gates": [gate], **extra}


SLIDE = {"kind": "path", "hold_within_m": 0.0, "waypoints": [
    {"t_s": 4.0, "position_m": [1.5, 0.0], "yaw_deg": 0.0},
    {"t_s": 10.0, "position_m": [1.5, 1.0], "yaw_deg": 20.0}]}


# ------------------------------------------------------------------ tracks


def test_a_path_passes_its_waypoints_stopping_at_each_within_its_limits():
    spec = world_from_dict(_world(SLIDE))
    tr = gate_tracks(spec)["g"]
    assert tr.pose(0.0) == pytest.approx((1.5, 0.0, 0.0, 1.0))
    assert tr.pose(4.0) == pytest.approx((1.5, 0.0, 0.0, 1.0))
    assert tr.pose(7.0) == pytest.approx((1.5, 0.5, math.radians(10.0), 1.0))  # smoothstep: half way at mid-time
    assert tr.pose(10.0) == pytest.approx((1.5, 1.0, math.radians(20.0), 1.0))
    assert tr.pose(99.0) == pytest.approx((1.5, 1.0, math.radians(20.0), 1.0))  # no loop: the last pose holds
    ts = np.arange(4.0, 10.0, 1e-3)
    ys = np.array([tr.pose(t)[1] for t in ts])
    v = np.diff(ys) / 1e-3
    # stops at both ends; the peak is 1.5x the mean (1 m in 6 s), by finite differences
    assert abs(v[0]) < 1e-3 and abs(v[-1]) < 1e-3
    assert v.max() == pytest.approx(SMOOTHSTEP_PEAK * 1.0 / 6.0, rel=1e-3)


def test_a_looping_path_repeats_and_must_end_where_it_starts():
    loop = {"kind": "path", "loop": True, "waypoints": [
        {"t_s": 5.0, "position_m": [1.5, 0.5]}, {"t_s": 10.0, "position_m": [1.5, 0.0]}]}
    tr = gate_tracks(world_from_dict(_world(loop)))["g"]
    assert tr.period == 10.0
    for t in (1.3, 5.0, 7.7):
        assert tr.pose(t) == pytest.approx(tr.pose(t + 30.0))
    bad = {**loop, "waypoints": loop["waypoints"][:1]}
    with pytest.raises(WorldError, match=r"gates\.0\.motion\.loop: a looping path must end where the gate starts"):
        world_from_dict(_world(bad))


def test_a_gate_on_legs_is_lifted_never_sunk_and_a_path_may_change_its_height():
    walk = {"kind": "random_walk", "up_m": 0.3, "hold_s": [1.0, 2.0], "start_s": 0.0, "seed": 2}
    on_legs = gate_tracks(world_from_dict(_world(walk)))["g"]
    z = np.array([on_legs.pose(t)[3] for t in np.arange(0.0, 200.0, 0.05)])
    assert z.min() >= 1.0 - 1e-12 and z.max() > 1.2 and z.max() <= 1.3 + 1e-12
    floating = {"room": ROOM, "gates": [{"name": "g", "position_m": [1.5, 0.0], "legs": False, "motion": walk}]}
    held = gate_tracks(world_from_dict(floating))["g"]  # built once (rebuilt for each sample the test took 48 s)
    z = np.array([held.pose(t)[3] for t in np.arange(0.0, 200.0, 0.05)])
    assert z.min() < 0.85 and z.max() > 1.15  # held up by hand: down as well as up
    lift = {"kind": "path", "waypoints": [{"t_s": 4.0, "position_m": [1.5, 0.0], "height_m": 1.4}]}
    assert gate_tracks(world_from_dict(_world(lift)))["g"].pose(4.0)[3] == pytest.approx(1.4)


@pytest.mark.parametrize("motion, match", [
    ({"kind": "path", "waypoints": [{"t_s": 1.0, "position_m": [1.5, 2.0]}]},
     r"gates\.0\.motion\.waypoints\.0\.t_s: .*peak speed of 3\.00 m/s, over max_speed_mps 0\.5"),
    ({"kind": "path", "waypoints": [{"t_s": 2.0, "position_m": [1.5, 0.0], "yaw_deg": 90}]},
     r"gates\.0\.motion\.waypoints\.0\.t_s: .*peak yaw rate of 67\.5 deg/s"),
    ({"kind": "path", "waypoints": [{"t_s": 9.0, "position_m": [1.5, 2.9]}]},
     r"gates\.0\.motion\.waypoints\.0\.position_m: .*outside the room"),
    ({"kind": "random_walk", "across_m": 2.9},
     r"gates\.0\.motion: along_m 0\.3 / across_m 2\.9 let the gate's frame leave the room"),
    ({"kind": "path", "waypoints": [{"t_s": 9.0, "position_m": [1.5, 0.0], "height_m": 0.8}]},
     r"gates\.0\.motion\.waypoints\.0\.height_m: 0\.8 m puts the gate's feet below the floor"),
    ({"kind": "random_walk", "up_m": 1.7}, r"gates\.0\.motion\.up_m: 1\.7 m lifts the gate's top above the ceiling"),
    ({"kind": "random_walk", "hold_s": [3.0, 1.0]}, r"gates\.0\.motion\.random_walk\.hold_s: expected 0 < low <= high"),
    ({"kind": "teleport"}, r"gates\.0\.motion"),
])
def test_a_bad_motion_is_one_line_naming_the_field(motion, match):
    with pytest.raises(WorldError, match=match):
        world_from_dict(_world(motion), "w.yaml")


def test_a_random_walk_stays_in_its_bounds_and_limits_and_each_flight_seed_draws_its_own():
    walk = {"kind": "random_walk", "along_m": 0.3, "across_m": 0.5, "yaw_deg": 20, "max_speed_mps": 0.3,
            "max_yaw_rate_dps": 20, "hold_s": [1.0, 3.0], "start_s": 5.0}
    spec = world_from_dict(_world(walk, yaw=30.0))
    tr = gate_tracks(spec, flight_seed=0)["g"]
    ts = np.arange(0.0, 300.0, 0.01)
    poses = np.array([tr.pose(t) for t in ts])
    assert np.all(poses[ts < 5.0] == poses[0])  # still until start_s
    n = np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    rel = poses[:, :2] - [1.5, 0.0]
    along, across = rel @ n, rel @ np.array([n[1], -n[0]])
    assert np.abs(along).max() <= 0.3 + 1e-9 and np.abs(across).max() <= 0.5 + 1e-9
    assert np.abs(np.degrees(poses[:, 2]) - 30.0).max() <= 20.0 + 1e-9
    assert np.abs(across).max() > 0.3  # it does walk
    speed = np.hypot(*np.diff(poses[:, :2], axis=0).T) / 0.01
    yaw_rate = np.degrees(np.abs(np.diff(poses[:, 2]))) / 0.01
    assert speed.max() <= 0.3 * 1.001 and yaw_rate.max() <= 20.0 * 1.001
    other = gate_tracks(spec, flight_seed=1)["g"]
    assert other.pose(60.0) != tr.pose(60.0)
    assert gate_tracks(spec, flight_seed=0)["g"].pose(60.0) == tr.pose(60.0)
    fixed = world_from_dict(_world({**walk, "seed": 5}))
    assert gate_tracks(fixed, 0)["g"].pose(60.0) == gate_tracks(fixed, 1)["g"].pose(60.0)


def test_the_gate_stands_still_while_the_drone_is_within_hold_within_m():
    spec = world_from_dict(_world({**SLIDE, "hold_within_m": 0.8}))
    gates = [gate_geometry(g) for g in spec.gates]
    m = WorldMotion(spec, gates)
    for k in range(1, 601):  # the drone close to the gate through the start of the slide: nothing moves
        m.update(k * 0.01, (1.2, 0.0, 1.0))
    assert m.current["g"] == pytest.approx((1.5, 0.0, 0.0, 1.0)) and m.held_s["g"] == pytest.approx(6.0)
    for k in range(601, 901):  # the drone gone: the track runs from where it stopped
        m.update(k * 0.01, (-2.0, 0.0, 1.0))
    assert m.tau["g"] == pytest.approx(3.0) and m.current["g"] == pytest.approx((1.5, 0.0, 0.0, 1.0))
    for k in range(901, 1401):
        m.update(k * 0.01, (-2.0, 0.0, 1.0))
    assert m.current["g"][1] == pytest.approx(20 / 27, abs=1e-6)  # track time 8 of 4..10: u = 2/3, 3u^2 - 2u^3


# ------------------------------------------------------------------ judge, oracle


def _walk_judge(m: WorldMotion, judge: GateJudge, path, t0: float, t1: float, dt: float = 0.002):
    t = t0
    while t <= t1 + 1e-9:
        m.update(t, path(t))
        judge.update(t, path(t))
        t += dt


def test_a_passage_through_a_moved_gate_counts_and_one_where_it_used_to_be_does_not():
    spec = world_from_dict(_world(SLIDE))
    gates = [gate_geometry(g) for g in spec.gates]
    # after the slide the gate stands at y = 1.0: crossing x = 1.5 at y = 0 (its old opening) is a miss
    m = WorldMotion(spec, gates)
    judge = GateJudge(gates, m)
    _walk_judge(m, judge, lambda t: (1.5 + 0.5 * (t - 12.0), 0.0, 1.0), 11.0, 13.0)
    assert judge.passages == [] and judge.misses == 1
    # and through its new opening it is a passage (the gate yawed 20 deg: the crossing is on its plane)
    m = WorldMotion(spec, gates)
    judge = GateJudge(gates, m)
    _walk_judge(m, judge, lambda t: (1.5 + 0.5 * (t - 12.0), 1.0, 1.0), 11.0, 13.0)
    assert len(judge.passages) == 1 and judge.passages[0].direction == "forward"
    assert judge.passages[0].t == pytest.approx(12.0, abs=0.01)


def test_a_gate_carried_over_a_still_drone_is_a_passage_of_that_drone():
    # the drone hovers at x = 2.0; the gate is carried along +x through it: relative to the gate the
    # drone went from its back to its front, a backward passage
    carry = {"kind": "path", "hold_within_m": 0.0, "waypoints": [{"t_s": 10.0, "position_m": [2.5, 0.0]}]}
    spec = world_from_dict(_world(carry))
    gates = [gate_geometry(g) for g in spec.gates]
    m = WorldMotion(spec, gates)
    judge = GateJudge(gates, m)
    _walk_judge(m, judge, lambda t: (2.0, 0.05, 1.1), 0.0, 12.0, dt=0.01)
    assert [q.direction for q in judge.passages] == ["backward"]
    assert judge.passages[0].offset_m == pytest.approx((-0.05, 0.1), abs=2e-3)


def test_the_oracle_sees_a_moving_gate_where_it_stood_at_capture():
    from gatenav.hal.types import Frame, Pose
    from gatenav.sitl.camera import camera_intrinsics, camera_pose
    from gatenav.sitl.config import CameraConfig, OracleConfig
    from gatenav.sitl.oracle import OracleDetector

    spec = world_from_dict(_world(SLIDE))
    gates = [gate_geometry(g) for g in spec.gates]
    m = WorldMotion(spec, gates)
    cam = CameraConfig()
    oracle = OracleDetector(OracleConfig(noise_px=0.0, miss_rate=0.0, corner_dropout=0.0), cam, gates,
                            np.random.default_rng(0), m)
    t = 0.0
    while t < 8.0:
        t += 0.01
        m.update(t, (-2.0, 0.0, 1.0))
    captured = t
    moved_then = place_gate(gates[0], *m.current["g"])
    while t < 8.1:  # the gate goes on moving between capture and detection
        t += 0.01
        m.update(t, (-2.0, 0.0, 1.0))
    body = ((-1.0, 0.3, 1.0), tuple(p.getQuaternionFromEuler([0, 0, 0])))
    frame = Frame(np.zeros((160, 160), np.uint8), captured, camera_intrinsics(cam), 0, Pose(*body))
    est = oracle.detect(frame)
    cam_pos, R = camera_pose(cam, *body)
    want, _ = project_points(camera_intrinsics(cam), cam_pos, R, moved_then.corners_seen_from(cam_pos))
    assert est.confidence > 0 and np.allclose(est.corners_px, want, atol=1e-9)
    still, _ = project_points(camera_intrinsics(cam), cam_pos, R, gates[0].corners_seen_from(cam_pos))
    assert np.abs(est.corners_px - still).max() > 5.0  # and not where it stood at t = 0


# ------------------------------------------------------------------ physics and pixels


def test_place_gate_moves_every_body_of_the_gate_as_one_rigid_frame():
    spec = load_world("moving_gates")
    c = p.connect(p.DIRECT)
    try:
        bw = build_world(c, spec)
        g = bw.gate("gate_a")
        x, y, yaw, z = 1.2, 0.4, math.radians(-15.0), 1.3
        bw.place_gate("gate_a", x, y, yaw, z)
        moved = place_gate(g, x, y, yaw, z)
        assert moved.centre[2] == pytest.approx(1.3)
        # the opening's corners, ray-cast: each just inside the moved opening is free, just outside hits a bar
        for k, corner in enumerate(moved.inner_corners_world):
            inward = (moved.centre - corner) / np.linalg.norm(moved.centre - corner)
            for off, hit in ((0.02, False), (-0.02, True)):
                pt = corner + off * inward
                a, b = pt - 0.2 * moved.normal, pt + 0.2 * moved.normal
                res = p.rayTest(a.tolist(), b.tolist(), physicsClientId=c)[0]
                assert (res[0] in g.body_ids) == hit, (k, off, res)
    finally:
        p.disconnect(physicsClientId=c)


def test_the_renderer_and_the_render_worker_draw_the_gate_where_it_was_moved():
    from gatenav.sitl.camera import camera_intrinsics, camera_pose
    from gatenav.sitl.camera.tiny import TinyRenderer
    from gatenav.sitl.camera.worker import RenderWorker
    from gatenav.sitl.config import CameraConfig

    spec = load_world("moving_gates")
    cam = CameraConfig()
    intr = camera_intrinsics(cam)
    body = ((-0.5, 0.0, 1.0), tuple(p.getQuaternionFromEuler([0, 0, 0])))
    cam_pos, R = camera_pose(cam, *body)
    pose = (1.6, 0.35, math.radians(12.0), 1.2)  # turned, slid and lifted 0.2 m
    with TinyRenderer(spec) as r:
        g = r.world.gate("gate_a")
        before = r.render(intr, cam_pos, R)
        r.set_gate_poses({"gate_a": pose})
        grey, seg = r.render(intr, cam_pos, R, segmentation=True)
        moved = place_gate(g, *pose)
        uv, _ = project_points(intr, cam_pos, R, moved.corners_seen_from(cam_pos, outer=True))
        mask = np.isin(seg, g.body_ids)
        vs, us = np.nonzero(mask)
        # the gate's pixels span the moved frame's projected outer corners (to a pixel or two: legs below)
        assert abs(us.min() - uv[:, 0].min()) <= 2 and abs(us.max() - uv[:, 0].max()) <= 2
        assert abs(vs.min() - uv[:, 1].min()) <= 2  # the top bar: lifted with the gate
        assert np.abs(grey.astype(int) - before.astype(int)).mean() > 1.0
    with RenderWorker(cam, spec, renderer="tiny") as w:  # the same renderer as the frames above
        w.submit(0, *body, {"gate_a": pose})
        w.submit(1, *body)  # a later frame without poses: the gate stays where it was put
        assert np.array_equal(w.collect(0), grey) and np.array_equal(w.collect(1), grey)


def test_a_gate_carried_into_the_drone_on_the_floor_is_a_collision(tmp_path):
    from gatenav.sitl.simulator import Simulation

    # the gate's right leg (0.425 m right of its centre, right = -y for yaw 0) is carried over the
    # landed drone at the origin
    carry = {"kind": "path", "hold_within_m": 0.0, "max_speed_mps": 0.3,
             "waypoints": [{"t_s": 6.0, "position_m": [0.0, 0.425]}]}
    path = tmp_path / "carry.yaml"
    path.write_text(yaml.safe_dump(_world(carry, position=(0.0, 1.2))))
    sim = Simulation(load_config(None, {"sitl.world": str(path), "sitl.sensors.camera.enabled": False}))
    try:
        sim.run_until(7.0)
        hits = [e for e in sim.collisions if e.data["kind"] == "gate"]
        assert sim.crashed and hits and hits[0].data["name"].startswith("g.leg")
        assert 2.5 < hits[0].timestamp < 6.5
    finally:
        sim.close()


def test_the_moving_gates_world_flies_deterministically_with_its_gates_moving():
    cfg = {"mission.kind": "gates", "sitl.world": "moving_gates", "sitl.gap8.detector": "oracle",
           "sitl.sensors.camera.render": False, "seed": 3, "mission.gates.duration_s": 34.0}
    a = run_mission(load_config(None, cfg), out=None)
    b = run_mission(load_config(None, cfg), out=None)
    ra, rb = a["backend_report"], b["backend_report"]
    assert ra["judge"] == rb["judge"] and ra["gate_motion"] == rb["gate_motion"]
    assert a["collisions"] == 0 and a["gates_passed"] >= 4, ra["judge"]
    track = np.array(ra["gate_motion"]["gate_a"])
    assert np.hypot(track[:, 1] - 1.5, track[:, 2]).max() > 0.1  # gate_a did walk
    later = [q for q in ra["judge"]["passages"] if q["gate"] == "gate_a" and q["t"] > 20.0]
    assert later, ra["judge"]  # and it was passed again after it had moved
