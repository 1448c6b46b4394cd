"""PMW3901 (Flow-deck optical flow) model, as the firmware's ``mm_flow.c`` sees it.

True pixel motion over a sample of length ``dt``, with the surface distance along
the beam ``range_m`` (floored at ``min_height_m``) in place of the firmware's z/R22::

    px_x = dt * npix / thetapix * (v_body_x / range - omega_y)
    px_y = dt * npix / thetapix * (v_body_y / range + omega_x)

Raw counts are px * 10 (one count is 0.1 px, ``FLOW_RESOLUTION``). The sensor's
integer counts come from an accumulator of true motion (plus white noise of
``count_noise_std`` counts per sample), so quantisation never drifts: the counts
reported are the integer steps of the accumulated motion. Counts are in the
firmware's body convention (after ``flowdeck_v1v2.c``'s axis swap): flying forward
gives positive ``dpixel_x``, flying left positive ``dpixel_y``.
"""

from __future__ import annotations

import math

import numpy as np

from .config import FlowConfig
from gatenav.hal.types import FlowSample, Vec3

NOISE_BLOCK = 4096
COUNTS_PER_PIXEL = 10.0  # mm_flow.c FLOW_RESOLUTION = 0.1 px per count
_floor = math.floor


class FlowModel:
    __slots__ = (
        "cfg",
        "rng",
        "_k",
        "_min_h",
        "_noise_std",
        "_limit",
        "_squal",
        "_squal_min",
        "_res_x",
        "_res_y",
        "_rows",
        "_i",
    )

    def __init__(self, cfg: FlowConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self._k = cfg.npix / cfg.thetapix * COUNTS_PER_PIXEL  # counts per (rad) of apparent motion
        self._min_h = cfg.min_height_m
        self._noise_std = cfg.count_noise_std
        self._limit = cfg.outlier_limit_counts
        self._squal = int(cfg.squal_textured)
        self._squal_min = int(cfg.squal_threshold)
        # sub-count motion not yet reported (accumulated true motion + noise, minus the counts reported)
        self._res_x = 0.0
        self._res_y = 0.0
        self._rows: list = rng.standard_normal((NOISE_BLOCK, 2)).tolist()
        self._i = 0

    def true_counts(self, dt: float, v_body: Vec3, omega_body: Vec3, range_m: float) -> tuple[float, float]:
        """Noise-free, unquantised counts for one sample (the mm_flow.c model times 10)."""
        h = range_m if range_m > self._min_h else self._min_h
        c = dt * self._k
        return (c * (v_body[0] / h - omega_body[1]), c * (v_body[1] / h + omega_body[0]))

    def sample(
        self,
        t: float,
        dt: float,
        v_body: Vec3,
        omega_body: Vec3,
        range_m: float | None,
        textured: bool,
    ) -> FlowSample:
        i = self._i
        if i >= NOISE_BLOCK:
            self._rows = self.rng.standard_normal((NOISE_BLOCK, 2)).tolist()
            i = 0
        nx, ny = self._rows[i]  # drawn every call: the stream does not depend on the scene
        self._i = i + 1

        if not textured or range_m is None or not (range_m < math.inf) or not (dt > 0.0):
            # nothing the sensor can track: no motion is accumulated
            return FlowSample(t, dt, 0.0, 0.0, 0, False)

        h = range_m if range_m > self._min_h else self._min_h
        c = dt * self._k
        s = self._noise_std
        ax = self._res_x + c * (v_body[0] / h - omega_body[1]) + s * nx
        ay = self._res_y + c * (v_body[1] / h + omega_body[0]) + s * ny
        if not (abs(ax) < 1e9 and abs(ay) < 1e9):  # NaN/inf input: report nothing, keep the residual
            return FlowSample(t, dt, 0.0, 0.0, 0, False)
        # the integer counts are the whole steps of the accumulated motion; the rest carries over
        cx = float(_floor(ax + 0.5))
        cy = float(_floor(ay + 0.5))
        self._res_x = ax - cx
        self._res_y = ay - cy
        lim = self._limit
        # flowdeck_v1v2.c drops |counts| >= outlier limit; squal below threshold means no lock
        valid = -lim < cx < lim and -lim < cy < lim and self._squal >= self._squal_min
        return FlowSample(t, dt, cx, cy, self._squal, valid)
