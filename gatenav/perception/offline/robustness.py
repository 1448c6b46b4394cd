"""The perturbations of ``gatenav eval --robustness``: fixed amounts of the camera's failure modes.

Each perturbation is one of ``augment``'s numpy functions at a fixed amount,
named with that amount (the row label of the robustness table). Its random
parts (a blur direction, noise, the occluded corner) come from
``numpy.random.default_rng([seed, crc32(name), index])``: a pure function of
(perturbation, image index, seed), so float32 and int8 see the same pixels,
a rerun sees the same pixels, and an image's pixels do not depend on which
other images are in the batch.

The amounts are our choice (the paper names no test perturbations), each
past what training saw (``augment.AugmentConfig``, ``data.TorchAugmentConfig``):
blur of 8 and 12 px (training: up to 6 px in the numpy pipeline, none in the
batched one; at the 166.7 px focal length 8 px is a 0.05 rad turn
during the exposure, e.g. 5 rad/s for 10 ms), exposure one stop and ~1.7 stops
under and ~2/3 stop over, which clips highlights (training: x0.7..1.3), read
noise of 16 and 25 DN (training: up to 6 DN), the HM01B0 look at full strength,
and a box over one corner.
"""

from __future__ import annotations

import zlib

import numpy as np

from . import augment

OCCLUDER_PX = 24  # side of the occluding box: covers the corner and the first ~10 px of both bars meeting there


def occlude_one_corner(image, corners, visible, rng: np.random.Generator):
    """A box of noise over one visible corner (drawn at random), which is then not visible
    (``augment.erase(occlude=True)``: every corner under the box). Unchanged without visible corners."""
    vis = np.asarray(visible, dtype=bool)
    if not vis.any():
        return np.array(image, copy=True), np.array(corners, dtype=np.float64), vis.copy()
    k = int(rng.choice(np.flatnonzero(vis)))
    h, w = image.shape
    iu, iv = (int(np.rint(x)) for x in corners[k])
    # the corner falls at a random place inside the box, not always its centre
    u0 = min(max(0, iu - int(rng.integers(OCCLUDER_PX // 4, 3 * OCCLUDER_PX // 4 + 1))), w - OCCLUDER_PX)
    v0 = min(max(0, iv - int(rng.integers(OCCLUDER_PX // 4, 3 * OCCLUDER_PX // 4 + 1))), h - OCCLUDER_PX)
    return augment.erase(image, corners, vis, (u0, v0, u0 + OCCLUDER_PX, v0 + OCCLUDER_PX), rng=rng)


PERTURBATIONS = {  # row name -> f(image, corners, visible, rng) -> (image, corners, visible)
    "motion blur 8 px": lambda i, c, v, r: augment.motion_blur(i, c, v, 8.0, float(r.uniform(0.0, 180.0))),
    "motion blur 12 px": lambda i, c, v, r: augment.motion_blur(i, c, v, 12.0, float(r.uniform(0.0, 180.0))),
    "exposure x0.5": lambda i, c, v, r: augment.gamma_exposure(i, c, v, 1.0, 0.5),
    "exposure x0.3": lambda i, c, v, r: augment.gamma_exposure(i, c, v, 1.0, 0.3),
    "exposure x1.6 (clipping)": lambda i, c, v, r: augment.gamma_exposure(i, c, v, 1.0, 1.6),
    "noise 16 DN": lambda i, c, v, r: augment.noise(i, c, v, r, 16.0),
    "noise 25 DN": lambda i, c, v, r: augment.noise(i, c, v, r, 25.0),
    "Himax look (strength 1)": lambda i, c, v, r: augment.himax_look(i, c, v, r, 1.0),
    f"occlusion: {OCCLUDER_PX} px box over one visible corner": occlude_one_corner,
}


def image_rng(name: str, index: int, seed: int) -> np.random.Generator:
    """The generator of image ``index`` under perturbation ``name`` (crc32: stable across runs, unlike hash())."""
    return np.random.default_rng([int(seed), zlib.crc32(name.encode()), int(index)])


def perturb(name: str, images, corners, visible, seed: int = 0, indices=None):
    """Apply perturbation ``name`` to every image -> (images uint8 (N, H, W), visible (N, 4)).

    ``indices``: the images' indices for their generators (default 0..N-1)."""
    fn = PERTURBATIONS[name]
    images, corners, visible = np.asarray(images), np.asarray(corners), np.asarray(visible, dtype=bool)
    idx = np.arange(len(images)) if indices is None else np.asarray(indices)
    out_img = np.empty_like(images)
    out_vis = visible.copy()
    for j, i in enumerate(idx):
        out_img[j], _, out_vis[j] = fn(images[j], corners[j], visible[j], image_rng(name, int(i), seed))
    return out_img, out_vis
