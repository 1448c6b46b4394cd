"""Backend registry: the config's ``backend`` name picks the factory.

Backends register lazily (module path + attribute) so that choosing the
SITL does not import cflib, and choosing a Crazyflie does not import PyBullet.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:
    from gatenav.config import GatenavConfig
    from gatenav.hal.interfaces import Hal

_BACKENDS: dict[str, str] = {
    "sitl": "gatenav.hal.backends.sitl:build_sitl_hal",
    "crazyflie": "gatenav.hal.backends.crazyflie:build_crazyflie_hal",  # cflib (radio, USB, udp://)
    "mavlink": "gatenav.hal.backends.mavlink:build_mavlink_hal",  # pymavlink
}


def register_backend(name: str, target: str) -> None:
    """Register ``"package.module:function"`` as the factory for ``name``."""
    _BACKENDS[name] = target


def available_backends() -> list[str]:
    return list(_BACKENDS)  # registration order: the default (sitl) first


def build_hal(config: "GatenavConfig") -> "Hal":
    target = _BACKENDS.get(config.backend)
    if target is None:
        raise KeyError(f"backend: unknown backend {config.backend!r} (allowed: {', '.join(available_backends())})")
    module_name, attr = target.split(":")
    factory: Callable[["GatenavConfig"], "Hal"] = getattr(importlib.import_module(module_name), attr)
    return factory(config)
