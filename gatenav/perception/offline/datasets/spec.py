"""The generator config of a gate dataset and the plan of visible-corner classes.

``DatasetConfig`` is everything that decides a dataset's bytes (written into its
manifest); the number of worker processes is not part of it, because the bytes
do not depend on it.

Visible-corner classes: every sample is assigned, before it is rendered, the
number of target-gate corners that must be visible in it (0..4). The classes
follow the requested mix exactly up to rounding: sample ``i`` gets the class
whose cumulative-mix interval holds ``frac((i + 1) * (sqrt(5) - 1) / 2)``, a
golden-ratio (Weyl) sequence that is equidistributed with discrepancy
O(log N / N), so every prefix of the dataset, and the whole, match the mix
within a couple of samples per class whatever the shard size.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from gatenav.hal.config_base import ConfigError
from gatenav.sitl.sensors.config import CameraConfig

DOMAINS = ("synthetic", "synthetic_wide", "lab", "unseen")

# share of samples with 4, 3, 2, 1, 0 visible corners in the paper's real lab set (paper, sec. III-C)
PAPER_LAB_MIX = (0.8375, 0.026, 0.1188, 0.0172, 0.0005)

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
# a second irrational step for the no-gate plan: with 1 and the golden step it is rationally independent,
# so the two sequences are jointly equidistributed and every visibility class gets its share of no-gate draws
_SILVER = math.sqrt(2.0) - 1.0


class DatasetError(ConfigError):
    """A dataset that cannot be generated or read; the message is one line naming the problem."""


class DatasetConfig(BaseModel):
    """What a dataset is made of. Field defaults follow the issue and the paper."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    domain: Literal["synthetic", "synthetic_wide", "lab", "unseen"] = "synthetic"
    n: int = Field(1000, gt=0)
    seed: int = 0
    shard_size: int = Field(256, gt=0, le=65536)
    # synthetic and synthetic_wide only: a new random room every this many images (a world build costs ~25 ms, ~4 frames)
    images_per_scene: int = Field(32, gt=0)
    # share of samples with 4, 3, 2, 1, 0 visible corners
    visibility_mix: tuple[float, float, float, float, float] = PAPER_LAB_MIX
    # of the samples with 0 visible corners, the share that must show no gate at all (not one pixel of any
    # gate); the others must show the labelled gate's bars (>= GATE_PRESENT_MIN_PX pixels), no corner. A
    # detector learns "no gate" only from both (issue 13: trained on the paper's mix, 6 gate-free frames in
    # 12,000, its gate-present head said "gate" on every gate-free frame). None: whatever the pose shows
    no_gate_share: float | None = Field(None, ge=0, le=1)
    # where camera poses come from: random spawns, the lab grid sweep, or both (grid_fraction of them)
    pose_source: Literal["domain", "random", "grid", "mixed"] = "domain"
    grid_fraction: float = Field(0.5, ge=0, le=1)
    # random spawns (issue: distance 0.5..4 m, height 0.3..1.8 m, roll +-20 deg, pitch +-10 deg)
    distance_m: tuple[float, float] = (0.5, 4.0)
    height_m: tuple[float, float] = (0.3, 1.8)
    roll_deg: float = Field(20.0, ge=0, le=60)
    pitch_deg: float = Field(10.0, ge=0, le=45)
    # spawn bearing off the gate's axis, at most this (a gate seen edge-on has no useful corners)
    bearing_deg: float = Field(60.0, ge=0, le=85)
    back_view_p: float = Field(0.25, ge=0, le=1)  # share of spawns on the gate's back side
    # the paper's lab grid: 1 m x 1 m, heights 0.5/1.0/1.5 m, start orientations -45/0/+45 deg
    grid_spacing_m: float = Field(1.0, gt=0)
    grid_heights_m: tuple[float, ...] = (0.5, 1.0, 1.5)
    grid_yaw_offsets_deg: tuple[float, ...] = (-45.0, 0.0, 45.0)
    max_tries: int = Field(600, gt=0)  # pose draws per sample before giving up on its class
    shadows: Literal["domain", "on", "off"] = "domain"
    compress: bool = True  # deflate level 1 inside the shard (~3x smaller, costs ~0.3 ms per image)
    camera: CameraConfig = CameraConfig()

    @field_validator("visibility_mix")
    @classmethod
    def _mix(cls, v):
        if any(x < 0 for x in v) or not math.isclose(sum(v), 1.0, abs_tol=1e-3):
            raise ValueError(f"the five shares (4, 3, 2, 1, 0 visible corners) must be >= 0 and sum to 1, got {list(v)}")
        return tuple(float(x) / sum(v) for x in v)

    @field_validator("distance_m", "height_m")
    @classmethod
    def _range(cls, v):
        if not 0 < v[0] <= v[1]:
            raise ValueError(f"expected 0 < low <= high, got {list(v)}")
        return v

    @property
    def n_shards(self) -> int:
        return (self.n + self.shard_size - 1) // self.shard_size

    def shard_range(self, shard: int) -> tuple[int, int]:
        """Global sample indices [start, stop) of shard ``shard``."""
        start = shard * self.shard_size
        return start, min(self.n, start + self.shard_size)


def parse_mix(text: str) -> tuple[float, ...]:
    """'83.75,2.6,11.88,1.72,0.05' (percent or fractions) -> five fractions summing to 1."""
    try:
        vals = [float(x) for x in text.replace(" ", "").split(",")]
    except ValueError:
        raise DatasetError(f"--mix {text!r}: expected five comma-separated numbers (4,3,2,1,0 visible corners)") from None
    if len(vals) != 5 or any(v < 0 for v in vals) or sum(vals) <= 0:
        raise DatasetError(f"--mix {text!r}: expected five non-negative shares for 4,3,2,1,0 visible corners")
    s = sum(vals)
    return tuple(v / s for v in vals)


def class_plan(mix, start: int, stop: int) -> np.ndarray:
    """Requested visible-corner count (4..0) of global samples start..stop-1 (see the module docstring)."""
    idx = np.arange(start, stop, dtype=np.float64)
    x = np.mod((idx + 1.0) * _GOLDEN, 1.0)
    edges = np.cumsum(np.asarray(mix, dtype=np.float64))
    bucket = np.minimum(np.searchsorted(edges, x, side="right"), 4)  # bucket 0 -> 4 visible, ... 4 -> 0
    return (4 - bucket).astype(np.int8)


def no_gate_plan(share: float | None, start: int, stop: int) -> np.ndarray:
    """(stop - start,) bool: True where a 0-visible sample must show no gate (``DatasetConfig.no_gate_share``).

    Only read for samples whose class is 0; the same Weyl construction as ``class_plan``, so the share holds
    on every prefix of the 0-visible samples within a couple of samples."""
    if share is None:
        return np.zeros(stop - start, dtype=bool)
    idx = np.arange(start, stop, dtype=np.float64)
    return np.mod((idx + 1.0) * _SILVER, 1.0) < share
