"""Post-processing of a raw rendered frame, in the caller's process with the caller's rng.

``postprocess``: optional motion blur (a directional box blur along the image motion at the image
centre over ``exposure_s``), vignetting (a cos^4 falloff scaled so the *full sensor's* corners lose
``vignetting``; a crop sees less of it), additive Gaussian read noise (``noise_std_dn``), rounding
and clipping to uint8. Noise is drawn here, in capture order, so the frames are bit-identical
whichever renderer or process drew the raw image.

The read noise (``read_noise``): "table", the default, takes one 16-bit word of the rng's bit
generator per pixel (``random_raw``: 64 bits for four pixels) and looks up N(0, 1)'s quantile at
(k + 1/2) / 65536 (|z| <= 4.3); "gaussian" is numpy's ``standard_normal`` (ziggurat), the draw of every
frame and dataset before 2026-12-24. The two are the same distribution to the table's 16 bits, but
not the same numbers, and the rng is left in another state (a dataset's later poses differ too).
"table" with the vignetting, rounding and clipping is one compiled pass: 0.07 against 0.32 ms a
160 x 160 frame on this VM (docs/sitl.md, "Read noise from a table").
"""

from __future__ import annotations

import math

from functools import lru_cache
from statistics import NormalDist

import numba
import numpy as np

from gatenav.hal.camera_model import vignetting_gain as _vignetting_gain
from gatenav.hal.geometry import quat_to_matrix
from gatenav.hal.types import CameraIntrinsics
from gatenav.sitl.sensors.config import CameraConfig

from .model import body_from_camera_rotation, camera_intrinsics

# translational motion blur needs a depth; the image motion is evaluated for a scene this far away
BLUR_DEPTH_M = 2.0


def vignetting_gain(cfg: CameraConfig) -> np.ndarray:
    """(H, W) float32 gain of the output image: 1 at the sensor centre, 1 - vignetting at its corners."""
    sw, sh = cfg.sensor_size
    return _vignetting_gain(camera_intrinsics(cfg), cfg.vignetting, ((sw - 1) / 2.0) ** 2 + ((sh - 1) / 2.0) ** 2)


def blur_vector(
    cfg: CameraConfig, intrinsics: CameraIntrinsics, body_quat=None, body_vel=None, body_omega=None, depth_m: float = BLUR_DEPTH_M
) -> tuple[float, float]:
    """Image motion (du, dv) in pixels over the exposure, at the image centre.

    ``body_vel``: world-frame velocity (m/s), needs ``body_quat``;
    ``body_omega``: body-frame angular velocity (rad/s), as ``TruthState``.
    A static point at depth d on the optical axis moves at
    u' = -fx (w_y + v_x / d), v' = fy (w_x - v_y / d) (camera-frame w, v).
    Roll about the optical axis and motion along it (radial blur) are left out.
    """
    r_bc = body_from_camera_rotation(cfg)
    w_b = np.zeros(3) if body_omega is None else np.asarray(body_omega, dtype=float)
    w_c = r_bc.T @ w_b
    v_c = np.zeros(3)
    if body_vel is not None:
        if body_quat is None:
            raise ValueError("blur_vector: body_vel (world frame) needs body_quat")
        r_wb = quat_to_matrix(body_quat)
        v_cam_b = r_wb.T @ np.asarray(body_vel, dtype=float) + np.cross(w_b, np.asarray(cfg.mount_position_m, dtype=float))
        v_c = r_bc.T @ v_cam_b
    du = -intrinsics.fx * (w_c[1] + v_c[0] / depth_m)
    dv = intrinsics.fy * (w_c[0] - v_c[1] / depth_m)
    return float(du * cfg.exposure_s), float(dv * cfg.exposure_s)


def directional_box_blur(img: np.ndarray, du: float, dv: float) -> np.ndarray:
    """Average of the image shifted along the segment [-0.5, 0.5] * (du, dv) (edges clamped)."""
    length = math.hypot(du, dv)
    img = np.asarray(img, dtype=np.float32)
    if length < 0.5:
        return img
    n = int(math.ceil(length)) + 1
    ts = np.linspace(-0.5, 0.5, n)
    shifts = {(int(round(t * du)), int(round(t * dv))) for t in ts}
    pad = max(max(abs(a), abs(b)) for a, b in shifts)
    padded = np.pad(img, pad, mode="edge")
    h, w = img.shape
    acc = np.zeros_like(img)
    for t in ts:
        sx, sy = int(round(t * du)), int(round(t * dv))
        # the pixel at (u, v) integrates the scene at (u - shift): the image is swept by +shift
        acc += padded[pad - sy : pad - sy + h, pad - sx : pad - sx + w]
    return acc / n


@lru_cache(maxsize=1)
def noise_table() -> np.ndarray:
    """N(0, 1)'s quantiles at (k + 1/2) / 65536, k = 0..65535, float32 (std 0.99999, |z| <= 4.325)."""
    inv = NormalDist().inv_cdf
    return np.array([inv((k + 0.5) / 65536.0) for k in range(65536)], dtype=np.float32)


@numba.njit(cache=True, nogil=True)
def _finish(img, gain, words, table, std, out):  # pragma: no cover - compiled; tests compare with numpy
    """out = clip(rint(img * gain + table[words] * std), 0, 255): numpy's float32 operations, in order."""
    a = img.ravel()
    g = gain.ravel()
    o = out.ravel()
    zero, top = np.float32(0.0), np.float32(255.0)
    for k in range(a.size):
        v = np.rint(a[k] * g[k] + table[words[k]] * std)
        o[k] = np.uint8(min(max(v, zero), top))
    return out


def warm_up() -> None:
    """The table and the compiled pass loaded once (~0.3 s in a process where numba has not run yet): in a
    camera's set-up, not in its first frame (where the AI-deck worker's first frame made the loop wait)."""
    img = np.zeros((2, 2), dtype=np.float32)
    _finish(img, np.ones_like(img), np.zeros(4, dtype=np.uint16)[:4], noise_table(), np.float32(1.0),
            np.empty((2, 2), dtype=np.uint8))


def table_noise_words(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` uint16 words from ``rng``'s bit generator, four to a 64-bit draw (little-endian order)."""
    return rng.bit_generator.random_raw((n + 3) // 4).view("<u2")[:n]


def postprocess(
    cfg: CameraConfig,
    raw: np.ndarray,
    rng: np.random.Generator,
    gain: np.ndarray | None = None,
    blur_px: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """Blur (if cfg.motion_blur), vignetting, read noise, uint8. Deterministic given ``rng``'s state."""
    img = np.asarray(raw, dtype=np.float32)
    if cfg.motion_blur:
        img = directional_box_blur(img, *blur_px)
    if cfg.vignetting > 0:
        gain = vignetting_gain(cfg) if gain is None else gain
        if gain.shape != img.shape:
            raise ValueError(f"postprocess: image {img.shape} is not the camera's output size {gain.shape}")
    if cfg.noise_std_dn > 0 and cfg.read_noise == "table":
        g = np.asarray(gain, dtype=np.float32) if cfg.vignetting > 0 else np.ones(img.shape, dtype=np.float32)
        img = np.ascontiguousarray(img)
        words = table_noise_words(rng, img.size)
        return _finish(img, np.ascontiguousarray(g), words, noise_table(), np.float32(cfg.noise_std_dn),
                       np.empty(img.shape, dtype=np.uint8))
    if cfg.vignetting > 0:
        img = img * gain
    if cfg.noise_std_dn > 0:
        img = img + rng.standard_normal(img.shape, dtype=np.float32) * np.float32(cfg.noise_std_dn)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
