"""The config schema's base: a section forbids unknown keys, is frozen and holds finite numbers; one error type.

Each owner declares its own sections on this base (``sitl.config``, ``control.config``,
``mission.config``, ``hal.backends.config``); ``gatenav.config`` composes them into one
validated tree and loads YAML files into it.

Numbers are finite: a NaN or an infinity in a config is a typo or a bad computation upstream
(``turn_deg: nan`` flew a drone that never finished its turn), so ``Section`` refuses them in
every float, tuples and dicts included. A field where infinity means something ("no limit")
opts out with ``Field(..., allow_inf_nan=True)`` and a bound such as ``gt=0`` that NaN fails.

A check across fields raises :class:`FieldError` naming the field it blames, relative to the
section, so the one-line error names it in full (``mission.gates.min_height_m: ...``).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class ConfigError(ValueError):
    """A configuration file that cannot be used; the message is one line."""


class FieldError(ValueError):
    """A cross-field check's failure, blamed on ``field`` (dotted, relative to the section that
    runs the check); ``gatenav.config`` prefixes the section's own path."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


class Section(BaseModel):
    # an allowed infinity is written "Infinity" in JSON (and `gatenav config show`), which loads back
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, ser_json_inf_nan="strings")


def registered(value: str, allowed, what: str) -> str:
    """``value`` if a registry knows it; else the validation error a config names its field by."""
    allowed = tuple(allowed)
    if value not in allowed:
        raise ValueError(f"unknown {what} {value!r} (allowed: {', '.join(allowed)})")
    return value


def positive(values, what: str = "every value"):
    """``values`` (a tuple of numbers) if each is > 0; else a validation error."""
    if any(not v > 0 for v in values):
        raise ValueError(f"{what} must be > 0, got {list(values)}")
    return values
