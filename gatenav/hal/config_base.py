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
