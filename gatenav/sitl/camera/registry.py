"""Renderers by name: ``make_renderer(name, world_spec, ...)`` is where a new renderer plugs in.

Two today: ``"tiny"`` (``tiny.TinyRenderer``, PyBullet's software rasteriser: the reference, and what
draws wherever EGL is missing) and ``"gl"`` (``gl.GLRenderer``, OpenGL through moderngl on a headless
EGL context: Mesa's llvmpipe on a CPU machine, the GPU where there is one; the default, as it draws
tiny's pixels, but for a few on edges, ~9x cheaper). Where "gl" cannot start (no moderngl, no
EGL) ``make_renderer`` draws with its fallback, "tiny", and says so in one line (``FALLBACKS``).

Adding a renderer (``gl`` is a worked example):

1. write ``gatenav/sitl/camera/<name>.py`` with a subclass of ``renderer.Renderer``: its constructor
   takes ``(world_spec, *, shadows, lighting, client=None)`` and builds its scene from the spec
   (``gatenav.sitl.world``: the schema, ``gate_geometry``, ``textures``, ``meshes``), giving its
   bodies the ids ``build_world`` would (walk the spec in the builder's order); ``render`` keeps the
   interface's contract (pixel geometry, body ids, same call same bytes); a constructor that finds
   its libraries or device missing raises ``RendererUnavailable``;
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
import logging
import multiprocessing as mp
from typing import TYPE_CHECKING

from gatenav.hal.config_base import ConfigError

from .renderer import DEFAULT_LIGHTING, Lighting, Renderer

if TYPE_CHECKING:
    from gatenav.sitl.world import WorldSpec

DEFAULT_RENDERER = "gl"  # falls back to "tiny" (FALLBACKS) where it cannot start

_RENDERERS: dict[str, str] = {
    "tiny": "gatenav.sitl.camera.tiny:TinyRenderer",
    "gl": "gatenav.sitl.camera.gl:GLRenderer",
}

# what draws instead of a renderer that cannot start here (RendererUnavailable)
FALLBACKS: dict[str, str] = {"gl": "tiny"}

# the render worker's process name (worker.RenderWorker): its parent draws too and says it once
_WORKER_PROCESS = "gatenav-render"

log = logging.getLogger("gatenav.sitl.camera")
_said: set[str] = set()  # fallbacks already announced by this process


class RendererUnavailable(RuntimeError):
    """A renderer's library or device is missing here (its constructor raises it; the message says what)."""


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
    """The renderer ``name`` for one world (see ``renderer.Renderer`` for ``client``).

    A renderer that cannot start here (``RendererUnavailable``) is replaced by its fallback
    (``FALLBACKS``), with one warning line per process; a render worker stays quiet, as the
    pipeline that started it makes the same renderer itself and says it."""
    try:
        return renderer_class(name)(world_spec, shadows=shadows, lighting=lighting, client=client)
    except RendererUnavailable as err:
        fallback = FALLBACKS.get(name)
        if fallback is None:
            raise
        if name not in _said:
            _said.add(name)
            level = logging.DEBUG if mp.current_process().name == _WORKER_PROCESS else logging.WARNING
            log.log(level, "renderer %r unavailable (%s): drawing with %r instead", name, err, fallback)
        return make_renderer(fallback, world_spec, shadows=shadows, lighting=lighting, client=client)
