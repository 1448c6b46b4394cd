"""Worlds: rooms, gates and objects, described in YAML and built in PyBullet.

The world's *description* needs no PyBullet:

* ``schema``    the world file's pydantic models (``WorldSpec``, ``Surface``...) and ``WorldError``.
* ``loading``   shipped names (``gatenav/sitl/worlds/<name>.yaml``) or paths, YAML, error messages,
                cross-field checks: ``load_world``, ``world_from_dict``.
* ``layout``    geometry from the spec: ``GateInfo`` and ``gate_geometry`` (corners, axes, the
                side a viewer sees), ``start_blocked_by``, ``place_gate``.
* ``motion``    moving gates: tracks and ``WorldMotion`` (where each gate is at each moment).
* ``walk``      the one walk over the world's bodies in build order (``walk_world``), which the
                PyBullet builder and the gl renderer both draw.

Its *builders* turn it into something to draw:

* ``textures``  procedural, tileable surface textures, cached as PNG.
* ``meshes``    UV-mapped box and cylinder meshes.
* ``builder``   the PyBullet builder: ``build_world(client, spec) -> BuiltWorld``.

Every public name is importable from ``gatenav.sitl.world``. The builder's names are loaded on
first use (``__getattr__``), so that importing the description (the judge, the oracle, a world
check) does not import PyBullet.
"""

from __future__ import annotations

import importlib

from .layout import START_CLEARANCE_M, GateInfo, gate_geometry, start_blocked_by
from .loading import WORLDS_DIR, available_worlds, load_world, resolve_world_path, world_from_dict
from .meshes import CYLINDER_SEGMENTS, ROOM_TILE_M
from .schema import GateSpec, ObjectSpec, RoomSpec, Surface, WorldError, WorldSpec
from .textures import TEXTURE_PX, make_texture, texture_cache_dir, texture_file, texture_tile_m

_BUILDER_NAMES = ("BuiltWorld", "WALL_THICKNESS_M", "build_world")


def __getattr__(name: str):
    if name in _BUILDER_NAMES:
        return getattr(importlib.import_module(".builder", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "BuiltWorld", "CYLINDER_SEGMENTS", "GateInfo", "GateSpec", "ObjectSpec", "ROOM_TILE_M", "RoomSpec",
    "START_CLEARANCE_M", "Surface", "TEXTURE_PX", "WALL_THICKNESS_M", "WORLDS_DIR", "WorldError", "WorldSpec",
    "available_worlds", "build_world", "gate_geometry", "load_world", "make_texture", "resolve_world_path",
    "start_blocked_by", "texture_cache_dir", "texture_file", "texture_tile_m", "world_from_dict",
]
