"""Configuration: one YAML file picks the backend and every parameter.

Each part of gatenav declares its own sections, with their defaults and sources, next to the code
that reads them (``gatenav/sitl/config.py``, ``gatenav/control/config.py``,
``gatenav/mission/config.py``, ``gatenav/hal/backends/config.py``); this module composes them into
one tree. Loading validates everything; a bad file fails with one line that names the field and
says what is allowed, e.g.::

    config error in my.yaml: sitl.physics.rate_hz: Input should be a valid number (got 'fast')
    config error in my.yaml: sitl.sensorz: unknown key (allowed: camera, estimator, ...)
    config error in my.yaml: mission.gates.min_height_m: 2.0 m is above max_height_m (1.8 m)

Numbers are finite (``hal/config_base.Section``), checks across fields name the field they blame,
and a key given twice in one YAML mapping is an error (PyYAML would keep the last silently).
:func:`check_references` goes further for ``gatenav config check``: it loads what the config
names (the world, the detector's weights, the renderer, key files) and finds the start position
an object blocks, so a config that checks is one that ``gatenav fly`` accepts.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, Field, ValidationError, model_validator

from gatenav.control.config import *  # noqa: F401,F403 (every section, for users of gatenav.config)
from gatenav.control.config import ControlConfig
from gatenav.hal.backends.config import *  # noqa: F401,F403
from gatenav.hal.backends.config import CrazyflieConfig, MavlinkConfig
from gatenav.hal.backends.registry import available_backends
from gatenav.hal.config_base import ConfigError, FieldError, Section, registered
from gatenav.mission.config import *  # noqa: F401,F403
from gatenav.mission.config import MissionConfig
from gatenav.sitl.config import *  # noqa: F401,F403
from gatenav.sitl.config import SitlConfig

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = REPO_ROOT / "configs" / "sitl.yaml"
_Section = Section


class GatenavConfig(_Section):
    backend: str = "sitl"
    seed: int = Field(0, ge=0)  # numpy's SeedSequence takes non-negative integers
    mission: MissionConfig = MissionConfig()
    control: ControlConfig = ControlConfig()
    sitl: SitlConfig = SitlConfig()
    crazyflie: CrazyflieConfig = CrazyflieConfig()  # backend: crazyflie
    mavlink: MavlinkConfig = MavlinkConfig()  # backend: mavlink

    @model_validator(mode="after")
    def _known_backend(self) -> "GatenavConfig":
        registered(self.backend, available_backends(), "backend")
        return self

    @model_validator(mode="after")
    def _flight_camera_matches_the_sitl_camera(self) -> "GatenavConfig":
        # in the SITL the flight side's calibration describes the simulated camera: corner pixels
        # read against another image size would steer the IBVS to the wrong place, silently
        cam = self.sitl.sensors.camera
        if self.backend != "sitl" or self.mission.kind != "gates" or not cam.enabled:
            return self
        size = tuple(cam.crop_size if cam.output == "crop" else cam.sensor_size)
        if tuple(self.control.camera.image_size) != size:
            raise FieldError("control.camera.image_size", f"{list(self.control.camera.image_size)} is not the SITL "
                             f"camera's {list(size)} (sitl.sensors.camera output {cam.output}): calibrate for "
                             "the image the detector sees")
        return self


def _allowed_keys(model: type[BaseModel], loc: tuple) -> list[str]:
    """Field names of the section that holds ``loc`` (for 'unknown key' errors)."""
    for part in loc[:-1]:
        if isinstance(part, int):  # an item of a list of sections (mission.script, sitl.faults.inject)
            continue
        field = model.model_fields.get(str(part))
        ann = getattr(field, "annotation", None) if field else None
        items = getattr(ann, "__args__", ())  # tuple[Section, ...]
        if items and isinstance(items[0], type) and issubclass(items[0], BaseModel):
            ann = items[0]
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            model = ann
        else:
            return []
    return sorted(model.model_fields)


def format_validation_error(err: ValidationError) -> str:
    first = err.errors()[0]
    loc = tuple(first["loc"])
    blamed = (first.get("ctx") or {}).get("error")
    if isinstance(blamed, FieldError):  # a cross-field check names its field below the section
        loc = (*loc, *blamed.field.split("."))
    where = ".".join(str(p) for p in loc) or "(top level)"
    if first["type"] == "missing" and len(loc) > 1 and isinstance(loc[-1], int):  # a tuple that is too short
        return f"{'.'.join(str(p) for p in loc[:-1])}: too few values (item {loc[-1]} is missing)"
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
    """Validate ``data`` over the defaults: a section given in part keeps the defaults of the fields
    it leaves out, its own field's defaults included (``sitl.firmware.pos_z: {ki: 0}`` keeps
    pos_z's kp of 2.0, which PidGains alone does not have)."""
    if not isinstance(data, dict):
        raise ConfigError(f"config error in {source}: the file must hold a mapping of sections, got {type(data).__name__}")
    data = merge(GatenavConfig().model_dump(), data, strict=False)
    try:
        return GatenavConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"config error in {source}: {format_validation_error(err)}") from None


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's SafeLoader, but a key given twice in one mapping is an error, not the last one wins."""


def _construct_unique_mapping(loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False):
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        try:
            dup = key in seen
        except TypeError:  # an unhashable key: SafeLoader's own error follows
            continue
        if dup:
            raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_unique_mapping)


def load_yaml(text: str) -> Any:
    """YAML as a config reads it (safe, duplicate keys refused); yaml.YAMLError otherwise."""
    return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader subclass)


def yaml_problem(err: yaml.YAMLError) -> str:
    """One line saying where and what: ``line 3: duplicate key 'seed'``."""
    mark = getattr(err, "problem_mark", None)
    where = f"line {mark.line + 1}" if mark else ""
    problem = " ".join(str(getattr(err, "problem", "") or "").split())
    return ": ".join(x for x in (where, problem) if x) or "not valid YAML"


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> GatenavConfig:
    """Load and validate a YAML config; ``overrides`` is merged on top (dotted keys allowed)."""
    path = Path(path) if path is not None else DEFAULT_CONFIG
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"config error: cannot read {path}: {err.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config error: {path} is not a text (UTF-8) file") from None
    try:
        data = load_yaml(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"config error in {path}: not valid YAML ({yaml_problem(err)})") from None
    if data is None:  # an empty file (or only comments): every default
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"config error in {path}: the file must hold a mapping of sections, got {type(data).__name__}")
    if overrides:
        try:
            data = merge(data, expand_dotted(overrides))
        except ConfigError as err:
            raise ConfigError(f"config error in {path}: {err}") from None
    return config_from_dict(data, str(path))


def expand_dotted(flat: dict[str, Any]) -> dict[str, Any]:
    """``{"a.b": 1}`` -> ``{"a": {"b": 1}}``; ConfigError for an empty part or two overrides that
    collide (``a=1`` then ``a.b=2``)."""
    out: dict[str, Any] = {}
    for key, value in flat.items():
        parts = str(key).split(".")
        if not all(p.strip() for p in parts):
            raise ConfigError(f"override {key!r}: empty field name (want dotted names, e.g. sitl.world)")
        node = out
        for i, p in enumerate(parts[:-1]):
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {key!r}: {'.'.join(parts[:i + 1])} is set to {node!r} by another "
                                  "override, so it has no fields to set")
        node[parts[-1]] = value
    return out


def merge(base: dict[str, Any], extra: dict[str, Any], where: str = "", strict: bool = True) -> dict[str, Any]:
    """``extra`` merged into ``base``, sections field by field; with ``strict``, ConfigError where
    ``extra`` sets fields inside something ``base`` holds that is not a section (else it replaces it)."""
    out = dict(base)
    for k, v in extra.items():
        path = f"{where}{k}"
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v, f"{path}.", strict)
        elif strict and isinstance(v, dict) and k in out:
            field = next(iter(v), "")
            raise ConfigError(f"{path}: is {out[k]!r} in the file, not a section, so an override of "
                              f"{path}.{field} cannot go into it")
        else:
            out[k] = v
    return out


def _strip(msg: object, *prefixes: str) -> str:
    text = str(msg)
    for prefix in prefixes:
        if text.startswith(prefix):
            text = text[len(prefix):]
    return text


def check_references(cfg: GatenavConfig, source: str = "<config>") -> list[str]:
    """Load what ``cfg`` names, as a flight would before take-off, and say what was loaded (one
    note each); ConfigError (``config error in SOURCE: FIELD: problem``) for the first thing that
    does not load. What it loads: the SITL's world (and whether the start position is free, and
    the take-off and the script below its ceiling), the renderer, the simulated GAP8's network
    and weights (through the detector registry, which verifies them), the IBVS's desired corners,
    the MAVLink key files, the tlog's folder, and the AI-deck UART URL's protocol. Nothing is
    opened or connected: no link, no port, no simulation."""

    def fail(field: str, problem: object) -> ConfigError:
        return ConfigError(f"config error in {source}: {field}: {problem}")

    from gatenav.sitl.config import ORACLE_DETECTOR
    from gatenav.sitl.world import load_world, start_blocked_by

    notes: list[str] = []
    sc, mission = cfg.sitl, cfg.mission
    try:
        world = load_world(sc.world)
    except ConfigError as err:
        raise fail("sitl.world", _strip(err, "world error: ")) from None
    notes.append(f"world {world.name}: {len(world.gates)} gates, {len(world.objects)} objects")
    blocked = start_blocked_by(world, *sc.start.position_m)
    if blocked:
        raise fail("sitl.start.position_m", f"{list(sc.start.position_m)} is {blocked} in world {sc.world!r}")
    if cfg.backend == "sitl":  # on hardware the sitl section's world is not the room flown in
        ceiling = world.room.size_m[2] - sc.vehicle.collision_box_m[2] / 2
        if mission.takeoff_height_m >= ceiling:
            raise fail("mission.takeoff_height_m", f"{mission.takeoff_height_m} m is at or above the ceiling of "
                       f"world {sc.world!r} ({world.room.size_m[2]} m, less half the drone's height)")
        if mission.kind == "scripted":
            z = mission.takeoff_height_m
            for i, seg in enumerate(mission.script):
                z += seg.climb_m
                if z >= ceiling:
                    raise fail(f"mission.script.{i}.climb_m", f"{seg.climb_m} m takes the drone to z = {z:.2f} m, "
                               f"into the ceiling of world {sc.world!r} ({world.room.size_m[2]} m)")
    cam, gap8 = sc.sensors.camera, sc.gap8
    if cam.enabled:
        from gatenav.sitl.camera.registry import renderer_class

        try:
            renderer_class(cam.renderer)
        except ConfigError as err:
            raise fail("sitl.sensors.camera.renderer", _strip(err, "renderer: ")) from None
    if cam.enabled and gap8.enabled and gap8.detector != ORACLE_DETECTOR:
        from gatenav.perception.registry import build_detector

        try:
            det = build_detector(gap8.detector, gap8.weights, gap8.precision, gap8.runtime, threads=1)
        except ConfigError as err:
            raise fail("sitl.gap8.weights" if gap8.weights else "sitl.gap8.detector",
                       _strip(err, "detector error: ")) from None
        notes.append(f"detector {getattr(det, 'name', gap8.detector)}")
    if mission.kind == "gates":
        from gatenav.control.ibvs import Ibvs

        try:
            Ibvs(cfg.control.ibvs, cfg.control.camera)
        except ValueError as err:
            raise fail("control.ibvs", _strip(err, "control.ibvs: ")) from None
    keys = [("sitl.mavlink.signing_key_file", sc.mavlink.signing_key_file if sc.mavlink.enabled else None)]
    if cfg.backend == "mavlink":
        keys.append(("mavlink.signing_key_file", cfg.mavlink.signing_key_file))
    for field, key_file in keys:
        if key_file:
            from gatenav.hal.mavlink_signing import read_signing_key

            try:
                read_signing_key(key_file)
            except OSError as err:
                raise fail(field, f"cannot read {key_file}: {err.strerror or err}") from None
            except ValueError as err:
                raise fail(field, err) from None
    if sc.mavlink.enabled and sc.mavlink.tlog:
        from gatenav.mission.runner.outputs import check_output_path

        try:
            check_output_path("sitl.mavlink.tlog", sc.mavlink.tlog)
        except ConfigError as err:
            raise ConfigError(f"config error in {source}: {err}") from None
    backend = {"crazyflie": cfg.crazyflie, "mavlink": cfg.mavlink}.get(cfg.backend)
    url = getattr(backend, "aideck_uart_url", None)
    wifi = getattr(backend, "aideck", "uart") == "wifi"  # crazyflie: the detections over the deck's Wi-Fi
    if backend is not None and mission.kind == "gates" and not url and not wifi:
        # as gate_mission.build_gate_mission refuses it, after connecting to the vehicle
        raise fail(f"{cfg.backend}.aideck_uart_url", "mission.kind gates needs the AI-deck's detections: set a "
                   "pyserial URL (/dev/ttyUSB0, socket://HOST:PORT)" + (" or tunnel" if cfg.backend == "mavlink" else ""))
    if url and not (cfg.backend == "mavlink" and url == "tunnel"):
        import serial

        try:  # the protocol only: do_not_open connects nothing
            serial.serial_for_url(url, do_not_open=True)
        except (ValueError, serial.SerialException) as err:
            raise fail(f"{cfg.backend}.aideck_uart_url", err) from None
    return notes
