"""The config schema's base: a section forbids unknown keys and is frozen; one error type.

Each owner declares its own sections on this base (``sitl.config``, ``control.config``,
``mission.config``, ``hal.backends.config``); ``gatenav.config`` composes them into one
validated tree and loads YAML files into it.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class ConfigError(ValueError):
    """A configuration file that cannot be used; the message is one line."""


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def registered(value: str, allowed, what: str) -> str:
    """``value`` if a registry knows it; else the validation error a config names its field by."""
    allowed = tuple(allowed)
    if value not in allowed:
        raise ValueError(f"unknown {what} {value!r} (allowed: {', '.join(allowed)})")
    return value
