"""IBVS: the interaction matrix against finite differences, the body mapping, convergence, signs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gatenav.config import FlightCameraConfig, IbvsConfig, load_config
from gatenav.control.ibvs import (
    Ibvs,
    body_from_camera,
    desired_features,
    gate_corners_body,
    interaction_matrix,
    project_body_points,
)

F, CX, CY = 166.7, 79.5, 79.5


def _rot(axis: str, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return {
        "x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def _exp(w: np.ndarray) -> np.ndarray:
    th = np.linalg.norm(w)
    if th < 1e-15:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


def _project_cam(P: np.ndarray) -> np.ndarray:
    return np.column_stack([F * P[:, 0] / P[:, 2] + CX, F * P[:, 1] / P[:, 2] + CY])


def test_interaction_matrix_matches_finite_differences():
    rng = np.random.default_rng(0)
    Z = 0.5
    uv = rng.uniform(10, 150, (5, 2))
    P = np.column_stack([(uv[:, 0] - CX) / F * Z, (uv[:, 1] - CY) / F * Z, np.full(5, Z)])
    L = interaction_matrix(uv, Z, F, F, CX, CY)
    h = 1e-6
    for k in range(6):
        tw = np.zeros(6)
        tw[k] = 1.0
        # the camera moves by (v h, w h): points in the new camera frame are R^T (P - v h)
        R = _exp(tw[3:] * h)
        P2 = (P - tw[:3] * h) @ R
        num = (_project_cam(P2) - uv) / h
        np.testing.assert_allclose(L[:, k], num.reshape(-1), rtol=1e-4, atol=1e-3)


def test_camera_frame_is_body_forward_right_down():
    cam = FlightCameraConfig()
    R, t = body_from_camera(cam)
    # camera z = body forward, camera x = body right (-y), camera y = body down (-z)
    np.testing.assert_allclose(R[:, 2], [1, 0, 0])
    np.testing.assert_allclose(R[:, 0], [0, -1, 0])
    np.testing.assert_allclose(R[:, 1], [0, 0, -1])
    # a point straight ahead of the camera projects to the principal point; left is left, up is up
    ahead = t + np.array([2.0, 0.0, 0.0])
    left_up = ahead + np.array([0.0, 0.3, 0.2])
    uv = project_body_points(cam, np.array([ahead, left_up]))
    np.testing.assert_allclose(uv[0], [CX, CY], atol=1e-9)
    assert uv[1, 0] < CX and uv[1, 1] < CY
    # a pitched-up mount moves a level point down in the image
    up = FlightCameraConfig(mount_pitch_up_deg=10.0)
    assert project_body_points(up, np.array([ahead]))[0, 1] > CY + 20


def test_body_jacobian_matches_moving_the_drone():
    """jacobian() (through the mount offset) against finite differences of a moved and yawed body."""
    cam = FlightCameraConfig(mount_pitch_up_deg=5.0)
    ib = Ibvs(IbvsConfig(depth_m=0.5, desired_distance_m=1.5), cam)
    R, t = body_from_camera(cam)
    uv = np.array([[30.0, 40.0], [60.0, 120.0], [130.0, 110.0], [100.0, 25.0]])
    # points with camera depth exactly depth_m, so the constant-depth L is the true one
    Pc = np.column_stack([(uv[:, 0] - CX) / F * 0.5, (uv[:, 1] - CY) / F * 0.5, np.full(4, 0.5)])
    Pb = Pc @ R.T + t
    J = ib.jacobian(uv)
    h = 1e-6
    for k, (v, w) in enumerate([((1, 0, 0), 0), ((0, 1, 0), 0), ((0, 0, 1), 0), ((0, 0, 0), 1)]):
        # the body moves by v h and yaws by w h: points in the new body frame are Rz^T (P - v h)
        Pb2 = (Pb - np.array(v, float) * h) @ _rot("z", w * h)
        num = (project_body_points(cam, Pb2) - uv) / h
        np.testing.assert_allclose(J[:, k], num.reshape(-1), rtol=1e-4, atol=1e-3)


def test_desired_features_are_computed_from_the_gate_and_camera():
    cfg, cam = IbvsConfig(), FlightCameraConfig()
    p = desired_features(cam, cfg)
    # TL, BL, BR, TR; symmetric about the vertical axis through the principal point
    assert p[0, 0] < CX < p[3, 0] and p[0, 1] < p[1, 1]
    np.testing.assert_allclose(p[0, 0] + p[3, 0], 2 * CX, atol=1e-9)
    # by hand: half the opening (0.4 m) at the camera's depth (1.1 - 0.025 m) times f
    np.testing.assert_allclose(p[3, 0] - CX, F * 0.4 / (1.1 - 0.025), rtol=1e-9)
    # the mount is 1.5 cm above the centre of mass: the gate centre is 1.5 cm below the camera axis
    np.testing.assert_allclose((p[0, 1] + p[1, 1]) / 2 - CY, F * 0.015 / (1.1 - 0.025), rtol=1e-9)
    with pytest.raises(ValueError, match="desired_distance_m"):
        Ibvs(IbvsConfig(desired_distance_m=0.5), cam)  # the paper's 0.5 m: the 0.8 m gate overflows the crop


def test_flight_camera_defaults_match_the_sitl_camera():
    c = load_config(None)
    sim, fl = c.sitl.sensors.camera, c.control.camera
    assert tuple(sim.crop_size) == fl.image_size
    assert sim.focal_px == fl.focal_px
    assert tuple(sim.mount_position_m) == fl.mount_position_m and sim.mount_pitch_up_deg == fl.mount_pitch_up_deg
    from gatenav.sitl.camera import camera_intrinsics

    intr = camera_intrinsics(sim)
    assert (intr.cx, intr.cy) == fl.principal_point_px


def _features(cam, pose, opening=(0.8, 0.8)):
    """Corners of a gate at the world origin plane x = 0 (normal +x) seen by a drone at pose (x, y, z, yaw)."""
    x, y, z, yaw = pose
    gate_world = gate_corners_body(0.0, opening)  # corners on the plane x = 0, centred at the origin
    Rz = _rot("z", yaw)
    body = (gate_world - np.array([x, y, z])) @ Rz
    return project_body_points(cam, body)


@pytest.mark.parametrize("depth_mode", ["constant", "gate_size"])
@pytest.mark.parametrize("start", [(-2.5, 0.3, 0.2, 0.2), (-1.6, -0.4, -0.15, -0.3), (-3.0, 0.0, 0.0, 0.0)])
def test_ibvs_drives_the_features_to_the_desired_ones(start, depth_mode):
    """Kinematic loop: integrate the commanded body twist; the corners converge to p*."""
    cam, cfg = FlightCameraConfig(), IbvsConfig(depth_mode=depth_mode, min_corners=2)
    ib = Ibvs(cfg, cam)
    x, y, z, yaw = start
    dt = 1 / 30
    err = None
    steps, t_8px = 0, None
    for _ in range(30 * 40):  # 40 s: the constant 0.5 m depth under-estimates 1-3 m, so it is slow
        uv = _features(cam, (x, y, z, yaw))
        vis = (uv[:, 0] > -0.5) & (uv[:, 0] < 159.5) & (uv[:, 1] > -0.5) & (uv[:, 1] < 159.5)
        cmd = ib.command(uv, vis)
        assert cmd is not None
        err = cmd.error_px
        steps += 1
        if err < 8.0 and t_8px is None:
            t_8px = steps / 30
        c, s = math.cos(yaw), math.sin(yaw)
        x += (c * cmd.vx - s * cmd.vy) * dt
        y += (s * cmd.vx + c * cmd.vy) * dt
        z += cmd.vz * dt
        yaw += math.radians(cmd.yaw_rate_dps) * dt
    assert err < 0.5
    if depth_mode == "gate_size":  # true depths: the paper's 8 px is reached several times sooner
        assert t_8px is not None and t_8px < 8.0, t_8px
    # and the drone ends where p* was defined: 1.1 m in front of the gate, centred, facing it
    assert x == pytest.approx(-1.1, abs=0.02) and abs(y) < 0.02 and abs(z) < 0.02 and abs(yaw) < 0.01


def test_command_signs_on_hand_made_cases():
    cam, cfg = FlightCameraConfig(), IbvsConfig()
    ib = Ibvs(cfg, cam)
    vis = np.ones(4, bool)
    p = ib.p_star
    # gate too small (far): forward
    far = _features(cam, (-2.0, 0.0, 0.0, 0.0))
    assert ib.command(far, vis).vx > 0.1
    ib.reset()
    # gate shifted left in the image: go left and/or yaw left
    left = p - np.array([25.0, 0.0])
    c = ib.command(left, vis)
    assert c.vy > 0 or c.yaw_rate_dps > 0
    assert c.vy >= -1e-9 and c.yaw_rate_dps >= -1e-9
    ib.reset()
    # gate higher in the image: climb
    assert ib.command(p - np.array([0.0, 20.0]), vis).vz > 0.01
    ib.reset()
    # gate lower: descend; right: go right / yaw right
    assert ib.command(p + np.array([0.0, 20.0]), vis).vz < -0.01
    ib.reset()
    c = ib.command(p + np.array([25.0, 0.0]), vis)
    assert c.vy <= 1e-9 and c.yaw_rate_dps <= 1e-9 and (c.vy < -0.01 or c.yaw_rate_dps < -0.5)
    ib.reset()
    # at the goal: nothing
    c = ib.command(p, vis)
    assert max(abs(c.vx), abs(c.vy), abs(c.vz), abs(c.yaw_rate_dps)) < 1e-9 and c.error_px < 1e-9


def test_hidden_nan_and_jumping_corners_leave_the_law():
    cam, cfg = FlightCameraConfig(), IbvsConfig()
    ib = Ibvs(cfg, cam)
    far = _features(cam, (-2.0, 0.1, 0.0, 0.0))
    assert ib.command(far, np.ones(4, bool)).n_corners == 4
    bad = far.copy()
    bad[2] = (np.nan, np.nan)
    c = ib.command(bad, np.ones(4, bool))
    assert c.n_corners == 3 and ib.rejected_nan == 1
    jump = far.copy()
    jump[1] += 100.0
    c = ib.command(jump, np.ones(4, bool))
    assert c.n_corners == 3 and ib.outliers == 1
    # 1 corner < min_corners: the reduced law (no vy, never a standoff); partial_law off: no command
    one = ib.command(far, np.array([True, False, False, False]))
    assert one.partial and one.n_corners == 1 and one.vy == 0.0 and one.vx == 0.0
    off = Ibvs(cfg.model_copy(update={"partial_law": False}), cam)
    assert off.command(far, np.array([True, False, False, False])) is None
    # every corner moving at once is a new gate, not an outlier
    c = ib.command(far + 80.0, np.ones(4, bool))
    assert c.n_corners == 4


def test_corner_depths_from_the_gate_size():
    cam, cfg = FlightCameraConfig(), IbvsConfig()
    ib = Ibvs(cfg, cam)
    # a gate 2 m ahead (camera depth 1.975 m), yawed 30 deg: the left edge is nearer than the right
    R = _rot("z", math.radians(30))
    body = gate_corners_body(0.0, (0.8, 0.8)) @ R.T + np.array([2.0, 0.0, 0.0])
    uv = project_body_points(cam, body)
    z = ib.corner_depths(uv, np.ones(4, bool))
    true = body[:, 0] - cam.mount_position_m[0]
    np.testing.assert_allclose(z, true, rtol=0.03)  # within 3 %: edges are vertical, the drone level
    assert z[0] < z[3]  # the left edge swings toward the camera
    assert ib.corner_depths(uv, np.array([True, False, True, False])) is None  # no full vertical edge


def test_commands_are_saturated_to_the_firmware_limits():
    cam, cfg = FlightCameraConfig(), IbvsConfig(gain=50.0)
    c = Ibvs(cfg, cam).command(_features(cam, (-2.0, 0.5, 0.3, 0.3)), np.ones(4, bool))
    assert c.saturated
    assert abs(c.vx) <= cfg.max_speed_mps and abs(c.vy) <= cfg.max_speed_mps
    assert abs(c.vz) <= cfg.max_vz_mps + 1e-12 and abs(c.yaw_rate_dps) <= cfg.max_yaw_rate_dps + 1e-9
    # within lateral_full_within_m, scaled as a whole: the direction is the unsaturated law's
    free = Ibvs(IbvsConfig(gain=50.0, max_speed_mps=1e9, max_vz_mps=1e9, max_yaw_rate_dps=1e9), cam).command(
        _features(cam, (-2.0, 0.5, 0.3, 0.3)), np.ones(4, bool))
    a = np.array([c.vx, c.vy, c.vz, c.yaw_rate_dps])
    b = np.array([free.vx, free.vy, free.vz, free.yaw_rate_dps])
    np.testing.assert_allclose(a / np.linalg.norm(a), b / np.linalg.norm(b), rtol=1e-9)


def _gate_ahead(cam, distance, yaw_deg=0.0, lateral=0.0):
    """Corners of the gate with the drone ``distance`` m in front of it, ``lateral`` m to its left,
    yawed ``yaw_deg`` (positive: the gate appears to the right)."""
    return _features(cam, (-distance, lateral, 0.0, math.radians(yaw_deg)))


def test_gate_range_from_its_size_matches_the_projection():
    cam, cfg = FlightCameraConfig(), IbvsConfig()
    ib = Ibvs(cfg, cam)
    for d in (1.0, 2.0, 3.5, 5.0):
        r = ib.gate_range_m(_gate_ahead(cam, d), np.ones(4, bool))
        assert r == pytest.approx(d - cam.mount_position_m[0], rel=0.01)  # camera to gate plane
    assert ib.gate_range_m(_gate_ahead(cam, 2.0), np.array([True, False, True, False])) is None


def test_lateral_weight_falls_from_one_to_zero_with_range():
    cam = FlightCameraConfig()
    ib = Ibvs(IbvsConfig(lateral_full_within_m=2.0, lateral_none_beyond_m=4.0), cam)
    vis = np.ones(4, bool)
    t = cam.mount_position_m[0]
    assert ib.lateral_weight(_gate_ahead(cam, 1.5), vis) == 1.0
    assert ib.lateral_weight(_gate_ahead(cam, 3.0 + t), vis) == pytest.approx(0.5, abs=0.02)
    assert ib.lateral_weight(_gate_ahead(cam, 4.5), vis) == 0.0
    assert ib.lateral_weight(_gate_ahead(cam, 4.5), np.array([True, False, True, True])) == 0.0  # one edge
    assert ib.lateral_weight(_gate_ahead(cam, 4.5), np.array([True, False, True, False])) == 1.0  # none


def test_far_gate_is_met_by_yawing_not_sliding():
    """4.5 m out, yawed 20 deg: no sideways command, and the turn towards the gate is not scaled
    down with the saturated forward speed."""
    cam, cfg = FlightCameraConfig(), IbvsConfig()
    uv = _gate_ahead(cam, 4.5, yaw_deg=20.0)
    c = Ibvs(cfg, cam).command(uv, np.ones(4, bool))
    assert c.vy == 0.0
    assert c.vx == pytest.approx(cfg.max_speed_mps)  # the far gate's scale error saturates vx
    bearing_deg = 20.0 - math.degrees(math.atan2(cam.mount_position_m[1], 4.5))
    # lambda x bearing, plus what holds the gate centred against the 1 m/s approach's image expansion
    # (an off-centre point drifts outwards at ~ v / d x its bearing)
    assert cfg.gain * bearing_deg < -c.yaw_rate_dps < (cfg.gain + 1.0 / 4.5) * bearing_deg * 1.1
    # the paper's 4-DOF law everywhere slides (away from the axis it is on) and yaws slower
    paper = IbvsConfig(lateral_full_within_m=100.0, lateral_none_beyond_m=100.0)
    c4 = Ibvs(paper, cam).command(uv, np.ones(4, bool))
    assert c4.vy > 0.1 and abs(c4.yaw_rate_dps) < abs(c.yaw_rate_dps)


@pytest.mark.parametrize("yaw_deg", [-20.0, 20.0])
def test_far_yawed_start_stays_nearer_the_axis_than_the_4dof_law(yaw_deg):
    """Kinematic loop from 4.5 m, on the axis but yawed 20 deg (where the drone is after a turn):
    both laws end at p*, but the 4-DOF law slides off the axis on the way (away from it first,
    the runaway that took the drone into the wall from +45 deg once the CNN's errors and the
    vehicle's lag joined in); the range-blended law strays less."""
    cam = FlightCameraConfig()

    def fly(cfg):
        ib = Ibvs(cfg, cam)
        x, y, z, yaw = -4.5, 0.0, 0.0, math.radians(yaw_deg)
        dt, worst = 1 / 30, 0.0
        for _ in range(30 * 20):
            uv = _features(cam, (x, y, z, yaw))
            vis = (uv[:, 0] > -0.5) & (uv[:, 0] < 159.5) & (uv[:, 1] > -0.5) & (uv[:, 1] < 159.5)
            cmd = ib.command(uv, vis)
            assert cmd is not None, "the gate left the view"
            c, s = math.cos(yaw), math.sin(yaw)
            x += (c * cmd.vx - s * cmd.vy) * dt
            y += (s * cmd.vx + c * cmd.vy) * dt
            z += cmd.vz * dt
            yaw += math.radians(cmd.yaw_rate_dps) * dt
            worst = max(worst, abs(y))
        return worst, (x, y)

    worst, end = fly(IbvsConfig())
    assert end[0] == pytest.approx(-1.1, abs=0.02) and abs(end[1]) < 0.02
    worst4, end4 = fly(IbvsConfig(lateral_full_within_m=100.0, lateral_none_beyond_m=100.0))
    assert end4[0] == pytest.approx(-1.1, abs=0.02)
    assert worst < 0.35 and worst4 > worst + 0.08, (worst, worst4)


@pytest.mark.parametrize("pose", [(-1.1, 0.0, 0.0, 0.0), (-1.1, 0.3, 0.0, 0.3), (-1.0, -0.45, 0.05, -0.38),
                                  (-2.0, 0.5, -0.1, 0.2)])
def test_gate_yaw_from_its_edges_matches_the_pose(pose):
    """The gate's passage direction relative to the body is minus the drone's yaw in the gate's frame."""
    cam = FlightCameraConfig()
    ib = Ibvs(IbvsConfig(), cam)
    uv = _features(cam, pose)
    assert math.degrees(ib.gate_yaw_rad(uv, np.ones(4, bool))) == pytest.approx(-math.degrees(pose[3]), abs=0.05)
    # a corner hidden or NaN: no estimate
    assert ib.gate_yaw_rad(uv, np.array([True, True, False, True])) is None
    bad = uv.copy()
    bad[0] = np.nan
    assert ib.gate_yaw_rad(bad, np.ones(4, bool)) is None


@pytest.mark.parametrize("pose", [(-1.1, 0.0, 0.0, 0.0), (-1.3, 0.35, 0.1, 0.4), (-2.0, -0.6, -0.1, -0.3),
                                  (-3.5, 1.0, 0.0, 0.25)])
def test_a_whole_view_has_the_gates_width(pose):
    """Projected corners of the real gate, head-on or oblique, near or far: width error ~0, the full law."""
    cam = FlightCameraConfig()
    ib = Ibvs(IbvsConfig(), cam)
    uv = _features(cam, pose)
    assert abs(ib.width_error(uv, np.ones(4, bool))) < 1e-9
    cmd = ib.command(uv, np.ones(4, bool))
    assert not cmd.inconsistent and ib.inconsistent == 0


def test_a_gate_partly_out_of_the_crop_is_not_read_as_a_turned_gate():
    """The shipped CNN's corners (int8 Frontnet, rendered moving_gates view) of gate_b 1.1-1.3 m away
    with its right edge 5-38 px beyond the crop: it put that edge ~55 px inside, flagged visible. The
    paper's law read the narrow gate as a turned one and slid at the 1 m/s limit (in flight: beside the
    gate, then into its post); with the width check: no vy, no standoff."""
    cam = FlightCameraConfig()
    cnn = [[46.9, 21.0], [47.6, 136.0], [110.7, 130.7], [113.4, 26.3]]  # TL, BL, BR, TR
    truth = [[49.1, 18.9], [49.1, 138.6], [171.1, 140.2], [171.1, 17.3]]
    ib = Ibvs(IbvsConfig(), cam)
    assert ib.width_error(cnn, np.ones(4, bool)) < -0.3  # ~0.49 m of the 0.8 m
    assert abs(ib.width_error(truth, np.ones(4, bool))) < 0.05  # the true corners have the gate's width
    paper = Ibvs(IbvsConfig(max_width_error=math.inf), cam).command(cnn, np.ones(4, bool))
    assert abs(paper.vy) > 0.5  # what it did in flight
    cmd = ib.command(cnn, np.ones(4, bool))
    assert cmd.inconsistent and cmd.vy == 0.0 and ib.inconsistent == 1
    assert abs(cmd.yaw_rate_dps) < abs(paper.yaw_rate_dps)
