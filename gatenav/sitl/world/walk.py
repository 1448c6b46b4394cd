"""The one walk over a world's bodies, in build order: what the PyBullet builder and the GL renderer both draw.

``walk_world(spec, sink)`` calls ``sink.box(kind, name, surface, key, centre, half, yaw=0.0,
only_face=None)`` and ``sink.cylinder(kind, name, surface, key, centre, radius, height, yaw)`` for
every body, in a fixed order (floor, walls +x -x +y -y, ceiling, each gate's parts, objects): a
sink that numbers its bodies in call order gives them PyBullet's ids (``builder.build_world``,
``gatenav.sitl.camera.gl``). It returns, per gate, its geometry and its parts as
``(the sink's handle, offset)``: the part's centre from the opening's centre in the gate's own frame
(along the normal, to the left, up), which is what a moving gate carries along (``place_gate``).
No PyBullet here.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np

from .layout import GateInfo, gate_geometry
from .schema import Surface, WorldSpec

WALL_THICKNESS_M = 0.1  # floor, wall and ceiling slabs (our choice; only their inner faces are drawn)

Offset = tuple[float, float, float]


class WorldSink(Protocol):
    def box(self, kind: str, name: str, surface: Surface, key: str, centre, half, yaw: float = 0.0,
            only_face: tuple[int, float] | None = None) -> Any: ...

    def cylinder(self, kind: str, name: str, surface: Surface, key: str, centre, radius: float, height: float,
                 yaw: float) -> Any: ...


def gate_part_boxes(g, info: GateInfo) -> list[tuple[str, np.ndarray, list[float]]]:
    """(part, centre, box half extents in the gate's axes: x = normal (depth), y = left, z = up) of the
    frame's four bars and, with legs, the two legs from the bottom corners to the floor."""
    right, c = info.right, info.centre
    up = np.array([0.0, 0.0, 1.0])
    w, h = g.opening_m
    bar = g.bar_m
    parts = [
        ("top", c + (h / 2 + bar / 2) * up, [bar / 2, w / 2 + bar, bar / 2]),
        ("bottom", c - (h / 2 + bar / 2) * up, [bar / 2, w / 2 + bar, bar / 2]),
        ("left", c - (w / 2 + bar / 2) * right, [bar / 2, bar / 2, h / 2]),
        ("right", c + (w / 2 + bar / 2) * right, [bar / 2, bar / 2, h / 2]),
    ]
    frame_bottom = c[2] - h / 2 - bar
    if g.legs and frame_bottom > 1e-6:
        for side, sgn in (("leg_left", -1.0), ("leg_right", 1.0)):
            foot = c + sgn * (w / 2 + bar / 2) * right
            parts.append((side, np.array([foot[0], foot[1], frame_bottom / 2]), [bar / 2, bar / 2, frame_bottom / 2]))
    return parts


def walk_world(spec: WorldSpec, sink: WorldSink) -> list[tuple[GateInfo, list[tuple[Any, Offset]]]]:
    room = spec.room
    lx, ly, lz = room.size_m
    ox, oy = room.origin_m
    t = WALL_THICKNESS_M
    # floor: top face at z = 0, under the walls too
    sink.box("floor", "floor", room.floor, "floor", [ox, oy, -t / 2], [lx / 2 + t, ly / 2 + t, t / 2], only_face=(2, 1.0))
    # walls: inner faces on the room's boundary, full height (the last item: the inner face, the only one drawn)
    walls = [
        ("wall_px", [ox + lx / 2 + t / 2, oy, lz / 2], [t / 2, ly / 2 + t, lz / 2], (0, -1.0)),
        ("wall_nx", [ox - lx / 2 - t / 2, oy, lz / 2], [t / 2, ly / 2 + t, lz / 2], (0, 1.0)),
        ("wall_py", [ox, oy + ly / 2 + t / 2, lz / 2], [lx / 2, t / 2, lz / 2], (1, -1.0)),
        ("wall_ny", [ox, oy - ly / 2 - t / 2, lz / 2], [lx / 2, t / 2, lz / 2], (1, 1.0)),
    ]
    for name, centre, half, face in walls:
        sink.box("wall", name, room.walls, "walls", centre, half, only_face=face)
    sink.box("ceiling", "ceiling", room.ceiling, "ceiling", [ox, oy, lz + t / 2], [lx / 2 + t, ly / 2 + t, t / 2],
             only_face=(2, -1.0))

    gates = []
    for gi, g in enumerate(spec.gates):
        info = gate_geometry(g)
        yaw = math.radians(g.yaw_deg)
        c = info.centre
        key = f"gates.{gi}"
        cy, sy = math.cos(yaw), math.sin(yaw)
        x0, y0 = float(c[0]), float(c[1])
        parts = []
        for part, pc, half in gate_part_boxes(g, info):
            handle = sink.box("gate", f"{g.name}.{part}", g.surface, key, pc, half, yaw)
            parts.append((handle, (cy * (pc[0] - x0) + sy * (pc[1] - y0), -sy * (pc[0] - x0) + cy * (pc[1] - y0),
                                   float(pc[2] - c[2]))))
        gates.append((info, parts))

    for oi, o in enumerate(spec.objects):
        key = f"objects.{oi}"
        yaw = math.radians(o.yaw_deg)
        if o.shape == "box":
            sink.box("object", o.name, o.surface, key, o.position_m, np.asarray(o.size_m) / 2, yaw)
        else:
            r, hgt = o.size_m
            sink.cylinder("object", o.name, o.surface, key, o.position_m, r, hgt, yaw)
    return gates
