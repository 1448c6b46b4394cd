"""Configuration: one YAML file picks the backend and every parameter.

Each part of gatenav declares its own sections, with their defaults and sources, next to the code
that reads them (``gatenav/sitl/config.py``, ``gatenav/control/config.py``,
``gatenav/mission/config.py``, ``gatenav/hal/backends/config.py``); this module composes them into
one tree. Loading validates everything; a bad file fails with one line that names the field and
says what is allowed, e.g.::

    config error in my.yaml: sitl.physics.rate_hz: Input should be a valid number (got 'fast')
    config error in my.yaml: sitl.sensorz: unknown key (allowed: camera, estimator, ...)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError, model_validator

from gatenav.control.config import *  # noqa: F401,F403 (every section, for users of gatenav.config)
from gatenav.control.config import ControlConfig
from gatenav.hal.backends.config import *  # noqa: F401,F403
from gatenav.hal.backends.config import CrazyflieConfig, MavlinkConfig
from gatenav.hal.backends.registry import available_backends
from gatenav.hal.config_base import ConfigError, Section, registered
from gatenav.mission.config import *  # noqa: F401,F403
from gatenav.mission.config import MissionConfig
from gatenav.sitl.config import *  # noqa: F401,F403
from gatenav.sitl.config import SitlConfig

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = REPO_ROOT / "configs" / "sitl.yaml"
_Section = Section


class GatenavConfig(_Section):
    backend: str = "sitl"
    seed: int = 0
    mission: MissionConfig = MissionConfig()
    control: ControlConfig = ControlConfig()
    sitl: SitlConfig = SitlConfig()
    crazyflie: CrazyflieConfig = CrazyflieConfig()  # backend: crazyflie
    mavlink: MavlinkConfig = MavlinkConfig()  # backend: mavlink

    @model_validator(mode="after")
    def _known_backend(self) -> "GatenavConfig":
        registered(self.backend, available_backends(), "backend")
        return self


def _allowed_keys(model: type[BaseModel], loc: tuple) -> list[str]:
    """Field names of the section that holds ``loc`` (for 'unknown key' errors)."""
    for part in loc[:-1]:
        field = model.model_fields.get(str(part))
        ann = getattr(field, "annotation", None) if field else None
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            model = ann
        else:
            return []
    return sorted(model.model_fields)


def format_validation_error(err: ValidationError) -> str:
    first = err.errors()[0]
    loc = tuple(first["loc"])
    where = ".".join(str(p) for p in loc) or "(top level)"
    if first["type"] == "extra_forbidden":
        allowed = _allowed_keys(GatenavConfig, loc)
        return f"{where}: unknown key (allowed: {', '.join(allowed)})"
    msg = first["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    if first["type"] not in ("value_error", "missing") and "input" in first:
        inp = repr(first["input"])
        msg = f"{msg} (got {inp[:60]})"
    more = len(err.errors()) - 1
    if more:
        msg += f" [+{more} more]"
    if first["type"] == "value_error" and not loc:
        return f"backend: {msg}" if "backend" in msg else msg
    return f"{where}: {msg}"


def config_from_dict(data: dict[str, Any], source: str = "<dict>") -> GatenavConfig:
    if not isinstance(data, dict):
        raise ConfigError(f"config error in {source}: the file must hold a mapping of sections, got {type(data).__name__}")
    try:
        return GatenavConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"config error in {source}: {format_validation_error(err)}") from None


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> GatenavConfig:
    """Load and validate a YAML config; ``overrides`` is merged on top (dotted keys allowed)."""
    path = Path(path) if path is not None else DEFAULT_CONFIG
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"config error: cannot read {path}: {err.strerror}") from None
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark else ""
        raise ConfigError(f"config error in {path}:{where} not valid YAML") from None
    if overrides:
        data = merge(data, expand_dotted(overrides))
    return config_from_dict(data, str(path))


def expand_dotted(flat: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    return out


def merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out
