"""The statistics of ``gatenav eval``: corner error with intervals, negatives, visibility precision / recall.

All functions are numpy, take a detector's decoded output (``models/decode.py``:
corners (N, 4, 2) px, visible prob (N, 4), present prob (N,)) and the dataset's
labels, and return plain dicts (JSON-ready; an undefined value is ``None``).

What "the detector says" follows the runtime (``perception/runtime.py``): a
corner is *called visible* when its probability is >= the visible threshold
**and** the gate-present probability is >= the present threshold (a gate the
model says is not there has no visible corners); the gate is *called present*
when the present probability is >= the present threshold.

Intervals: RMSE gets a percentile bootstrap over **images** (an image's corners
share its pose, light and clutter, so they are not independent draws; resampling
corners would give too narrow an interval); rates get a Wilson score interval
(correct near 0 and 1, where the normal approximation gives negative bounds).
"""

from __future__ import annotations

import math

import numpy as np

from gatenav.perception.models.decode import reported

N_BOOT = 1000  # resamples: Efron & Tibshirani (1993, ch. 13) ask for >= 1000 for percentile intervals
LEVEL = 0.95
Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile (two-sided 95 %)
_CHUNK = 100  # resamples per block: bounds the index array to 100 x N (8 MB for 8000 images)


def _num(x) -> float | None:
    x = float(x)
    return None if math.isnan(x) else x


# --------------------------------------------------------------------------- corner error


def per_image_sums(pred, corners, visible) -> tuple[np.ndarray, np.ndarray]:
    """Per image: the sum over its visible corners of du^2 + dv^2, and its number of visible corners."""
    vis = np.asarray(visible, dtype=bool)
    d2 = ((np.asarray(pred, dtype=np.float64) - np.asarray(corners, dtype=np.float64)) ** 2).sum(-1)
    return np.where(vis, d2, 0.0).sum(1), vis.sum(1)


def rmse_from_sums(sse: np.ndarray, nvis: np.ndarray) -> float:
    """sqrt(sum(du^2 + dv^2) / (2 * visible corners)): the RMSE of the visible corners' coordinates (NaN if none)."""
    n = int(np.sum(nvis))
    return math.sqrt(float(np.sum(sse)) / n / 2.0) if n else float("nan")


def bootstrap_rmse(sse: np.ndarray, nvis: np.ndarray, n_boot: int = N_BOOT, seed: int = 0,
                   level: float = LEVEL) -> tuple[float, float]:
    """Percentile bootstrap interval of ``rmse_from_sums``: draw len(sse) images with replacement, ``n_boot``
    times (``numpy.random.default_rng(seed)``), take the (1 - level) / 2 and (1 + level) / 2 quantiles of
    the resampled RMSEs. Resamples that drew no visible corner are left out. (NaN, NaN) without corners."""
    sse, nvis = np.asarray(sse, dtype=np.float64), np.asarray(nvis, dtype=np.int64)
    n = len(sse)
    if n == 0 or nvis.sum() == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    r = []
    for start in range(0, n_boot, _CHUNK):
        idx = rng.integers(0, n, size=(min(_CHUNK, n_boot - start), n))
        s, c = sse[idx].sum(1), nvis[idx].sum(1)
        with np.errstate(invalid="ignore", divide="ignore"):
            r.append(np.sqrt(s / c / 2.0))
    r = np.concatenate(r)
    r = r[np.isfinite(r)]
    lo, hi = np.percentile(r, [50 * (1 - level), 50 * (1 + level)])
    return float(lo), float(hi)


def error_stats(pred, corners, visible, seed: int = 0, n_boot: int = N_BOOT) -> dict:
    """Corner error over the visible corners of these images: ``rmse_px`` (as ``rmse_from_sums``) with its
    ``rmse_ci95`` (``bootstrap_rmse``; None with fewer than 2 images with corners), and the ``median_px``
    and ``p99_px`` of the per-corner Euclidean error sqrt(du^2 + dv^2) (numpy's linear-interpolation
    percentiles)."""
    vis = np.asarray(visible, dtype=bool)
    sse, nvis = per_image_sums(pred, corners, vis)
    d = np.sqrt(((np.asarray(pred, dtype=np.float64) - np.asarray(corners, dtype=np.float64)) ** 2).sum(-1))[vis]
    # one image (or none) with corners: every resample is that image, a zero-width interval that says nothing
    lo, hi = bootstrap_rmse(sse, nvis, n_boot, seed) if (nvis > 0).sum() >= 2 else (float("nan"),) * 2
    return {"n_images": int(len(vis)), "n_corners": int(nvis.sum()), "rmse_px": _num(rmse_from_sums(sse, nvis)),
            "rmse_ci95": [_num(lo), _num(hi)],
            "median_px": _num(np.median(d)) if d.size else None,
            "p99_px": _num(np.percentile(d, 99)) if d.size else None}


def error_by_visible(pred, corners, visible, seed: int = 0, n_boot: int = N_BOOT) -> dict:
    """``error_stats`` over all images (``"all"``) and over the images with 4, 3, 2, 1 visible corners
    (``"4"`` .. ``"1"``; each subgroup bootstrapped on its own images)."""
    vis = np.asarray(visible, dtype=bool)
    k = vis.sum(1)
    out = {"all": error_stats(pred, corners, vis, seed, n_boot)}
    for n in (4, 3, 2, 1):
        sel = k == n
        out[str(n)] = error_stats(np.asarray(pred)[sel], np.asarray(corners)[sel], vis[sel], seed, n_boot)
    return out


# --------------------------------------------------------------------------- rates


def wilson(k: int, n: int, z: float = Z95) -> tuple[float | None, float | None]:
    """Wilson score interval of a proportion k / n ((None, None) for n = 0)."""
    if n == 0:
        return None, None
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def rate(hits: np.ndarray) -> dict:
    """``{"k", "n", "rate", "ci95"}`` of a boolean array (rate None when empty)."""
    hits = np.asarray(hits, dtype=bool)
    k, n = int(hits.sum()), int(hits.size)
    return {"k": k, "n": n, "rate": k / n if n else None, "ci95": list(wilson(k, n))}


def negatives(vis_prob, present_prob, labels: dict, present_threshold: float, visible_threshold: float) -> dict:
    """What the detector says where the label has no visible corner.

    * ``gate_free.false_present``: frames with ``gate_present`` False (fewer than 10 target-gate pixels)
      that it calls present;
    * ``gate_free.phantom_corner`` / ``bars_only.phantom_corner``: frames with zero visible corners in the
      label where it calls >= 1 corner visible, split into gate-free frames (``gate_present`` False) and
      bars-only ones (``gate_present`` True: bars in view, every corner outside the image or hidden).

    Each is ``rate``: counts, the rate and its Wilson interval.
    """
    vis = np.asarray(labels["visible"], dtype=bool)
    gp = np.asarray(labels["gate_present"], dtype=bool)
    pres, cvis = reported(vis_prob, present_prob, present_threshold, visible_threshold)
    phantom = cvis.any(1)
    zero = ~vis.any(1)
    return {"gate_free": {"false_present": rate(pres[~gp]), "phantom_corner": rate(phantom[zero & ~gp])},
            "bars_only": {"phantom_corner": rate(phantom[zero & gp])}}


def visibility_pr(vis_prob, present_prob, labels: dict, present_threshold: float, visible_threshold: float) -> dict:
    """Precision / recall of "invisible" on the corners of frames whose gate is present (``gate_present``).

    The positive class is an invisible corner (label ``visible`` False): ``recall`` = share of the
    invisible corners that the detector calls invisible (not called visible, module doc);
    ``precision`` = share of the corners it calls invisible that are invisible. None where undefined.
    """
    gp = np.asarray(labels["gate_present"], dtype=bool)
    inv = ~np.asarray(labels["visible"], dtype=bool)[gp]
    _, cvis = reported(vis_prob, present_prob, present_threshold, visible_threshold)
    cinv = ~cvis[gp]
    tp, n_inv, n_called = int((inv & cinv).sum()), int(inv.sum()), int(cinv.sum())
    return {"n_corners": int(inv.size), "invisible": n_inv, "called_invisible": n_called, "both": tp,
            "recall": tp / n_inv if n_inv else None, "precision": tp / n_called if n_called else None}
