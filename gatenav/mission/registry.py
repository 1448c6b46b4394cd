"""Missions by kind: a config's ``mission.kind`` picks the factory that builds the mission for a HAL.

A factory takes ``(config, hal)`` (the whole config: a mission may read ``control.*`` too) and
returns a :class:`~gatenav.mission.base.Mission`; it raises ``ConfigError`` for a HAL it cannot fly
(the gate mission needs ``hal.aideck_uart``). ``MissionConfig`` validates ``mission.kind`` against
:func:`mission_kinds`, so a registered kind is flyable by config.

The shipped kinds are named ``"module:function"`` and imported when built, as the backend registry
does: the missions import their config section, which consults this registry, so naming them
lazily keeps that free of cycles, and validating a config loads no mission code.

Adding a mission: write it (a ``Mission``, usually a ``PhaseMachine``) with its factory, then add
its line below, or call ``register_mission(kind, factory)`` before the config is loaded.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Callable

from gatenav.hal.config_base import ConfigError

from .base import Mission

if TYPE_CHECKING:
    from gatenav.config import GatenavConfig
    from gatenav.hal.interfaces import Hal

MissionFactory = Callable[["GatenavConfig", "Hal"], Mission]

_MISSIONS: dict[str, MissionFactory | str] = {
    "scripted": "gatenav.mission.scripted:build_scripted_flight",  # take off, velocity segments, land
    "gates": "gatenav.mission.gate_mission:build_gate_mission",  # the paper's gate-to-gate state machine
}


def register_mission(kind: str, factory: MissionFactory | str) -> None:
    """Make ``mission.kind: <kind>`` build its mission with ``factory`` (a callable, or
    ``"package.module:function"`` imported when first built); replaces an earlier registration."""
    if not kind or not isinstance(kind, str):
        raise ValueError(f"a mission kind is a non-empty string, got {kind!r}")
    _MISSIONS[kind] = factory


def mission_kinds() -> list[str]:
    """The kinds ``mission.kind`` may name, in registration order (the shipped ones first)."""
    return list(_MISSIONS)


def build_mission(config: GatenavConfig, hal: Hal) -> Mission:
    """The mission of ``config.mission.kind``, wired to ``hal`` (ConfigError if it cannot fly it)."""
    kind = config.mission.kind
    factory = _MISSIONS.get(kind)
    if factory is None:  # validated at load time; unregistered since
        raise ConfigError(f"mission.kind: unknown mission kind {kind!r} (allowed: {', '.join(mission_kinds())})")
    if isinstance(factory, str):
        module_name, attr = factory.split(":")
        factory = getattr(importlib.import_module(module_name), attr)
    mission = factory(config, hal)
    if not isinstance(mission, Mission):
        raise TypeError(f"the factory of mission kind {kind!r} returned a {type(mission).__name__}, not a Mission")
    return mission
