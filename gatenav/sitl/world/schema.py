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
        motion: MOTION            # optional: the gate moves (``motion``; none: it stands still)
    objects:
      - name: cabinet
        shape: box                # box | cylinder
        position_m: [x, y, z]     # centre of the shape
        size_m: [sx, sy, sz]      # box; a cylinder takes [radius, height]
        yaw_deg: 0
        surface: SURFACE
    seed: 0                       # texture seed
    light: {direction: [x, y, z], ambient: 0.7, diffuse: 0.35, specular: 0}   # optional: the
                                  # room's one directional light (default: the renderer's)

    SURFACE = {color: [r, g, b] (0..1),
               texture: none|checker|noise|stripes|tiles|bricks|gradient|planks|cells|dots|waves|veins|grid,
               texture_scale_m: size of one pattern feature (checker square, stripe, tile, noise blob,
                                brick height, gradient period, plank width, cell, dot spacing, wave
                                period, vein spacing, grid cell),
               contrast: pattern contrast around its mean (default 1 = the generator's own)}

The families ``bricks``, ``gradient``, ``planks`` and ``cells`` were added
for the randomized gate datasets (``gatenav/perception/offline/datasets``); the
first four families and their cache names are unchanged by them (a
``contrast`` of 1 leaves every texture byte-identical). ``dots``, ``waves``,
``veins`` and ``grid`` were added later for the ``synthetic_wide`` domain; no
earlier family changed with them.

    MOTION = {kind: path, waypoints: [{t_s, position_m: [x, y], yaw_deg, height_m}, ...], loop: false,
              max_speed_mps: 0.5, max_yaw_rate_dps: 30, hold_within_m: 1.0}
           | {kind: random_walk, along_m: 0.3, across_m: 0.5, yaw_deg: 20, up_m: 0, max_speed_mps: 0.3,
              max_yaw_rate_dps: 20, hold_s: [1, 4], start_s: 5, seed: null, hold_within_m: 1.0}

A moving gate's ``position_m`` / ``yaw_deg`` are its pose at t = 0; ``gatenav.sitl.world.motion``
says how it moves (a path's waypoints are absolute; a random walk's bounds are about the start
pose, along the gate's normal and across it).

Every model is frozen and forbids unknown keys; ``loading`` turns a validation error into one
line naming the file and the field.
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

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
    texture: Literal["none", "checker", "noise", "stripes", "tiles", "bricks", "gradient", "planks", "cells",
                     "dots", "waves", "veins", "grid"] = "none"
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


class LightSpec(_M):
    """The room's one directional light (``gatenav.sitl.camera.Lighting``'s fields)."""

    direction: tuple[float, float, float] = (0.35, 0.25, 1.0)  # towards the light
    ambient: float = Field(0.7, ge=0, le=2)
    diffuse: float = Field(0.35, ge=0, le=2)
    specular: float = Field(0.0, ge=0, le=2)
    distance: float = Field(2.5, gt=0)  # shadow-map light position = direction * distance


class Waypoint(_M):
    t_s: float = Field(gt=0)  # track time of arrival (the start pose is at t = 0)
    position_m: tuple[float, float]
    yaw_deg: float = 0.0  # absolute; interpolated as written (350 -> 10 turns back 340 deg)
    height_m: float | None = None  # the opening's centre height; None: the gate's centre_height_m


class PathMotion(_M):
    """A scripted path: the gate is carried from waypoint to waypoint, stopping at each."""

    kind: Literal["path"]
    waypoints: tuple[Waypoint, ...] = Field(min_length=1)
    loop: bool = False  # play again from the start; the last waypoint must be the start pose
    max_speed_mps: float = Field(0.5, gt=0)  # a person walking with a gate (our choice)
    max_yaw_rate_dps: float = Field(30.0, gt=0)
    hold_within_m: float = Field(1.0, ge=0)  # still while the drone is this close (0: never)


class RandomWalkMotion(_M):
    """A person moving the gate now and then: hold, move to a random pose within bounds, hold..."""

    kind: Literal["random_walk"]
    along_m: float = Field(0.3, ge=0)  # +- along the gate's normal at t = 0
    across_m: float = Field(0.5, ge=0)  # +- across it
    yaw_deg: float = Field(20.0, ge=0, le=180)  # +- about the start yaw
    up_m: float = Field(0.0, ge=0)  # +- in height (a gate on legs cannot go lower than its start)
    max_speed_mps: float = Field(0.3, gt=0)
    max_yaw_rate_dps: float = Field(20.0, gt=0)
    hold_s: tuple[float, float] = (1.0, 4.0)  # pause at each pose, uniform in this range
    start_s: float = Field(5.0, ge=0)  # still until then (the take-off)
    seed: int | None = None  # None: drawn from the flight's seed (each seed its own walk)
    hold_within_m: float = Field(1.0, ge=0)

    @field_validator("hold_s")
    @classmethod
    def _check_hold(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not 0 < v[0] <= v[1]:
            raise ValueError(f"expected 0 < low <= high, got {list(v)}")
        return v


GateMotion = Annotated[Union[PathMotion, RandomWalkMotion], Field(discriminator="kind")]


class GateSpec(_M):
    name: str = Field(min_length=1)
    position_m: tuple[float, float]
    yaw_deg: float = 0.0
    opening_m: tuple[float, float] = (0.8, 0.8)
    centre_height_m: float = Field(1.0, gt=0)
    bar_m: float = Field(0.05, gt=0)
    legs: bool = True
    surface: Surface = Surface(color=(1.0, 0.75, 0.1))
    motion: GateMotion | None = None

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
    light: LightSpec | None = None

    @property
    def moving_gates(self) -> tuple[GateSpec, ...]:
        return tuple(g for g in self.gates if g.motion is not None)

    def gate(self, name: str) -> GateSpec:
        for g in self.gates:
            if g.name == name:
                return g
        raise KeyError(name)
