"""The "gl" renderer (moderngl on headless EGL) against TinyRenderer, the reference: same world, same
body ids, the same gate masks to a pixel along their edges, the same brightness, the same dataset
labels; moving gates; and the one-line fallback to "tiny" where EGL or moderngl is missing.

These tests need moderngl and an EGL driver (Mesa's llvmpipe is enough): they fail, not skip,
without them, as the gl renderer is then untested (``pip install -e '.[test]'``; Debian/Ubuntu:
``apt-get install libegl1 libgl1-mesa-dri``).
"""

from __future__ import annotations

import logging
import math
import sys

import numpy as np
import pybullet as p
import pytest

from gatenav.config import CameraConfig
from gatenav.perception.offline.datasets.labels import confirm_with_mask, geometric_label
from gatenav.sitl.camera import TinyRenderer, camera_intrinsics, make_renderer, project_points, registry
from gatenav.sitl.camera.gl import GLRenderer, _Scene
from gatenav.sitl.world import build_world, load_world, world_from_dict

BRIGHTNESS_TOL_DN = 0.5  # |mean grey gl - mean grey tiny| per frame (measured: <= 0.02 DN)
MISMATCH_FRACTION = 0.002  # pixels whose grey differs by more than 2 DN (measured: ~0.01 %, edge pixels)


def look_at(eye, target, roll=0.0):
    """(cam_pos, R_world_from_cam) at ``eye`` looking at ``target``, image upright, then rolled."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = math.cos(roll), math.sin(roll)
    return np.asarray(eye, float), np.column_stack([x, y, z]) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


# two_gates: gate_a at x = 1.5 facing +x (front seen from x < 1.5), gate_b at x = -2.5 facing -x
POSES = {
    "near": look_at([0.6, 0.05, 1.0], [1.5, 0.0, 1.0]),
    "far": look_at([-1.5, 0.2, 1.1], [1.5, 0.0, 1.0]),
    "image_edge_side": look_at([0.3, 0.0, 1.0], [1.5, 0.75, 1.0]),
    "image_edge_top": look_at([0.5, 0.3, 1.2], [1.5, 0.0, 0.45]),
    "oblique_rolled": look_at([0.8, -1.2, 0.9], [1.5, 0.0, 1.0], roll=0.3),
    "behind_near": look_at([2.2, 0.1, 1.05], [-2.5, 0.0, 1.0]),
    "behind_far": look_at([3.5, -0.5, 1.3], [1.5, 0.0, 1.0]),
    "gate_b_through_gate_a": look_at([2.4, 0.0, 1.0], [-2.5, 0.0, 1.0], roll=-0.1),
}


@pytest.fixture(scope="module")
def pair():
    """two_gates drawn by both renderers (tiny on its own client, whose world the labels use)."""
    spec = load_world("two_gates")
    tiny = TinyRenderer(spec)
    gl = make_renderer("gl", spec)
    assert isinstance(gl, GLRenderer), "the gl renderer did not start here: see this module's docstring"
    yield spec, tiny, gl
    gl.close()
    tiny.close()


def _shift_or(mask: np.ndarray, op) -> np.ndarray:
    """3x3 dilation (np.logical_or) or erosion (np.logical_and); the image border repeats its pixels."""
    h, w = mask.shape
    pad = np.pad(mask, 1, mode="edge")
    out = pad[1 : h + 1, 1 : w + 1].copy()
    for dv in (0, 1, 2):
        for du in (0, 1, 2):
            out = op(out, pad[dv : dv + h, du : du + w])
    return out


def near_edge(mask: np.ndarray) -> np.ndarray:
    """Pixels within 1 px of the mask's boundary (inside or out)."""
    return _shift_or(mask, np.logical_or) & ~_shift_or(mask, np.logical_and)


def _gate_ids(world) -> np.ndarray:
    return np.array([b for g in world.gates for b in g.body_ids])


def _compare(tiny_out, gl_out, ids):
    (gt, st), (gg, sg) = tiny_out, gl_out
    mt, mg = np.isin(st, ids), np.isin(sg, ids)
    xor = mt ^ mg
    d = np.abs(gt.astype(int) - gg.astype(int))
    return mt, mg, xor, d


def test_the_scene_has_build_worlds_bodies_in_build_worlds_order():
    spec = world_from_dict({
        "room": {"size_m": [6, 5, 3], "origin_m": [0.5, -0.2]},
        "gates": [{"name": "g", "position_m": [1.5, 0.3], "yaw_deg": 30},
                  {"name": "h", "position_m": [-1.0, 0.0], "yaw_deg": 200, "legs": False, "centre_height_m": 0.5,
                   "surface": {"texture": "checker", "color": [0.9, 0.2, 0.2]}}],
        "objects": [{"name": "crate", "shape": "box", "position_m": [1.2, 1.0, 0.6], "size_m": [0.4, 0.3, 0.5],
                     "yaw_deg": 25, "surface": {"texture": "tiles"}},
                    {"name": "bin", "shape": "cylinder", "position_m": [-1.5, -1.5, 0.3], "size_m": [0.2, 0.6]},
                    {"name": "drum", "shape": "cylinder", "position_m": [2.0, -1.5, 0.3], "size_m": [0.2, 0.6],
                     "surface": {"texture": "stripes"}}],
    })
    c = p.connect(p.DIRECT)
    try:
        world = build_world(c, spec)
        scene = _Scene(spec)
        assert scene.names == world.body_names and scene.kinds == world.body_kinds
        for name, parts in world.gate_parts.items():
            mine = scene.gate_parts[name]
            assert [part.body for part, _ in mine] == [b for b, _ in parts]
            np.testing.assert_allclose([off for _, off in mine], [off for _, off in parts], atol=1e-12)
            for part, _ in mine:  # the poses build_world gave the bodies
                pos, q = p.getBasePositionAndOrientation(part.body, physicsClientId=c)
                np.testing.assert_allclose(part.pos, pos, atol=1e-9)
                yaw = math.atan2(math.sin(part.yaw), math.cos(part.yaw))
                assert p.getEulerFromQuaternion(q)[2] == pytest.approx(yaw, abs=1e-9)
    finally:
        p.disconnect(physicsClientId=c)


@pytest.mark.parametrize("pose", list(POSES))
def test_gl_and_tiny_agree_on_the_gate_masks_brightness_and_labels(pair, pose):
    spec, tiny, gl = pair
    intr = camera_intrinsics(CameraConfig())
    cam_pos, r = POSES[pose]
    ids = _gate_ids(tiny.world)
    tiny_out = tiny.render(intr, cam_pos, r, segmentation=True)
    gl_out = gl.render(intr, cam_pos, r, segmentation=True)
    mt, mg, xor, d = _compare(tiny_out, gl_out, ids)
    assert mt.sum() > 30, "the pose should show a gate"
    # drawn without its mask (another framebuffer), the frame is the same, before and after a masked one
    np.testing.assert_array_equal(gl.render(intr, cam_pos, r), gl_out[0])
    np.testing.assert_array_equal(gl.render(intr, cam_pos, r, segmentation=True)[1], gl_out[1])
    # the gate masks differ only on pixels along their edges
    assert not (xor & ~near_edge(mt)).any(), f"{pose}: masks differ away from the edges"
    assert xor.sum() <= 0.02 * near_edge(mt).sum()
    # every body, not only the gates: ids differ on few pixels, all at some body's edge
    seg_t, seg_g = tiny_out[1], gl_out[1]
    edges = np.zeros_like(mt)
    for b in np.unique(seg_t):
        edges |= near_edge(seg_t == b)
    assert not ((seg_t != seg_g) & ~edges).any()
    assert abs(float(tiny_out[0].mean()) - float(gl_out[0].mean())) <= BRIGHTNESS_TOL_DN
    assert (d > 2).mean() <= MISMATCH_FRACTION
    # the labels the dataset generator computes from the mask are the same
    for gate in tiny.world.gates:
        geo = geometric_label(tiny.client, gate, intr, cam_pos, r)
        lt = confirm_with_mask(geometric_label(tiny.client, gate, intr, cam_pos, r), tiny_out[1], gate)
        lg = confirm_with_mask(geo, gl_out[1], gate)
        np.testing.assert_array_equal(lg.state, lt.state)
        assert abs(lg.gate_pixels - lt.gate_pixels) <= 0.02 * max(lt.gate_pixels, 50)


def test_the_labels_see_corners_in_several_states(pair):
    """The poses above exercise the label states, not only "all visible"."""
    spec, tiny, gl = pair
    intr = camera_intrinsics(CameraConfig())
    states = set()
    for cam_pos, r in POSES.values():
        for gate in tiny.world.gates:
            states |= set(geometric_label(tiny.client, gate, intr, cam_pos, r).state.tolist())
    assert {0, 1, 2} <= states


def test_textures_and_shadows_match(pair):
    """The textured floor and walls, and TinyRenderer's shadow map, are drawn alike."""
    spec, _, _ = pair
    intr = camera_intrinsics(CameraConfig(output="full"))
    with TinyRenderer(spec, shadows=True) as tiny, make_renderer("gl", spec, shadows=True) as gl:
        assert isinstance(gl, GLRenderer)
        for cam_pos, r in (look_at([-0.5, 0.5, 1.4], [1.5, -0.3, 0.0]), look_at([3.0, 1.5, 1.0], [-1.0, 2.3, 0.4])):
            gt, gg = tiny.render(intr, cam_pos, r), gl.render(intr, cam_pos, r)
            assert gt.std() > 10  # texture and shading to compare
            d = np.abs(gt.astype(int) - gg.astype(int))
            assert abs(float(gt.mean()) - float(gg.mean())) <= BRIGHTNESS_TOL_DN
            assert (d > 2).mean() <= MISMATCH_FRACTION
        # the shadows are there: the same view without them is brighter somewhere
        with make_renderer("gl", spec) as flat:
            assert (flat.render(intr, cam_pos, r).astype(int) - gg > 5).sum() > 100


def test_an_untextured_cylinder_is_tinyrenderers_hull(pair):
    """two_gates' bin (a flat-coloured GEOM_CYLINDER): TinyRenderer draws btShapeHull's hull of it,
    shaded with position normals; gl draws the same polyhedron, close up at the full sensor."""
    spec, tiny, gl = pair
    intr = camera_intrinsics(CameraConfig(output="full"))
    (bin_id,) = [b for b, n in tiny.world.body_names.items() if n == "bin"]
    for eye in ([-1.0, -0.9, 1.0], [-1.0, -1.2, 0.35], [-0.4, -1.9, 0.9]):
        cam_pos, r = look_at(eye, [-1.0, -1.8, 0.35])
        gt, st = tiny.render(intr, cam_pos, r, segmentation=True)
        gg, sg = gl.render(intr, cam_pos, r, segmentation=True)
        mt, mg = st == bin_id, sg == bin_id
        assert mt.sum() > 4000
        xor = mt ^ mg
        assert not (xor & ~near_edge(mt)).any() and xor.sum() <= 0.002 * mt.sum()
        both = mt & mg
        assert abs(float(gt[both].mean()) - float(gg[both].mean())) <= BRIGHTNESS_TOL_DN
        assert np.abs(gt[both].astype(int) - gg[both]).max() <= 3


def test_the_dataset_generator_makes_the_same_samples_with_gl():
    """ShardGenerator (a renderer beside its own PyBullet client, random rooms, textures, lights with
    specular, shadows in some scenes): the same poses and labels, images alike."""
    from gatenav.perception.offline.datasets.generate import ShardGenerator
    from gatenav.perception.offline.datasets.spec import DatasetConfig

    cfg = DatasetConfig(domain="synthetic", n=24, shard_size=24, images_per_scene=6)
    shards = {}
    for name in ("tiny", "gl"):
        gen = ShardGenerator(cfg, renderer=name)
        try:
            shards[name] = gen.shard(0)
            assert type(gen._renderer).__name__ == {"tiny": "TinyRenderer", "gl": "GLRenderer"}[name]
        finally:
            gen.close()
    a, b = shards["tiny"], shards["gl"]
    for key in ("corner_state", "visible", "cam_pos", "cam_R", "shadows", "target"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert a["shadows"].any() and not a["shadows"].all()
    assert np.abs(a["gate_pixels"].astype(int) - b["gate_pixels"]).max() <= 0.02 * a["gate_pixels"].max()
    means = lambda x: x["image"].reshape(len(x["image"]), -1).mean(axis=1)  # noqa: E731
    assert np.abs(means(a) - means(b)).max() <= BRIGHTNESS_TOL_DN
    assert (np.abs(a["image"].astype(int) - b["image"]) > 2).mean() <= MISMATCH_FRACTION


def test_set_gate_poses_moves_the_gate_as_in_tiny(pair):
    spec, _, _ = pair
    intr = camera_intrinsics(CameraConfig())
    cam_pos, r = look_at([0.0, 0.0, 1.1], [1.5, 0.0, 1.0])
    with TinyRenderer(spec) as tiny, make_renderer("gl", spec) as gl:
        ids = np.array(tiny.world.gate("gate_a").body_ids)
        before = np.isin(gl.render(intr, cam_pos, r, segmentation=True)[1], ids)
        pose = {"gate_a": (1.3, 0.35, math.radians(25), 1.25)}
        tiny.set_gate_poses(pose)
        gl.set_gate_poses(pose)
        mt, mg, xor, _ = _compare(tiny.render(intr, cam_pos, r, segmentation=True),
                                  gl.render(intr, cam_pos, r, segmentation=True), ids)
        assert (mg != before).sum() > 200  # it moved
        assert not (xor & ~near_edge(mt)).any()
        # to where the projection puts the moved gate's opening (left of the image centre, higher)
        (u, v), = project_points(intr, cam_pos, r, [[1.3, 0.35, 1.25]])[0]
        vs, us = np.nonzero(mg)
        assert us.min() < u < us.max() and vs.min() < v < vs.max() and u < 79.5 and v < 79.5
        with pytest.raises(KeyError, match="no gate 'nope'"):
            gl.set_gate_poses({"nope": (0, 0, 0, 1)})


def test_dataset_generate_draws_with_the_renderer_it_is_given(tmp_path, capsys, monkeypatch):
    """``gatenav dataset generate`` draws with the flight config's ``sitl.sensors.camera.renderer``, or
    ``--renderer``, or the camera's default (gl): the manifest names it, a worker's generator (built
    from the manifest's config) draws with it, and gl's labels are tiny's (the reference's) on the same poses."""
    import gatenav.cli
    import gatenav.config
    from gatenav.perception.offline.datasets import cli, format as fmt
    from gatenav.perception.offline.datasets.generate import ShardGenerator
    from gatenav.perception.offline.datasets.spec import DatasetConfig

    flight = tmp_path / "flight.yaml"  # a flight config that picks tiny, not the default
    flight.write_text("sitl: {sensors: {camera: {renderer: tiny}}}\n")
    monkeypatch.setattr(gatenav.config, "DEFAULT_CONFIG", flight)
    argv = ["dataset", "generate", "--domain", "lab", "--n", "6", "--seed", "5", "-q", "--out"]
    runs = {"tiny, from the config": (gatenav.cli.main, []), "gl, the default": (cli.main, []),
            "gl, --renderer": (cli.main, ["--renderer", "gl"])}
    shards = {}
    for key, (main, extra) in runs.items():
        name = key.split(",")[0]
        out = tmp_path / name.replace(" ", "_") / str(len(shards))
        assert main([*argv, str(out), *extra]) == 0
        assert f"renderer {name})" in capsys.readouterr().out
        manifest = fmt.read_manifest(out)
        assert manifest["generator"]["config"]["camera"]["renderer"] == name, key
        shards[key] = fmt.read_shard(out / manifest["shards"][0]["file"])
    cfg = DatasetConfig.model_validate(manifest["generator"]["config"])  # what a spawned worker is given
    gen = ShardGenerator(cfg)
    try:
        gen._build(gen._fixed)
        assert isinstance(gen._renderer, GLRenderer)
    finally:
        gen.close()
    a = shards["tiny, from the config"]
    means = lambda x: x["image"].reshape(len(x["image"]), -1).mean(axis=1)  # noqa: E731
    for key in ("gl, the default", "gl, --renderer"):
        b = shards[key]
        for field in ("corners", "visible", "corner_state", "cam_pos", "cam_R", "target"):
            np.testing.assert_array_equal(a[field], b[field], err_msg=f"{key}: {field}")
        assert np.abs(a["gate_pixels"].astype(int) - b["gate_pixels"]).max() <= 0.02 * a["gate_pixels"].max()
        assert np.abs(means(a) - means(b)).max() <= BRIGHTNESS_TOL_DN
    assert cli.main(["dataset", "generate", "--domain", "lab", "--n", "1", "--out", str(tmp_path / "x"),
                     "--renderer", "vulkan", "-q"]) == 2
    err = capsys.readouterr().err
    assert "--renderer: unknown renderer 'vulkan'" in err and err.count("\n") == 1


def test_a_dataset_asked_for_gl_without_it_says_so_once_and_names_tiny(tmp_path, monkeypatch, caplog):
    from gatenav.perception.offline.datasets import format as fmt
    from gatenav.perception.offline.datasets.generate import generate_dataset
    from gatenav.perception.offline.datasets.spec import DatasetConfig

    monkeypatch.setattr(registry, "_said", set())
    monkeypatch.setitem(sys.modules, "moderngl", None)
    cfg = DatasetConfig(domain="lab", n=2, shard_size=1, seed=2, camera=CameraConfig(renderer="gl"))
    with caplog.at_level(logging.WARNING, logger="gatenav.sitl.camera"):
        manifest = generate_dataset(cfg, tmp_path)
    assert manifest["n_images"] == 2
    # the manifest says what drew the images: resuming the same request finds the same dataset
    assert manifest["generator"]["config"]["camera"]["renderer"] == "tiny"
    (rec,) = _warnings(caplog)
    assert "'gl' unavailable" in rec.getMessage() and "\n" not in rec.getMessage()
    assert generate_dataset(cfg, tmp_path)["complete"] and fmt.verify(tmp_path) == []


def test_gl_draws_in_the_pipeline_and_its_render_worker():
    """renderer "gl" through CameraPipeline: this process draws one band, a spawned worker the other."""
    from gatenav.sitl.camera import CameraPipeline, camera_pose

    spec = load_world("two_gates")
    cfg = CameraConfig(render_workers=1, aideck_worker=False, noise_std_dn=0, vignetting=0)
    pipe = CameraPipeline(cfg, np.random.default_rng(0), spec, renderer="gl")
    try:
        assert isinstance(pipe._renderer, GLRenderer)
        pos, q = (0.2, 0.1, 1.0), p.getQuaternionFromEuler([0.02, -0.03, 0.1])
        pipe.on_tick(0.0, pos, q, (0, 0, 0), (0, 0, 0))
        pipe.on_tick(cfg.latency_s, pos, q, (0, 0, 0), (0, 0, 0))
        frame = pipe.latest()
        assert frame is not None
        with make_renderer("gl", spec) as whole:
            want = whole.render(camera_intrinsics(cfg), *camera_pose(cfg, pos, q))
        assert (frame.image != want).mean() < 0.001  # bands vs one frame: rounding at band edges only
    finally:
        pipe.close()


def test_the_config_field_picks_gl():
    from gatenav.config import load_config
    from gatenav.sitl.simulator import Simulation

    sim = Simulation(load_config(None, {"sitl.gap8.detector": "oracle", "sitl.sensors.camera.render_workers": 0,
                                        "sitl.sensors.camera.aideck_worker": False,
                                        "sitl.sensors.camera.renderer": "gl"}))
    try:
        assert type(sim.camera._renderer).__name__ == "GLRenderer"
    finally:
        sim.close()


def _warnings(caplog):
    return [rec for rec in caplog.records if rec.name == "gatenav.sitl.camera" and rec.levelno >= logging.WARNING]


def test_without_moderngl_gl_falls_back_to_tiny_with_one_line(monkeypatch, caplog):
    monkeypatch.setattr(registry, "_said", set())
    monkeypatch.setitem(sys.modules, "moderngl", None)  # "import moderngl" raises ImportError
    spec = load_world("empty_room")
    with caplog.at_level(logging.WARNING, logger="gatenav.sitl.camera"):
        with make_renderer("gl", spec) as r:
            assert isinstance(r, TinyRenderer)
        with make_renderer("gl", spec) as r:  # said once per process
            assert isinstance(r, TinyRenderer)
    (rec,) = _warnings(caplog)
    msg = rec.getMessage()
    assert "\n" not in msg and "'gl' unavailable" in msg and "moderngl is not installed" in msg and "'tiny'" in msg


def test_without_egl_gl_falls_back_to_tiny(monkeypatch, caplog):
    import moderngl

    def no_egl(*args, **kwargs):
        raise Exception("eglGetDisplay failed\nmore detail")  # what glcontext raises without a driver

    monkeypatch.setattr(registry, "_said", set())
    monkeypatch.setattr(moderngl, "create_context", no_egl)
    spec = load_world("empty_room")
    with caplog.at_level(logging.WARNING, logger="gatenav.sitl.camera"):
        with make_renderer("gl", spec, shadows=True) as r:
            assert isinstance(r, TinyRenderer) and r.shadows
    (rec,) = _warnings(caplog)
    assert rec.getMessage() == ("renderer 'gl' unavailable (no headless EGL OpenGL 3.3 context (eglGetDisplay failed)): "
                                "drawing with 'tiny' instead")
    # a render worker's fallback is its parent's to announce (the parent makes the same renderer)
    caplog.clear()
    monkeypatch.setattr(registry, "_said", set())
    monkeypatch.setattr(registry, "_WORKER_PROCESS", __import__("multiprocessing").current_process().name)
    with caplog.at_level(logging.WARNING, logger="gatenav.sitl.camera"):
        make_renderer("gl", spec).close()
    assert _warnings(caplog) == []
    # a renderer with no fallback raises
    monkeypatch.setitem(registry.FALLBACKS, "gl", None)
    with pytest.raises(registry.RendererUnavailable, match="EGL"):
        make_renderer("gl", spec)


def test_two_gl_renderers_in_one_process_each_draw_their_own_world(pair):
    spec, _, gl = pair
    intr = camera_intrinsics(CameraConfig())
    cam_pos, r = POSES["near"]
    want = gl.render(intr, cam_pos, r)
    with make_renderer("gl", load_world("empty_room")) as other:  # its context is made current
        empty = other.render(intr, cam_pos, r)
        np.testing.assert_array_equal(gl.render(intr, cam_pos, r), want)
        np.testing.assert_array_equal(other.render(intr, cam_pos, r), empty)
        assert not np.array_equal(empty, want)
    np.testing.assert_array_equal(gl.render(intr, cam_pos, r), want)


def test_gl_renderer_needs_a_spec_and_closes_once():
    with pytest.raises(ValueError, match="world_spec"):
        GLRenderer()
    r = GLRenderer(load_world("empty_room"))
    assert r.device  # the GL_RENDERER string: llvmpipe here, the GPU's name elsewhere
    r.close()
    r.close()
    with pytest.raises(RuntimeError, match="closed"):
        r.render(camera_intrinsics(CameraConfig()), *look_at([0, 0, 1], [1, 0, 1]))
