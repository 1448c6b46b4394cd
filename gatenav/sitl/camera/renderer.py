"""The renderer interface: what draws a world's raw greyscale image (and body ids) from a camera pose.

A renderer is built for one world (``registry.make_renderer(name, world_spec, ...)``) with its
light and shadow setting, and then only answers ``render(intrinsics, cam_pos, R_world_from_cam)``:
the camera model (``model``), post-processing (``postprocess``), the bands shared between
processes (``bands``, ``worker``) and the frame schedule (``pipeline``) are the same whichever
renderer draws. Each renderer owns what it draws with (TinyRenderer: a PyBullet DIRECT client);
nothing outside it touches those resources.

Contract, tested for every registered renderer in tests/test_camera.py:

* geometry: a point that ``gatenav.hal.camera_model.project_points`` puts at (u, v) is drawn in
  pixel (round(u), round(v)) of the (H, W) image, ``image[v, u]``, v down;
* segmentation ids are the body ids ``gatenav.sitl.world.build_world`` gives the world's bodies
  (the builder's fixed order makes them the same in every client), -1 where nothing is hit;
* the same call gives the same bytes (flight logs are byte-identical only if every frame is);
* ``set_gate_poses`` moves a world's moving gates (``gatenav.sitl.world.motion``) for later calls.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from gatenav.hal.types import CameraIntrinsics

NEAR_M = 0.02  # near clip plane; the camera sits 2.5 cm behind the deck's front edge
FAR_M = 30.0  # far clip plane: beyond every room we ship or generate (the largest diagonal is ~15 m)


@dataclass(frozen=True)
class Lighting:
    """One directional light (our choice: an indoor, mostly diffuse look)."""

    direction: tuple[float, float, float] = (0.35, 0.25, 1.0)  # towards the light
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    distance: float = 2.5  # shadow-map light position = direction * distance (inside a 3 m room)
    ambient: float = 0.7
    diffuse: float = 0.35
    specular: float = 0.0


DEFAULT_LIGHTING = Lighting()


def world_lighting(world_spec) -> Lighting:
    """The world's own light (``WorldSpec.light``), else the renderer's default."""
    light = world_spec.light if world_spec is not None else None
    if light is None:
        return DEFAULT_LIGHTING
    return Lighting(direction=tuple(light.direction), distance=light.distance, ambient=light.ambient,
                    diffuse=light.diffuse, specular=light.specular)


def rgb_to_grey(rgba: np.ndarray) -> np.ndarray:
    """ITU-R BT.601 luminance of an (H, W, 3|4) uint8 image, as uint8."""
    a = rgba.astype(np.uint32)
    return ((a[..., 0] * 299 + a[..., 1] * 587 + a[..., 2] * 114 + 500) // 1000).astype(np.uint8)


class Renderer(ABC):
    """Draws one world. Constructed as ``cls(world_spec, *, shadows, lighting, client=None)``.

    ``client``: a PyBullet client in which ``world_spec`` is already built (``build_world``), for a
    caller that needs that client itself (the dataset generator casts its label rays there). A
    renderer that draws PyBullet's scene draws that client instead of building a copy, and does not
    disconnect it; any other renderer builds its own scene from ``world_spec``.

    ``draws_client``: whether it draws a given client's visual shapes (TinyRenderer). Where none does, a
    caller may build its client without them (``build_world(..., visuals=False)``: the same bodies, ids
    and collision shapes, so the same rays).
    """

    name: ClassVar[str] = ""
    draws_client: ClassVar[bool] = False

    @abstractmethod
    def render(self, intrinsics: CameraIntrinsics, cam_pos, R_world_from_cam, *, segmentation: bool = False):
        """Grey (H, W) uint8; with ``segmentation`` the pair (grey, (H, W) int32 body ids, -1: none)."""

    def set_gate_poses(self, poses) -> None:
        """Move the world's moving gates: ``{name: (x, y, yaw [rad], z)}``, the gate's centre on the
        floor plan, its passage direction and its opening's centre height (``gatenav.sitl.world.motion``); later renders draw them there.
        A renderer that cannot must say so, never draw a gate where it no longer is."""
        raise NotImplementedError(f"renderer {self.name!r} cannot draw moving gates")

    def close(self) -> None:
        """Release what the renderer holds; idempotent."""

    def __enter__(self) -> "Renderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
