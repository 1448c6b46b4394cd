"""The Himax camera: intrinsics, pose, projection vs. TinyRenderer, post-processing, render worker."""

from __future__ import annotations

import math
import os
import signal
import time

import numpy as np
import pybullet as p
import pytest

from gatenav.config import CameraConfig
from gatenav.hal.types import CameraIntrinsics
from gatenav.sitl.camera import (
    HimaxCamera,
    Renderer,
    RenderWorker,
    band_intrinsics,
    blur_vector,
    camera_intrinsics,
    camera_pose,
    directional_box_blur,
    available_renderers,
    in_image,
    postprocess,
    project_points,
    render_raw,
    split_rows,
    vignetting_gain,
)
from gatenav.sitl.world import build_world, load_world


@pytest.fixture
def client():
    c = p.connect(p.DIRECT)
    yield c
    p.disconnect(physicsClientId=c)


@pytest.fixture(scope="module")
def two_gates():
    spec = load_world("two_gates")
    c = p.connect(p.DIRECT)
    world = build_world(c, spec)
    yield spec, c, world
    p.disconnect(physicsClientId=c)


def quat(roll=0.0, pitch=0.0, yaw=0.0):
    return p.getQuaternionFromEuler([roll, pitch, yaw])


def look_at_pose(eye, target):
    """A camera pose (cam_pos, R_world_from_cam) at ``eye`` looking at ``target``, image upright."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.asarray(eye, float), np.column_stack([x, y, z])


# --------------------------------------------------------------------------- intrinsics and pose


def test_intrinsics_crop_and_full():
    crop = camera_intrinsics(CameraConfig())
    assert (crop.width, crop.height) == (160, 160)
    assert crop.fx == crop.fy == pytest.approx(166.7)
    assert (crop.cx, crop.cy) == (79.5, 79.5)
    full = camera_intrinsics(CameraConfig(output="full"))
    assert (full.width, full.height, full.cx, full.cy) == (324, 244, 161.5, 121.5)
    assert full.fx == pytest.approx(166.7)
    # ~88 deg horizontal FOV on the sensor (edge to edge), ~51 deg on the crop
    assert math.degrees(2 * math.atan(324 / 2 / full.fx)) == pytest.approx(88.3, abs=0.2)
    assert math.degrees(2 * math.atan(160 / 2 / crop.fx)) == pytest.approx(51.3, abs=0.2)
    narrow = camera_intrinsics(CameraConfig(crop_size=(160, 96)))
    assert (narrow.width, narrow.height, narrow.cx, narrow.cy) == (160, 96, 79.5, 47.5)
    with pytest.raises(ValueError):
        camera_intrinsics(CameraConfig(crop_size=(400, 96)))


def test_camera_pose_level_yawed_pitched():
    cfg = CameraConfig()
    pos, r = camera_pose(cfg, [1.0, 2.0, 1.0], quat())
    np.testing.assert_allclose(pos, [1.025, 2.0, 1.015])
    # x right = body -y, y down = body -z, z forward = body +x
    np.testing.assert_allclose(r, [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-12)

    pos, r = camera_pose(cfg, [0, 0, 1], quat(yaw=math.pi / 2))
    np.testing.assert_allclose(pos, [0, 0.025, 1.015], atol=1e-12)
    np.testing.assert_allclose(r[:, 2], [0, 1, 0], atol=1e-12)  # looks along +y
    np.testing.assert_allclose(r[:, 0], [1, 0, 0], atol=1e-12)  # its right is +x

    a = math.radians(20)  # positive pitch: nose down
    pos, r = camera_pose(cfg, [0, 0, 1], quat(pitch=a))
    np.testing.assert_allclose(r[:, 2], [math.cos(a), 0, -math.sin(a)], atol=1e-12)
    np.testing.assert_allclose(pos, [0, 0, 1] + np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]]) @ [0.025, 0, 0.015])

    up = CameraConfig(mount_pitch_up_deg=10)
    _, r = camera_pose(up, [0, 0, 1], quat(yaw=math.pi))
    b = math.radians(10)
    np.testing.assert_allclose(r[:, 2], [-math.cos(b), 0, math.sin(b)], atol=1e-12)
    np.testing.assert_allclose(r[:, 0], [0, 1, 0], atol=1e-12)  # facing -x, right is +y
    # a 10 deg mount pitch cancels a 10 deg nose-down body pitch
    _, r = camera_pose(up, [0, 0, 1], quat(pitch=b, yaw=0.4))
    assert r[2, 2] == pytest.approx(0.0, abs=1e-12)
    for rr in (r,):
        np.testing.assert_allclose(rr.T @ rr, np.eye(3), atol=1e-12)
        assert np.linalg.det(rr) == pytest.approx(1.0)


def test_project_points_axes():
    intr = camera_intrinsics(CameraConfig())
    pos, r = camera_pose(CameraConfig(), [0, 0, 1], quat())
    ahead = pos + [2, 0, 0]
    pts = np.array([ahead, ahead + [0, 0.3, 0], ahead + [0, 0, 0.3], pos - [1, 0, 0]])
    uv, front = project_points(intr, pos, r, pts)
    np.testing.assert_allclose(uv[0], [79.5, 79.5])
    assert uv[1, 0] < 79.5 and uv[1, 1] == pytest.approx(79.5)  # world +y is to the left: small u
    assert uv[2, 1] < 79.5 and uv[2, 0] == pytest.approx(79.5)  # up is small v
    assert uv[1, 0] == pytest.approx(79.5 - 166.7 * 0.3 / 2)
    assert list(front) == [True, True, True, False] and np.isnan(uv[3]).all()
    assert list(in_image(intr, uv)) == [True, True, True, False]


# --------------------------------------------------------------------------- renderer vs projection








MARGIN_PX = 0.1  # rasterisation vs. projection, at pixel centres (measured: exact to < 0.02 px)


def _cross2(a, b):
    return a[0] * b[1] - a[1] * b[0]


def _convex_hull(pts):
    pts = sorted(map(tuple, pts))
    lower, upper = [], []
    for seq, out in ((pts, lower), (reversed(pts), upper)):
        for q in seq:
            while len(out) >= 2 and _cross2(np.subtract(out[-1], out[-2]), np.subtract(q, out[-2])) <= 0:
                out.pop()
            out.append(q)
    return np.array(lower[:-1] + upper[:-1])


def _signed_inside(hull, u, v):
    """Per pixel, the smallest distance inside the convex polygon (negative outside)."""
    d = np.full(u.shape, np.inf)
    for a, b in zip(hull, np.roll(hull, -1, axis=0)):
        e = b - a
        n = np.array([-e[1], e[0]]) / np.linalg.norm(e)  # inward for a counter-clockwise hull
        d = np.minimum(d, (u - a[0]) * n[0] + (v - a[1]) * n[1])
    return d


@pytest.mark.parametrize(
    "intr",
    [
        camera_intrinsics(CameraConfig()),
        camera_intrinsics(CameraConfig(output="full")),
        CameraIntrinsics(width=96, height=64, fx=70.0, fy=90.0, cx=40.25, cy=37.0, name="odd"),
    ],
    ids=["crop", "full", "off-centre"],
)
def test_box_silhouette_matches_projection(client, intr):
    """Every pixel centre well inside the projected box is the box's, every one well outside is not."""
    rng = np.random.default_rng(7)
    half = np.array([0.15, 0.1, 0.08])
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half.tolist(), rgbaColor=[1, 1, 1, 1], physicsClientId=client)
    body = p.createMultiBody(0, -1, vis, physicsClientId=client)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    vv, uu = np.mgrid[0 : intr.height, 0 : intr.width]
    for _ in range(6):
        centre = rng.uniform([-0.3, -0.3, 0.6], [0.3, 0.3, 1.4])
        q = p.getQuaternionFromEuler(rng.uniform(-np.pi, np.pi, 3).tolist())
        p.resetBasePositionAndOrientation(body, centre.tolist(), q, physicsClientId=client)
        eye = centre + rng.uniform([-1.6, -0.4, -0.3], [-1.0, 0.4, 0.3])
        cam_pos, r = look_at_pose(eye, centre + rng.uniform(-0.1, 0.1, 3))
        rb = np.array(p.getMatrixFromQuaternion(q)).reshape(3, 3)
        verts = centre + (signs * half) @ rb.T
        uv, front = project_points(intr, cam_pos, r, verts)
        assert front.all()
        _, seg = render_raw(client, intr, cam_pos, r, segmentation=True)
        mask = seg == body
        d = _signed_inside(_convex_hull(uv), uu, vv)
        assert mask[d > MARGIN_PX].all(), "pixels inside the projected box are not the box"
        assert not mask[d < -MARGIN_PX].any(), "pixels outside the projected box are the box"
        assert mask.sum() > 50


def test_left_right_up_down(client):
    """An object to the camera's left appears at small u, one above at small v, in the grey image too."""
    cfg = CameraConfig()
    cam = HimaxCamera(cfg, np.random.default_rng(0), renderer="tiny")  # it draws the bodies added to the client
    tiny = cam.make_renderer(client=client)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.05, 0.05, 0.05], rgbaColor=[1, 1, 1, 1], physicsClientId=client)
    body_pos, body_q = [0, 0, 1], quat(yaw=0.3)
    cam_pos, r = cam.pose(body_pos, body_q)
    empty = cam.render_raw(tiny, body_pos, body_q)
    for offset, check in (
        (-0.4 * r[:, 0], lambda u, v: u < 50 and abs(v - 79.5) < 5),  # camera's left
        (0.4 * r[:, 0], lambda u, v: u > 110 and abs(v - 79.5) < 5),  # right
        (-0.4 * r[:, 1], lambda u, v: v < 50 and abs(u - 79.5) < 5),  # up
        (0.4 * r[:, 1], lambda u, v: v > 110 and abs(u - 79.5) < 5),  # down
    ):
        b = p.createMultiBody(0, -1, vis, basePosition=(cam_pos + 1.5 * r[:, 2] + offset).tolist(), physicsClientId=client)
        grey = cam.render_raw(tiny, body_pos, body_q)
        vs, us = np.nonzero(grey != empty)
        assert len(us) > 10
        assert check(us.mean(), vs.mean()), (offset, us.mean(), vs.mean())
        (uv,), _ = cam.project(body_pos, body_q, [p.getBasePositionAndOrientation(b, physicsClientId=client)[0]])
        # the box's centre projects inside the changed region, near its middle (perspective shifts it a little)
        assert us.min() < uv[0] < us.max() and vs.min() < uv[1] < vs.max()
        assert abs(us.mean() - uv[0]) < 2.0 and abs(vs.mean() - uv[1]) < 2.0
        p.removeBody(b, physicsClientId=client)
    # the world's "left" of a drone facing +x is +y: seen at small u
    world_left = np.array([0, 1.0, 0])
    assert np.dot(world_left, cam.pose([0, 0, 1], quat())[1][:, 0]) < 0


def test_gate_corners_in_front_of_gate(two_gates):
    """From the start pose, gate_a's projected inner corners lie on gate_a's pixels (within 1 px)."""
    spec, c, world = two_gates
    gate = world.gate("gate_a")
    ids = np.array(gate.body_ids)
    for cfg in (CameraConfig(), CameraConfig(output="full")):
        cam = HimaxCamera(cfg, np.random.default_rng(0), spec)
        for body_pos, q in (([0, 0, 1.0], quat()), ([0.2, 0.15, 0.95], quat(roll=0.05, pitch=0.03, yaw=-0.15))):
            cam_pos, _ = cam.pose(body_pos, q)
            corners = gate.corners_seen_from(cam_pos)
            uv, front = cam.project(body_pos, q, corners)
            assert front.all() and in_image(cam.intrinsics, uv).all()
            # image order: TL, BL, BR, TR
            tl, bl, br, tr = uv
            assert tl[0] < tr[0] and bl[0] < br[0] and tl[1] < bl[1] and tr[1] < br[1]
            _, seg = cam.render_raw(cam.make_renderer(client=c), body_pos, q, segmentation=True)
            on_gate = np.isin(seg, ids)
            for u, v in uv:
                iu, iv = int(round(u)), int(round(v))
                assert on_gate[iv - 1 : iv + 2, iu - 1 : iu + 2].any(), (u, v)
            # the middle of the opening is not the gate
            (mid,), _ = cam.project(body_pos, q, [gate.centre])
            assert not on_gate[int(round(mid[1])), int(round(mid[0]))]
            # just outside the outer corners is not gate_a either (3 px out along the diagonal)
            ouv, _ = cam.project(body_pos, q, gate.corners_seen_from(cam_pos, outer=True))
            centre_uv = ouv.mean(axis=0)
            for pt in ouv:
                out = pt + 3 * (pt - centre_uv) / np.linalg.norm(pt - centre_uv)
                iu, iv = int(round(out[0])), int(round(out[1]))
                if 0 <= iu < cam.intrinsics.width and 0 <= iv < cam.intrinsics.height:
                    assert not on_gate[iv, iu]


# --------------------------------------------------------------------------- post-processing


def test_postprocess_deterministic_and_noisy():
    cfg = CameraConfig()
    raw = np.full((160, 160), 120, np.uint8)
    a = HimaxCamera(cfg, np.random.default_rng(5)).postprocess(raw)
    b = HimaxCamera(cfg, np.random.default_rng(5)).postprocess(raw)
    c = HimaxCamera(cfg, np.random.default_rng(6)).postprocess(raw)
    assert a.dtype == np.uint8 and a.shape == (160, 160)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    gain = vignetting_gain(cfg)
    resid = a.astype(float) - 120 * gain
    assert resid.std() == pytest.approx(3.0, rel=0.1)
    # no noise, no vignetting: identity
    quiet = CameraConfig(noise_std_dn=0, vignetting=0)
    np.testing.assert_array_equal(postprocess(quiet, raw, np.random.default_rng(0)), raw)
    # clipping
    hot = postprocess(CameraConfig(noise_std_dn=50, vignetting=0), np.full((8, 8), 250, np.uint8), np.random.default_rng(0))
    assert hot.max() == 255


def test_table_read_noise_is_numpys_float32_arithmetic_on_16_bit_quantiles():
    """The compiled "table" pass against the same sum in numpy, from the same rng state: bit for bit,
    with vignetting and clipping; the rng advances by one 64-bit word for four pixels."""
    from statistics import NormalDist

    from gatenav.sitl.camera.postprocess import noise_table, table_noise_words

    table = noise_table()
    inv = NormalDist().inv_cdf
    for k in (0, 1, 32767, 32768, 65535):
        assert table[k] == np.float32(inv((k + 0.5) / 65536))
    assert table.dtype == np.float32 and float(table.mean()) == pytest.approx(0.0, abs=1e-6)
    assert float(table.std()) == pytest.approx(1.0, abs=1e-4) and abs(float(table[0])) < 4.33
    for cfg in (CameraConfig(), CameraConfig(noise_std_dn=40.0, vignetting=0.0), CameraConfig(output="full")):
        shape = (cfg.crop_size[1], cfg.crop_size[0]) if cfg.output == "crop" else cfg.sensor_size[::-1]
        raw = np.random.default_rng(1).integers(0, 256, shape, dtype=np.uint8)
        a_rng, b_rng = np.random.default_rng(7), np.random.default_rng(7)
        out = postprocess(cfg, raw, a_rng, vignetting_gain(cfg))
        words = table_noise_words(b_rng, raw.size).reshape(shape)
        img = raw.astype(np.float32)
        if cfg.vignetting > 0:
            img = img * vignetting_gain(cfg)
        want = np.clip(np.rint(img + table[words] * np.float32(cfg.noise_std_dn)), 0, 255).astype(np.uint8)
        np.testing.assert_array_equal(out, want)
        assert a_rng.bit_generator.state == b_rng.bit_generator.state
        if cfg.noise_std_dn >= 40:
            assert (out == 255).any() and (out == 0).any()  # both clips exercised


def test_table_read_noise_is_gaussian_and_white():
    """On a flat grey frame: the residual's mean, std and tails are N(0, 3^2)'s; neighbouring pixels (which
    share a 64-bit draw four at a time) and successive frames are uncorrelated."""
    cfg = CameraConfig(vignetting=0.0, noise_std_dn=3.0)
    rng = np.random.default_rng(3)
    flat = np.full((160, 160), 128, np.uint8)
    frames = np.stack([postprocess(cfg, flat, rng).astype(float) - 128 for _ in range(40)])  # 1,024,000 px
    assert abs(frames.mean()) < 0.02 and frames.std() == pytest.approx(3.0, rel=0.01)
    # rint(3 z) = 0 for |z| < 1/6: P = 0.1324; |.| >= 6 DN for |z| >= 11/6: P = 0.0668
    assert (frames == 0).mean() == pytest.approx(0.1324, abs=0.003)
    assert (np.abs(frames) >= 6).mean() == pytest.approx(0.0668, abs=0.002)
    for lag in (1, 2, 3, 4):
        r = np.corrcoef(frames[:, :, lag:].ravel(), frames[:, :, :-lag].ravel())[0, 1]
        assert abs(r) < 0.01, (lag, r)
    assert abs(np.corrcoef(frames[1:].ravel(), frames[:-1].ravel())[0, 1]) < 0.01
    g = CameraConfig(vignetting=0.0, noise_std_dn=3.0, read_noise="gaussian")
    want = np.clip(np.rint(np.float32(128) + np.random.default_rng(3).standard_normal((160, 160), dtype=np.float32)
                           * np.float32(3.0)), 0, 255).astype(np.uint8)
    np.testing.assert_array_equal(postprocess(g, flat, np.random.default_rng(3)), want)  # the draw before


def test_vignetting_full_sensor_corners_and_crop():
    full = CameraConfig(output="full", vignetting=0.35, noise_std_dn=0)
    g = vignetting_gain(full)
    assert g.shape == (244, 324)
    for corner in (g[0, 0], g[0, -1], g[-1, 0], g[-1, -1]):
        assert corner == pytest.approx(0.65, abs=1e-6)
    assert g[121:123, 161:163].min() > 0.999
    img = postprocess(full, np.full((244, 324), 200, np.uint8), np.random.default_rng(0))
    assert img[0, 0] == 130 and img[122, 162] == 200
    crop = vignetting_gain(CameraConfig(vignetting=0.35))
    # the crop is the sensor's centre window: it sees the same gain there, so less darkening
    np.testing.assert_allclose(crop, g[42 : 42 + 160, 82 : 82 + 160], rtol=1e-6)
    assert crop[0, 0] > 0.65 + 0.1 and crop[0, 0] < crop[80, 80]


def test_motion_blur():
    cfg = CameraConfig(motion_blur=True, exposure_s=0.01, noise_std_dn=0, vignetting=0)
    intr = camera_intrinsics(cfg)
    # turning left (positive yaw rate) sweeps the scene to the right; pitching nose-down sweeps it up
    du, dv = blur_vector(cfg, intr, body_omega=[0, 0, 2.0])
    assert du == pytest.approx(166.7 * 2.0 * 0.01) and dv == pytest.approx(0.0, abs=1e-9)
    du, dv = blur_vector(cfg, intr, body_omega=[0, 1.0, 0])
    assert dv < 0 and abs(du) < 1e-9
    # flying left (world +y, drone facing +x) sweeps the scene to the right
    du, _ = blur_vector(cfg, intr, body_quat=quat(), body_vel=[0, 1.0, 0])
    assert du == pytest.approx(166.7 * 1.0 / 2.0 * 0.01, rel=1e-6)
    with pytest.raises(ValueError):
        blur_vector(cfg, intr, body_vel=[1, 0, 0])

    edge = np.zeros((160, 160), np.uint8)
    edge[:, 30:] = 200
    blurred = directional_box_blur(edge, 10.0, 0.0)
    row = blurred[20]
    assert row[:24].max() == 0 and row[37:].min() == 200  # only a ~10 px band changes
    assert 0 < row[30] < 200
    with pytest.raises(ValueError, match="output size"):
        postprocess(CameraConfig(), np.zeros((40, 60), np.uint8), np.random.default_rng(0))
    assert np.array_equal(directional_box_blur(edge, 0.2, 0.1), edge.astype(np.float32))
    cam = HimaxCamera(cfg, np.random.default_rng(0))
    out = cam.postprocess(edge, body_quat=quat(), body_omega=[0, 0, 6.0])
    assert (out[20, 20:40] > 0).sum() > (edge[20, 20:40] > 0).sum()
    still = HimaxCamera(cfg.model_copy(update={"motion_blur": False}), np.random.default_rng(0))
    np.testing.assert_array_equal(still.postprocess(edge, body_quat=quat(), body_omega=[0, 0, 6.0]), edge)


# --------------------------------------------------------------------------- render worker


def test_render_worker_matches_in_process(two_gates):
    spec, c, _ = two_gates
    cfg = CameraConfig()
    cam = HimaxCamera(cfg, np.random.default_rng(0), spec)
    poses = [([0, 0, 1.0], quat()), ([0.5, -0.2, 1.1], quat(0.05, -0.1, 0.2)), ([2.5, 0.1, 1.0], quat(yaw=math.pi))]
    with RenderWorker(cfg, spec, timeout_s=30) as worker:
        assert worker.intrinsics == cam.intrinsics
        for i, (pos, q) in enumerate(poses):
            worker.submit(i, pos, q)
        assert worker.pending == 3
        # collected out of order
        for i in (2, 0, 1):
            img = worker.collect(i)
            np.testing.assert_array_equal(img, cam.render_raw(cam.make_renderer(client=c), *poses[i]))
            assert img.dtype == np.uint8 and img.shape == (160, 160)
        assert worker.pending == 0
        with pytest.raises(KeyError):
            worker.collect(99)
        with pytest.raises(ValueError):
            worker.submit(5, *poses[0])
            worker.submit(5, *poses[0])
        worker.collect(5)
        proc = worker._proc
    assert not proc.is_alive() and proc.exitcode == 0
    worker.close()  # twice is fine
    with pytest.raises(RuntimeError, match="closed"):
        worker.submit(7, *poses[0])
    with pytest.raises(RuntimeError, match="closed"):
        worker.collect(7)
    # noise in the caller, with the caller's rng: deterministic
    a = HimaxCamera(cfg, np.random.default_rng(3)).postprocess(img)
    b = HimaxCamera(cfg, np.random.default_rng(3)).postprocess(img)
    np.testing.assert_array_equal(a, b)


def test_split_rows_cover_the_image():
    for h in (1, 7, 160, 244):
        for n in (1, 2, 3, 8):
            bands = split_rows(h, n)
            assert bands[0][0] == 0 and bands[-1][1] == h
            assert all(b[0] < b[1] for b in bands)
            assert all(a[1] == b[0] for a, b in zip(bands, bands[1:]))
            assert max(b[1] - b[0] for b in bands) - min(b[1] - b[0] for b in bands) <= 1
    with pytest.raises(ValueError):
        band_intrinsics(camera_intrinsics(CameraConfig()), (100, 200))


def test_bands_stack_to_the_whole_frame(two_gates):
    """Rendering in bands (how the pipeline shares a frame between processes) draws the same image."""
    spec, c, _ = two_gates
    cfg = CameraConfig()
    intr = camera_intrinsics(cfg)
    rng = np.random.default_rng(4)
    for _ in range(6):
        q = quat(rng.normal(0, 0.1), rng.normal(0, 0.1), rng.uniform(-math.pi, math.pi))
        cam_pos, r = camera_pose(cfg, [rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(0.3, 2)], q)
        whole = render_raw(c, intr, cam_pos, r).astype(int)
        for n in (2, 3):
            parts = [render_raw(c, band_intrinsics(intr, rows), cam_pos, r) for rows in split_rows(intr.height, n)]
            diff = np.abs(np.vstack(parts).astype(int) - whole)
            assert whole.std() > 5  # a real scene, not a blank frame
            assert (diff > 0).mean() < 1e-3 and diff.max() <= 16


def test_render_worker_draws_its_band(two_gates):
    spec, c, _ = two_gates
    cfg = CameraConfig()
    intr = camera_intrinsics(cfg)
    pos, q = [0.2, 0.1, 1.0], quat(0.03, -0.05, 0.1)
    with RenderWorker(cfg, spec, rows=(60, 160)) as worker:
        assert worker.intrinsics.height == 100
        worker.submit(0, pos, q)
        band = worker.collect(0)
    cam_pos, r = camera_pose(cfg, pos, q)
    np.testing.assert_array_equal(band, render_raw(c, band_intrinsics(intr, (60, 160)), cam_pos, r))
    assert band.shape == (100, 160)


def test_render_worker_death_is_an_error_not_a_hang():
    spec = load_world("empty_room")
    worker = RenderWorker(CameraConfig(), spec, timeout_s=20)
    try:
        worker.wait_ready(timeout=20)
        os.kill(worker.pid, signal.SIGKILL)
        worker._proc.join(5)
        t0 = time.monotonic()
        with pytest.raises(RuntimeError, match="died"):  # from submit (broken pipe) or collect
            worker.submit(1, [0, 0, 1], quat())
            worker.collect(1)
        assert time.monotonic() - t0 < 5
    finally:
        worker.close()
    assert not worker.alive


def test_render_worker_times_out(monkeypatch):
    spec = load_world("empty_room")
    with RenderWorker(CameraConfig(), spec) as worker:
        worker.wait_ready(timeout=20)
        os.kill(worker.pid, signal.SIGSTOP)  # alive but stuck
        try:
            worker.submit(1, [0, 0, 1], quat())
            with pytest.raises(RuntimeError, match="no frame 1 within 0.5 s"):
                worker.collect(1, timeout=0.5)
        finally:
            os.kill(worker.pid, signal.SIGCONT)


def test_textured_meshes_render_from_outside(client):
    """Textured boxes and cylinders (UV-mapped meshes) are visible and show their pattern."""
    from gatenav.sitl.world import world_from_dict

    tex = {"color": [0.9, 0.9, 0.9], "texture": "checker", "texture_scale_m": 0.05}
    spec = world_from_dict(
        {
            "room": {"size_m": [6, 6, 3], "floor": {"texture": "none"}},
            "objects": [
                {"name": "crate", "shape": "box", "position_m": [1.5, 0.4, 1.0], "size_m": [0.4, 0.4, 0.4], "yaw_deg": 30, "surface": tex},
                {"name": "drum", "shape": "cylinder", "position_m": [1.5, -0.4, 1.0], "size_m": [0.2, 0.5], "surface": tex},
            ],
        }
    )
    world = build_world(client, spec)
    ids = {n: b for b, n in world.body_names.items()}
    cam = HimaxCamera(CameraConfig(), np.random.default_rng(0), spec)
    grey, seg = cam.render_raw(cam.make_renderer(client=client), [0, 0, 1.0], quat(), segmentation=True)
    for name, side in (("crate", "left"), ("drum", "right")):
        mask = seg == ids[name]
        assert mask.sum() > 300, name
        us = np.nonzero(mask)[1]
        assert (us.mean() < 79.5) == (side == "left")
        assert grey[mask].std() > 20, f"{name} shows no texture"


# --------------------------------------------------------------------------- renderers


def test_tiny_renderer_owns_its_world_or_draws_a_given_client(two_gates):
    """TinyRenderer(spec) builds the world in a client of its own and draws what render_raw draws there."""
    from gatenav.sitl.camera import Lighting, TinyRenderer

    spec, c, world = two_gates
    cfg = CameraConfig()
    intr = camera_intrinsics(cfg)
    cam_pos, r = camera_pose(cfg, [0.3, -0.2, 1.05], quat(0.04, -0.06, 0.15))
    want_grey, want_seg = render_raw(c, intr, cam_pos, r, shadows=True, segmentation=True)
    own = TinyRenderer(spec, shadows=True)
    assert own.client != c and own.world.body_names == world.body_names
    grey, seg = own.render(intr, cam_pos, r, segmentation=True)
    np.testing.assert_array_equal(grey, want_grey)
    np.testing.assert_array_equal(seg, want_seg)
    np.testing.assert_array_equal(own.render(intr, cam_pos, r), want_grey)
    # the renderer's own light is the one drawn
    dim = TinyRenderer(client=c, shadows=True, lighting=Lighting(ambient=0.3)).render(intr, cam_pos, r)
    assert dim.mean() < want_grey.mean() - 20
    own.close()
    own.close()  # idempotent
    assert not p.isConnected(own.client)
    with pytest.raises(RuntimeError, match="closed"):
        own.render(intr, cam_pos, r)
    with TinyRenderer(client=c) as borrowed:
        assert borrowed.world is None
    assert p.isConnected(c)  # a given client is the caller's: not disconnected
    with pytest.raises(ValueError, match="world_spec"):
        TinyRenderer()


def test_make_renderer_by_name():
    from gatenav.hal.config_base import ConfigError
    from gatenav.sitl.camera import TinyRenderer, make_renderer

    assert available_renderers()[0] == "tiny"
    with make_renderer("tiny", load_world("empty_room"), shadows=True) as r:
        assert isinstance(r, TinyRenderer) and r.shadows
    with pytest.raises(ConfigError, match=r"unknown renderer 'nope' \(allowed: tiny"):
        make_renderer("nope", load_world("empty_room"))


class FlatRenderer(Renderer):
    """A stand-in renderer (registered by name in a test): a constant image, and what it was asked."""

    made: list = []

    def __init__(self, world_spec, *, shadows, lighting, client=None):
        self.world_spec, self.shadows, self.client = world_spec, shadows, client
        self.calls: list = []
        self.closed = False
        FlatRenderer.made.append(self)

    def render(self, intrinsics, cam_pos, R_world_from_cam, *, segmentation=False):
        self.calls.append((intrinsics, np.array(cam_pos), np.array(R_world_from_cam)))
        grey = np.full((intrinsics.height, intrinsics.width), 77, np.uint8)
        return (grey, np.full(grey.shape, -1, np.int32)) if segmentation else grey

    def close(self):
        self.closed = True


def test_the_pipeline_draws_with_the_named_renderer(monkeypatch):
    """A renderer registered by name is what CameraPipeline draws with: the extension point works end to end."""
    from gatenav.sitl.camera import CameraPipeline, registry

    monkeypatch.setitem(registry._RENDERERS, "flat", f"{__name__}:FlatRenderer")
    FlatRenderer.made.clear()
    spec = load_world("empty_room")
    cfg = CameraConfig(render_workers=0, aideck_worker=False, noise_std_dn=0, vignetting=0, shadows=True)
    pipe = CameraPipeline(cfg, np.random.default_rng(0), spec, renderer="flat")
    try:
        (flat,) = FlatRenderer.made
        assert flat.world_spec is spec and flat.shadows and flat.client is None
        pos, q = (0.5, 0.2, 1.0), quat(yaw=0.4)
        pipe.on_tick(0.0, pos, q, (0, 0, 0), (0, 0, 0))
        pipe.on_tick(cfg.latency_s, pos, q, (0, 0, 0), (0, 0, 0))
        frame = pipe.latest()
        assert frame is not None and (frame.image == 77).all() and frame.image.shape == (160, 160)
        (intr, cam_pos, r), = flat.calls
        want_pos, want_r = camera_pose(cfg, pos, q)
        assert intr == camera_intrinsics(cfg)
        np.testing.assert_array_equal(cam_pos, want_pos)
        np.testing.assert_array_equal(r, want_r)
    finally:
        pipe.close()
    assert flat.closed


def _contract_world():
    from gatenav.sitl.world import world_from_dict

    return world_from_dict({
        "room": {"size_m": [6, 5, 3]},
        "gates": [{"name": "g", "position_m": [1.5, 0.0]}],
        "objects": [{"name": "crate", "shape": "box", "position_m": [1.2, 1.0, 0.6], "size_m": [0.4, 0.3, 0.5],
                     "yaw_deg": 25, "surface": {"color": [0.3, 0.5, 0.9], "texture": "tiles"}}],
    })


@pytest.mark.parametrize("name", available_renderers())
def test_every_renderer_keeps_the_interface_contract(name):
    """Projection geometry, build_world's body ids, same call same bytes: what any renderer must keep."""
    from gatenav.sitl.camera import make_renderer
    from gatenav.sitl.world import build_world

    spec = _contract_world()
    c = p.connect(p.DIRECT)
    try:
        ids = build_world(c, spec)
    finally:
        p.disconnect(physicsClientId=c)
    crate = next(b for b, n in ids.body_names.items() if n == "crate")
    gate_ids = np.array(ids.gate("g").body_ids)
    o = spec.objects[0]
    half = np.array(o.size_m) / 2
    yaw = math.radians(o.yaw_deg)
    rot = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    verts = np.array(o.position_m) + (signs * half) @ rot.T
    intr = camera_intrinsics(CameraConfig())
    vv, uu = np.mgrid[0 : intr.height, 0 : intr.width]
    with make_renderer(name, spec) as r:
        for eye in ([-0.8, 0.2, 1.0], [-0.3, -0.4, 1.3]):
            cam_pos, rc = look_at_pose(eye, [1.3, 0.5, 0.8])
            grey, seg = r.render(intr, cam_pos, rc, segmentation=True)
            assert grey.dtype == np.uint8 and grey.shape == (intr.height, intr.width)
            assert seg.dtype == np.int32 and seg.shape == grey.shape
            uv, front = project_points(intr, cam_pos, rc, verts)
            assert front.all()
            d = _signed_inside(_convex_hull(uv), uu, vv)
            mask = seg == crate
            assert mask[d > 1.0].all() and not mask[d < -1.0].any() and mask.sum() > 100
            # the gate's projected inner corners lie on the gate's pixels
            g = ids.gate("g")
            guv, _ = project_points(intr, cam_pos, rc, g.corners_seen_from(cam_pos))
            on_gate = np.isin(seg, gate_ids)
            for u, v in guv[in_image(intr, guv)]:
                iu, iv = int(round(u)), int(round(v))
                assert on_gate[max(0, iv - 1) : iv + 2, max(0, iu - 1) : iu + 2].any()
            again_grey, again_seg = r.render(intr, cam_pos, rc, segmentation=True)
            np.testing.assert_array_equal(again_grey, grey)
            np.testing.assert_array_equal(again_seg, seg)
            np.testing.assert_array_equal(r.render(intr, cam_pos, rc), grey)


def test_the_config_picks_the_renderer_and_a_bad_name_is_a_config_error_naming_the_field():
    from gatenav.config import ConfigError, load_config
    from gatenav.sitl.simulator import Simulation

    cfg = load_config(None, {"sitl.gap8.detector": "oracle", "sitl.sensors.camera.renderer": "no_such_renderer"})
    with pytest.raises(ConfigError, match=r"sitl\.sensors\.camera\.renderer: unknown renderer 'no_such_renderer' "
                                          r"\(allowed: tiny"):
        Simulation(cfg)
    for name, cls in (("tiny", "TinyRenderer"), (None, "GLRenderer")):  # None: the default, gl
        ov = {"sitl.gap8.detector": "oracle", "sitl.sensors.camera.aideck_worker": False}
        sim = Simulation(load_config(None, ov if name is None else {**ov, "sitl.sensors.camera.renderer": name}))
        try:
            assert type(sim.camera._renderer).__name__ == cls
        finally:
            sim.close()
