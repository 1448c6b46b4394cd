"""World files: loading, validation errors, built bodies, gate geometry, textures."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from gatenav.sitl.world import (
    GateSpec,
    Surface,
    WorldError,
    available_worlds,
    build_world,
    gate_geometry,
    load_world,
    make_texture,
    texture_file,
    world_from_dict,
)


@pytest.fixture
def client():
    c = p.connect(p.DIRECT)
    yield c
    p.disconnect(physicsClientId=c)


def _write(tmp_path, name, text):
    f = tmp_path / name
    f.write_text(text)
    return f


MINIMAL = """
room:
  size_m: [4, 4, 3]
gates:
  - name: g
    position_m: [1, 0]
"""


# --------------------------------------------------------------------------- loading


def test_shipped_worlds_load_and_build(client):
    assert {"empty_room", "two_gates"} <= set(available_worlds())
    empty = load_world("empty_room")
    assert empty.name == "empty_room" and empty.gates == () and empty.room.floor.texture != "none"

    spec = load_world("two_gates")
    assert [g.name for g in spec.gates] == ["gate_a", "gate_b"]
    w = build_world(client, spec)
    kinds = sorted(w.body_kinds.values())
    assert kinds.count("floor") == 1 and kinds.count("wall") == 4 and kinds.count("ceiling") == 1
    assert kinds.count("gate") == 12  # 4 bars + 2 legs per gate
    assert kinds.count("object") == len(spec.objects) == 3
    assert set(w.body_names) == set(w.body_kinds)
    assert w.floor_textured
    assert w.room_size == (9.0, 5.0, 3.0)
    np.testing.assert_allclose(w.room_min, [-5.0, -2.5, 0.0])
    np.testing.assert_allclose(w.room_max, [4.0, 2.5, 3.0])
    # every gate body is listed under its gate
    gate_bodies = {b for g in w.gates for b in g.body_ids}
    assert gate_bodies == {b for b, k in w.body_kinds.items() if k == "gate"}


def test_circuit_layout_matches_the_start_pose():
    """A drone at the origin facing +x has gate_a's front ~1.5 m ahead; gate_b faces it back."""
    spec = load_world("two_gates")
    a = gate_geometry(spec.gate("gate_a"))
    b = gate_geometry(spec.gate("gate_b"))
    assert a.seen_from_front([0, 0, 1]) and b.seen_from_front([0, 0, 1])
    np.testing.assert_allclose(a.centre, [1.5, 0, 1.0])
    np.testing.assert_allclose(a.normal, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(b.normal, [-1, 0, 0], atol=1e-12)
    assert np.linalg.norm(a.centre - b.centre) == pytest.approx(4.0)
    # after gate_a, 1 m on and a 180 deg turn, gate_b is ahead and seen from its front
    assert b.seen_from_front([2.5, 0, 1.0])


def test_bare_name_and_path(tmp_path):
    f = _write(tmp_path, "mine.yaml", MINIMAL)
    spec = load_world(str(f))
    assert spec.name == "mine"
    g = spec.gates[0]
    assert g.opening_m == (0.8, 0.8) and g.bar_m == 0.05 and g.centre_height_m == 1.0 and g.legs
    with pytest.raises(WorldError, match="shipped worlds: .*two_gates"):
        load_world("no_such_world")


@pytest.mark.parametrize(
    "text, where",
    [
        (MINIMAL + "    colour: [1, 0, 0]\n", "gates.0.colour: unknown key (allowed: bar_m, centre_height_m"),
        (MINIMAL + "    opening_m: big\n", "gates.0.opening_m:"),
        (MINIMAL + "    opening_m: [0.8, -1]\n", "gates.0.opening_m: all sizes must be > 0"),
        (MINIMAL.replace("size_m: [4, 4, 3]", "size_m: [4, 4, 3]\n  floor: {texture: marble}"), "room.floor.texture:"),
        (MINIMAL.replace("size_m: [4, 4, 3]", "size_m: [4, 4, 3]\n  floor: {color: [2, 0, 0]}"), "room.floor.color: each colour"),
        (MINIMAL + "    centre_height_m: 0.3\n", "gates.0.centre_height_m: the frame's bottom would be below the floor"),
        (MINIMAL + "    centre_height_m: 2.9\n", "gates.0.centre_height_m: the frame's top"),
        (MINIMAL.replace("[1, 0]", "[3, 0]"), "gates.0.position_m: [3.0, 0.0] is outside the room"),
        (MINIMAL + "  - name: g\n    position_m: [0, 0]\n", "gates.1.name: duplicate name 'g'"),
        (
            MINIMAL + "objects:\n  - {name: o, shape: cylinder, position_m: [0, 1, 0.5], size_m: [1, 1, 1]}\n",
            "objects.0.size_m: a cylinder takes [radius, height]",
        ),
        (MINIMAL + "lights: 3\n", "lights: unknown key (allowed: description, gates, light, name, objects, room, seed)"),
        ("room: {size_m: [4, 4]}\n", "room.size_m: too few values"),
        ("room: {size_m: [4, 4, 3, 3]}\n", "room.size_m: Tuple should have at most 3 items"),
        ("gates: []\n", "room: Field required"),
        ("- 1\n- 2\n", "the file must hold a mapping"),
        ("room: [\n", "not valid YAML"),
    ],
)
def test_bad_world_names_file_and_field(tmp_path, text, where):
    f = _write(tmp_path, "bad.yaml", text)
    with pytest.raises(WorldError) as info:
        load_world(str(f))
    msg = str(info.value)
    assert msg.startswith("world error in bad.yaml"), msg
    assert where in msg, msg
    assert "\n" not in msg
    assert isinstance(info.value, ValueError)


# --------------------------------------------------------------------------- gates


@pytest.mark.parametrize("yaw_deg", [0.0, 180.0, 35.0, -120.0])
def test_inner_corner_order(yaw_deg):
    g = gate_geometry(GateSpec(name="g", position_m=(0.3, -0.2), yaw_deg=yaw_deg, opening_m=(0.8, 0.6)))
    tl, bl, br, tr = g.inner_corners_world
    n = g.normal
    assert np.linalg.norm(n) == pytest.approx(1.0)
    np.testing.assert_allclose(n, [math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg)), 0], atol=1e-12)
    # top corners above bottom ones, by the opening's height
    assert tl[2] - bl[2] == pytest.approx(0.6) and tr[2] - br[2] == pytest.approx(0.6)
    # a viewer in front, looking along the normal with z up, has its left at z x n
    left = np.cross([0, 0, 1], n)
    assert np.dot(tl - tr, left) == pytest.approx(0.8) and np.dot(bl - br, left) == pytest.approx(0.8)
    # all on the mid-plane through the centre, centred on it
    np.testing.assert_allclose((g.inner_corners_world - g.centre) @ n, 0, atol=1e-12)
    np.testing.assert_allclose(g.inner_corners_world.mean(axis=0), g.centre, atol=1e-12)
    assert g.centre[2] == pytest.approx(1.0)
    # outer corners: bar_m further out, same order
    out = g.outer_corners_world
    assert out[0][2] - tl[2] == pytest.approx(0.05) and np.dot(out[0] - tl, left) == pytest.approx(0.05)


def test_gate_a_corners_explicit_and_from_behind():
    g = gate_geometry(load_world("two_gates").gate("gate_a"))
    # facing +x, the viewer's left is +y
    np.testing.assert_allclose(
        g.inner_corners_world, [[1.5, 0.4, 1.4], [1.5, 0.4, 0.6], [1.5, -0.4, 0.6], [1.5, -0.4, 1.4]], atol=1e-12
    )
    front = g.corners_seen_from([0, 0, 1])
    back = g.corners_seen_from([3, 0, 1])
    np.testing.assert_allclose(front, g.inner_corners_world)
    # from behind (looking along -x, left is -y) the image-order TL is the front's TR
    np.testing.assert_allclose(back, g.inner_corners_world[[3, 2, 1, 0]])
    assert back[0][1] < back[3][1] and back[0][2] > back[1][2]


def test_gate_bodies_where_the_geometry_says(client):
    spec = world_from_dict(
        {
            "room": {"size_m": [6, 6, 3]},
            "gates": [{"name": "g", "position_m": [1.0, 0.5], "yaw_deg": 90, "opening_m": [0.8, 0.6], "centre_height_m": 1.2}],
        }
    )
    w = build_world(client, spec)
    (g,) = w.gates
    assert len(g.body_ids) == 6
    lo = np.min([p.getAABB(b, physicsClientId=client)[0] for b in g.body_ids], axis=0)
    hi = np.max([p.getAABB(b, physicsClientId=client)[1] for b in g.body_ids], axis=0)
    # yaw 90: the frame spans x (width), is bar_m deep along y, legs reach the floor
    np.testing.assert_allclose(lo, [1.0 - 0.45, 0.5 - 0.025, 0.0], atol=2e-3)
    np.testing.assert_allclose(hi, [1.0 + 0.45, 0.5 + 0.025, 1.2 + 0.35], atol=2e-3)
    # nothing in the opening: a ray along the normal through the centre passes
    start = g.centre - g.normal * 0.5
    end = g.centre + g.normal * 0.5
    assert p.rayTest(start.tolist(), end.tolist(), physicsClientId=client)[0][0] == -1
    # a ray through the top bar hits a gate body
    top = g.centre + np.array([0, 0, 0.3 + 0.025])
    hit = p.rayTest((top - g.normal * 0.5).tolist(), (top + g.normal * 0.5).tolist(), physicsClientId=client)[0]
    assert w.body_kinds[hit[0]] == "gate" and w.body_names[hit[0]] == "g.top"


def test_floor_walls_and_ceiling_bound_the_room(client):
    w = build_world(client, load_world("two_gates"))

    def hit(a, b):
        h = p.rayTest(a, b, physicsClientId=client)[0]
        return w.body_kinds.get(h[0]), np.asarray(h[3])

    kind, pos = hit([-4.0, 1.0, 1.0], [-4.0, 1.0, -1.0])
    assert kind == "floor" and pos[2] == pytest.approx(0.0, abs=1e-4)
    kind, pos = hit([-4.0, 1.0, 1.0], [-4.0, 1.0, 5.0])
    assert kind == "ceiling" and pos[2] == pytest.approx(3.0, abs=1e-4)
    kind, pos = hit([0.0, 1.0, 1.0], [10.0, 1.0, 1.0])
    assert kind == "wall" and pos[0] == pytest.approx(4.0, abs=1e-4)
    kind, pos = hit([0.0, 1.0, 1.0], [-10.0, 1.0, 1.0])
    assert kind == "wall" and pos[0] == pytest.approx(-5.0, abs=1e-4)
    kind, pos = hit([0.0, 1.0, 2.5], [0.0, 10.0, 2.5])
    assert kind == "wall" and pos[1] == pytest.approx(2.5, abs=1e-4)


def test_same_spec_same_body_ids_in_two_clients():
    spec = load_world("two_gates")
    ids = []
    for _ in range(2):
        c = p.connect(p.DIRECT)
        try:
            w = build_world(c, spec)
            ids.append((dict(w.body_names), [g.body_ids for g in w.gates]))
        finally:
            p.disconnect(physicsClientId=c)
    assert ids[0] == ids[1]


# --------------------------------------------------------------------------- textures


@pytest.mark.parametrize("kind", ["checker", "noise", "stripes", "tiles"])
def test_textures_deterministic_and_tileable(kind):
    s = Surface(color=(0.8, 0.6, 0.4), texture=kind, texture_scale_m=0.2)
    a = make_texture(s, "floor", seed=3)
    assert a.shape == (128, 128, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, make_texture(s, "floor", seed=3))
    assert a.std() > 5  # there is a pattern
    if kind in ("noise", "checker", "tiles"):
        assert not np.array_equal(a, make_texture(s, "floor", seed=4))
    # tileable: the jump across the wrap is no bigger than the biggest jump inside (pattern edges)
    lum = a.mean(axis=2)
    for img in (lum, lum.T):
        wrap = np.abs(img[:, 0] - img[:, -1]).mean()
        inner = np.abs(np.diff(img, axis=1)).mean(axis=0).max()
        assert wrap <= 1.1 * inner


def test_texture_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GATENAV_CACHE", str(tmp_path))
    s = Surface(texture="noise")
    f1 = texture_file(s, "floor", 0)
    assert f1.parent == tmp_path / "textures" and f1.exists()
    mtime = f1.stat().st_mtime_ns
    assert texture_file(s, "floor", 0) == f1 and f1.stat().st_mtime_ns == mtime
    assert texture_file(s, "walls", 0) != f1


def test_a_start_on_an_object_under_a_gate_or_outside_the_room_is_named():
    from gatenav.sitl.world import start_blocked_by

    spec = load_world("two_gates")
    assert start_blocked_by(spec, 0.0, 0.0) is None  # the default start
    assert "cabinet" in start_blocked_by(spec, -0.5, 2.0)  # box, 1.2 x 0.5 m around (-0.5, 2.0)
    assert start_blocked_by(spec, -0.5, 2.0 - 0.25 - 0.11) is None  # just clear of its -y face
    assert "bin" in start_blocked_by(spec, -1.0 + 0.25, -1.8)  # cylinder r 0.2: within r + 0.1
    assert "gate_a" in start_blocked_by(spec, 1.5, 0.3)  # under the frame: the bottom bar is above
    assert start_blocked_by(spec, 1.5 + 0.2, 0.3) is None  # beside the frame's slab
    assert "outside the room" in start_blocked_by(spec, 3.95, 0.0)  # the +x wall is at x = 4


def test_the_description_needs_no_pybullet():
    """Schema, loading and gate geometry load without PyBullet; the builder's names still import from the package."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from gatenav.sitl.world import GateInfo, gate_geometry, load_world, make_texture, start_blocked_by\n"
        "spec = load_world('two_gates')\n"
        "assert gate_geometry(spec.gate('gate_a')).centre[0] == 1.5 and start_blocked_by(spec, 0, 0) is None\n"
        "assert 'pybullet' not in sys.modules, 'the description imported pybullet'\n"
        "from gatenav.sitl.world import BuiltWorld, build_world\n"
        "assert 'pybullet' in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# --------------------------------------------------------------------------- meshes, visual-less clients


@pytest.mark.parametrize("only_face", [None, (0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0), (2, 1.0), (2, -1.0)])
def test_box_mesh_covers_its_faces_outwards_with_uvs_in_metres(only_face):
    """Every vertex on its face, every triangle counter-clockwise seen from outside, the triangles tiling the
    face(s) exactly (their areas add up), UVs the vertex's world position along the face's axes / tile."""
    from gatenav.sitl.world.meshes import box_mesh, box_mesh_arrays

    rng = np.random.default_rng(7)
    for _ in range(20):
        half = rng.uniform(0.05, 4.0, 3)
        origin = rng.normal(0.0, 2.0, 3)
        tile = float(rng.uniform(0.2, 2.0))
        v, idx, uv, nrm = box_mesh_arrays(half, tile, origin, only_face)
        assert box_mesh(half, tile, origin, only_face) == (v.tolist(), idx.tolist(), uv.tolist(), nrm.tolist())
        axis = np.argmax(np.abs(nrm), axis=1)
        sign = nrm[np.arange(len(nrm)), axis]
        np.testing.assert_array_equal(v[np.arange(len(v)), axis], sign * half[axis])  # on the face's plane
        assert (np.abs(v) <= half + 1e-12).all()
        tri = v[idx].reshape(-1, 3, 3)
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n_tri = nrm[idx].reshape(-1, 3, 3)[:, 0]
        assert (np.einsum("ij,ij->i", cross, n_tri) > 0).all()  # outwards
        faces = [(a, s) for a in range(3) for s in (1.0, -1.0)] if only_face is None else [only_face]
        want = sum(4 * np.prod(np.delete(half, a)) for a, _ in faces)
        assert 0.5 * np.linalg.norm(cross, axis=1).sum() == pytest.approx(want, rel=1e-12)
        assert set(zip(axis.tolist(), sign.tolist())) == set(faces)
        # UVs: the world point along the face's two in-plane axes (either order), over the tile
        w = (v + origin) / tile
        for k in range(len(v)):
            others = [i for i in range(3) if i != axis[k]]
            assert sorted(uv[k].tolist()) == pytest.approx(sorted(w[k, others].tolist()), abs=1e-12)


def test_a_client_built_without_visuals_has_the_same_bodies_and_rays(client):
    from gatenav.perception.offline.datasets.domains import synthetic_scene

    spec = synthetic_scene(np.random.default_rng(5)).world
    full = build_world(client, spec)
    c2 = p.connect(p.DIRECT)
    try:
        bare = build_world(c2, spec, visuals=False)
        assert (bare.body_names, bare.body_kinds) == (full.body_names, full.body_kinds)
        assert [g.body_ids for g in bare.gates] == [g.body_ids for g in full.gates]
        # PyBullet shows a collision shape itself where there is no visual one: never a (textured) mesh
        def geoms(c):
            return {d[2] for b in full.body_names for d in p.getVisualShapeData(b, physicsClientId=c)}

        assert p.GEOM_MESH in geoms(client) and p.GEOM_MESH not in geoms(c2)
        rng = np.random.default_rng(0)
        lo, hi = full.room_min + 0.1, full.room_max - 0.1
        # from inside the room to points inside it or past its walls: gates, objects and walls are hit
        bars = [0.5 * (g.inner_corners_world[k] + g.outer_corners_world[k]) for g in full.gates for k in range(4)]
        ends = rng.uniform(lo - 1.0, hi + 1.0, (200, 3)).tolist() + [b.tolist() for b in bars] * 5
        starts = rng.uniform(lo, hi, (len(ends), 3)).tolist()
        hits = [p.rayTestBatch(starts, ends, physicsClientId=c) for c in (client, c2)]
        assert [h[:3] for h in hits[0]] == [h[:3] for h in hits[1]]
        kinds = {full.body_kinds[h[0]] for h in hits[0] if h[0] >= 0}
        assert {"wall", "gate"} <= kinds
    finally:
        p.disconnect(physicsClientId=c2)


def test_texture_pixels_are_the_pngs_and_in_memory_writes_no_file(tmp_path, monkeypatch):
    from PIL import Image

    from gatenav.sitl.world.textures import texture_name, texture_pixels, textures_in_memory

    monkeypatch.setenv("GATENAV_CACHE", str(tmp_path))
    for k, kind in enumerate(("noise", "bricks", "veins", "grid")):
        s = Surface(color=(0.7, 0.5, 0.3), texture=kind, texture_scale_m=0.2)
        with textures_in_memory():
            mem = texture_pixels(s, f"gates.{k}", 3)
        assert not list((tmp_path / "textures").glob("*.png"))  # nothing written
        np.testing.assert_array_equal(mem, make_texture(s, f"gates.{k}", 3))
        png = texture_file(s, f"gates.{k}", 3)
        assert png.name == f"{texture_name(s, f'gates.{k}', 3, 128)}.png"
        with Image.open(png) as im:
            np.testing.assert_array_equal(mem, np.asarray(im.convert("RGB")))  # the file's pixels
        np.testing.assert_array_equal(texture_pixels(s, f"gates.{k}", 3), mem)  # read back from it
        png.unlink()
