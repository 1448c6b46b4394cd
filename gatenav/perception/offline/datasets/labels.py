"""Labels of one view: the target gate's corners, their visibility, presence and relative pose.

Corners: ``GateInfo.corners_seen_from(cam_pos)``, the inner corners on the
frame's mid-plane in TL, BL, BR, TR order *as the viewer sees them* (left and
right swap when the gate is seen from its back), projected with the pinhole
model (``gatenav.hal.camera_model.project_points``: integer (u, v) are pixel
centres) into the network input (the 160 x 160 centre crop). The order is
``CORNER_ORDER``, the UART protocol's.

Visibility, per corner (``format.STATE_*``):

1. behind the camera, 2. outside the image (``in_image``), or
3. hidden: the line of sight is blocked. Two rays are cast with PyBullet's
   ``rayTestBatch`` against the bodies' collision shapes, which are the
   visual shapes: one to the mid-plane corner, one to the same corner of the
   frame's camera-side face (``bar_m / 2`` towards the camera), each aimed
   3 mm into the opening and stopped 1 mm short, so that a ray grazing the
   bars' inner faces does not hit them. Any hit on the camera-side ray hides
   the corner (another body is in the way), and so does a hit of another body
   on the mid-plane ray alone when the two points project more than
   ``SELF_OCCLUSION_PX`` apart.
4. not confirmed: none of the target gate's pixels in the segmentation mask
   lies within 1 px (the 3 x 3 pixels around the rounded label). Rare; it
   catches a thin occluder's edge passing between the rays and the pixel.
5. self-hidden: a hit on the mid-plane ray only, by the gate itself (its own
   bar covers the mid-plane point, seen obliquely), when the two points
   project more than ``SELF_OCCLUSION_PX`` apart: the visible edge of the
   opening is then too far from the label to be "the corner", so it is not
   ``visible``; but nothing else is in the way, the rest of the gate says where
   the corner is, and a controller servoing on four corners needs it (at
   35-65 deg off the gate's axis one or two corners of a lab view are
   self-hidden; docs/models.md, "Issue 13: self-hidden corners"). Before this state
   existed (datasets made before 2026-12-24) these corners were state 3.

``visible`` is state 0. ``gate_present``: at least ``GATE_PRESENT_MIN_PX``
pixels of the target gate in the mask.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from gatenav.hal.camera_model import in_image, project_points
from gatenav.hal.types import CameraIntrinsics
from gatenav.sitl.world import GateInfo

from .format import (
    GATE_PRESENT_MIN_PX,
    STATE_BEHIND,
    STATE_HIDDEN,
    STATE_OUTSIDE,
    STATE_SELF_HIDDEN,
    STATE_UNCONFIRMED,
    STATE_VISIBLE,
)

RAY_INSET_M = 0.003  # aim this far into the opening (along the diagonal's axes)
RAY_SHORT_M = 0.001  # and stop this short of the point
SELF_OCCLUSION_PX = 1.0  # the label test's tolerance


@dataclass
class ViewLabel:
    corners: np.ndarray  # (4, 2) float, NaN where behind the camera
    state: np.ndarray  # (4,) uint8
    gate_pixels: int = 0
    other_gate_pixels: int = 0  # of every other gate (confirm_with_mask): a second gate in view
    # camera to the centre of the nearest other gate with >= GATE_PRESENT_MIN_PX pixels in view (inf: none); nearer
    # than ``distance``: the labelled gate is seen past or through a near gate whose corners are out of the image
    other_gate_distance: float = math.inf
    distance: float = 0.0
    gate_in_cam: np.ndarray | None = None
    gate_normal_in_cam: np.ndarray | None = None
    from_front: bool = True

    @property
    def visible(self) -> np.ndarray:
        return self.state == STATE_VISIBLE

    @property
    def n_visible(self) -> int:
        return int(self.visible.sum())

    @property
    def gate_present(self) -> bool:
        return self.gate_pixels >= GATE_PRESENT_MIN_PX


def _row_norms(x: np.ndarray, keepdims: bool = False) -> np.ndarray:
    """``np.linalg.norm(x, axis=1)``, the same operations (numpy's own 2-norm: sqrt of the summed squares)
    without its argument checks; a label draw calls it several times."""
    return np.sqrt(np.add.reduce(x * x, axis=1, keepdims=keepdims))


def _rays(client: int, cam_pos: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Object id of the first hit on each segment cam_pos -> target (stopped RAY_SHORT_M short); -1: clear."""
    d = targets - cam_pos
    length = _row_norms(d, keepdims=True)
    ends = cam_pos + d * np.maximum(0.0, 1.0 - RAY_SHORT_M / np.maximum(length, 1e-9))
    hits = p.rayTestBatch([cam_pos.tolist()] * len(ends), ends.tolist(), physicsClientId=client)
    return np.array([h[0] for h in hits], dtype=int)


def project_corners(gate: GateInfo, intr: CameraIntrinsics, cam_pos, R_world_from_cam):
    """(corners (4, 3) as the viewer sees them, uv (4, 2), in front (4,)): the projection a label starts from."""
    cam_pos = np.asarray(cam_pos, dtype=float)
    corners = gate.corners_seen_from(cam_pos)
    uv, front = project_points(intr, cam_pos, np.asarray(R_world_from_cam, dtype=float), corners)
    return corners, uv, front


def corners_in_image(intr: CameraIntrinsics, projected) -> np.ndarray:
    """(4,) bool: in front of the camera and in the image, from ``project_corners``' result."""
    _, uv, front = projected
    return front & in_image(intr, uv)


def max_visible(intr: CameraIntrinsics, projected) -> int:
    """Corners in front and in the image: the most ``geometric_label`` can call visible (rays only hide)."""
    return int(corners_in_image(intr, projected).sum())


def geometric_label(client: int, gate: GateInfo, intr: CameraIntrinsics, cam_pos, R_world_from_cam,
                    projected=None) -> ViewLabel:
    """Corners and states 0..3 (no rendering needed). ``projected``: ``project_corners``' result for this
    view, when the caller has it already."""
    cam_pos = np.asarray(cam_pos, dtype=float)
    R = np.asarray(R_world_from_cam, dtype=float)
    corners, uv, front = project_corners(gate, intr, cam_pos, R) if projected is None else projected
    state = np.full(4, STATE_VISIBLE, dtype=np.uint8)
    state[~front] = STATE_BEHIND
    inside = in_image(intr, uv)
    state[front & ~inside] = STATE_OUTSIDE
    todo = np.flatnonzero(state == STATE_VISIBLE)
    from_front = gate.seen_from_front(cam_pos)
    if len(todo):
        seen = corners[todo]
        inward = gate.centre - seen
        inward /= _row_norms(inward, keepdims=True)
        mid = seen + RAY_INSET_M * np.sqrt(2.0) * inward
        towards_cam = -gate.normal if from_front else gate.normal
        face = mid + 0.5 * gate.bar_m * towards_cam
        hit = _rays(client, cam_pos, np.vstack([face, mid]))
        hit_face, hit_mid = hit[: len(todo)], hit[len(todo):]
        face_uv, _ = project_points(intr, cam_pos, R, seen + 0.5 * gate.bar_m * towards_cam)
        apart = _row_norms(face_uv - uv[todo])
        ids = gate.body_ids
        own = np.array([h in ids for h in hit_mid.tolist()], dtype=bool)  # np.isin's sort, for <= 4 hits
        hidden = (hit_face >= 0) | ((hit_mid >= 0) & ~own & (apart > SELF_OCCLUSION_PX))
        self_hidden = ~hidden & own & (apart > SELF_OCCLUSION_PX)
        state[todo[hidden]] = STATE_HIDDEN
        state[todo[self_hidden]] = STATE_SELF_HIDDEN
    d = gate.centre - cam_pos
    return ViewLabel(
        corners=uv,
        state=state,
        distance=math.sqrt(d.dot(d)),  # np.linalg.norm of a vector: sqrt of its dot with itself
        gate_in_cam=R.T @ d,
        gate_normal_in_cam=R.T @ gate.normal,
        from_front=from_front,
    )


def confirm_with_mask(label: ViewLabel, seg: np.ndarray, gate: GateInfo, others: tuple[GateInfo, ...] = (),
                      cam_pos=None) -> ViewLabel:
    """Add the segmentation mask's verdict (state 4), the gate's pixel count and the ``others``' (every
    other gate of the world), and with ``cam_pos`` the distance to the nearest of them in view."""
    # every body's pixel count in one pass over the mask (ids from -1: nothing): a comparison per body
    # cost a pass each, ~10 of them per view
    counts = np.bincount(seg.ravel() + 1)
    n_ids = len(counts)

    def pixels(g: GateInfo) -> int:
        return sum(int(counts[b + 1]) for b in g.body_ids if b + 1 < n_ids)

    label.gate_pixels = pixels(gate)
    per_gate = [pixels(g) for g in others]
    label.other_gate_pixels = sum(per_gate)
    if cam_pos is not None:
        cp = np.asarray(cam_pos, dtype=float)
        seen = [math.sqrt((g.centre - cp).dot(g.centre - cp)) for g, n in zip(others, per_gate)
                if n >= GATE_PRESENT_MIN_PX]
        label.other_gate_distance = min(seen, default=math.inf)
    ids = set(gate.body_ids)
    for k in np.flatnonzero(label.state == STATE_VISIBLE):
        iu, iv = int(round(label.corners[k, 0])), int(round(label.corners[k, 1]))
        if ids.isdisjoint(seg[max(0, iv - 1) : iv + 2, max(0, iu - 1) : iu + 2].ravel().tolist()):
            label.state[k] = STATE_UNCONFIRMED
    return label
