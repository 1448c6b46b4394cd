"""Camera poses for dataset samples: random spawns around the gate, the lab grid sweep, partial views.

A pose is the drone's body pose (position, roll, pitch, yaw; ZYX, positive pitch
nose down, as everywhere in gatenav); the camera follows from the mount
(``gatenav.sitl.camera.camera_pose``), so the images are the ones the drone's
own camera would take.

* Random spawn (issue): horizontal distance to the gate's centre 0.5..4 m (log-
  uniform: near views are the rare, hard ones), height 0.3..1.8 m, bearing off
  the gate's axis within +-``bearing_deg``, on the back side with probability
  ``back_view_p``; roll within +-20 deg, pitch within +-10 deg; yaw aimed at the
  gate with an offset chosen by the *aim mode*: ``centred`` keeps the whole gate
  in the horizontal field of view, ``edge`` puts the gate's centre near the
  left or right image border (partial views), ``away`` beyond it.
* Grid sweep (paper, sec. III-C): a 1 m x 1 m grid on the gate's front side in
  the gate's own axes (1..4 m out, up to 3 m to either side), heights 0.5, 1.0,
  1.5 m, starting yaw -45/0/+45 deg off the gate's bearing.
  ``grid_sweep_poses`` lists the nodes exactly; ``grid_candidate`` draws poses
  along the sweep's path as the drone flies it (between two neighbouring nodes,
  turning from its starting yaw towards the gate, near-level hover attitude).

The visible-corner mix is reached by rejection: ``PoseSampler.draw`` is called
with the class the sample must have and the generator keeps drawing until the
labeller agrees (``labels.geometric_label``; cheap: a projection and four rays).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from gatenav.hal.types import CameraIntrinsics
from gatenav.sitl.world import BuiltWorld, GateInfo

from .spec import DatasetConfig

WALL_MARGIN_M = 0.3  # the drone's centre stays this far from walls, floor and ceiling
OBSTACLE_MARGIN_M = 0.25  # ... and from objects and other gates
MIN_GATE_DISTANCE_M = 0.5
GRID_SIDE_M = 3.0  # the grid reaches this far to either side of the gate's axis
HOVER_TILT_DEG = 3.0  # roll/pitch along the grid sweep: a hovering drone is near level


@dataclass(frozen=True)
class BodyPose:
    position: tuple[float, float, float]
    rpy: tuple[float, float, float]  # rad

    @property
    def quat(self) -> tuple[float, float, float, float]:
        # PyBullet's conversion, not hal.geometry.quat_from_rpy: they differ in the last bits (measured on
        # a third of random angles) and every dataset byte follows these poses
        return tuple(p.getQuaternionFromEuler(list(self.rpy)))


def _obstacles(world: BuiltWorld, target: GateInfo) -> list[tuple[float, float, float, float]]:
    """(x, y, radius, top) footprints to keep the camera out of: the objects (other gates: ``_gate_slabs``)."""
    out = []
    for o in world.spec.objects:
        x, y, z = o.position_m
        if o.shape == "box":
            r = 0.5 * math.hypot(o.size_m[0], o.size_m[1])
            top = z + o.size_m[2] / 2
        else:
            r = o.size_m[0]
            top = z + o.size_m[1] / 2
        out.append((x, y, r, top))
    return out


def _gate_slabs(world: BuiltWorld, target: GateInfo) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, float, float]]:
    """(centre, normal, right, half depth, half width) of the other gates' frames, margins included.

    A slab, not a disc: a drone that has just flown through a gate is right behind its frame, looking at
    the next one through or past it (the view after the mission's turn); a disc of the gate's width
    would keep every such pose out of the data, and the detector would first meet it in flight.
    """
    return [(g.centre, g.normal, g.right, 0.5 * g.bar_m + OBSTACLE_MARGIN_M,
             0.5 * g.opening[0] + g.bar_m + OBSTACLE_MARGIN_M) for g in world.gates if g.name != target.name]


class PoseSampler:
    """Draws body poses around one target gate of a built world."""

    def __init__(self, cfg: DatasetConfig, world: BuiltWorld, target: GateInfo, intrinsics: CameraIntrinsics) -> None:
        self.cfg = cfg
        self.world = world
        self.gate = target
        self.half_fov = math.atan2(intrinsics.width / 2.0, intrinsics.fx)
        self.obstacles = _obstacles(world, target)
        self.slabs = _gate_slabs(world, target)
        self.grid = grid_nodes(cfg, world, target, self.obstacles)
        # each node's sweep neighbours, listed on its first draw and kept: rebuilding the list on every draw
        # was a fifth of a draw's cost, listing all nodes up front costs more than a short run's draws
        self._neighbours: dict[int, list[np.ndarray]] = {}
        self._right = target.right  # a property computing a cross product on every access
        self._lo = world.room_min + WALL_MARGIN_M  # the room less its margins, for ``free``
        self._hi = world.room_max - WALL_MARGIN_M
        # grid nodes by (height, yaw offset): a node's sweep neighbours share both
        self._groups: dict[tuple[float, float], list[tuple]] = {}
        for node in self.grid:
            self._groups.setdefault((node[1], node[2]), []).append(node)

    # -- checks
    def free(self, pos: np.ndarray) -> bool:
        if (pos < self._lo).any() or (pos > self._hi).any():
            return False
        px, py, pz = pos.tolist()
        for x, y, r, top in self.obstacles:
            if pz < top + OBSTACLE_MARGIN_M and math.hypot(px - x, py - y) < r + OBSTACLE_MARGIN_M:
                return False
        for c, n, r, half_depth, half_width in self.slabs:
            d = pos - c
            if abs(float(d @ n)) < half_depth and abs(float(d @ r)) < half_width:
                return False
        return math.hypot(*(pos[:2] - self.gate.centre[:2])) >= MIN_GATE_DISTANCE_M

    def _aim(self, pos: np.ndarray) -> tuple[float, float, float]:
        """(yaw at the gate, pitch at the gate (nose down +), the gate's angular half-size)."""
        d = self.gate.centre - pos
        horiz = math.hypot(d[0], d[1])
        half = math.atan2(0.5 * math.hypot(*self.gate.opening), max(horiz, 1e-6))
        return math.atan2(d[1], d[0]), math.atan2(-d[2], horiz), half

    # -- draws
    def random_spawn(self, rng: np.random.Generator, mode: str) -> BodyPose | None:
        cfg = self.cfg
        g = self.gate
        lo, hi = cfg.distance_m
        dist = math.exp(rng.uniform(math.log(lo), math.log(hi)))
        bearing = math.radians(rng.uniform(-cfg.bearing_deg, cfg.bearing_deg))
        side = 1.0 if rng.random() < cfg.back_view_p else -1.0  # +1: behind the gate (along its normal)
        axis = side * g.normal
        horiz = math.cos(bearing) * axis + math.sin(bearing) * self._right
        pos = g.centre + dist * horiz
        pos[2] = rng.uniform(*cfg.height_m)
        if not self.free(pos):
            return None
        yaw0, pitch0, half = self._aim(pos)
        if mode == "centred":
            m = max(0.0, self.half_fov - half)
            yaw = yaw0 + rng.uniform(-m, m)
        elif mode == "edge":
            yaw = yaw0 + rng.choice([-1.0, 1.0]) * rng.uniform(max(0.0, self.half_fov - 1.2 * half), self.half_fov + 1.2 * half)
        else:  # away
            yaw = yaw0 + rng.choice([-1.0, 1.0]) * rng.uniform(self.half_fov + half, math.radians(120))
        pmax = math.radians(cfg.pitch_deg)
        pitch = float(np.clip(pitch0 + rng.uniform(-pmax, pmax), -pmax, pmax))
        roll = math.radians(rng.uniform(-cfg.roll_deg, cfg.roll_deg))
        return BodyPose(tuple(map(float, pos)), (roll, pitch, yaw))

    def grid_candidate(self, rng: np.random.Generator) -> BodyPose | None:
        if not self.grid:
            return None
        i = int(rng.integers(len(self.grid)))
        a, h, off = self.grid[i]
        nbrs = self._neighbours.get(i)
        if nbrs is None:
            reach = 1.01 * self.cfg.grid_spacing_m
            # math.sqrt(v.dot(v)) is what np.linalg.norm computes for a vector, without its checks
            nbrs = self._neighbours[i] = [b for b, _, _ in self._groups[(h, off)]
                                          if 0 < math.sqrt((b - a).dot(b - a)) <= reach]
        b = nbrs[int(rng.integers(len(nbrs)))] if nbrs else a
        pos = a + rng.uniform(0.0, 1.0) * (b - a)
        pos = np.array([pos[0], pos[1], h + rng.uniform(-0.03, 0.03)])
        if not self.free(pos):
            return None
        yaw0, _, _ = self._aim(pos)
        yaw = yaw0 + math.radians(off) * rng.uniform(0.0, 1.0)  # turning from the start yaw towards the gate
        tilt = math.radians(HOVER_TILT_DEG)
        return BodyPose(tuple(map(float, pos)), (rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt), yaw))

    def draw(self, rng: np.random.Generator, want_visible: int, source: str, zero: str | None = None) -> BodyPose | None:
        """One candidate pose for a sample that should show ``want_visible`` corners (None: try again).

        ``zero`` (0-visible samples of a dataset with ``no_gate_share``): "no_gate" looks away from the gate,
        "bars" at it from near or past its border (corners out of the image, bars in it)."""
        if zero == "no_gate":
            return self.random_spawn(rng, "away")
        if zero == "bars":
            return self.random_spawn(rng, "centred" if rng.random() < 0.5 else "edge")
        if source == "grid" or (source == "mixed" and rng.random() < self.cfg.grid_fraction):
            pose = self.grid_candidate(rng)
            if pose is not None:
                return pose
        mode = "centred" if want_visible == 4 else "away" if want_visible == 0 and rng.random() < 0.7 else "edge"
        return self.random_spawn(rng, mode)


def grid_nodes(cfg: DatasetConfig, world: BuiltWorld, gate: GateInfo, obstacles=None):
    """[(position (3,), height, yaw offset deg)] of the lab grid sweep in front of ``gate``."""
    obstacles = _obstacles(world, gate) if obstacles is None else obstacles
    # the paper's sweep stands on the floor plan in front of the gate: nodes on another gate are dropped
    obstacles = list(obstacles) + [(float(g.centre[0]), float(g.centre[1]), 0.5 * g.opening[0] + g.bar_m, 10.0)
                                   for g in world.gates if g.name != gate.name]
    s = cfg.grid_spacing_m
    out = []
    n_out = int(math.floor(cfg.distance_m[1] / s + 1e-9))
    n_side = int(math.floor(GRID_SIDE_M / s + 1e-9))
    lo = world.room_min + WALL_MARGIN_M
    hi = world.room_max - WALL_MARGIN_M
    for i in range(1, n_out + 1):
        for j in range(-n_side, n_side + 1):
            xy = gate.centre[:2] - i * s * gate.normal[:2] + j * s * gate.right[:2]
            if np.any(xy < lo[:2]) or np.any(xy > hi[:2]):
                continue
            if any(math.hypot(xy[0] - x, xy[1] - y) < r + OBSTACLE_MARGIN_M for x, y, r, _ in obstacles):
                continue
            for h in cfg.grid_heights_m:
                for off in cfg.grid_yaw_offsets_deg:
                    out.append((np.array([xy[0], xy[1], h]), float(h), float(off)))
    return out


def grid_sweep_poses(cfg: DatasetConfig, world: BuiltWorld, gate: GateInfo) -> list[BodyPose]:
    """The sweep's nodes as poses: level, yawed by the node's start offset from the gate's bearing."""
    poses = []
    for pos, _, off in grid_nodes(cfg, world, gate):
        d = gate.centre - pos
        yaw = math.atan2(d[1], d[0]) + math.radians(off)
        poses.append(BodyPose(tuple(map(float, pos)), (0.0, 0.0, yaw)))
    return poses
