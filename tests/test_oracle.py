"""The oracle's compiled truth against the numpy projection it replaced, on random poses in a gate track."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gatenav.config import CameraConfig, OracleConfig
from gatenav.hal.camera_model import in_image, project_points
from gatenav.sitl.camera import camera_intrinsics, camera_pose
from gatenav.sitl.oracle import OracleDetector
from gatenav.sitl.world import load_world
from gatenav.sitl.world.layout import gate_geometry


def reference_truth(intr, cfg: OracleConfig, gates, cam_pos, R):
    """The numpy search the kernel replaced: nearest gate within range, all corners in front, enough in the image."""
    best, best_d = (None, None, None), np.inf
    for g in gates:
        d = float(np.linalg.norm(g.centre - cam_pos))
        if d > cfg.max_range_m or d >= best_d:
            continue
        uv, front = project_points(intr, cam_pos, R, g.corners_seen_from(cam_pos))
        if not front.all():
            continue
        inside = in_image(intr, uv)
        if int(inside.sum()) < cfg.min_visible_corners:
            continue
        best, best_d = (g, uv, inside), d
    return best


@pytest.mark.parametrize("world", ["two_gates", "gate_track"])
def test_compiled_truth_matches_the_numpy_projection(world):
    gates = [gate_geometry(g) for g in load_world(world).gates]
    cam_cfg = CameraConfig()
    cfg = OracleConfig()
    oracle = OracleDetector(cfg, cam_cfg, gates, np.random.default_rng(0))
    intr = camera_intrinsics(cam_cfg)
    rng = np.random.default_rng(1)
    import pybullet as p

    seen = from_back = none = 0
    for _ in range(3000):
        g = gates[rng.integers(len(gates))]
        # around a gate, facing it more or less, from either side and close enough to be inside it
        pos = g.centre + rng.normal(0.0, [1.5, 1.5, 0.3])
        look = g.centre - pos
        yaw = np.arctan2(look[1], look[0]) + rng.normal(0.0, 0.6)
        quat = p.getQuaternionFromEuler([rng.normal(0, 0.15), rng.normal(0, 0.15), float(yaw)])
        cam_pos, R = camera_pose(cam_cfg, pos, quat)
        want = reference_truth(intr, cfg, gates, cam_pos, R)
        got = oracle.truth(cam_pos, R)
        assert got[0] is want[0]
        if want[0] is None:
            none += 1
            assert not got[2].any()
            continue
        seen += 1
        from_back += not want[0].seen_from_front(cam_pos)
        np.testing.assert_allclose(got[1], want[1], rtol=0, atol=1e-9)
        assert (got[2] == want[2]).all()
    assert seen > 1000 and from_back > 100 and none > 100  # every branch, often


def test_the_in_flight_corner_error_is_the_numpy_sum_bit_for_bit():
    """gap8.corner_error in plain floats against the numpy expression it replaced, on random frames."""
    from gatenav.sitl.gap8 import corner_error

    rng = np.random.default_rng(11)
    for _ in range(5000):
        true_uv = rng.uniform(-20, 180, (4, 2))
        corners = true_uv + rng.normal(0, rng.choice([0.3, 3.0, 40.0]), (4, 2))
        inside, visible = rng.random(4) < 0.8, rng.random(4) < 0.8
        both = inside & visible
        total, n = corner_error(true_uv, inside, corners, visible)
        assert n == int(both.sum())
        if n:
            d2 = ((corners - true_uv) ** 2).sum(-1)[both]
            assert total == float(d2.sum()) and math.sqrt(total / n / 2.0) == math.sqrt(float(d2.mean()) / 2.0)


def reference_detect(oracle: OracleDetector, frame):
    """The numpy detect that the plain-float one replaced (random() and random(4) drawn apart, then the noise)."""
    from gatenav.perception.detector import GateEstimate

    pose = frame.capture_pose
    cam_pos, R = camera_pose(oracle.camera_cfg, pose.position, pose.quaternion)
    gate, uv, inside = oracle.truth(cam_pos, R, frame.timestamp)
    rng, cfg = oracle.rng, oracle.cfg
    miss = rng.random() < cfg.miss_rate
    drop = rng.random(4) < cfg.corner_dropout
    noise = rng.normal(0.0, cfg.noise_px, (4, 2)) if cfg.noise_px > 0 else np.zeros((4, 2))
    if gate is None or miss:
        return GateEstimate.none()
    visible = inside & ~drop
    if not visible.any():
        return GateEstimate.none()
    w, h = oracle.image_size
    corners = uv + noise * visible[:, None]
    corners[:, 0] = np.clip(corners[:, 0], -w, 2 * w)
    corners[:, 1] = np.clip(corners[:, 1], -h, 2 * h)
    return GateEstimate(corners, visible, 1.0)


@pytest.mark.parametrize("noise_px, miss_rate, dropout", [(1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (40.0, 0.2, 0.3)])
def test_detect_is_the_numpy_version_bit_for_bit(noise_px, miss_rate, dropout):
    """The same estimates, to the bit, and the same random streams afterwards, on random poses (corners
    off the image and clipped included: 40 px noise pushes some past the protocol's range)."""
    import pybullet as p

    from gatenav.hal.types import Frame, Pose

    gates = [gate_geometry(g) for g in load_world("two_gates").gates]
    cfg = OracleConfig(noise_px=noise_px, miss_rate=miss_rate, corner_dropout=dropout)
    a = OracleDetector(cfg, CameraConfig(), gates, np.random.default_rng(5))
    b = OracleDetector(cfg, CameraConfig(), gates, np.random.default_rng(5))
    rng = np.random.default_rng(2)
    seen = clipped = 0
    for i in range(1500):
        g = gates[rng.integers(len(gates))]
        pos = g.centre + rng.normal(0.0, [1.5, 1.5, 0.3])
        look = g.centre - pos
        yaw = float(np.arctan2(look[1], look[0]) + rng.normal(0.0, 0.6))
        quat = p.getQuaternionFromEuler([rng.normal(0, 0.15), rng.normal(0, 0.15), yaw])
        frame = Frame(None, 0.01 * i, a.intrinsics, seq=i, capture_pose=Pose(tuple(pos), tuple(quat)))
        got, want = a.detect(frame), reference_detect(b, frame)
        assert got.corners_px.tobytes() == want.corners_px.tobytes()
        assert got.visible.tolist() == want.visible.tolist() and got.confidence == want.confidence
        seen += got.n_visible > 0
        clipped += bool(np.any(np.abs(got.corners_px) >= 320.0))
    assert a.rng.random() == b.rng.random()
    assert seen > 300 and (noise_px < 40 or clipped > 0)
