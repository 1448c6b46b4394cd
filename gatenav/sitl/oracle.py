"""The oracle gate detector: the true corners of the nearest gate in view, made imperfect.

It projects the inner corners of every gate through the camera model at the
frame's capture pose (ground truth the real drone never has), picks the
nearest gate whose front or back faces the camera with at least
``min_visible_corners`` corners inside the image, and reports them in the
order the camera sees them (``GateInfo.corners_seen_from``: TL, BL, BR, TR
in the image, from either side). Imperfections, each from its own seeded
stream: Gaussian pixel noise on visible corners, whole-frame misses, and
visible corners reported as not visible. Occlusion by other objects is not
modelled (a gate behind a gate is seen through its opening anyway).
Moving gates (``motion``: the flight's ``WorldMotion``) are projected where they stood at the
frame's capture time.

It is the baseline that separates perception errors from control errors:
a mission that fails with the oracle fails in control.
"""

from __future__ import annotations

import numpy as np

from gatenav.sitl.config import CameraConfig, OracleConfig
from gatenav.hal.types import Frame
from gatenav.perception.detector import GateDetector, GateEstimate

from . import oracle_kernel
from .camera import camera_intrinsics, camera_pose
from .world import GateInfo

ORACLE_MODEL_ID = 0

_nearest = oracle_kernel.nearest_gate_in_view
_NO_NOISE = (0.0,) * 8  # noise_px 0: numpy's zeros, added all the same (-0.0 + 0.0 is 0.0)


def _gate_arrays(gates: list[GateInfo]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centres (G, 3), normals (G, 3), inner corners seen from the front (G, 4, 3)) for the kernel."""
    if not gates:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4, 3))
    return (np.array([g.centre for g in gates], dtype=float), np.array([g.normal for g in gates], dtype=float),
            np.array([g.inner_corners_world for g in gates], dtype=float))


class OracleDetector(GateDetector):
    name = "oracle"
    model_id = ORACLE_MODEL_ID

    def __init__(
        self,
        cfg: OracleConfig,
        camera_cfg: CameraConfig,
        gates: list[GateInfo],
        rng: np.random.Generator,
        motion=None,
    ) -> None:
        self.cfg = cfg
        self.camera_cfg = camera_cfg
        self.intrinsics = camera_intrinsics(camera_cfg)
        self.image_size = (self.intrinsics.width, self.intrinsics.height)
        self.gates = list(gates)
        self.motion = motion if motion else None  # a WorldMotion with moving gates, or None
        self.rng = rng
        self._arrays = _gate_arrays(self.gates)
        oracle_kernel.warm_up()
        self.last_gate: str | None = None  # which gate the last detection was of (for logs and judges)

    def truth(self, cam_pos, R, t: float | None = None) -> tuple[GateInfo | None, np.ndarray, np.ndarray]:
        """(gate, (4, 2) uv, (4,) in-image) of the nearest gate in view, noise-free; moving gates
        as they stood at simulated time ``t`` (None: now). The search is ``oracle_kernel``'s."""
        if self.motion is not None:
            gates = self.motion.gates_at(t)
            arrays = _gate_arrays(gates)
        else:
            gates, arrays = self.gates, self._arrays
        uv = np.zeros((4, 2))
        inside = np.zeros(4, dtype=bool)
        k = self.intrinsics
        best = _nearest(np.asarray(cam_pos, dtype=float), np.ascontiguousarray(R, dtype=float), *arrays,
                        float(self.cfg.max_range_m), int(self.cfg.min_visible_corners), k.fx, k.fy, k.cx, k.cy,
                        k.width, k.height, uv, inside)
        return (None, uv, inside) if best < 0 else (gates[best], uv, inside)

    def detect(self, frame: Frame) -> GateEstimate:
        pose = frame.capture_pose
        if pose is None:
            return GateEstimate.none()
        cam_pos, R = camera_pose(self.camera_cfg, pose.position, pose.quaternion)
        gate, uv, inside = self.truth(cam_pos, R, frame.timestamp)
        cfg = self.cfg
        # draw every random number every frame, so the streams do not shift with what is in view: the miss and
        # the four dropouts as one call (the stream of random() then random(4)), then the noise
        u = self.rng.random(5).tolist()
        noise = self.rng.normal(0.0, cfg.noise_px, 8).tolist() if cfg.noise_px > 0 else _NO_NOISE
        if gate is None or u[0] < cfg.miss_rate:
            self.last_gate = None
            return GateEstimate.none()
        dropout = cfg.corner_dropout
        visible = [ins and not d < dropout for ins, d in zip(inside.tolist(), u[1:])]
        if not any(visible):
            self.last_gate = None
            return GateEstimate.none()
        # a network regresses all four; a corner far outside the image is reported clipped to the
        # protocol's range, flagged not visible. Plain floats (numpy's calls on four corners cost ~20 us a
        # frame): uv + noise * visible, then np.clip's max-then-min, the same IEEE operations, so the same bits
        w, h = self.image_size
        lo_u, hi_u, lo_v, hi_v = float(-w), float(2 * w), float(-h), float(2 * h)
        corners = []
        for k, (cu, cv) in enumerate(uv.tolist()):
            m = 1.0 if visible[k] else 0.0
            cu = cu + noise[2 * k] * m
            cv = cv + noise[2 * k + 1] * m
            corners.append((min(max(cu, lo_u), hi_u), min(max(cv, lo_v), hi_v)))
        self.last_gate = gate.name
        return GateEstimate(np.array(corners, dtype=float), np.array(visible, dtype=bool), 1.0)
