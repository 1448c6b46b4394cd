"""The ground-truth judge: gate passages, outside the flight software.

A passage is the drone's centre of mass crossing a gate's mid-plane inside
its inner opening (the crossing point, interpolated between two physics
ticks, within half the opening's width and height of the centre). Crossing
along the gate's normal is "forward", against it "backward"; both count as
passages. Collisions are judged by the simulation's contact handling.

A moving gate (``world.motion``) is judged where it stands at each tick: the side of its plane
the drone is on is taken against the gate's pose of that tick, so a crossing is a sign change of
the drone's position *relative to the gate*, whichever of the two moved (the crossing point is
placed on the gate of the later tick: off by at most the gate's travel in one tick, < 1 mm).

Where no gate moves, the judge skips the planes while the drone stays inside a ball around where it
last measured them, of half its distance to the nearest plane: no plane can be crossed inside it, so
the passages and misses are the per-tick ones, bit for bit (a plane's side at the tick before a
crossing is computed again from that tick's position when the drone leaves the ball).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .world import GateInfo

BALL_MIN_M = 0.02  # nearer a plane than 4 cm, the judge measures every tick (a ball would last a tick or two)

if TYPE_CHECKING:
    from .world.motion import WorldMotion


@dataclass(frozen=True)
class GatePassage:
    t: float
    gate: str
    direction: str  # forward | backward
    offset_m: tuple[float, float]  # (right, up) of the crossing point from the opening's centre


class GateJudge:
    def __init__(self, gates: list[GateInfo], motion: "WorldMotion | None" = None) -> None:
        self.gates = [
            (g.name, g.centre.copy(), g.normal.copy(), g.right.copy(), g.opening[0] / 2.0, g.opening[1] / 2.0)
            for g in gates
        ]
        self.motion = motion if motion else None
        self._moving = [k for k, g in enumerate(self.gates) if self.motion and g[0] in self.motion.tracks]
        self._planes = [self._plane(g) for g in self.gates]
        self._prev: list[float] | None = None
        self._prev_pos: tuple[float, float, float] | None = None
        # (x, y, z, r^2): no plane within r of (x, y, z); None: measure every tick (a gate moves, or one is near)
        self._ball: tuple[float, float, float, float] | None = None
        self.ticks_skipped = 0  # ticks the ball answered without measuring the planes
        self.passages: list[GatePassage] = []
        self.misses = 0  # plane crossings outside an opening (beside or over a gate)

    def update(self, t: float, pos) -> GatePassage | None:
        x0, y0, z0 = pos[0], pos[1], pos[2]
        ball = self._ball
        if ball is not None:
            dx, dy, dz = x0 - ball[0], y0 - ball[1], z0 - ball[2]
            if dx * dx + dy * dy + dz * dz < ball[3]:
                self._prev_pos = (x0, y0, z0)
                self.ticks_skipped += 1
                return None
            # out of it: the planes' sides at the last tick, as that tick would have measured them
            self._ball = None
            self._prev = self._sides(*self._prev_pos)
        if self._moving:
            self._follow_motion()
        side = self._sides(x0, y0, z0)
        out = None
        if self._prev is not None:
            for k, (name, c, n, r, hw, hh) in enumerate(self.gates):
                s0, s1 = self._prev[k], side[k]
                if (s0 < 0.0) == (s1 < 0.0) or s0 == s1:
                    continue
                a = s0 / (s0 - s1)
                q = np.array(self._prev_pos)
                x = q + a * (np.asarray(pos, dtype=float) - q)
                right = float(np.dot(x - c, r))
                up = float(x[2] - c[2])
                if abs(right) <= hw and abs(up) <= hh:
                    out = GatePassage(t, name, "forward" if s1 > s0 else "backward", (round(right, 3), round(up, 3)))
                    self.passages.append(out)
                elif abs(right) <= hw + 1.0 and abs(up) <= hh + 1.0:
                    self.misses += 1
        self._prev = side
        self._prev_pos = (x0, y0, z0)
        if not self._moving and side:
            # half the distance to the nearest plane (the normals are unit vectors): a margin no rounding reaches
            r = 0.5 * min(map(abs, side))
            if r > BALL_MIN_M:
                self._ball = (x0, y0, z0, r * r)
        return out

    def _sides(self, x0: float, y0: float, z0: float) -> list[float]:
        """The side of each gate's plane, in plain floats: the same products summed in the same order as
        np.dot(p - c, n) (the same bits), without two small arrays per gate."""
        return [(x0 - cx) * nx + (y0 - cy) * ny + (z0 - cz) * nz for cx, cy, cz, nx, ny, nz in self._planes]

    def _follow_motion(self) -> None:
        current = self.motion.current
        for k in self._moving:
            name, _, _, _, hw, hh = self.gates[k]
            x, y, yaw, z = current[name]
            cy, sy = math.cos(yaw), math.sin(yaw)
            self.gates[k] = g = (name, np.array([x, y, z]), np.array([cy, sy, 0.0]), np.array([sy, -cy, 0.0]), hw, hh)
            self._planes[k] = self._plane(g)

    @staticmethod
    def _plane(gate) -> tuple[float, float, float, float, float, float]:
        """A gate's centre and normal as six floats."""
        _, c, n, _, _, _ = gate
        return (float(c[0]), float(c[1]), float(c[2]), float(n[0]), float(n[1]), float(n[2]))

    def report(self) -> dict:
        times = [q.t for q in self.passages]
        return {
            "gates_passed": len(self.passages),
            "passages": [
                {"t": round(q.t, 3), "gate": q.gate, "direction": q.direction, "offset_m": list(q.offset_m)}
                for q in self.passages
            ],
            "time_per_gate_s": round(float(np.mean(np.diff(times))), 3) if len(times) > 1 else None,
            "plane_crossings_outside": self.misses,
        }
