"""Gate datasets: labels against the renderer, determinism, resume, checksums, the CLI, the reader."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pybullet as p
import pytest

from gatenav.perception.offline.datasets import format as fmt
from gatenav.perception.offline.datasets.domains import HELD_OUT, UNSEEN_FAMILIES, SYNTH_ROOM_FAMILIES, lab_scene, synthetic_scene, unseen_scene
from gatenav.perception.offline.datasets.generate import ShardGenerator, generate_dataset
from gatenav.perception.offline.datasets.poses import grid_sweep_poses
from gatenav.perception.offline.datasets.spec import PAPER_LAB_MIX, DatasetConfig, DatasetError, class_plan, no_gate_plan
from gatenav.sitl.camera import TinyRenderer, render_raw
from gatenav.sitl.sensors.config import CameraConfig
from gatenav.sitl.world import build_world


def _shards(d):
    return {f.name: f.read_bytes() for f in sorted(d.glob("shard-*.npz"))}


# --------------------------------------------------------------------------- labels


def _check_view(client, world, tidx, cam_pos, R, label, intr, shadows, lighting):
    """Re-render the view and check every visible corner against the target gate's own pixels."""
    gate = world.gates[tidx]
    # the labels are exactly the pinhole projection (written out here, not gatenav's) of the viewer-ordered
    # corners into the 160x160 input, integer = pixel centre: a label offset or swapped axis fails here
    pc = (gate.corners_seen_from(cam_pos) - cam_pos) @ R
    assert (pc[:, 2] > 0).all() or not label.visible.all()
    ok = pc[:, 2] > 0
    mine = np.column_stack([166.7 * pc[:, 0] / pc[:, 2] + 79.5, 166.7 * pc[:, 1] / pc[:, 2] + 79.5])
    np.testing.assert_allclose(label.corners[ok], mine[ok], atol=1e-6)
    _, seg = render_raw(client, intr, cam_pos, R, shadows=shadows, segmentation=True, lighting=lighting)
    on_gate = np.isin(seg, gate.body_ids)
    assert label.gate_pixels == on_gate.sum()
    others = [b for g in world.gates if g is not gate for b in g.body_ids]
    assert label.other_gate_pixels == np.isin(seg, others).sum()
    # the nearest other gate in view (>= 10 of its pixels), by its centre, or none
    seen = [float(np.linalg.norm(g.centre - np.asarray(cam_pos, float))) for g in world.gates
            if g is not gate and np.isin(seg, g.body_ids).sum() >= fmt.GATE_PRESENT_MIN_PX]
    assert label.other_gate_distance == pytest.approx(min(seen, default=math.inf))
    uv = label.corners
    for k in np.flatnonzero(label.visible):
        iu, iv = int(round(uv[k, 0])), int(round(uv[k, 1]))
        assert 0 <= iu < intr.width and 0 <= iv < intr.height
        assert on_gate[max(0, iv - 1) : iv + 2, max(0, iu - 1) : iu + 2].any(), (k, uv[k])
    # order as the viewer sees it: TL left of TR, BL left of BR, TL above BL, TR above BR (roll <= 20 deg)
    if label.visible.all():
        tl, bl, br, tr = uv
        assert tl[0] < tr[0] and bl[0] < br[0] and tl[1] < bl[1] and tr[1] < br[1]
        # the opening's middle is not the gate (the gate is not drawn mirrored or shifted)
        m = uv.mean(axis=0)
        assert not on_gate[int(round(m[1])), int(round(m[0]))]


@pytest.mark.parametrize("domain", ["synthetic", "lab", "unseen"])
def test_visible_corners_lie_on_the_gate(domain):
    # drawn by the reference renderer, which _check_view re-renders with (gl against tiny: test_renderer_gl.py)
    cfg = DatasetConfig(domain=domain, n=24, shard_size=24, shadows="off", camera=CameraConfig(renderer="tiny"))
    gen = ShardGenerator(cfg)
    try:
        rng = np.random.default_rng(11)
        plan = class_plan(PAPER_LAB_MIX, 0, 24)
        checked = two_gate_views = 0
        geometric_visible = 0
        scene = None
        for j in range(24):
            if domain == "synthetic" and j % 6 == 0:
                scene = synthetic_scene(rng)
            elif scene is None:
                scene = lab_scene() if domain == "lab" else unseen_scene()
            grey, label, cam_pos, R, shadows, tidx = gen.sample(rng, scene, int(plan[j]))
            world = gen._built[1]
            assert grey.shape == (160, 160) and grey.std() > 3
            _check_view(gen.client, world, tidx, cam_pos, R, label, gen.intr, shadows, scene.lighting)
            checked += label.n_visible
            two_gate_views += label.other_gate_pixels >= fmt.GATE_PRESENT_MIN_PX
            geometric_visible += int(np.isin(label.state, (fmt.STATE_VISIBLE, fmt.STATE_UNCONFIRMED)).sum())
            if label.n_visible:
                assert label.gate_present
        assert checked > 60
        # the mask almost always agrees with projection + rays: a wrong axis, a flip or a half-pixel shift would not
        assert checked >= 0.97 * geometric_visible
        if domain == "lab":  # the lab's two gates: some views hold both (each view's count checked above)
            assert 0 < two_gate_views < 24, two_gate_views
    finally:
        gen.close()


def test_back_view_swaps_left_and_right():
    """Seen from behind, label 0 (TL) is the gate's front-TR corner, still at the image's top left."""
    cfg = DatasetConfig(domain="lab", n=1)
    gen = ShardGenerator(cfg)
    try:
        scene = lab_scene()
        world = gen._build(scene)
        gate = world.gate("gate_a")
        from gatenav.perception.offline.datasets.labels import confirm_with_mask, geometric_label
        from gatenav.sitl.camera import camera_pose

        for x, yaw, front in ((0.0, 0.0, True), (3.0, math.pi, False)):
            cam_pos, R = camera_pose(cfg.camera, [x, 0.0, 1.0], p.getQuaternionFromEuler([0, 0, yaw]))
            lab = geometric_label(gen.client, gate, gen.intr, cam_pos, R)
            _, seg = render_raw(gen.client, gen.intr, cam_pos, R, segmentation=True)
            lab = confirm_with_mask(lab, seg, gate)
            assert lab.from_front == front and lab.visible.all()
            tl, bl, br, tr = lab.corners
            assert tl[0] < tr[0] and tl[1] < bl[1]
            world_tl = gate.inner_corners_world[0 if front else 3]
            np.testing.assert_allclose(gate.corners_seen_from(cam_pos)[0], world_tl)
            # the relative pose: the gate is straight ahead
            assert lab.gate_in_cam[2] == pytest.approx(lab.distance, rel=0.02)
    finally:
        gen.close()


class SpyRenderer(TinyRenderer):
    """TinyRenderer that remembers every instance (registered by name in a test)."""

    made: list = []

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        SpyRenderer.made.append(self)


def test_the_generator_draws_each_scene_with_a_renderer_of_it(monkeypatch):
    """ShardGenerator makes its renderer by name, per scene, on its own client (body ids and rays agree)."""
    from gatenav.sitl.camera import registry

    monkeypatch.setitem(registry._RENDERERS, "spy", f"{__name__}:SpyRenderer")
    made = SpyRenderer.made
    made.clear()
    cfg = DatasetConfig(domain="synthetic", n=4, shard_size=4, shadows="on")
    gen = ShardGenerator(cfg, renderer="spy")
    try:
        rng = np.random.default_rng(3)
        first, second = synthetic_scene(rng), synthetic_scene(rng)
        gen.sample(rng, first, 4)
        gen.sample(rng, first, 4)
        assert len(made) == 1 and made[0].client == gen.client and made[0].shadows and made[0].lighting == first.lighting
        gen.sample(rng, second, 4)
        assert len(made) == 2 and made[0]._closed and not made[1]._closed and made[1].lighting == second.lighting
    finally:
        gen.close()
    assert made[1]._closed


class _NoGlHere:
    """A renderer that cannot start here: the generator draws with its fallback, tiny."""

    draws_client = False

    def __init__(self, *args, **kwargs):
        from gatenav.sitl.camera.registry import RendererUnavailable

        raise RendererUnavailable("no EGL (a test)")


def test_a_gl_dataset_needs_no_visuals_in_the_label_client_and_a_fallback_to_tiny_gets_them(monkeypatch, tmp_path):
    """The label client is built without visual shapes for gl (its rays see collision shapes only) and the
    random rooms' textures stay in memory: the shards are byte for byte the ones made with the visuals and
    PNG files. A renderer that falls back to tiny, which draws that client, gets them rebuilt."""
    from contextlib import nullcontext

    from gatenav.perception.offline.datasets import generate as gen_mod
    from gatenav.sitl.camera import registry

    cfg = DatasetConfig(domain="synthetic", n=8, shard_size=8, images_per_scene=4, seed=2,
                        camera=CameraConfig(renderer="gl"))
    built = []
    real_build = gen_mod.build_world

    def spy(client, spec, visuals=True):
        built.append(visuals)
        return real_build(client, spec, visuals=visuals)

    monkeypatch.setattr(gen_mod, "build_world", spy)
    generate_dataset(cfg, tmp_path / "bare", workers=1)
    assert built == [False, False]  # two rooms, neither with visuals
    monkeypatch.setattr(gen_mod, "build_world", lambda client, spec, visuals=True: real_build(client, spec))
    monkeypatch.setattr(gen_mod, "textures_in_memory", nullcontext)
    generate_dataset(cfg, tmp_path / "full", workers=1)
    assert _shards(tmp_path / "bare") == _shards(tmp_path / "full")

    monkeypatch.setattr(gen_mod, "build_world", spy)
    monkeypatch.setitem(registry._RENDERERS, "nogl", f"{__name__}:_NoGlHere")
    monkeypatch.setitem(registry.FALLBACKS, "nogl", "tiny")
    small = cfg.model_copy(update={"n": 4, "shard_size": 4})
    built.clear()
    ShardGenerator(small, renderer="nogl").close()  # (nothing built before the first sample)
    g = ShardGenerator(small, renderer="nogl")
    try:
        g.shard(0)
    finally:
        g.close()
    assert built == [False, True]  # built bare for the name, rebuilt with visuals for tiny
    g = ShardGenerator(small, renderer="tiny")
    try:
        want = g.shard(0)
    finally:
        g.close()
    g = ShardGenerator(small, renderer="nogl")
    try:
        got = g.shard(0)
    finally:
        g.close()
    for name in want:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)


def test_domains_hold_out_what_they_say():
    rng = np.random.default_rng(0)
    families, heights, ambient = set(), [], []
    for _ in range(40):
        s = synthetic_scene(rng)
        r = s.world.room
        families |= {r.floor.texture, r.walls.texture, r.ceiling.texture}
        families |= {o.surface.texture for o in s.world.objects}
        heights.append(r.size_m[2])
        ambient.append(s.lighting.ambient)
    lab = lab_scene().world
    families |= {lab.room.floor.texture, lab.room.walls.texture, lab.room.ceiling.texture}
    families |= {o.surface.texture for o in lab.objects}
    assert not families & set(UNSEEN_FAMILIES)
    assert set(HELD_OUT["texture_families"]) == set(UNSEEN_FAMILIES)
    u = unseen_scene()
    assert {u.world.room.floor.texture, u.world.room.walls.texture} <= set(UNSEEN_FAMILIES)
    assert u.world.room.size_m[2] > max(heights) and u.lighting.ambient < min(ambient)
    assert set(SYNTH_ROOM_FAMILIES) >= {"bricks", "gradient", "noise", "stripes", "tiles"}


def test_grid_sweep_is_the_papers():
    cfg = DatasetConfig(domain="lab")
    c = p.connect(p.DIRECT)
    try:
        world = build_world(c, lab_scene().world)
        poses = grid_sweep_poses(cfg, world, world.gate("gate_a"))
        heights = sorted({round(q.position[2], 3) for q in poses})
        assert heights == [0.5, 1.0, 1.5]
        assert len(poses) % 9 == 0 and len(poses) >= 27
        # the nodes are on a 1 m grid in front of the gate (x < 1.5 in the lab)
        xs = sorted({round(q.position[0], 6) for q in poses})
        assert all(x < 1.5 for x in xs) and np.allclose(np.diff(xs), 1.0)
    finally:
        p.disconnect(physicsClientId=c)


def test_poses_may_stand_just_past_another_gate_but_not_in_its_frame():
    """The view after the mission's turn (just behind gate_a, looking at gate_b) must be in the data."""
    from gatenav.perception.offline.datasets.poses import PoseSampler
    from gatenav.sitl.camera import camera_intrinsics

    cfg = DatasetConfig(domain="lab")
    c = p.connect(p.DIRECT)
    try:
        world = build_world(c, lab_scene().world)
        s = PoseSampler(cfg, world, world.gate("gate_b"), camera_intrinsics(cfg.camera))
        ga = world.gate("gate_a")  # at x = 1.5, passed along +x
        behind = ga.centre + 0.5 * ga.normal
        assert s.free(np.array([behind[0], behind[1], 1.0]))
        in_frame = ga.centre + 0.45 * ga.right  # in the right bar's slab
        assert not s.free(np.array([in_frame[0], in_frame[1], 1.0]))
        assert not s.free(np.array([ga.centre[0], ga.centre[1], 1.0]))
    finally:
        p.disconnect(physicsClientId=c)


def test_a_view_is_labelled_with_the_nearest_gate_in_view():
    """The oracle's rule, so the CNN learns what the mission servoes on (a random target made views ambiguous)."""
    from gatenav.perception.offline.datasets.generate import labelled_gate
    from gatenav.sitl.camera import camera_intrinsics, camera_pose
    from gatenav.perception.offline.datasets.poses import BodyPose

    cfg = DatasetConfig(domain="lab")
    intr = camera_intrinsics(cfg.camera)
    c = p.connect(p.DIRECT)
    try:
        world = build_world(c, lab_scene().world)
        ga, gb = world.gate("gate_a"), world.gate("gate_b")
        def label_at(x, y, yaw_deg, target, z=1.0):
            pose = BodyPose((x, y, z), (0.0, 0.0, np.radians(yaw_deg)))
            cam_pos, R = camera_pose(cfg.camera, pose.position, pose.quat)
            return labelled_gate(world, target, intr, cam_pos, R).name
        # 0.5 m past gate_a, turned back: straight down the axis gate_a's corners are out of view -> gate_b
        assert label_at(2.0, 0.0, 180.0, ga) == "gate_b"
        # 20 deg off the axis a corner of gate_a's back comes into view: it is the nearest gate in view
        assert label_at(2.1, 0.15, -150.0, gb, z=1.1) == "gate_a"
        # in front of gate_a looking at it, gate_b behind the camera
        assert label_at(0.0, 0.0, 0.0, gb) == "gate_a"
    finally:
        p.disconnect(physicsClientId=c)


def test_projection_fast_path_gives_the_same_doubles():
    # project_points and in_image take a fast path when every point is in front of the camera (the
    # labeller's and the oracle's common case); datasets regenerate bit-for-bit from their seeds and
    # flights are byte-identical, so it must give the very same doubles as the per-column formula
    from gatenav.config import CameraConfig
    from gatenav.hal.camera_model import in_image, project_points
    from gatenav.hal.geometry import quat_to_matrix
    from gatenav.sitl.camera import camera_intrinsics

    intr = camera_intrinsics(CameraConfig())
    rng = np.random.default_rng(3)
    all_front = 0
    for _ in range(3000):
        q = rng.normal(size=4)
        R = quat_to_matrix(q / np.linalg.norm(q))
        cam = rng.uniform(-3, 3, 3)
        pts = cam + R @ [0.0, 0.0, 2.0] + rng.uniform(-2.5, 2.5, (int(rng.integers(1, 9)), 3))
        uv, front = project_points(intr, cam, R, pts)
        pc = (pts - cam) @ R
        ref = np.full((len(pts), 2), np.nan)
        f = pc[:, 2] > 0.0
        ref[f, 0] = intr.fx * pc[f, 0] / pc[f, 2] + intr.cx
        ref[f, 1] = intr.fy * pc[f, 1] / pc[f, 2] + intr.cy
        assert (front == f).all() and np.array_equal(uv, ref, equal_nan=True)
        with np.errstate(invalid="ignore"):
            inside = (ref[:, 0] >= -0.5) & (ref[:, 0] < intr.width - 0.5) & (ref[:, 1] >= -0.5) & (ref[:, 1] < intr.height - 0.5)
        assert (in_image(intr, uv) == inside).all()
        all_front += bool(front.all())
    assert 300 < all_front < 2700  # both branches were taken
    edge = np.array([[-0.5, 3.0], [-0.5000000000000001, 3.0], [159.49999999999997, 3.0], [159.5, 3.0], [3.0, 159.5]])
    assert in_image(intr, edge).tolist() == [True, False, True, False, False]


@pytest.mark.parametrize("domain", ["synthetic", "lab"])
def test_no_gate_samples_show_no_gate_and_bars_samples_only_bars(domain):
    """``no_gate_share``: re-rendered with PyBullet's own renderer, a no-gate view has not one pixel of any
    gate, a bars view has the labelled gate's bars and no visible corner."""
    cfg = DatasetConfig(domain=domain, n=12, visibility_mix=(0, 0, 0, 0, 1), no_gate_share=0.5, shadows="off")
    gen = ShardGenerator(cfg)
    try:
        rng = np.random.default_rng(4)
        scene = None
        for j, kind in enumerate(["no_gate", "bars"] * 5):
            if domain == "synthetic" and j % 4 == 0:
                scene = synthetic_scene(rng)
            elif scene is None:
                scene = lab_scene()
            _, label, cam_pos, R, _, tidx = gen.sample(rng, scene, 0, kind)
            world = gen._built[1]
            _, seg = render_raw(gen.client, gen.intr, cam_pos, R, shadows=False, segmentation=True,
                                lighting=scene.lighting)
            assert label.n_visible == 0
            if kind == "no_gate":
                assert not np.isin(seg, [b for g in world.gates for b in g.body_ids]).any(), j
                assert not label.gate_present
            else:
                assert np.isin(seg, world.gates[tidx].body_ids).sum() >= fmt.GATE_PRESENT_MIN_PX, j
                assert label.gate_present
    finally:
        gen.close()


def test_no_gate_plan_keeps_its_share_on_every_class():
    plan = class_plan((0.6, 0.05, 0.1, 0.05, 0.2), 0, 10000)
    free = no_gate_plan(0.5, 0, 10000)
    zero = plan == 0
    assert abs(int(free[zero].sum()) - 0.5 * zero.sum()) <= 0.02 * zero.sum()
    assert not no_gate_plan(None, 0, 50).any()


def test_class_plan_follows_the_mix():
    plan = class_plan(PAPER_LAB_MIX, 0, 10000)
    counts = [int((plan == k).sum()) for k in (4, 3, 2, 1, 0)]
    for got, share in zip(counts, PAPER_LAB_MIX):
        assert abs(got - 10000 * share) <= 2
    np.testing.assert_array_equal(class_plan(PAPER_LAB_MIX, 100, 200), plan[100:200])


# --------------------------------------------------------------------------- storage


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """A tiny synthetic dataset generated in this process: 3 shards of 8."""
    d = tmp_path_factory.mktemp("ref")
    cfg = DatasetConfig(domain="synthetic", n=20, shard_size=8, images_per_scene=4, seed=5)
    manifest = generate_dataset(cfg, d, workers=1)
    return cfg, d, manifest


def test_manifest(reference):
    cfg, d, m = reference
    assert m["complete"] and m["n_images"] == 20 and len(m["shards"]) == 3
    assert m["seed"] == 5 and m["generator"]["config"]["domain"] == "synthetic"
    assert m["intrinsics"] == {"width": 160, "height": 160, "fx": 166.7, "fy": 166.7, "cx": 79.5, "cy": 79.5,
                               "name": "himax_hm01b0_crop_160x160"}
    assert m["crop"]["offset_on_sensor"] == [82, 42]
    h = m["visibility_histogram"]
    assert sum(h["achieved_counts"]) == 20 and h["achieved_counts"] == h["requested_counts"]
    assert [s["n"] for s in m["shards"]] == [8, 8, 4]
    for s in m["shards"]:
        assert fmt.sha256_file(d / s["file"]) == s["sha256"]
    a = fmt.read_shard(d / "shard-00002.npz")
    assert a["image"].shape == (4, 160, 160) and a["image"].dtype == np.uint8
    assert list(a["index"]) == [16, 17, 18, 19]
    assert set(a) == set(fmt.FIELDS)
    assert not list(d.glob("*.tmp"))


def test_same_seed_same_bytes_whatever_the_workers(reference, tmp_path):
    cfg, d, _ = reference
    generate_dataset(cfg, tmp_path, workers=2)
    assert _shards(tmp_path) == _shards(d)
    assert (tmp_path / "manifest.json").read_bytes() == (d / "manifest.json").read_bytes()
    other = tmp_path / "other"
    generate_dataset(cfg.model_copy(update={"seed": 6, "n": 8}), other, workers=1)
    assert _shards(other)["shard-00000.npz"] != _shards(d)["shard-00000.npz"]


def test_resume_after_interruption(reference, tmp_path, monkeypatch):
    cfg, d, _ = reference
    real = ShardGenerator.shard

    def dies_on_the_last(self, index, progress=None):
        if index == 2:
            raise KeyboardInterrupt  # the run is stopped while shard 2 renders
        return real(self, index, progress)

    monkeypatch.setattr(ShardGenerator, "shard", dies_on_the_last)
    with pytest.raises(KeyboardInterrupt):
        generate_dataset(cfg, tmp_path, workers=1)
    m = fmt.read_manifest(tmp_path)
    assert not m["complete"] and [s["index"] for s in m["shards"]] == [0, 1]
    assert sorted(_shards(tmp_path)) == ["shard-00000.npz", "shard-00001.npz"]
    monkeypatch.setattr(ShardGenerator, "shard", real)
    # debris a hard kill could leave: a half-written temp file, and a shard the manifest never listed
    (tmp_path / "shard-00002.npz.tmp").write_bytes(b"half")
    (tmp_path / "shard-00002.npz").write_bytes(b"not a finished shard")
    before = (tmp_path / "shard-00000.npz").stat().st_mtime_ns
    calls = []
    monkeypatch.setattr(ShardGenerator, "shard", lambda self, i, progress=None: calls.append(i) or real(self, i, progress))
    generate_dataset(cfg, tmp_path, workers=1)
    assert calls == [2]  # only the missing shard is rendered again
    assert (tmp_path / "shard-00000.npz").stat().st_mtime_ns == before
    assert _shards(tmp_path) == _shards(d) and not list(tmp_path.glob("*.tmp"))
    assert fmt.read_manifest(tmp_path)["complete"]
    # another config in the same directory is refused, not mixed in
    with pytest.raises(DatasetError, match="different dataset"):
        generate_dataset(cfg.model_copy(update={"seed": 99}), tmp_path, workers=1)


def test_checksums_detect_a_corrupted_shard(reference, tmp_path):
    import shutil

    _, d, _ = reference
    shutil.copytree(d, tmp_path / "ds")
    ds = tmp_path / "ds"
    assert fmt.verify(ds) == []
    f = ds / "shard-00001.npz"
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0xFF
    f.write_bytes(bytes(data))
    problems = fmt.verify(ds)
    assert len(problems) == 1 and "shard-00001.npz" in problems[0] and "sha256" in problems[0]
    with pytest.raises(DatasetError, match="shard-00001.npz"):
        fmt.DatasetReader(ds, verify=True)
    (ds / "shard-00002.npz").unlink()
    assert any("missing" in x for x in fmt.verify(ds))


def test_torch_reader(reference):
    import torch

    from gatenav.perception.offline.augment import Augmenter
    from gatenav.perception.offline.datasets.reader import GateShardDataset

    _, d, _ = reference
    ds = GateShardDataset(d)
    items = list(ds)
    assert len(items) == len(ds) == 20
    assert items[0]["image"].shape == (1, 160, 160) and items[0]["image"].dtype == torch.float32
    assert [int(x["index"]) for x in items] == list(range(20))
    loader = torch.utils.data.DataLoader(GateShardDataset(d, shuffle=True, transform=Augmenter()), batch_size=5)
    batches = list(loader)
    assert sum(len(b["index"]) for b in batches) == 20
    assert sorted(torch.cat([b["index"] for b in batches]).tolist()) == list(range(20))


# --------------------------------------------------------------------------- command line


def _run(argv):
    from gatenav.config import ConfigError
    from gatenav.perception.offline.datasets.cli import register

    parser = argparse.ArgumentParser(prog="gatenav")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as err:
        return ("error", str(err))


def test_cli_read_noise_picks_the_draw_and_the_manifest_says_which(tmp_path):
    """``--read-noise gaussian`` draws the sets made before the table (numpy's standard_normal); the default is the
    table. The first view's pose comes before any noise, so it is the same; its pixels differ only by noise."""
    from gatenav.perception.offline.datasets import format as fmt

    shards = {}
    for how in ("table", "gaussian"):
        out = tmp_path / how
        argv = ["dataset", "generate", "--domain", "lab", "--n", "2", "--out", str(out), "--seed", "9", "-q"]
        assert _run(argv + ([] if how == "table" else ["--read-noise", how])) == 0
        manifest = fmt.read_manifest(out)
        assert manifest["generator"]["config"]["camera"]["read_noise"] == how
        shards[how] = fmt.read_shard(out / manifest["shards"][0]["file"])
    a, b = shards["table"], shards["gaussian"]
    np.testing.assert_array_equal(a["corners"][0], b["corners"][0])
    d = a["image"][0].astype(float) - b["image"][0].astype(float)
    assert 0 < np.abs(d).mean() < 6 and abs(d.mean()) < 0.5 and d.std() == pytest.approx(3 * 2 ** 0.5, rel=0.25)


def test_cli_generate_and_inspect(tmp_path, capsys):
    out = tmp_path / "lab"
    assert _run(["dataset", "generate", "--domain", "lab", "--n", "12", "--out", str(out), "--seed", "3",
                 "--shard-size", "6"]) == 0
    cap = capsys.readouterr()
    assert "12 images in 2 shards" in cap.out and "12/12 images" in cap.err
    assert _run(["dataset", "inspect", str(out)]) == 0
    text = capsys.readouterr().out
    assert "domain lab, seed 3, 12 images" in text and "checksums: ok" in text
    from gatenav.perception.offline.data import load_arrays

    a = load_arrays(out, extra=("other_gate_pixels", "other_gate_distance", "distance"))
    two = a["other_gate_pixels"] >= 10
    assert (f"another gate in view: {two.sum()} (nearer than the labelled one: "
            f"{(two & (a['other_gate_distance'] < a['distance'])).sum()})") in text
    from PIL import Image

    sheet = Image.open(out / "contact_sheet.png")
    assert sheet.size[0] > 320
    assert _run(["dataset", "inspect", str(out), "--json", "--sheet", str(tmp_path / "s.png")]) == 0
    assert json.loads(capsys.readouterr().out.split("contact sheet:")[0])["n_images"] == 12
    # errors: one line naming the problem
    res = _run(["dataset", "generate", "--domain", "lab", "--n", "12", "--out", str(out), "--seed", "4", "-q"])
    assert res[0] == "error" and "different dataset" in res[1] and "\n" not in res[1]
    res = _run(["dataset", "generate", "--domain", "lab", "--n", "5", "--out", str(tmp_path / "m"), "--mix", "1,2", "-q"])
    assert res[0] == "error" and "--mix" in res[1]
    res = _run(["dataset", "inspect", str(tmp_path / "nothing")])
    assert res[0] == "error" and "nothing" in res[1]
    for bad in (["dataset", "generate", "--domain", "mars", "--n", "1", "--out", "x"],
                ["dataset", "generate", "--domain", "lab", "--n", "0", "--out", "x"]):
        with pytest.raises(SystemExit) as e:
            _run(bad)
        assert e.value.code == 2
    for sub in (["dataset", "generate", "--help"], ["dataset", "inspect", "--help"]):
        with pytest.raises(SystemExit) as e:
            _run(sub)
        assert e.value.code == 0


def test_oblique_views_mark_corners_the_gates_own_bar_hides_as_self_hidden():
    """Seen 50 deg off its axis, a corner of the gate's far side is covered by the gate's own bar: state 5
    (self-hidden), checked with rays of this test's own; head on, none is; a box on the line of sight makes
    a corner hidden (3), not self-hidden."""
    from gatenav.perception.offline.datasets.labels import geometric_label
    from gatenav.sitl.camera import camera_pose

    cfg = DatasetConfig(domain="lab", n=1)
    gen = ShardGenerator(cfg)
    try:
        world = gen._build(lab_scene())
        gate = world.gate("gate_a")
        n = gate.normal / np.linalg.norm(gate.normal)

        def view(angle_deg, dist=1.6):
            a = math.radians(angle_deg)
            yaw_axis = math.atan2(n[1], n[0])
            pos = gate.centre - dist * np.array([math.cos(yaw_axis + a), math.sin(yaw_axis + a), 0.0])
            pos[2] = gate.centre[2]
            d = gate.centre - pos
            cam_pos, R = camera_pose(cfg.camera, pos.tolist(), p.getQuaternionFromEuler([0, 0, math.atan2(d[1], d[0])]))
            return cam_pos, R, geometric_label(gen.client, gate, gen.intr, cam_pos, R)

        _, _, head_on = view(0.0)
        assert head_on.visible.all() and not (head_on.state == fmt.STATE_SELF_HIDDEN).any()
        cam_pos, R, lab = view(50.0)
        self_hidden = np.flatnonzero(lab.state == fmt.STATE_SELF_HIDDEN)
        assert len(self_hidden) >= 1 and not (lab.state == fmt.STATE_HIDDEN).any(), lab.state
        seen = gate.corners_seen_from(cam_pos)
        for k in self_hidden:
            assert 0 <= lab.corners[k, 0] < 160 and 0 <= lab.corners[k, 1] < 160  # in the image
            inward = (gate.centre - seen[k]) / np.linalg.norm(gate.centre - seen[k])
            target = seen[k] + 0.003 * math.sqrt(2.0) * inward
            hit = p.rayTest(cam_pos.tolist(), (cam_pos + 0.999 * (target - cam_pos)).tolist(), physicsClientId=gen.client)[0]
            assert hit[0] in gate.body_ids  # the mid-plane corner is behind the gate itself, nothing else
        # a box halfway along the line of sight to that corner: now something else is in the way
        k = int(self_hidden[0])
        mid = cam_pos + 0.5 * (seen[k] - cam_pos)
        box = p.createMultiBody(0, p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.03] * 3, physicsClientId=gen.client),
                                basePosition=mid.tolist(), physicsClientId=gen.client)
        try:
            blocked = geometric_label(gen.client, gate, gen.intr, cam_pos, R)
            assert blocked.state[k] == fmt.STATE_HIDDEN
        finally:
            p.removeBody(box, physicsClientId=gen.client)
    finally:
        gen.close()


def test_self_hidden_corners_load_as_visible_only_when_asked_and_only_from_datasets_that_have_them(tmp_path, oblique_lab):
    import shutil

    from gatenav.perception.offline.data import load_arrays

    d = tmp_path / "oblique"
    shutil.copytree(oblique_lab, d)  # its manifest is edited below
    m = json.loads((d / "manifest.json").read_text())
    assert "self-hidden" in m["labels"]["corner_state"]["5"]
    strict = load_arrays(d, extra=("corner_state",))
    state = strict["corner_state"]
    assert (state == fmt.STATE_SELF_HIDDEN).sum() > 0  # the sampler's oblique views have some
    np.testing.assert_array_equal(strict["visible"], state == fmt.STATE_VISIBLE)
    in_view = load_arrays(d, self_hidden_visible=True)
    assert "corner_state" not in in_view
    np.testing.assert_array_equal(in_view["visible"], (state == fmt.STATE_VISIBLE) | (state == fmt.STATE_SELF_HIDDEN))
    np.testing.assert_array_equal(in_view["image"], strict["image"])
    # a dataset made before the state existed has those corners as 3: refused, with what to do
    m["labels"]["corner_state"].pop("5")
    (d / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match="made before self-hidden corners .* run the command that made it again"):
        load_arrays(d, self_hidden_visible=True)
    assert load_arrays(d)["visible"].sum() == strict["visible"].sum()
