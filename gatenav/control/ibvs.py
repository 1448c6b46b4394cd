"""Image-based visual servoing of the gate's four corners (the paper's law).

    u = lambda * pinv(L) * (p* - p)

``p`` stacks the visible corners (pixels, TL, BL, BR, TR), ``p*`` their
positions with the drone ``desired_distance_m`` in front of the gate's
centre, level and centred. ``L`` is the point-feature interaction matrix in
pixels (Chaumette and Hutchinson 2006) at the constant depth ``depth_m``
(the paper's choice, ``depth_mode: constant``) or at each corner's depth
from the gate's known size (``depth_mode: gate_size``, the default: see
``corner_depths``), for a camera twist (v, omega) in the camera frame::

    [du]   [fx  0] [-1/Z   0   x/Z   x y    -(1+x^2)   y] [v    ]
    [dv] = [ 0 fy] [  0  -1/Z  y/Z  1+y^2    -x y     -x] [omega]

with x = (u - cx)/fx, y = (v - cy)/fy. The drone commands a body twist
(FLU): three linear velocities and the yaw rate, so ``L`` is mapped through
the camera's mount (``camera_twist_from_body``: v_c = R^T (v_b + w_b x t),
w_c = R^T w_b) and only the columns of vx, vy, vz and the yaw rate are kept;
roll and pitch rates are left out because the drone cannot command them
independently (it tilts to accelerate). Corners flagged not visible, NaN or
jumping by more than ``max_jump_px`` since the last detection leave the law
(their rows of ``L`` go); with fewer than ``min_corners`` the command is the
reduced law of ``_partial`` (vx, vz and yaw rate from the corners seen, no vy;
``partial_law: false``: no command). The output is scaled down as a whole
(direction kept) to the firmware's velocity limits.

Beyond the paper: far from the gate (range from its size, ``gate_range_m``) the law drops vy and
solves for vx, vz and yaw alone, blended in between ``lateral_none_beyond_m`` and
``lateral_full_within_m`` (``lateral_weight``, ``_approach_and_yaw``); ``gate_yaw_rad`` measures
the gate's yaw from its edges, for the mission's aligned turn. docs/ibvs.md says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gatenav.control.config import FlightCameraConfig, IbvsConfig
from gatenav.hal.camera_model import camera_twist_from_body

_COMMAND_COLUMNS = (0, 1, 2, 5)  # vx, vy, vz, yaw rate of the body twist (vx, vy, vz, p, q, r)

try:  # numpy's SVD kernel itself, which np.linalg.pinv calls through ~25 us of wrappers
    from numpy.linalg import _umath_linalg

    _svd_s = _umath_linalg.svd_s
except (ImportError, AttributeError):  # pragma: no cover - a numpy without it: the public function
    _svd_s = None


def pinv(a: np.ndarray) -> np.ndarray:
    """``np.linalg.pinv(a)`` (default cutoff 1e-15 x the largest singular value) for a real 2-D float64
    ``a``, bit for bit: the same SVD kernel and the same operations, without the per-call wrappers
    (IBVS solves one to three small least-squares problems per detection)."""
    if _svd_s is None:
        return np.linalg.pinv(a)
    u, s, vt = _svd_s(a, signature="d->ddd")
    # the (at most four) singular values as floats: numpy's isfinite / amax / divide-where on them cost
    # more than the SVD; the same comparisons and IEEE divisions, so the same bits
    sv = s.tolist()
    for x in sv:
        if not math.isfinite(x):
            raise np.linalg.LinAlgError("SVD did not converge")
    cutoff = 1e-15 * max(sv)
    s_inv = np.array([1.0 / x if x > cutoff else 0.0 for x in sv])
    return np.matmul(vt.T, np.multiply(s_inv[:, None], u.T))


def _is_scalar(x) -> bool:
    """``np.ndim(x) == 0``; a float, an int, a list or a tuple (the per-corner depths) answered without
    numpy's call."""
    t = type(x)
    if t is float or t is int:
        return True
    if t is list or t is tuple:
        return False
    return np.ndim(x) == 0


def body_from_camera(cam: FlightCameraConfig) -> tuple[np.ndarray, np.ndarray]:
    """(R_body_from_cam, camera position in the body frame) of the flight side's calibration."""
    m = cam.camera_model()
    return m.R_body_from_cam, m.t_body


def interaction_matrix(uv: np.ndarray, depth_m, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(2N, 6) pixel-velocity Jacobian of N points w.r.t. the camera twist (v, omega), camera frame;
    ``depth_m`` one depth for all points or (N,) one per point."""
    # plain floats, row by row: numpy's element-wise version cost ~20 us a detection in per-call
    # overhead for at most eight rows; the same operations in the same order, so the same bits
    pts = np.asarray(uv, dtype=float).reshape(-1, 2).tolist()
    n = len(pts)
    if _is_scalar(depth_m):
        izs = [1.0 / float(depth_m)] * n
    else:
        izs = [1.0 / z for z in np.asarray(depth_m, dtype=float).reshape(n).tolist()]
    rows = []
    for (u, v), iz in zip(pts, izs):
        x = (u - cx) / fx
        y = (v - cy) / fy
        rows.append((-iz * fx, 0.0, x * iz * fx, x * y * fx, -(1.0 + x * x) * fx, y * fx))
        rows.append((0.0, -iz * fy, y * iz * fy, (1.0 + y * y) * fy, -x * y * fy, -x * fy))
    return np.array(rows, dtype=float).reshape(2 * n, 6)


def project_body_points(cam: FlightCameraConfig, points_body: np.ndarray) -> np.ndarray:
    """Pinhole projection (pixels) of points given in the body frame."""
    return cam.camera_model().project_body(points_body)


def gate_corners_body(distance_m: float, opening_m: tuple[float, float], height_offset_m: float = 0.0) -> np.ndarray:
    """(4, 3) inner corners TL, BL, BR, TR of a gate ``distance_m`` ahead, centred, in the body frame."""
    w, h = opening_m
    d = float(distance_m)
    z0 = float(height_offset_m)
    return np.array(
        [[d, w / 2, z0 + h / 2], [d, w / 2, z0 - h / 2], [d, -w / 2, z0 - h / 2], [d, -w / 2, z0 + h / 2]]
    )


def desired_features(cam: FlightCameraConfig, ibvs: IbvsConfig) -> np.ndarray:
    """p* (4, 2): the corners with the drone ``desired_distance_m`` in front of the gate centre."""
    return project_body_points(cam, gate_corners_body(ibvs.desired_distance_m, ibvs.gate_opening_m))


@dataclass(frozen=True)
class IbvsCommand:
    vx: float  # m/s, body (yaw-aligned) frame, forward
    vy: float  # m/s, left
    vz: float  # m/s, up
    yaw_rate_dps: float  # deg/s, counter-clockwise seen from above
    error_px: float  # mean distance of the corners used to their desired positions
    n_corners: int
    saturated: bool
    partial: bool = False  # fewer than min_corners: the reduced law (``Ibvs._partial``), never a standoff
    # the four corners break the gate's known width (``Ibvs.width_error``): no vy, never a standoff
    inconsistent: bool = False


class Ibvs:
    def __init__(self, cfg: IbvsConfig, cam: FlightCameraConfig) -> None:
        self.cfg = cfg
        self.cam = cam
        self.model = cam.camera_model()
        self.R_body_cam, self.t_cam_body = self.model.R_body_from_cam, self.model.t_body
        self.W = camera_twist_from_body(self.R_body_cam, self.t_cam_body)
        self.p_star = desired_features(cam, cfg)
        self._p_star = [tuple(q) for q in self.p_star.tolist()]
        w, h = cam.image_size
        self.image_size = (w, h)
        if not np.all((self.p_star >= -0.5) & (self.p_star <= np.array([w, h]) - 0.5)):
            raise ValueError(
                f"control.ibvs: the desired corners {np.round(self.p_star, 1).tolist()} fall outside the "
                f"{w}x{h} image; raise desired_distance_m or use a smaller gate_opening_m"
            )
        # per corner: the last position kept ((u, v), None once forgotten); None before the first detection
        self._filtered: list[tuple[float, float] | None] | None = None
        self._jumps = [0, 0, 0, 0]  # detections in a row each corner was rejected as a jump
        self.outliers = 0
        self.rejected_nan = 0
        self.inconsistent = 0  # detections whose corners broke the gate's known width

    def reset(self) -> None:
        """Forget the feature history (a new gate is the target)."""
        self._filtered = None
        self._jumps = [0, 0, 0, 0]

    def jacobian(self, uv: np.ndarray, depth_m=None) -> np.ndarray:
        """(2N, 4): pixel velocities per (vx, vy, vz, yaw rate in rad/s) of the body; ``depth_m`` a
        scalar or one depth per point (default: the constant ``depth_m`` of the config)."""
        f = self.cam.focal_px
        cx, cy = self.cam.principal_point_px
        z = self.cfg.depth_m if depth_m is None else depth_m
        L = interaction_matrix(uv, float(z) if _is_scalar(z) else z, f, f, cx, cy)
        return (L @ self.W)[:, _COMMAND_COLUMNS]

    # the gate's vertical edges as corner indices: left (TL, BL), right (TR, BR)
    _EDGES = (("left", (0, 1)), ("right", (3, 2)))

    def _edge_lengths(self, p: np.ndarray, mask: np.ndarray) -> dict[str, float]:
        """Pixel length of each fully seen vertical edge longer than 2 px, by side."""
        out = {}
        for side, (a, b) in self._EDGES:
            if mask[a] and mask[b]:
                du, dv = float(p[a][0]) - float(p[b][0]), float(p[a][1]) - float(p[b][1])
                length = math.sqrt(du * du + dv * dv)
                if length > 2.0:
                    out[side] = length
        return out

    def corner_depths(self, p: np.ndarray, mask: np.ndarray, edges: dict[str, float] | None = None) -> np.ndarray | None:
        """Depth of each corner from the gate's known size: a vertical edge of height h spanning
        l px is f h / l away (the drone flies level, so vertical edges are not foreshortened by the
        gate's yaw); the left edge (TL, BL) gives the left corners', the right edge (TR, BR) the right
        ones'. One edge seen: both sides get its depth. None if no vertical edge is fully seen.
        ``edges``: ``_edge_lengths`` if already measured."""
        edges = self._edge_lengths(p, mask) if edges is None else edges
        if not edges:
            return None
        fh = self.cam.focal_px * self.cfg.gate_opening_m[1]
        z = {side: fh / length for side, length in edges.items()}
        zl = z.get("left", z.get("right"))
        zr = z.get("right", zl)
        return np.array([zl, zl, zr, zr])

    def gate_range_m(self, p: np.ndarray, mask: np.ndarray, edges: dict[str, float] | None = None) -> float | None:
        """Range to the gate from the mean length of its fully seen vertical edges (None: none seen)."""
        edges = self._edge_lengths(p, mask) if edges is None else edges
        if not edges:
            return None
        total = 0.0
        for length in edges.values():
            total += length
        return self.cam.focal_px * self.cfg.gate_opening_m[1] / (total / len(edges))

    def gate_yaw_rad(self, corners_px, visible) -> float | None:
        """The gate's passage direction as a yaw relative to the body (rad, counter-clockwise), from
        its two vertical edges: each edge's depth from its length, its midpoint back-projected and
        mapped to the body; the gate's right-hand direction is the right edge minus the left. None
        without both edges seen."""
        pts = self._edge_midpoints_body(corners_px, visible)
        if pts is None:
            return None
        right = pts[1] - pts[0]
        return math.atan2(right[0], -right[1])  # passage direction = up x right = (-right_y, right_x)

    def width_error(self, corners_px, visible) -> float | None:
        """The gate's width as its edges show it (back-projected at the depths their lengths give),
        relative to ``gate_opening_m[0]``, minus 1; None without all four corners."""
        pts = self._edge_midpoints_body(corners_px, visible)
        if pts is None:
            return None
        return float(np.linalg.norm(pts[1] - pts[0])) / self.cfg.gate_opening_m[0] - 1.0

    def gate_centre_body(self, corners_px, visible) -> np.ndarray | None:
        """The gate opening's centre in the body frame (m): the middle of its two vertical edges, each
        at the depth its length gives. None without both edges seen."""
        pts = self._edge_midpoints_body(corners_px, visible)
        return None if pts is None else (pts[0] + pts[1]) / 2.0

    def _edge_midpoints_body(self, corners_px, visible) -> tuple[np.ndarray, np.ndarray] | None:
        """(left, right) vertical edges' midpoints in the body frame, each back-projected at the depth
        its length gives; None unless all four corners and both edges are seen."""
        c = np.asarray(corners_px, dtype=float).reshape(4, 2).tolist()  # floats: the same bits, no numpy calls
        if not all(np.asarray(visible, dtype=bool).reshape(4).tolist()):
            return None
        if not all(math.isfinite(u) and math.isfinite(v) for u, v in c):
            return None
        mask = (True, True, True, True)
        edges = self._edge_lengths(c, mask)
        if len(edges) < 2:
            return None
        depths = self.corner_depths(c, mask, edges)
        pts = []
        for (_side, (a, b)), z in zip(self._EDGES, (depths[0], depths[3])):
            pts.append(self.model.ray_body((c[a][0] + c[b][0]) / 2.0, (c[a][1] + c[b][1]) / 2.0, z))
        return pts[0], pts[1]

    def lateral_weight(self, p: np.ndarray, mask: np.ndarray, edges: dict[str, float] | None = None) -> float:
        """1: the full 4-DOF law; 0: no lateral velocity (gate far, see ``IbvsConfig``). With no vertical
        edge fully seen the gate is close or half out of view: full weight."""
        r = self.gate_range_m(p, mask, edges)
        near, far = self.cfg.lateral_full_within_m, self.cfg.lateral_none_beyond_m
        if r is None or r <= near:
            return 1.0
        if r >= far:
            return 0.0
        return float((far - r) / (far - near))

    def _approach_and_yaw(self, J: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, bool]:
        """The law without vy: J u = lambda e solved for (vx, vz, yaw). A far gate's scale error asks
        for far more than max_speed_mps forward; vx is clipped first and (vz, yaw) solved again for
        the speed the drone will really fly. Scaling the whole command down instead would scale the
        turn towards the gate with it (the drone flew on 25 deg off its bearing after the turn)."""
        c = self.cfg
        u = np.zeros(4)
        u[[0, 2, 3]] = pinv(J[:, [0, 2, 3]]) @ target
        sat = abs(u[0]) > c.max_speed_mps
        if sat:
            u[0] = math.copysign(c.max_speed_mps, u[0])
            u[[2, 3]] = pinv(J[:, [2, 3]]) @ (target - J[:, 0] * u[0])
        lim_vz, lim_r = c.max_vz_mps, math.radians(c.max_yaw_rate_dps)
        if abs(u[2]) > lim_vz or abs(u[3]) > lim_r:
            sat = True
            u[2] = max(-lim_vz, min(lim_vz, u[2]))
            u[3] = max(-lim_r, min(lim_r, u[3]))
        return u, sat

    def _saturate(self, u: np.ndarray) -> tuple[np.ndarray, bool]:
        """(vx, vy, vz, yaw rad/s) within the limits by one factor for the whole command, and whether it
        was cut: clamping each axis on its own would turn the direction the law asks for (e.g. slide
        left while yawing right, at 45 deg to a gate, until it leaves the view)."""
        c = self.cfg
        lim = (c.max_speed_mps, c.max_speed_mps, c.max_vz_mps, math.radians(c.max_yaw_rate_dps))
        # plain floats (numpy's per-call overhead on four numbers was most of this); a NaN anywhere
        # leaves the command unscaled, as numpy's max would (NaN) and max(1.0, NaN) then do
        worst = 0.0
        for x, m in zip(u.tolist(), lim):
            r = abs(x) / m
            if r != r:
                worst = r
                break
            if r > worst:
                worst = r
        k = 1.0 / max(1.0, worst)
        return u * k, k < 1.0

    def features(self, corners_px, visible) -> tuple[np.ndarray, np.ndarray]:
        """Cleaned features: (4, 2) and the (4,) mask of corners that enter the law (:meth:`_features`)."""
        out, mask = self._features(corners_px, visible)
        return np.array(out, dtype=float), np.array(mask, dtype=bool)

    def _features(self, corners_px, visible) -> tuple[list[tuple[float, float]], list[bool]]:
        """Cleaned features: four (u, v) and the four flags of the corners that enter the law, as lists.

        The history is per corner: a corner not in this detection forgets its last position (it left
        the crop or was dropped; where it comes back is news, not an outlier), and a corner rejected
        as a jump ``outlier_reset_after`` detections in a row is taken as it is (it really is there).
        Keeping the positions of corners that left the image rejected them for ever when they came
        back elsewhere: with two corners left the drone hovered in a gate's plane (issue 12)."""
        # four corners: plain floats and lists (the numpy version of this cost ~100 us a detection, in
        # per-call overhead; the same operations, so the same bits)
        c = np.asarray(corners_px, dtype=float).reshape(4, 2).tolist()
        vis = np.asarray(visible, dtype=bool).reshape(4).tolist()
        cfg = self.cfg
        mask = [False, False, False, False]
        for k in range(4):
            finite = math.isfinite(c[k][0]) and math.isfinite(c[k][1])
            if vis[k] and not finite:
                self.rejected_nan += 1
            mask[k] = vis[k] and finite
        prev = self._filtered
        jumped = [False, False, False, False]
        if prev is not None and any(mask):
            known = [mask[k] and prev[k] is not None for k in range(4)]
            for k in range(4):
                if known[k]:
                    du, dv = c[k][0] - prev[k][0], c[k][1] - prev[k][1]
                    jumped[k] = math.sqrt(du * du + dv * dv) > cfg.max_jump_px
            if sum(jumped) * 2 > sum(known):
                prev = None  # most corners with a history moved at once: a new gate, not outliers
                jumped = [False, False, False, False]
            else:
                jumps = [j + 1 if hit else 0 for j, hit in zip(self._jumps, jumped)]
                stuck = [j >= cfg.outlier_reset_after for j in jumps]
                if any(stuck):  # the same corner away again and again: its history is what is wrong
                    prev = [None if s else q for s, q in zip(stuck, prev)]
                    jumps = [0 if s else j for s, j in zip(stuck, jumps)]
                    jumped = [hit and not s for hit, s in zip(jumped, stuck)]
                self._jumps = jumps
                self.outliers += sum(jumped)
                mask = [m and not hit for m, hit in zip(mask, jumped)]
        if not any(jumped):
            self._jumps = [0, 0, 0, 0]
        a = cfg.smoothing
        out = [tuple(q) for q in c]
        if prev is not None and a > 0:
            for k in range(4):
                if mask[k] and prev[k] is not None:
                    out[k] = (a * prev[k][0] + (1.0 - a) * c[k][0], a * prev[k][1] + (1.0 - a) * c[k][1])
        # a rejected corner keeps its last position (the next detection is checked against it); one
        # not detected forgets it
        store: list[tuple[float, float] | None] = [out[k] if mask[k] else None for k in range(4)]
        if prev is not None:
            for k in range(4):
                if jumped[k]:
                    store[k] = prev[k]
        self._filtered = store
        return out, mask

    def _partial(self, J: np.ndarray, e: np.ndarray, n: int, err: float) -> IbvsCommand:
        """Fewer than ``min_corners``: steer the seen corners towards their own desired positions without
        vy (with two points vy and yaw fight and the drone circled the gate): two corners give four
        rows for (vx, vz, yaw), as far from the gate (``_approach_and_yaw``); one corner gives two, for
        (vz, yaw) alone. The mission takes no standoff from it (``IbvsCommand.partial``). Yawing the
        seen corners to the image centre instead (the old recentring) held still with one edge of
        the gate centred and the rest out of view."""
        c = self.cfg
        if n >= 2:
            u, sat = self._approach_and_yaw(J, c.gain * e)
        else:
            u = np.zeros(4)
            u[[2, 3]] = pinv(J[:, [2, 3]]) @ (c.gain * e)
            u, sat = self._saturate(u)
        vx, vy, vz, r = (float(x) for x in u)
        return IbvsCommand(vx, 0.0, vz, math.degrees(r), err, n, sat, partial=True)

    def command(self, corners_px, visible) -> IbvsCommand | None:
        # the features in plain floats and lists up to the matrices: the same operations as numpy's
        # element-wise ones, so the same bits, without ~10 us of per-call overhead each
        p, mask = self._features(corners_px, visible)
        n = sum(mask)
        if n == 0 or (n < self.cfg.min_corners and not self.cfg.partial_law):
            return None
        uv = [q for q, m in zip(p, mask) if m]
        e_list = []  # p* - p, stacked (u0, v0, u1, v1, ...)
        total = 0.0
        for (su, sv), (pu, pv) in zip((q for q, m in zip(self._p_star, mask) if m), uv):
            du, dv = su - pu, sv - pv
            e_list += (du, dv)
            total += math.sqrt(du * du + dv * dv)
        e = np.array(e_list, dtype=float)
        err = total / n  # the mean distance of the corners used to their desired positions
        edges = self._edge_lengths(p, mask)
        depth = None
        if self.cfg.depth_mode == "gate_size":
            zc = self.corner_depths(p, mask, edges)
            depth = [z for z, m in zip(zc.tolist(), mask) if m] if zc is not None else None
        J = self.jacobian(uv, depth)
        if n < self.cfg.min_corners:
            return self._partial(J, e, n, err)
        werr = self.width_error(p, mask) if n == 4 else None
        if werr is not None and abs(werr) > self.cfg.max_width_error:
            # part of the gate is not where the corners say: its perspective cannot tell sliding from
            # yawing, so approach and yaw only (as far away), and never call it a standoff
            self.inconsistent += 1
            u, sat = self._approach_and_yaw(J, self.cfg.gain * e)
            return IbvsCommand(float(u[0]), 0.0, float(u[2]), math.degrees(float(u[3])), err, n, sat,
                               inconsistent=True)
        u4, sat = self._saturate(self.cfg.gain * (pinv(J) @ e))
        w = self.lateral_weight(p, mask, edges)
        if w < 1.0:
            # without vy the error is met by approaching and yawing (see _approach_and_yaw)
            u3, sat3 = self._approach_and_yaw(J, self.cfg.gain * e)
            u4 = w * u4 + (1.0 - w) * u3
            sat = sat or sat3
        vx, vy, vz, r = (float(x) for x in u4)
        return IbvsCommand(vx, vy, vz, math.degrees(r), err, n, sat)
