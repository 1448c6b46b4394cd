"""Network outputs -> corners in pixels, visibility, gate-present confidence (numpy; every backend).

Regression layout (B, 13): ``[:8]`` corners (u, v) x 4 normalised as
(px - 79.5) / 80; ``[8:12]`` visibility logits; ``[12]`` gate-present logit.
A corner is reported visible when its probability is >= 0.5; the
confidence is the gate-present probability.

Heatmap layout (B, 4, 20, 20): the argmax cell (i, j) of each map is rescaled
to [0, 159] as u = j * 159 / 19, v = i * 159 / 19 (the paper's read-out).
Training targets are Gaussians of peak 1 on visible corners and all-zero maps
on the others, so the peak value is the visibility score (visible when
>= 0.5) and the confidence is the largest peak (clipped to [0, 1]).
"""

from __future__ import annotations

import numpy as np

CENTRE, SCALE = 79.5, 80.0
IMAGE = 160
MAP = 20
VIS_THRESHOLD = 0.5


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-np.asarray(x, dtype=np.float64)))


def map_to_px(idx: np.ndarray, size: int = MAP, image: int = IMAGE) -> np.ndarray:
    return np.asarray(idx, dtype=np.float64) * (image - 1) / (size - 1)


def px_to_map(px: np.ndarray, size: int = MAP, image: int = IMAGE) -> np.ndarray:
    return np.asarray(px, dtype=np.float64) * (size - 1) / (image - 1)


def heatmap_argmax(maps: np.ndarray):
    """(B, K, H, W) -> corners (B, K, 2) in image pixels, peak values (B, K)."""
    maps = np.asarray(maps)
    b, k, h, w = maps.shape
    flat = maps.reshape(b, k, h * w)
    idx = flat.argmax(axis=2)
    peak = np.take_along_axis(flat, idx[..., None], axis=2)[..., 0]
    iy, ix = np.divmod(idx, w)
    corners = np.stack([map_to_px(ix, w), map_to_px(iy, h)], axis=-1)
    return corners, peak


def decode(output: np.ndarray, kind: str):
    """Raw batch output -> (corners (B, 4, 2) px, visible prob (B, 4), present prob (B,))."""
    out = np.asarray(output, dtype=np.float64)
    if kind == "regression":
        corners = out[:, :8].reshape(-1, 4, 2) * SCALE + CENTRE
        return corners, _sigmoid(out[:, 8:12]), _sigmoid(out[:, 12])
    if kind == "heatmap":
        corners, peak = heatmap_argmax(out)
        vis = np.clip(peak, 0.0, 1.0)
        return corners, vis, vis.max(axis=1)
    raise ValueError(f"unknown output kind {kind!r}")


def reported(vis_prob, present_prob, present_threshold: float = VIS_THRESHOLD,
             visible_threshold: float = VIS_THRESHOLD):
    """(present (B,), visible (B, 4)) as a detection reports them: the gate is present when its probability
    is >= ``present_threshold``; a corner is visible when its probability is >= ``visible_threshold`` and
    the gate is present (the runtime's rule, which ``gatenav eval`` measures)."""
    present = np.asarray(present_prob) >= present_threshold
    return present, (np.asarray(vis_prob) >= visible_threshold) & present[:, None]


def gaussian_heatmaps(corners: np.ndarray, visible: np.ndarray, size: int = MAP, sigma: float = 1.0) -> np.ndarray:
    """Training targets: (B, 4, 2) px + (B, 4) visible -> (B, 4, size, size), peak 1 at each visible corner."""
    c = px_to_map(np.nan_to_num(np.asarray(corners, dtype=np.float64)), size)
    g = np.arange(size, dtype=np.float64)
    gx = np.exp(-0.5 * ((g[None, None, :] - c[..., 0:1]) / sigma) ** 2)
    gy = np.exp(-0.5 * ((g[None, None, :] - c[..., 1:2]) / sigma) ** 2)
    maps = gy[..., :, None] * gx[..., None, :]
    return (maps * np.asarray(visible, dtype=np.float64)[..., None, None]).astype(np.float32)
