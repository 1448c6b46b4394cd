"""The camera and its geometry, once for everyone: intrinsics, mount, projection, corner order.

IBVS, the SITL's camera and renderer, the dataset labels, the oracle, the MAVLink endpoint's
LANDING_TARGET and the augmentations all use this module; what differs between them is only
which numbers they hold (the flight side's calibration, ``control.camera``; the simulator's
sensor, ``sitl.sensors.camera``).

Conventions
-----------
* Pixels: u to the right, v down; integer (u, v) are pixel *centres*, so pixel (0, 0) covers
  [-0.5, 0.5]^2 and the principal point of a W x H image centred on the axis is
  ((W - 1) / 2, (H - 1) / 2). Images are indexed ``image[v, u]``.
* Camera (optical) frame: z forward along the body's +x, x right (body -y), y down (body -z),
  then pitched up by the mount's ``pitch_up_deg`` about the body y axis; origin at the mount's
  position in the body frame (FLU). ``R_world_from_cam`` has the camera axes as columns.
* Corners of a gate travel in ``CORNER_ORDER``: TL, BL, BR, TR as the camera sees the gate
  (the order of the author's simulation code and of the AI-deck protocol).
* A sensor window: the image may be a ``crop`` of the sensor at full resolution (no scaling),
  so its principal point is the sensor's centre minus the crop's offset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from .geometry import quat_to_matrix, rot_y, skew
from .types import CameraIntrinsics

CORNER_ORDER = ("TL", "BL", "BR", "TR")

# camera axes (x right, y down, z forward) as columns, in the body frame (FLU), before the pitch
R_BODY_FROM_CAM0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def body_from_camera_rotation(pitch_up_deg: float) -> np.ndarray:
    """R_body_from_cam (3, 3): camera axes as columns in FLU, pitched up by ``pitch_up_deg`` (read-only)."""
    return _body_from_camera_rotation(float(pitch_up_deg))


@lru_cache(maxsize=64)
def _body_from_camera_rotation(pitch_up_deg: float) -> np.ndarray:
    # once per mount, not per frame (11 us of a camera pose's 24); read-only, as it is shared
    # pitching up is a rotation about body +y by -a (positive pitch is nose down)
    r = rot_y(-math.radians(pitch_up_deg)) @ R_BODY_FROM_CAM0
    r.flags.writeable = False
    return r


@dataclass(frozen=True)
class CameraMount:
    """Where the camera sits on the body: position (m, FLU) and upward pitch (deg)."""

    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pitch_up_deg: float = 0.0

    @property
    def R_body_from_cam(self) -> np.ndarray:
        return body_from_camera_rotation(self.pitch_up_deg)

    @property
    def t_body(self) -> np.ndarray:
        return np.asarray(self.position_m, dtype=float)


def sensor_window(sensor_size: tuple[int, int], focal_px: float, window: tuple[int, int] | None,
                  name: str = "camera") -> tuple[CameraIntrinsics, tuple[int, int]]:
    """Intrinsics of the centred ``window`` (w, h) of a sensor (None: the whole sensor), and the
    window's offset (x0, y0): its pixel (0, 0) is sensor pixel (x0, y0)."""
    sw, sh = sensor_size
    if window is None:
        w, h, x0, y0 = sw, sh, 0, 0
    else:
        w, h = window
        if not (0 < w <= sw and 0 < h <= sh):
            raise ValueError(f"camera crop_size {tuple(window)} does not fit the sensor {tuple(sensor_size)}")
        x0, y0 = (sw - w) // 2, (sh - h) // 2
    f = float(focal_px)
    intr = CameraIntrinsics(width=int(w), height=int(h), fx=f, fy=f, cx=(sw - 1) / 2.0 - x0,
                            cy=(sh - 1) / 2.0 - y0, name=name)
    return intr, (x0, y0)


def camera_pose(mount: CameraMount, body_pos, body_quat_xyzw) -> tuple[np.ndarray, np.ndarray]:
    """(cam_pos (3,), R_world_from_cam (3, 3)) for a body pose (position, quaternion xyzw)."""
    r_wb = quat_to_matrix(body_quat_xyzw)
    cam_pos = np.asarray(body_pos, dtype=float) + r_wb @ mount.t_body
    return cam_pos, r_wb @ mount.R_body_from_cam


def project_points(intrinsics: CameraIntrinsics, cam_pos, R_world_from_cam, points_world) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of world points: ``uv`` (N, 2) pixels, NaN where not in front, and
    ``in_front`` (N,) bool (depth > 0). Points inside the image satisfy
    -0.5 <= u < W - 0.5, -0.5 <= v < H - 0.5."""
    pts = np.atleast_2d(np.asarray(points_world, dtype=float))
    pc = (pts - np.asarray(cam_pos, dtype=float)) @ np.asarray(R_world_from_cam, dtype=float)  # rows: R^T (p - t)
    z = pc[:, 2]
    in_front = z > 0.0
    if in_front.all():  # the common case, both columns at once: the same f * x / z + c, element by element
        uv = pc[:, :2] * (intrinsics.fx, intrinsics.fy)
        uv /= z[:, None]
        uv += (intrinsics.cx, intrinsics.cy)
        return uv, in_front
    uv = np.full((len(pts), 2), np.nan)
    zf = z[in_front]
    uv[in_front, 0] = intrinsics.fx * pc[in_front, 0] / zf + intrinsics.cx
    uv[in_front, 1] = intrinsics.fy * pc[in_front, 1] / zf + intrinsics.cy
    return uv, in_front


def in_image(intrinsics: CameraIntrinsics, uv: np.ndarray) -> np.ndarray:
    """(N,) bool: the projected point falls on a pixel of the image."""
    uv = np.asarray(uv, dtype=float)
    lo, hi = -0.5, (intrinsics.width - 0.5, intrinsics.height - 0.5)
    if not np.isnan(uv).any():  # no NaN (no point behind the camera): no warning to silence
        return ((uv >= lo) & (uv < hi)).all(axis=1)
    with np.errstate(invalid="ignore"):
        return ((uv >= lo) & (uv < hi)).all(axis=1)


def camera_twist_from_body(R_body_from_cam: np.ndarray, t_cam_body: np.ndarray) -> np.ndarray:
    """W (6, 6) with [v_c; w_c] = W [v_b; w_b] for a camera rigidly mounted at t with orientation R:
    v_c = R^T (v_b + w_b x t), w_c = R^T w_b."""
    Rt = R_body_from_cam.T
    W = np.zeros((6, 6))
    W[:3, :3] = Rt
    W[:3, 3:] = -Rt @ skew(t_cam_body)
    W[3:, 3:] = Rt
    return W


def vignetting_gain(intrinsics: CameraIntrinsics, strength: float, reference_half_diag_px2: float | None = None) -> np.ndarray:
    """(H, W) float32 gain: a cos^4 falloff about the principal point, scaled so that a point
    ``sqrt(reference_half_diag_px2)`` px off-axis loses ``strength`` (default: this image's own
    corners; the SITL passes the full sensor's, so a crop sees less of it)."""
    us = np.arange(intrinsics.width) - intrinsics.cx
    vs = np.arange(intrinsics.height) - intrinsics.cy
    r2 = vs[:, None] ** 2 + us[None, :] ** 2
    f2 = intrinsics.fx**2
    cos4 = (f2 / (f2 + r2)) ** 2  # cos^4 of the angle off-axis
    r2c = float(r2.max()) if reference_half_diag_px2 is None else float(reference_half_diag_px2)
    cos4c = (f2 / (f2 + r2c)) ** 2
    falloff = (1.0 - cos4) / (1.0 - cos4c)
    return (1.0 - strength * falloff).astype(np.float32)


@dataclass(frozen=True)
class CameraModel:
    """A calibrated camera on the body: what turns points into pixels and pixels into angles."""

    intrinsics: CameraIntrinsics
    mount: CameraMount = CameraMount()
    R_body_from_cam: np.ndarray = field(init=False, repr=False, compare=False)
    t_body: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "R_body_from_cam", self.mount.R_body_from_cam)
        object.__setattr__(self, "t_body", self.mount.t_body)

    @property
    def image_size(self) -> tuple[int, int]:
        return (self.intrinsics.width, self.intrinsics.height)

    def pose(self, body_pos, body_quat_xyzw) -> tuple[np.ndarray, np.ndarray]:
        return camera_pose(self.mount, body_pos, body_quat_xyzw)

    def project_world(self, body_pos, body_quat_xyzw, points_world) -> tuple[np.ndarray, np.ndarray]:
        cam_pos, R = self.pose(body_pos, body_quat_xyzw)
        return project_points(self.intrinsics, cam_pos, R, points_world)

    def project_body(self, points_body) -> np.ndarray:
        """(N, 2) pixels of points given in the body frame (assumed in front of the camera)."""
        pc = (np.atleast_2d(np.asarray(points_body, dtype=float)) - self.t_body) @ self.R_body_from_cam
        k = self.intrinsics
        return np.column_stack([k.fx * pc[:, 0] / pc[:, 2] + k.cx, k.fy * pc[:, 1] / pc[:, 2] + k.cy])

    def ray_body(self, u: float, v: float, depth_m: float) -> np.ndarray:
        """The body-frame point at optical depth ``depth_m`` behind pixel (u, v)."""
        k = self.intrinsics
        pc = np.array([(u - k.cx) * depth_m / k.fx, (v - k.cy) * depth_m / k.fy, depth_m])
        return self.R_body_from_cam @ pc + self.t_body

    def pixel_angles(self, u: float, v: float) -> tuple[float, float]:
        """Angles (rad) of pixel (u, v) off the optical axis, right and down (LANDING_TARGET's angle_x, angle_y)."""
        k = self.intrinsics
        return math.atan((u - k.cx) / k.fx), math.atan((v - k.cy) / k.fy)

    def in_image(self, uv) -> np.ndarray:
        return in_image(self.intrinsics, uv)
