"""Ibvs.features in plain floats against the numpy version it replaced, bit for bit, on random detection
streams that exercise every branch: jumps, a corner stuck away, a new gate, NaN corners, dropouts, resets.
And ibvs.pinv against np.linalg.pinv."""

from __future__ import annotations

import numpy as np
import pytest

from gatenav.control.config import FlightCameraConfig, IbvsConfig
from gatenav.control.ibvs import Ibvs, pinv


class RefFeatures:
    """The numpy features() (issue 12's per-corner history), as it was."""

    def __init__(self, cfg: IbvsConfig):
        self.cfg = cfg
        self._filtered = None
        self._jumps = np.zeros(4, dtype=int)
        self.outliers = 0
        self.rejected_nan = 0

    def reset(self):
        self._filtered = None
        self._jumps = np.zeros(4, dtype=int)

    def features(self, corners_px, visible):
        c = np.asarray(corners_px, dtype=float).reshape(4, 2)
        mask = np.asarray(visible, dtype=bool).reshape(4).copy()
        finite = np.isfinite(c).all(axis=1)
        self.rejected_nan += int(np.count_nonzero(mask & ~finite))
        mask &= finite
        prev = self._filtered
        jumped = np.zeros(4, dtype=bool)
        if prev is not None and mask.any():
            jump = np.linalg.norm(np.where(mask[:, None], c, 0.0) - np.nan_to_num(prev), axis=1)
            known = mask & np.isfinite(prev).all(axis=1)
            jumped = known & (jump > self.cfg.max_jump_px)
            if np.count_nonzero(jumped) * 2 > np.count_nonzero(known):
                prev = None
                jumped[:] = False
            else:
                self._jumps = np.where(jumped, self._jumps + 1, 0)
                stuck = self._jumps >= self.cfg.outlier_reset_after
                if stuck.any():
                    prev = prev.copy()
                    prev[stuck] = np.nan
                    self._jumps[stuck] = 0
                    jumped &= ~stuck
                self.outliers += int(np.count_nonzero(jumped))
                mask &= ~jumped
        if not jumped.any():
            self._jumps = np.zeros(4, dtype=int)
        a = self.cfg.smoothing
        out = c.copy()
        if prev is not None and a > 0:
            ok = mask & np.isfinite(prev).all(axis=1)
            out[ok] = a * prev[ok] + (1.0 - a) * c[ok]
        keep = jumped if prev is not None else np.zeros(4, dtype=bool)
        store = np.full((4, 2), np.nan)
        store[mask] = out[mask]
        if prev is not None:
            store[keep] = prev[keep]
        self._filtered = store
        return out, mask


@pytest.mark.parametrize("smoothing", [0.0, 0.6])
def test_features_match_the_numpy_version_bit_for_bit(smoothing):
    cfg = IbvsConfig(smoothing=smoothing)
    ibvs = Ibvs(cfg, FlightCameraConfig())
    ref = RefFeatures(cfg)
    rng = np.random.default_rng(7)
    base = np.array([[50.0, 50.0], [50.0, 110.0], [110.0, 110.0], [110.0, 50.0]])
    for k in range(6000):
        r = rng.random()
        if r < 0.01:
            ibvs.reset()
            ref.reset()
            continue
        if r < 0.03:
            base = rng.uniform(0, 160, (4, 2))  # a new gate: most corners move at once
        base = base + rng.normal(0.0, 1.0, (4, 2))
        c = base + rng.normal(0.0, 0.5, (4, 2))
        jump = rng.random(4) < 0.12
        c[jump] += rng.normal(0.0, 3 * cfg.max_jump_px, (int(jump.sum()), 2))
        if rng.random() < 0.05:
            c[rng.integers(4)] = [np.nan, 1.0]
        visible = rng.random(4) > 0.15
        p1, m1 = ibvs.features(c, visible)
        p2, m2 = ref.features(c, visible)
        assert (m1 == m2).all(), k
        np.testing.assert_array_equal(p1, p2)  # NaN where NaN, every other value exactly
    assert ibvs.outliers == ref.outliers > 100 and ibvs.rejected_nan == ref.rejected_nan > 50


def test_pinv_is_numpys_bit_for_bit():
    rng = np.random.default_rng(1)
    for shape in [(8, 4), (8, 3), (4, 3), (2, 2), (6, 4)]:
        for _ in range(200):
            a = rng.normal(size=shape)
            assert np.array_equal(pinv(a), np.linalg.pinv(a))
    rank1 = np.outer([1.0, 2.0, 3.0, 4.0], [1.0, -1.0])  # a rank-deficient one: the cutoff path
    assert np.array_equal(pinv(rank1), np.linalg.pinv(rank1))
    with pytest.raises(np.linalg.LinAlgError):
        pinv(np.array([[np.inf, 1.0], [0.0, 1.0]]))
