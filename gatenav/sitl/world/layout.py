"""Where a world's things are, from its spec alone (no PyBullet): gates' corners and axes, start checks.

Gate convention
---------------
``yaw_deg`` is the gate's *passage direction*: ``GateInfo.normal`` =
(cos yaw, sin yaw, 0). A drone passes the gate "forwards" when it flies along
``normal``; it then approaches from, and sees, the gate's *front*: the half
space ``(p - centre) . normal < 0``. "Left" and "right" are as seen by a
camera in front of the gate looking along ``normal``: right = normal x z.

``GateInfo.inner_corners_world`` is (4, 3): the inner opening's corners on
the frame's mid-plane (through ``centre``), in the fixed order
**TL, BL, BR, TR** as seen from the front (so in that camera's image they are
top-left, bottom-left, bottom-right, top-right). ``outer_corners_world`` is
the same for the frame's outer edge.

Default gate: 0.8 m x 0.8 m inner opening, 0.05 m square bars (outer
0.9 m x 0.9 m), opening centred 1.0 m above the floor (the paper's take-off
and flight height), with legs. A small lab gate; our choice, the paper gives
no dimensions.

Corner order is ``gatenav.hal.camera_model.CORNER_ORDER`` (TL, BL, BR, TR as the camera sees
the gate): ``GateInfo.corners_seen_from`` gives the corners in that order from any viewpoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .schema import GateSpec, WorldSpec


@dataclass(frozen=True, eq=False)
class GateInfo:
    """A gate's geometry (see the module docstring for the conventions); ``body_ids`` once built."""

    name: str
    centre: np.ndarray  # (3,) centre of the opening, on the frame's mid-plane
    normal: np.ndarray  # (3,) unit passage direction; the front is on the -normal side
    opening: tuple[float, float]  # inner (width, height), m
    bar_m: float
    inner_corners_world: np.ndarray  # (4, 3) TL, BL, BR, TR seen from the front
    outer_corners_world: np.ndarray  # (4, 3) same order, outer edge of the frame
    body_ids: tuple[int, ...] = ()

    @property
    def right(self) -> np.ndarray:
        """Unit vector to the right as seen from the front (normal x z)."""
        return np.cross(self.normal, [0.0, 0.0, 1.0])

    def seen_from_front(self, viewpoint) -> bool:
        """True if ``viewpoint`` (3,) is on the gate's front side."""
        return float(np.dot(np.asarray(viewpoint, dtype=float) - self.centre, self.normal)) < 0.0

    def corners_seen_from(self, viewpoint, outer: bool = False) -> np.ndarray:
        """(4, 3) corners in TL, BL, BR, TR order as a viewer at ``viewpoint`` sees them.

        From the front this is ``inner_corners_world``; from the back, left
        and right swap (TR, BR, BL, TL of the front order), so the order is
        always the one in that viewer's (upright) image.
        """
        corners = self.outer_corners_world if outer else self.inner_corners_world
        if self.seen_from_front(viewpoint):
            return corners.copy()
        return corners[[3, 2, 1, 0]].copy()



def frozen_array(a) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


# Crazyflie 2.1: 92 mm motor to motor across the diagonal, props 45 mm (bitcraze datasheet); with
# a hand's placement error on top, 0.1 m from the centre is what a start must keep clear
START_CLEARANCE_M = 0.1


def start_blocked_by(spec: WorldSpec, x: float, y: float, clearance: float = START_CLEARANCE_M) -> str | None:
    """Why the drone cannot take off from (x, y) in this world (None: it can): outside the room, or
    on the footprint of an object or of a gate's frame (taking off under a gate meets its bottom bar)."""
    r = spec.room
    lx, ly, _ = r.size_m
    ox, oy = r.origin_m
    if not (ox - lx / 2 + clearance <= x <= ox + lx / 2 - clearance and oy - ly / 2 + clearance <= y <= oy + ly / 2 - clearance):
        return (f"outside the room (x {ox - lx / 2:g}..{ox + lx / 2:g}, y {oy - ly / 2:g}..{oy + ly / 2:g} m, "
                f"{clearance:g} m from the walls)")

    def local(cx: float, cy: float, yaw_deg: float) -> tuple[float, float]:
        a = math.radians(yaw_deg)
        dx, dy = x - cx, y - cy
        return math.cos(a) * dx + math.sin(a) * dy, -math.sin(a) * dx + math.cos(a) * dy

    for o in spec.objects:
        u, v = local(o.position_m[0], o.position_m[1], o.yaw_deg)
        if o.shape == "box":
            inside = abs(u) <= o.size_m[0] / 2 + clearance and abs(v) <= o.size_m[1] / 2 + clearance
        else:
            inside = math.hypot(u, v) <= o.size_m[0] + clearance  # size_m: (radius, height)
        if inside:
            return f"on object {o.name!r}"
    for g in spec.gates:
        u, v = local(g.position_m[0], g.position_m[1], g.yaw_deg)  # u: along the passage, v: across
        if abs(u) <= g.bar_m / 2 + clearance and abs(v) <= g.opening_m[0] / 2 + g.bar_m + clearance:
            return f"under gate {g.name!r}"
    return None


def gate_geometry(g: GateSpec) -> GateInfo:
    """Corners and axes of a gate from its spec (no PyBullet needed)."""
    yaw = math.radians(g.yaw_deg)
    n = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(n, up)
    c = np.array([g.position_m[0], g.position_m[1], g.centre_height_m])
    w, h = g.opening_m
    b = g.bar_m

    def corners(hw: float, hh: float) -> np.ndarray:
        return np.array([c - hw * right + hh * up, c - hw * right - hh * up, c + hw * right - hh * up, c + hw * right + hh * up])

    return GateInfo(
        name=g.name,
        centre=frozen_array(c),
        normal=frozen_array(n),
        opening=(float(w), float(h)),
        bar_m=float(b),
        inner_corners_world=frozen_array(corners(w / 2, h / 2)),
        outer_corners_world=frozen_array(corners(w / 2 + b, h / 2 + b)),
    )


def gate_pose(g: GateInfo) -> tuple[float, float, float]:
    """(x, y, yaw [rad]) of a gate: its centre on the floor plan and its passage direction."""
    return float(g.centre[0]), float(g.centre[1]), math.atan2(float(g.normal[1]), float(g.normal[0]))


def lowest_point(g: GateSpec) -> float:
    """Height of a gate's lowest point: its feet (0) with legs, else its frame's bottom edge."""
    bottom = g.centre_height_m - g.opening_m[1] / 2 - g.bar_m
    return 0.0 if g.legs and bottom > 1e-6 else bottom


def place_gate(g: GateInfo, x: float, y: float, yaw: float, z: float | None = None) -> GateInfo:
    """The gate ``g`` moved to centre (x, y), opening's centre height ``z`` (None: kept) and passage
    direction ``yaw`` [rad]: every point turned about the gate's vertical axis and carried along
    (body ids kept)."""
    x0, y0, yaw0 = gate_pose(g)
    d = yaw - yaw0
    cd, sd = math.cos(d), math.sin(d)
    rot = np.array([[cd, -sd, 0.0], [sd, cd, 0.0], [0.0, 0.0, 1.0]])
    pivot = np.array([x0, y0, 0.0])
    to = np.array([x, y, 0.0 if z is None else z - float(g.centre[2])])

    def move(pts: np.ndarray) -> np.ndarray:
        return frozen_array((pts - pivot) @ rot.T + to)

    return GateInfo(
        name=g.name,
        centre=move(g.centre),
        normal=frozen_array(np.array([math.cos(yaw), math.sin(yaw), 0.0])),
        opening=g.opening,
        bar_m=g.bar_m,
        inner_corners_world=move(g.inner_corners_world),
        outer_corners_world=move(g.outer_corners_world),
        body_ids=g.body_ids,
    )
