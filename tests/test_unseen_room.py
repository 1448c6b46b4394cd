"""The unseen_room world (issue 12): a room no dataset domain draws from, lit by its own light, and
the built-in experiment that flies the shipped CNN in it for 4 min."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gatenav.config import CameraConfig, load_config
from gatenav.experiment import expand, load_experiment
from gatenav.perception.offline.datasets.domains import (
    SYNTH_LIGHT,
    SYNTH_ROOM_M,
    UNSEEN_LIGHTING,
    _SCALE_M,
    unseen_world,
)
from gatenav.sitl.camera import DEFAULT_LIGHTING, CameraPipeline, HimaxCamera
from gatenav.sitl.camera.himax import world_lighting
from gatenav.sitl.world import gate_geometry, load_world, start_blocked_by

# mean grey level the room's own light must move a frame by, against the same frame under the
# renderer's default light (measured: ~29 levels at the start pose; the lab light is dimmer)
MIN_LIGHT_EFFECT_GREY = 15.0


@pytest.fixture(scope="module")
def room():
    return load_world("unseen_room")


def _families(spec) -> set[str]:
    r = spec.room
    return {r.floor.texture, r.walls.texture, r.ceiling.texture} - {"none"}


def _elevation_deg(direction) -> float:
    x, y, z = direction
    return math.degrees(math.atan2(z, math.hypot(x, y)))


def test_room_is_held_out(room):
    lab, hall = load_world("two_gates"), unseen_world()
    size = room.room.size_m
    assert size != lab.room.size_m and size != hall.room.size_m
    # lower than every synthetic room, the lab and the hall
    assert size[2] < SYNTH_ROOM_M[2][0] and size[2] < lab.room.size_m[2] and size[2] < hall.room.size_m[2]
    fam = _families(room)
    assert fam, "the room's surfaces carry no texture"
    assert not fam & _families(lab), fam & _families(lab)
    assert not fam & _families(hall), fam & _families(hall)
    # the floor's and the walls' pattern scales lie outside the synthetic rooms' ranges for their family
    for surf in (room.room.floor, room.room.walls):
        lo, hi = _SCALE_M[surf.texture]
        assert not lo <= surf.texture_scale_m <= hi, (surf.texture, surf.texture_scale_m)
    # the gate is the lab's gate, carried over
    lab_gate = lab.gate("gate_a")
    for g in room.gates:
        assert g.opening_m == lab_gate.opening_m and g.surface == lab_gate.surface and g.bar_m == lab_gate.bar_m


def test_light_is_its_own(room):
    light = room.light
    assert light is not None
    assert world_lighting(room) not in (DEFAULT_LIGHTING, UNSEEN_LIGHTING)
    el = _elevation_deg(light.direction)
    lo, hi = SYNTH_LIGHT["elevation_deg"]
    assert not lo <= el <= hi, el
    assert abs(el - _elevation_deg(DEFAULT_LIGHTING.direction)) > 10 and abs(el - _elevation_deg(UNSEEN_LIGHTING.direction)) > 10
    assert not SYNTH_LIGHT["ambient"][0] <= light.ambient <= SYNTH_LIGHT["ambient"][1]
    assert light.ambient != DEFAULT_LIGHTING.ambient and light.diffuse != DEFAULT_LIGHTING.diffuse
    # the shadow-map light stays inside the room
    assert light.distance < room.room.size_m[2]


def test_gate_line_off_the_room_axis_and_gates_face_each_other(room):
    a, b = (np.array(room.gate(n).position_m) for n in ("gate_a", "gate_b"))
    d = a - b
    ang = math.degrees(math.atan2(d[1], d[0])) % 90.0
    assert 25.0 <= ang <= 35.0, ang
    assert 3.5 <= np.linalg.norm(d) <= 4.5
    ga, gb = room.gate("gate_a"), room.gate("gate_b")
    assert abs(((ga.yaw_deg - gb.yaw_deg) % 360.0) - 180.0) < 1e-6
    # each gate's passage axis points along the line: passing one, the drone turns 180 deg to the other
    na = gate_geometry(ga).normal[:2]
    assert np.dot(na, d / np.linalg.norm(d)) > 0.999


def test_camera_renders_with_the_worlds_light(room):
    cfg = CameraConfig(render_workers=0)
    pose = ([0.0, 0.0, 1.0], [0.0, 0.0, math.sin(math.radians(15)), math.cos(math.radians(15))])  # yaw 30 deg
    lit = HimaxCamera(cfg, np.random.default_rng(0), room)
    assert lit.lighting == world_lighting(room) != DEFAULT_LIGHTING
    unlit_spec = room.model_copy(update={"light": None})
    unlit = HimaxCamera(cfg, np.random.default_rng(0), unlit_spec)
    assert unlit.lighting == DEFAULT_LIGHTING
    # an explicit light (the dataset generator's scene light) wins over the world's
    forced = HimaxCamera(cfg, np.random.default_rng(0), room, lighting=DEFAULT_LIGHTING)
    with lit.make_renderer() as r1, unlit.make_renderer() as r2, forced.make_renderer() as r3:
        a = lit.render_raw(r1, *pose).astype(float)
        b = unlit.render_raw(r2, *pose).astype(float)
        c = forced.render_raw(r3, *pose).astype(float)
    assert a.mean() - b.mean() > MIN_LIGHT_EFFECT_GREY, (a.mean(), b.mean())
    assert np.array_equal(b, c)
    # the flight's camera (the pipeline builds HimaxCamera without a light) takes the world's
    pipe = CameraPipeline(CameraConfig(render_workers=0, render=False), np.random.default_rng(0), room)
    try:
        assert pipe.camera.lighting == world_lighting(room)
    finally:
        pipe.close()


def test_builtin_experiment_expands_to_five_cnn_flights(room):
    exp = load_experiment("unseen-room")
    flights = expand(exp)
    assert len(flights) == 5
    assert sorted(f.seed for f in flights) == [0, 1, 2, 3, 4]
    assert len({f.config_hash for f in flights}) == 5
    cfg = load_config(exp.config, flights[0].overrides)
    assert cfg.sitl.world == "unseen_room" and cfg.sitl.gap8.detector == "cnn"
    assert cfg.mission.gates.duration_s == 240.0
    assert {m.field for m in exp.metrics} >= {"gates_passed", "collisions", "mission_success", "distance_m"}
    # the start is clear and faces gate_a's front, 1.5 m ahead on its axis (as two_gates' start)
    x, y = cfg.sitl.start.position_m
    assert start_blocked_by(room, x, y) is None
    yaw = math.radians(cfg.sitl.start.yaw_deg)
    ga = room.gate("gate_a")
    to_gate = np.array(ga.position_m) - np.array([x, y])
    assert abs(np.linalg.norm(to_gate) - 1.5) < 0.01
    assert np.dot(to_gate / np.linalg.norm(to_gate), [math.cos(yaw), math.sin(yaw)]) > 0.999
    assert gate_geometry(ga).seen_from_front(np.array([x, y, 1.0]))
