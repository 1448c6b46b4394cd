"""An image as horizontal bands, drawn separately (by several processes) and stacked.

TinyRenderer's cost is per covered pixel (~3.5 ms per full 160 x 160 layer on this machine), so
two half-frames on two cores take half the wall time of one frame (``pipeline``, ``worker``).
"""

from __future__ import annotations

from dataclasses import replace

from gatenav.hal.types import CameraIntrinsics


def band_intrinsics(intrinsics: CameraIntrinsics, rows: tuple[int, int]) -> CameraIntrinsics:
    """Intrinsics of the horizontal band ``rows = (r0, r1)`` of an image: rendering every band and
    stacking them gives the whole image (measured: at most 1 pixel in 25,600 differs, by a few DN, where
    TinyRenderer's edge rule meets the band boundary)."""
    r0, r1 = int(rows[0]), int(rows[1])
    if not 0 <= r0 < r1 <= intrinsics.height:
        raise ValueError(f"band rows {rows} outside the image's 0..{intrinsics.height}")
    return replace(intrinsics, height=r1 - r0, cy=intrinsics.cy - r0)


def split_rows(height: int, n: int) -> list[tuple[int, int]]:
    """``n`` contiguous bands of nearly equal height covering rows 0..height."""
    n = max(1, min(int(n), int(height)))
    edges = [round(i * height / n) for i in range(n + 1)]
    return [(edges[i], edges[i + 1]) for i in range(n)]
