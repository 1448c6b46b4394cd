"""Training-time augmentations of (image, corners, visible) samples, in numpy.

Conventions are the dataset's (gatenav/perception/offline/datasets/format.py): greyscale
uint8 (H, W) images, corners (4, 2) as (u, v) with integer values at pixel
centres, order TL, BL, BR, TR as the viewer sees them, ``visible`` (4,) bool.
Every function takes and returns ``(image, corners, visible)``, never modifies
its inputs, and moves the labels exactly as it moves the pixels:

* geometric (the paper's random flip, rotation, erasure, scale-increase):
  ``hflip`` (u -> W - 1 - u, and left and right corners trade places: TL<->TR,
  BL<->BR, so the order stays "as the viewer sees them"), ``rotate`` and
  ``zoom`` (one affine warp about a centre, bilinear, labels through the same
  matrix; corners that leave the image become not visible), ``erase`` (a
  rectangle of noise; corners under it become not visible, ``occlude=True``).
* photometric (labels unchanged; the kernels are centred, so a point stays where
  it was): ``motion_blur``, ``gaussian_blur``, ``vignette``, ``noise``,
  ``gamma_exposure``, and ``himax_look``, which mimics the AI-deck's HM01B0 as
  seen in the paper's real images: a narrow dynamic range (lifted blacks,
  compressed highlights), slight softness, vignetting, read noise and
  fixed-pattern row noise.

``Augmenter`` draws a random pipeline per sample from ``AugmentConfig``
probabilities; call it with a ``numpy.random.Generator`` (one per DataLoader
worker, e.g. seeded from the worker id and epoch) for reproducible training.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gatenav.hal.camera_model import vignetting_gain
from gatenav.hal.types import CameraIntrinsics

FLIP_ORDER = [3, 2, 1, 0]  # TL, BL, BR, TR -> the mirrored image's TL is the old TR, ...


def _as_float(image: np.ndarray) -> np.ndarray:
    return np.asarray(image, dtype=np.float32)


def _to_u8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _in_image(corners: np.ndarray, shape) -> np.ndarray:
    h, w = shape
    with np.errstate(invalid="ignore"):
        return (corners[:, 0] >= -0.5) & (corners[:, 0] < w - 0.5) & (corners[:, 1] >= -0.5) & (corners[:, 1] < h - 0.5)


# --------------------------------------------------------------------------- geometric


def hflip(image, corners, visible):
    """Mirror left-right; corners relabelled TL<->TR, BL<->BR."""
    w = image.shape[1]
    img = np.ascontiguousarray(np.asarray(image)[:, ::-1])
    c = np.array(corners, dtype=np.float64)
    c[:, 0] = (w - 1) - c[:, 0]
    return img, c[FLIP_ORDER], np.asarray(visible, dtype=bool)[FLIP_ORDER]


def affine_matrix(angle_deg: float = 0.0, scale: float = 1.0, centre=None, shift=(0.0, 0.0), shape=(160, 160)) -> np.ndarray:
    """2x3 matrix A: output (u, v) = A @ (u, v, 1) of input pixels; rotation counter-clockwise on screen."""
    h, w = shape
    cu, cv = ((w - 1) / 2.0, (h - 1) / 2.0) if centre is None else centre
    a = math.radians(angle_deg)
    # v points down, so a counter-clockwise turn on screen is a clockwise rotation in (u, v)
    c, s = math.cos(a) * scale, math.sin(a) * scale
    m = np.array([[c, s], [-s, c]])
    t = np.array([cu, cv]) - m @ np.array([cu, cv]) + np.asarray(shift, dtype=float)
    return np.hstack([m, t[:, None]])


def warp_affine(image: np.ndarray, A: np.ndarray, fill: float | None = None) -> np.ndarray:
    """Resample ``image`` so that input pixel p lands at A p (bilinear; outside: ``fill``, default edge clamp)."""
    img = _as_float(image)
    h, w = img.shape
    m, t = A[:, :2], A[:, 2]
    inv = np.linalg.inv(m)
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    src = np.stack([uu - t[0], vv - t[1]], axis=-1) @ inv.T
    su, sv = src[..., 0], src[..., 1]
    u0 = np.floor(su).astype(int)
    v0 = np.floor(sv).astype(int)
    fu, fv = (su - u0).astype(np.float32), (sv - v0).astype(np.float32)
    u0c, u1c = np.clip(u0, 0, w - 1), np.clip(u0 + 1, 0, w - 1)
    v0c, v1c = np.clip(v0, 0, h - 1), np.clip(v0 + 1, 0, h - 1)
    out = (img[v0c, u0c] * (1 - fu) * (1 - fv) + img[v0c, u1c] * fu * (1 - fv)
           + img[v1c, u0c] * (1 - fu) * fv + img[v1c, u1c] * fu * fv)
    if fill is not None:
        outside = (su < -0.5) | (su > w - 0.5) | (sv < -0.5) | (sv > h - 0.5)
        out[outside] = fill
    return _to_u8(out)


def affine(image, corners, visible, A: np.ndarray, fill: float | None = None):
    """Warp image and labels by A; corners pushed out of the image are no longer visible."""
    img = warp_affine(image, A, fill)
    c = np.asarray(corners, dtype=np.float64)
    moved = c @ A[:, :2].T + A[:, 2]
    vis = np.asarray(visible, dtype=bool) & _in_image(moved, img.shape)
    return img, moved, vis


def rotate(image, corners, visible, angle_deg: float, centre=None, fill: float | None = None):
    """Rotate about ``centre`` (default the image centre), counter-clockwise on screen for positive angles.

    The corner order is kept: for the small angles it is meant for (the paper's
    random rotation; +-20 deg of roll is already in the poses) TL stays top-left.
    """
    return affine(image, corners, visible, affine_matrix(angle_deg, 1.0, centre, shape=image.shape), fill)


def zoom(image, corners, visible, scale: float, centre=None):
    """Scale up by ``scale`` >= 1 about ``centre`` (the paper's scale-increase): no border to fill."""
    if scale < 1.0:
        raise ValueError(f"zoom scale must be >= 1 (a scale-increase), got {scale}")
    return affine(image, corners, visible, affine_matrix(0.0, scale, centre, shape=image.shape))


def erase(image, corners, visible, box, value=None, rng: np.random.Generator | None = None, occlude: bool = True):
    """Fill ``box = (u0, v0, u1, v1)`` (pixel index ranges, end exclusive) with ``value`` or uniform noise.

    With ``occlude``, corners whose pixel falls inside the box are no longer visible.
    """
    img = np.array(image, dtype=np.uint8, copy=True)
    u0, v0, u1, v1 = (int(x) for x in box)
    if value is None:
        rng = np.random.default_rng(0) if rng is None else rng
        img[v0:v1, u0:u1] = rng.integers(0, 256, size=img[v0:v1, u0:u1].shape, dtype=np.uint8)
    else:
        img[v0:v1, u0:u1] = value
    vis = np.asarray(visible, dtype=bool).copy()
    if occlude:
        c = np.asarray(corners, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            iu, iv = np.rint(c[:, 0]), np.rint(c[:, 1])
            under = (iu >= u0) & (iu < u1) & (iv >= v0) & (iv < v1)
        vis &= ~under
    return img, np.array(corners, dtype=np.float64), vis


# --------------------------------------------------------------------------- photometric


def _convolve_sep(img: np.ndarray, ku: np.ndarray, kv: np.ndarray) -> np.ndarray:
    """Separable convolution with centred odd kernels, edges replicated."""
    ru, rv = len(ku) // 2, len(kv) // 2
    p = np.pad(img, ((rv, rv), (ru, ru)), mode="edge")
    h, w = img.shape
    tmp = sum(k * p[:, i : i + w] for i, k in enumerate(ku))
    return sum(k * tmp[i : i + h, :] for i, k in enumerate(kv))


def gaussian_kernel(sigma: float) -> np.ndarray:
    r = max(1, int(math.ceil(3 * sigma)))
    x = np.arange(-r, r + 1, dtype=np.float32)
    k = np.exp(-0.5 * (x / max(sigma, 1e-6)) ** 2)
    return (k / k.sum()).astype(np.float32)


def gaussian_blur(image, corners, visible, sigma: float):
    if sigma <= 0:
        return np.array(image, copy=True), np.array(corners, dtype=np.float64), np.array(visible, dtype=bool)
    k = gaussian_kernel(sigma)
    return _to_u8(_convolve_sep(_as_float(image), k, k)), np.array(corners, dtype=np.float64), np.array(visible, dtype=bool)


def motion_blur(image, corners, visible, length_px: float, angle_deg: float):
    """A centred line kernel of ``length_px`` along ``angle_deg`` (u axis = 0 deg, v down = 90 deg).

    Centred: the label is the middle of the exposure, where the point was at mid-exposure.
    """
    img = _as_float(image)
    n = max(1, int(math.ceil(length_px)))
    if n <= 1:
        return np.array(image, copy=True), np.array(corners, dtype=np.float64), np.array(visible, dtype=bool)
    a = math.radians(angle_deg)
    du, dv = math.cos(a), math.sin(a)
    h, w = img.shape
    acc = np.zeros_like(img)
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float32)
    for s in np.linspace(-length_px / 2, length_px / 2, n + 1):
        su = np.clip(uu + s * du, 0, w - 1)
        sv = np.clip(vv + s * dv, 0, h - 1)
        u0, v0 = np.floor(su).astype(int), np.floor(sv).astype(int)
        u1, v1 = np.minimum(u0 + 1, w - 1), np.minimum(v0 + 1, h - 1)
        fu, fv = su - u0, sv - v0
        acc += (img[v0, u0] * (1 - fu) * (1 - fv) + img[v0, u1] * fu * (1 - fv) + img[v1, u0] * (1 - fu) * fv
                + img[v1, u1] * fu * fv)
    return _to_u8(acc / (n + 1)), np.array(corners, dtype=np.float64), np.array(visible, dtype=bool)


def vignette_gain(shape, strength: float, focal_px: float = 166.7) -> np.ndarray:
    """cos^4 falloff about the image centre, scaled so the image's corners lose ``strength``."""
    h, w = shape
    return vignetting_gain(CameraIntrinsics(w, h, focal_px, focal_px, (w - 1) / 2.0, (h - 1) / 2.0), strength)


def vignette(image, corners, visible, strength: float):
    img = _as_float(image) * vignette_gain(image.shape, strength)
    return _to_u8(img), np.array(corners, dtype=np.float64), np.array(visible, dtype=bool)


def noise(image, corners, visible, rng: np.random.Generator, std_dn: float, shot: float = 0.0):
    """Gaussian read noise ``std_dn`` plus optional shot noise (variance ``shot`` * signal)."""
    img = _as_float(image)
    var = std_dn**2 + shot * np.maximum(img, 0)
    img = img + rng.standard_normal(img.shape, dtype=np.float32) * np.sqrt(var).astype(np.float32)
    return _to_u8(img), np.array(corners, dtype=np.float64), np.array(visible, dtype=bool)


def gamma_exposure(image, corners, visible, gamma: float = 1.0, exposure: float = 1.0):
    """out = 255 * (exposure * in / 255) ** gamma, clipped."""
    x = np.clip(_as_float(image) / 255.0 * exposure, 0.0, 1.0)
    return _to_u8(255.0 * x**gamma), np.array(corners, dtype=np.float64), np.array(visible, dtype=bool)


def himax_look(image, corners, visible, rng: np.random.Generator, strength: float = 1.0):
    """The HM01B0's look: lifted blacks, soft highlights, softness, vignetting, read and row noise.

    Our approximation from the paper's Fig. 3C real frames (no published sensor
    curve): output range ~[25, 215] DN at strength 1, a 0.7 px blur, 25 %
    corner falloff, 4 DN read noise and 2 DN per-row offsets.
    """
    s = float(strength)
    img = _as_float(image) / 255.0
    black, white = 25.0 / 255.0 * s, 1.0 - 40.0 / 255.0 * s
    knee = 1.0 - np.exp(-2.2 * img)  # soft shoulder: highlights compressed
    img = (1 - s) * img + s * knee / (1.0 - math.exp(-2.2))
    img = black + (white - black) * img
    img = img * 255.0
    if s > 0:
        k = gaussian_kernel(0.7 * s)
        img = _convolve_sep(img, k, k)
        img = img * vignette_gain(image.shape, 0.25 * s)
        img = img + rng.standard_normal(img.shape, dtype=np.float32) * np.float32(4.0 * s)
        img = img + rng.standard_normal((img.shape[0], 1), dtype=np.float32) * np.float32(2.0 * s)
    return _to_u8(img), np.array(corners, dtype=np.float64), np.array(visible, dtype=bool)


# --------------------------------------------------------------------------- random pipeline


@dataclass(frozen=True)
class AugmentConfig:
    """Probabilities and ranges of the random pipeline (our choice: the paper names the kinds, not the amounts)."""

    p_flip: float = 0.5
    p_rotate: float = 0.3
    max_rotate_deg: float = 10.0
    p_zoom: float = 0.3
    max_zoom: float = 1.3
    p_erase: float = 0.2
    erase_frac: tuple[float, float] = (0.02, 0.15)  # of the image area
    p_motion_blur: float = 0.2
    max_motion_px: float = 6.0
    p_gaussian_blur: float = 0.2
    max_sigma_px: float = 1.2
    p_vignette: float = 0.3
    max_vignette: float = 0.4
    p_gamma: float = 0.5
    gamma: tuple[float, float] = (0.7, 1.4)
    exposure: tuple[float, float] = (0.7, 1.3)
    p_himax: float = 0.5
    p_noise: float = 0.5
    max_noise_dn: float = 6.0


class Augmenter:
    """``aug(image, corners, visible, rng) -> (image, corners, visible)``: a random pipeline per call."""

    def __init__(self, config: AugmentConfig = AugmentConfig()) -> None:
        self.config = config

    def __call__(self, image, corners, visible, rng: np.random.Generator):
        c = self.config
        out = (np.asarray(image), np.asarray(corners, dtype=np.float64), np.asarray(visible, dtype=bool))
        h, w = out[0].shape
        if rng.random() < c.p_flip:
            out = hflip(*out)
        if rng.random() < c.p_rotate:
            out = rotate(*out, float(rng.uniform(-c.max_rotate_deg, c.max_rotate_deg)))
        if rng.random() < c.p_zoom:
            s = float(rng.uniform(1.0, c.max_zoom))
            centre = (float(rng.uniform(0.3, 0.7) * (w - 1)), float(rng.uniform(0.3, 0.7) * (h - 1)))
            out = zoom(*out, s, centre)
        if rng.random() < c.p_erase:
            area = rng.uniform(*c.erase_frac) * h * w
            aspect = math.exp(rng.uniform(math.log(0.3), math.log(3.3)))
            bw = int(min(w, max(1, round(math.sqrt(area * aspect)))))
            bh = int(min(h, max(1, round(math.sqrt(area / aspect)))))
            u0, v0 = int(rng.integers(0, w - bw + 1)), int(rng.integers(0, h - bh + 1))
            out = erase(*out, (u0, v0, u0 + bw, v0 + bh), rng=rng)
        if rng.random() < c.p_motion_blur:
            out = motion_blur(*out, float(rng.uniform(1.0, c.max_motion_px)), float(rng.uniform(0, 180)))
        if rng.random() < c.p_gaussian_blur:
            out = gaussian_blur(*out, float(rng.uniform(0.3, c.max_sigma_px)))
        if rng.random() < c.p_gamma:
            out = gamma_exposure(*out, float(rng.uniform(*c.gamma)), float(rng.uniform(*c.exposure)))
        if rng.random() < c.p_vignette:
            out = vignette(*out, float(rng.uniform(0.0, c.max_vignette)))
        if rng.random() < c.p_himax:
            out = himax_look(*out, rng, float(rng.uniform(0.5, 1.0)))
        elif rng.random() < c.p_noise:
            out = noise(*out, rng, float(rng.uniform(0.5, c.max_noise_dn)))
        return out
