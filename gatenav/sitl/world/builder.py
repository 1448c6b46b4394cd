"""The PyBullet builder: a world spec's static bodies in one client, with their kinds, names and gates.

All bodies are static (mass 0); every PyBullet call names the client. Bodies are created in a
fixed order, so two clients built from the same spec have the same body ids: renderers report
those ids in their segmentation masks (``gatenav.sitl.camera.renderer``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as p

from .layout import GateInfo, frozen_array
from .meshes import box_mesh, cylinder_mesh
from .schema import Surface, WorldError, WorldSpec
from .textures import texture_file, texture_tile_m
from .walk import WALL_THICKNESS_M, walk_world  # noqa: F401 (WALL_THICKNESS_M: the builder's name, kept)



@dataclass
class BuiltWorld:
    """A world as built in one PyBullet client: its bodies by id (kind, name), the room's bounds, the gates."""

    client: int
    spec: WorldSpec
    room_size: tuple[float, float, float]
    room_min: np.ndarray  # (3,) inner corner (x, y, 0)
    room_max: np.ndarray  # (3,) inner corner (x, y, lz)
    floor_textured: bool
    body_kinds: dict[int, str] = field(default_factory=dict)  # floor|wall|ceiling|gate|object
    body_names: dict[int, str] = field(default_factory=dict)
    gates: list[GateInfo] = field(default_factory=list)
    # per gate: (body id, its centre in the gate's frame at t = 0: along the normal, to the left, and
    # up from the opening's centre): what place_gate carries along
    gate_parts: dict[str, list[tuple[int, tuple[float, float, float]]]] = field(default_factory=dict)

    def gate(self, name: str) -> GateInfo:
        for g in self.gates:
            if g.name == name:
                return g
        raise KeyError(name)

    def place_gate(self, name: str, x: float, y: float, yaw: float, z: float | None = None) -> None:
        """Move gate ``name``'s bodies so that its centre is over (x, y), the opening's centre at height
        ``z`` (None: as built) and it faces ``yaw`` [rad] (a moving gate: ``gatenav.sitl.world.motion``;
        static bodies, teleported)."""
        c, s = math.cos(yaw), math.sin(yaw)
        quat = p.getQuaternionFromEuler([0.0, 0.0, yaw])
        zc = self.gate(name).centre[2] if z is None else z
        for body, (u, v, w) in self.gate_parts[name]:
            p.resetBasePositionAndOrientation(body, [x + c * u - s * v, y + s * u + c * v, zc + w], quat,
                                              physicsClientId=self.client)


class _Builder:
    def __init__(self, client: int, spec: WorldSpec, visuals: bool = True):
        self.client = client
        self.spec = spec
        self.visuals = visuals
        self.textures: dict[Path, int] = {}
        self.kinds: dict[int, str] = {}
        self.names: dict[int, str] = {}

    def _texture_id(self, surface: Surface, key: str) -> int:
        path = texture_file(surface, key, self.spec.seed)
        if path not in self.textures:
            tid = p.loadTexture(str(path), physicsClientId=self.client)
            if tid < 0:
                raise WorldError(f"world error: pybullet could not load texture {path}")
            self.textures[path] = tid
        return self.textures[path]

    def _body(self, kind: str, name: str, vis: int, col: int, pos, yaw: float = 0.0) -> int:
        quat = p.getQuaternionFromEuler([0.0, 0.0, yaw])
        body = p.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=col,
            baseVisualShapeIndex=vis,
            basePosition=list(map(float, pos)),
            baseOrientation=quat,
            # a static rigid body, not a multibody: Bullet then skips it in the multibody stages of every
            # step (the room's ~21 bodies cost 9.4 us a step as multibodies, 3.8 us so; bench: docs/sitl.md)
            useMaximalCoordinates=True,
            physicsClientId=self.client,
        )
        self.kinds[body] = kind
        self.names[body] = name
        return body

    def box(self, kind: str, name: str, surface: Surface, key: str, centre, half, yaw: float = 0.0,
            only_face: tuple[int, float] | None = None) -> int:
        c = self.client
        half = np.asarray(half, dtype=float)
        centre = np.asarray(centre, dtype=float)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half.tolist(), physicsClientId=c)
        if not self.visuals:
            return self._body(kind, name, -1, col, centre, yaw)
        if surface.texture == "none" and only_face is None:
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half.tolist(), rgbaColor=[*surface.color, 1.0], physicsClientId=c)
            return self._body(kind, name, vis, col, centre, yaw)
        cy, sy = math.cos(yaw), math.sin(yaw)
        local_origin = np.array([cy * centre[0] + sy * centre[1], -sy * centre[0] + cy * centre[1], centre[2]])
        tile = texture_tile_m(surface) if surface.texture != "none" else 1.0
        v, i, uv, nr = box_mesh(half, tile, local_origin, only_face)
        rgba = [1, 1, 1, 1] if surface.texture != "none" else [*surface.color, 1.0]
        vis = p.createVisualShape(p.GEOM_MESH, vertices=v, indices=i, uvs=uv, normals=nr, rgbaColor=rgba, physicsClientId=c)
        body = self._body(kind, name, vis, col, centre, yaw)
        if surface.texture != "none":
            p.changeVisualShape(body, -1, textureUniqueId=self._texture_id(surface, key), physicsClientId=c)
        return body

    def cylinder(self, kind: str, name: str, surface: Surface, key: str, centre, radius: float, height: float, yaw: float) -> int:
        c = self.client
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=radius, height=height, physicsClientId=c)
        if not self.visuals:
            return self._body(kind, name, -1, col, centre, yaw)
        if surface.texture == "none":
            vis = p.createVisualShape(
                p.GEOM_CYLINDER, radius=radius, length=height, rgbaColor=[*surface.color, 1.0], physicsClientId=c
            )
            return self._body(kind, name, vis, col, centre, yaw)
        v, i, uv, nr = cylinder_mesh(radius, height, texture_tile_m(surface))
        vis = p.createVisualShape(
            p.GEOM_MESH, vertices=v, indices=i, uvs=uv, normals=nr, rgbaColor=[1, 1, 1, 1], physicsClientId=c
        )
        body = self._body(kind, name, vis, col, centre, yaw)
        p.changeVisualShape(body, -1, textureUniqueId=self._texture_id(surface, key), physicsClientId=c)
        return body


def build_world(client: int, spec: WorldSpec, *, visuals: bool = True) -> BuiltWorld:
    """Create the world's static bodies in PyBullet client ``client``.

    Bodies are created in ``walk.walk_world``'s fixed order (floor, walls +x -x +y -y, ceiling,
    gates, objects), so two clients built from the same spec have the same
    body ids and render the same images (and the gl renderer, walking the same, the same ids).

    ``visuals=False``: collision shapes only (no meshes, no textures), for a client that nothing draws
    with TinyRenderer (physics, contacts and rays see only the collision shapes): the same bodies and
    ids. A random room of the dataset generator builds in ~8 ms so, ~150 ms with its visuals (new
    textures written as PNGs for PyBullet to read back; median of 6 synthetic rooms, this 2-core VM).
    """
    b = _Builder(client, spec, visuals)
    gates: list[GateInfo] = []
    gate_parts: dict[str, list] = {}
    for info, parts in walk_world(spec, b):
        gates.append(dataclasses.replace(info, body_ids=tuple(body for body, _ in parts)))
        gate_parts[info.name] = parts
    room = spec.room
    lx, ly, lz = room.size_m
    ox, oy = room.origin_m

    return BuiltWorld(
        client=client,
        spec=spec,
        room_size=(float(lx), float(ly), float(lz)),
        room_min=frozen_array([ox - lx / 2, oy - ly / 2, 0.0]),
        room_max=frozen_array([ox + lx / 2, oy + ly / 2, lz]),
        floor_textured=room.floor.texture != "none",
        body_kinds=b.kinds,
        body_names=b.names,
        gates=gates,
        gate_parts=gate_parts,
    )
