"""The simulated camera's geometry: ``CameraConfig`` -> intrinsics, mount, model and pose.

Thin adapters to the shared model (``gatenav.hal.camera_model``), which holds the math; this module
only reads the simulator's sensor section (``sitl.sensors.camera``).

Conventions
-----------
* Sensor: 324 x 244 greyscale pixels, ``focal_px`` = 166.7 (f = 0.6 mm over
  3.6 um pixels, ~88 deg horizontal FOV), principal point at the sensor's
  centre, no lens distortion (``config.CameraConfig``).
* Output image: ``output: crop`` is the centre ``crop_size`` window of the
  sensor at full resolution (no scaling; 160 x 160 gives fx = fy = 166.7,
  cx = cy = 79.5, ~51 deg FOV); ``output: full`` is the whole sensor. Only the
  output image is rendered.
* Pixels: u to the right, v down; integer (u, v) are pixel *centres*, so
  pixel (0, 0) covers [-0.5, 0.5]^2 and the principal point of a W x H image
  is ((W - 1) / 2, (H - 1) / 2). ``image[v, u]``.
* Camera (optical) frame: z forward along the body's +x, x right (body -y),
  y down (body -z); then pitched up by ``mount_pitch_up_deg`` about the body
  y axis; origin at ``mount_position_m`` in the body frame (FLU).
  ``R_world_from_cam`` has the camera axes as columns.
* ``project_points`` (``gatenav.hal.camera_model``) is the pinhole truth; the renderers' view
  and projection matrices are built (and tested) so that a point projected to (u, v) renders in
  pixel (round(u), round(v)) (``tiny.projection_matrix``).
"""

from __future__ import annotations

import numpy as np

from gatenav.hal.camera_model import CameraModel, CameraMount, sensor_window
from gatenav.hal.camera_model import body_from_camera_rotation as _body_from_camera_rotation
from gatenav.hal.camera_model import camera_pose as _camera_pose
from gatenav.hal.types import CameraIntrinsics
from gatenav.sitl.sensors.config import CameraConfig


def _window(cfg: CameraConfig):
    full = cfg.output == "full"
    w, h = cfg.sensor_size if full else cfg.crop_size
    return sensor_window(cfg.sensor_size, cfg.focal_px, None if full else cfg.crop_size,
                         name=f"himax_hm01b0_{cfg.output}_{w}x{h}")


def crop_offset(cfg: CameraConfig) -> tuple[int, int]:
    """(x0, y0): the output image's pixel (0, 0) is sensor pixel (x0, y0)."""
    return _window(cfg)[1]


def camera_intrinsics(cfg: CameraConfig) -> CameraIntrinsics:
    """Pinhole intrinsics of the image actually produced (crop or full sensor)."""
    return _window(cfg)[0]


def camera_mount(cfg: CameraConfig) -> CameraMount:
    return CameraMount(tuple(cfg.mount_position_m), cfg.mount_pitch_up_deg)


def camera_model(cfg: CameraConfig) -> CameraModel:
    """The simulated camera as the shared model: intrinsics of the output image and the mount."""
    return CameraModel(camera_intrinsics(cfg), camera_mount(cfg))


def body_from_camera_rotation(cfg: CameraConfig) -> np.ndarray:
    """R_body_from_cam (3, 3): camera axes as columns in FLU, pitched up by mount_pitch_up_deg."""
    return _body_from_camera_rotation(cfg.mount_pitch_up_deg)


def camera_pose(cfg: CameraConfig, body_pos, body_quat_xyzw) -> tuple[np.ndarray, np.ndarray]:
    """(cam_pos (3,), R_world_from_cam (3, 3)) for a body pose (position, quaternion xyzw)."""
    return _camera_pose(camera_mount(cfg), body_pos, body_quat_xyzw)
