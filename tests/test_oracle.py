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
