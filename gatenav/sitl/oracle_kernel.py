"""The oracle's ground truth compiled (numba): the nearest gate in view and its corners' pixels.

Why: the oracle and the in-flight score ask for it on every camera frame (30 Hz, twice a frame with
the oracle); in numpy, a dozen small array operations per gate cost ~150 us a frame with two gates.
Here it is one call that loops over the gates.

It computes what ``OracleDetector.truth`` did with ``project_points`` / ``in_image`` /
``GateInfo.corners_seen_from``: for each gate within ``max_range`` and nearer than the best so far,
its inner corners in the order a viewer on that side sees them (TL, BL, BR, TR; from the back, left
and right swap), projected through the pinhole ``(fx, fy, cx, cy)`` at the camera pose (``R`` is
world-from-camera); a gate with a corner behind the camera is skipped, one with fewer than
``min_visible`` corners on a pixel of the ``w`` x ``h`` image too. The sums run in loop order rather
than BLAS's: pixels agree with the numpy path to ~1e-13 px, not bit for bit
(``tests/test_oracle.py`` compares both).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_SEEN_FROM_BACK = (3, 2, 1, 0)


@njit(cache=True)
def nearest_gate_in_view(cam, R, centres, normals, corners, max_range, min_visible, fx, fy, cx, cy, w, h,
                         uv_out, inside_out):
    """Index of the nearest gate in view (-1: none); its (4, 2) pixels and (4,) in-image flags into
    ``uv_out`` / ``inside_out``. ``corners`` is (G, 4, 3): each gate's inner corners seen from its front."""
    best = -1
    best_d = np.inf
    uv = np.empty((4, 2))
    inside = np.empty(4, dtype=np.bool_)
    for g in range(centres.shape[0]):
        ex = centres[g, 0] - cam[0]
        ey = centres[g, 1] - cam[1]
        ez = centres[g, 2] - cam[2]
        d = math.sqrt(ex * ex + ey * ey + ez * ez)
        if d > max_range or d >= best_d:
            continue
        # the viewer is on the front side when (viewer - centre) . normal < 0
        front = (-ex) * normals[g, 0] + (-ey) * normals[g, 1] + (-ez) * normals[g, 2] < 0.0
        ok = True
        n_in = 0
        for k in range(4):
            src = k if front else 3 - k
            dx = corners[g, src, 0] - cam[0]
            dy = corners[g, src, 1] - cam[1]
            dz = corners[g, src, 2] - cam[2]
            # camera frame: R^T (p - cam)
            xc = dx * R[0, 0] + dy * R[1, 0] + dz * R[2, 0]
            yc = dx * R[0, 1] + dy * R[1, 1] + dz * R[2, 1]
            zc = dx * R[0, 2] + dy * R[1, 2] + dz * R[2, 2]
            if not zc > 0.0:  # a corner behind the camera: too close or beside the gate
                ok = False
                break
            u = xc * fx / zc + cx
            v = yc * fy / zc + cy
            uv[k, 0] = u
            uv[k, 1] = v
            inside[k] = -0.5 <= u < w - 0.5 and -0.5 <= v < h - 0.5
            n_in += inside[k]
        if not ok or n_in < min_visible:
            continue
        best = g
        best_d = d
        uv_out[:, :] = uv
        inside_out[:] = inside
    return best


_warm = False


def warm_up() -> None:
    global _warm
    if _warm:
        return
    corners = np.array([[[2.0, 0.4, 1.4], [2.0, 0.4, 0.6], [2.0, -0.4, 0.6], [2.0, -0.4, 1.4]]])
    R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # camera looking along +x
    nearest_gate_in_view(np.array([0.0, 0.0, 1.0]), R, np.array([[2.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]),
                         corners, 10.0, 1, 100.0, 100.0, 80.0, 80.0, 160, 160, np.zeros((4, 2)),
                         np.zeros(4, dtype=bool))
    _warm = True
