"""The world file's schema: rooms, gates, objects and their surfaces (pydantic; no PyBullet).

A world file (``gatenav/sitl/worlds/<name>.yaml``) holds::

    room:
      size_m: [lx, ly, lz]        # inner size; the floor is z = 0
      origin_m: [x, y]            # centre of the floor plan (default [0, 0])
      floor: SURFACE
      walls: SURFACE
      ceiling: SURFACE
    gates:
      - name: gate_a
        position_m: [x, y]        # centre of the opening, on the floor plan
        yaw_deg: 0                # passage direction (see below)
        opening_m: [0.8, 0.8]     # inner opening, width x height
        centre_height_m: 1.0      # height of the opening's centre
        bar_m: 0.05               # bar cross-section (thickness = depth)
        legs: true                # two legs from the frame's bottom corners to the floor
        surface: SURFACE
    objects:
      - name: cabinet
        shape: box                # box | cylinder
        position_m: [x, y, z]     # centre of the shape
        size_m: [sx, sy, sz]      # box; a cylinder takes [radius, height]
        yaw_deg: 0
        surface: SURFACE
    seed: 0                       # texture seed

    SURFACE = {color: [r, g, b] (0..1),
               texture: none|checker|noise|stripes|tiles|bricks|gradient|planks|cells,
               texture_scale_m: size of one pattern feature (checker square, stripe, tile, noise blob,
                                brick height, gradient period, plank width, cell),
               contrast: pattern contrast around its mean (default 1 = the generator's own)}

The families ``bricks``, ``gradient``, ``planks`` and ``cells`` were added
for the randomized gate datasets (``gatenav/perception/offline/datasets``); the
first four families and their cache names are unchanged by them (a
``contrast`` of 1 leaves every texture byte-identical).

Every model is frozen and forbids unknown keys; ``loading`` turns a validation error into one
line naming the file and the field.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from gatenav.hal.config_base import ConfigError


class WorldError(ConfigError):
    """A world file that cannot be used; the message is one line naming the file and field."""


# --------------------------------------------------------------------------- spec


class _M(BaseModel):
    # finite numbers only: a NaN position or size would build a world that silently is not there
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def _unit_interval(v: tuple[float, float, float]) -> tuple[float, float, float]:
    if any(not 0.0 <= c <= 1.0 for c in v):
        raise ValueError(f"each colour component must be in 0..1, got {list(v)}")
    return v


def _positive(v: tuple[float, ...]) -> tuple[float, ...]:
    if any(not c > 0 for c in v):
        raise ValueError(f"all sizes must be > 0, got {list(v)}")
    return v


class Surface(_M):
    color: tuple[float, float, float] = (0.7, 0.7, 0.7)
    texture: Literal["none", "checker", "noise", "stripes", "tiles", "bricks", "gradient", "planks", "cells"] = "none"
    texture_scale_m: float = Field(0.25, gt=0)
    # luminance contrast about the pattern's mean; 1 keeps the generator's pattern as it is
    contrast: float = Field(1.0, gt=0, le=4)

    _check_color = field_validator("color")(_unit_interval)


class RoomSpec(_M):
    size_m: tuple[float, float, float]
    origin_m: tuple[float, float] = (0.0, 0.0)
    floor: Surface = Surface(color=(0.45, 0.45, 0.45), texture="noise", texture_scale_m=0.1)
    walls: Surface = Surface(color=(0.8, 0.8, 0.78))
    ceiling: Surface = Surface(color=(0.9, 0.9, 0.9))

    _check_size = field_validator("size_m")(_positive)


class GateSpec(_M):
    name: str = Field(min_length=1)
    position_m: tuple[float, float]
    yaw_deg: float = 0.0
    opening_m: tuple[float, float] = (0.8, 0.8)
    centre_height_m: float = Field(1.0, gt=0)
    bar_m: float = Field(0.05, gt=0)
    legs: bool = True
    surface: Surface = Surface(color=(1.0, 0.75, 0.1))

    _check_opening = field_validator("opening_m")(_positive)


class ObjectSpec(_M):
    name: str = Field(min_length=1)
    shape: Literal["box", "cylinder"]
    position_m: tuple[float, float, float]
    size_m: tuple[float, ...]
    yaw_deg: float = 0.0
    surface: Surface = Surface(color=(0.5, 0.4, 0.3))

    _check_size = field_validator("size_m")(_positive)


class WorldSpec(_M):
    name: str = ""
    description: str = ""
    seed: int = 0
    room: RoomSpec
    gates: tuple[GateSpec, ...] = ()
    objects: tuple[ObjectSpec, ...] = ()

    def gate(self, name: str) -> GateSpec:
        for g in self.gates:
            if g.name == name:
                return g
        raise KeyError(name)
