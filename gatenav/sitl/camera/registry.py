"""Renderers by name: ``make_renderer(name, world_spec, ...)`` is where a new renderer plugs in.

Today there is one, ``"tiny"`` (``tiny.TinyRenderer``, PyBullet's software rasteriser).

Adding a renderer (say a moderngl/EGL one):

1. write ``gatenav/sitl/camera/<name>.py`` with a subclass of ``renderer.Renderer``: its constructor
   takes ``(world_spec, *, shadows, lighting, client=None)`` and builds its scene from the spec
   (``gatenav.sitl.world``: the schema, ``gate_geometry``, ``textures``, ``meshes``), giving its
   bodies the ids ``build_world`` would (walk the spec in the builder's order); ``render`` keeps the
   interface's contract (pixel geometry, body ids, same call same bytes);
2. add ``"<name>": "gatenav.sitl.camera.<name>:<Class>"`` to ``_RENDERERS`` below (or call
   ``register_renderer`` from a plugin): targets are imported on first use, so choosing "tiny"
   never imports the other's GPU libraries;
3. run tests/test_camera.py, whose renderer-contract tests cover every registered name.

Callers choose a renderer by name: ``CameraPipeline(..., renderer=)``, ``RenderWorker(..., renderer=)``
(the name crosses the process boundary, not an object), ``HimaxCamera(..., renderer=)``,
``ShardGenerator(..., renderer=)``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from gatenav.hal.config_base import ConfigError

from .renderer import DEFAULT_LIGHTING, Lighting, Renderer

if TYPE_CHECKING:
    from gatenav.sitl.world import WorldSpec

DEFAULT_RENDERER = "tiny"

_RENDERERS: dict[str, str] = {
    "tiny": "gatenav.sitl.camera.tiny:TinyRenderer",
}


def register_renderer(name: str, target: str) -> None:
    """Register ``"package.module:Class"`` (a ``Renderer`` subclass) as the renderer called ``name``."""
    _RENDERERS[name] = target


def available_renderers() -> list[str]:
    return list(_RENDERERS)  # registration order: the default first


def renderer_class(name: str) -> type[Renderer]:
    target = _RENDERERS.get(name)
    if target is None:
        raise ConfigError(f"renderer: unknown renderer {name!r} (allowed: {', '.join(available_renderers())})")
    module_name, attr = target.split(":")
    return getattr(importlib.import_module(module_name), attr)


def make_renderer(name: str, world_spec: "WorldSpec | None", *, shadows: bool = False,
                  lighting: Lighting = DEFAULT_LIGHTING, client: int | None = None) -> Renderer:
    """The renderer ``name`` for one world (see ``renderer.Renderer`` for ``client``)."""
    return renderer_class(name)(world_spec, shadows=shadows, lighting=lighting, client=client)
