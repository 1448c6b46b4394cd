"""Loading worlds: shipped names or paths, YAML, validation and cross-field checks (no PyBullet).

Errors are ``WorldError``: one line, ``world error in <file>: <field>: <problem>``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from .schema import WorldError, WorldSpec

# the shipped worlds stay in gatenav/sitl/worlds/ (pyproject's package-data names that folder)
WORLDS_DIR = Path(__file__).resolve().parent.parent / "worlds"


def _section_model(loc: tuple) -> type[BaseModel] | None:
    """The model that holds the last element of ``loc`` (for 'unknown key' errors)."""
    model: type[BaseModel] = WorldSpec
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        fld = model.model_fields.get(str(part))
        if fld is None:
            return None
        ann = fld.annotation
        sub = None
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            sub = ann
        else:
            for arg in getattr(ann, "__args__", ()):
                if isinstance(arg, type) and issubclass(arg, BaseModel):
                    sub = arg
        if sub is None:
            return None
        model = sub
    return model


def _format_error(err: ValidationError) -> str:
    first = err.errors()[0]
    loc = tuple(first["loc"])
    where = ".".join(str(x) for x in loc) or "(top level)"
    if first["type"] == "extra_forbidden":
        model = _section_model(loc)
        allowed = f" (allowed: {', '.join(sorted(model.model_fields))})" if model else ""
        return f"{where}: unknown key{allowed}"
    msg = first["msg"]
    if first["type"] == "missing" and loc and isinstance(loc[-1], int):  # a tuple that is too short
        where = ".".join(str(x) for x in loc[:-1])
        return f"{where}: too few values (item {loc[-1]} is missing)"
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    if first["type"] not in ("value_error", "missing") and "input" in first:
        msg = f"{msg} (got {repr(first['input'])[:60]})"
    more = len(err.errors()) - 1
    if more:
        msg += f" [+{more} more]"
    return f"{where}: {msg}"


def _check_world(spec: WorldSpec) -> str | None:
    """Cross-field checks; returns 'field: problem' or None."""
    lx, ly, lz = spec.room.size_m
    ox, oy = spec.room.origin_m
    names: set[str] = set()
    for i, g in enumerate(spec.gates):
        if g.name in names:
            return f"gates.{i}.name: duplicate name {g.name!r}"
        names.add(g.name)
        x, y = g.position_m
        if abs(x - ox) > lx / 2 or abs(y - oy) > ly / 2:
            return f"gates.{i}.position_m: {list(g.position_m)} is outside the room"
        bottom = g.centre_height_m - g.opening_m[1] / 2 - g.bar_m
        top = g.centre_height_m + g.opening_m[1] / 2 + g.bar_m
        if bottom < -1e-9:
            return f"gates.{i}.centre_height_m: the frame's bottom would be below the floor ({bottom:.3f} m)"
        if top > lz + 1e-9:
            return f"gates.{i}.centre_height_m: the frame's top ({top:.3f} m) would be above the ceiling ({lz} m)"
        if g.motion is not None:
            problem = _check_motion(g, f"gates.{i}.motion", (ox - lx / 2, ox + lx / 2), (oy - ly / 2, oy + ly / 2), lz)
            if problem:
                return problem
    for i, o in enumerate(spec.objects):
        if o.name in names:
            return f"objects.{i}.name: duplicate name {o.name!r}"
        names.add(o.name)
        want = 3 if o.shape == "box" else 2
        if len(o.size_m) != want:
            what = "[sx, sy, sz]" if o.shape == "box" else "[radius, height]"
            return f"objects.{i}.size_m: a {o.shape} takes {what}, got {list(o.size_m)}"
        x, y, _ = o.position_m
        if abs(x - ox) > lx / 2 or abs(y - oy) > ly / 2:
            return f"objects.{i}.position_m: {list(o.position_m)} is outside the room"
    return None


def _check_motion(g, where: str, xr: tuple[float, float], yr: tuple[float, float], zmax: float) -> str | None:
    """A moving gate stays in the room, within its speed and yaw-rate limits; a loop closes."""
    import math

    from .layout import lowest_point

    from .motion import segment_limits
    from .schema import PathMotion

    m = g.motion
    half = g.opening_m[0] / 2 + g.bar_m  # the frame's half width: it must stay inside too
    above = g.opening_m[1] / 2 + g.bar_m  # the frame's top over the opening's centre
    below = g.centre_height_m - lowest_point(g)  # the lowest point (feet or frame) under it

    def outside(x: float, y: float) -> bool:
        return not (xr[0] + half <= x <= xr[1] - half and yr[0] + half <= y <= yr[1] - half)

    if isinstance(m, PathMotion):
        prev_t, prev = 0.0, (g.position_m[0], g.position_m[1], math.radians(g.yaw_deg), g.centre_height_m)
        for k, w in enumerate(m.waypoints):
            wk = f"{where}.waypoints.{k}"
            if w.t_s <= prev_t:
                return f"{wk}.t_s: {w.t_s:g} s is not after the previous waypoint ({prev_t:g} s)"
            if outside(*w.position_m):
                return f"{wk}.position_m: {list(w.position_m)} puts the gate's frame outside the room"
            z = g.centre_height_m if w.height_m is None else w.height_m
            if z - below < -1e-9 or z + above > zmax + 1e-9:
                return (f"{wk}.height_m: {z:g} m puts the gate's {'feet' if g.legs else 'frame'} below the floor "
                        f"or its top above the ceiling ({zmax:g} m)")
            pose = (w.position_m[0], w.position_m[1], math.radians(w.yaw_deg), z)
            speed, rate = segment_limits(prev, pose, w.t_s - prev_t)
            if speed > m.max_speed_mps + 1e-9:
                return (f"{wk}.t_s: reaching it by {w.t_s:g} s takes a peak speed of {speed:.2f} m/s, over "
                        f"max_speed_mps {m.max_speed_mps:g} (the gate stops at every waypoint: peak = 1.5x mean)")
            if rate > m.max_yaw_rate_dps + 1e-9:
                return (f"{wk}.t_s: reaching it by {w.t_s:g} s takes a peak yaw rate of {rate:.1f} deg/s, over "
                        f"max_yaw_rate_dps {m.max_yaw_rate_dps:g}")
            prev_t, prev = w.t_s, pose
        last = m.waypoints[-1]
        if m.loop and (math.hypot(last.position_m[0] - g.position_m[0], last.position_m[1] - g.position_m[1]) > 1e-6
                       or abs(last.yaw_deg - g.yaw_deg) > 1e-6
                       or (last.height_m is not None and abs(last.height_m - g.centre_height_m) > 1e-6)):
            return (f"{where}.loop: a looping path must end where the gate starts "
                    f"({list(g.position_m)}, yaw {g.yaw_deg:g}); the last waypoint is {list(last.position_m)}, "
                    f"yaw {last.yaw_deg:g}")
        return None
    if g.centre_height_m + m.up_m + above > zmax + 1e-9:
        return f"{where}.up_m: {m.up_m:g} m lifts the gate's top above the ceiling ({zmax:g} m)"
    yaw = math.radians(g.yaw_deg)
    nx, ny = math.cos(yaw), math.sin(yaw)
    for a in (-m.along_m, m.along_m):
        for c in (-m.across_m, m.across_m):
            x, y = g.position_m[0] + a * nx + c * ny, g.position_m[1] + a * ny - c * nx
            if outside(x, y):
                return (f"{where}: along_m {m.along_m:g} / across_m {m.across_m:g} let the gate's frame leave the "
                        f"room (at ({x:.2f}, {y:.2f}))")
    return None


def world_from_dict(data: Any, source: str = "<dict>") -> WorldSpec:
    """Validate a world given as a mapping; raises WorldError."""
    if not isinstance(data, dict):
        raise WorldError(f"world error in {source}: the file must hold a mapping, got {type(data).__name__}")
    try:
        spec = WorldSpec.model_validate(data)
    except ValidationError as err:
        raise WorldError(f"world error in {source}: {_format_error(err)}") from None
    problem = _check_world(spec)
    if problem:
        raise WorldError(f"world error in {source}: {problem}")
    return spec


def available_worlds() -> list[str]:
    return sorted(f.stem for f in WORLDS_DIR.glob("*.yaml"))


def resolve_world_path(name_or_path: str | os.PathLike) -> Path:
    s = str(name_or_path)
    if os.sep not in s and "/" not in s and not s.endswith((".yaml", ".yml")):
        return WORLDS_DIR / f"{s}.yaml"
    return Path(s)


def load_world(name_or_path: str | os.PathLike) -> WorldSpec:
    """Load a world: a bare name means ``gatenav/sitl/worlds/<name>.yaml``."""
    path = resolve_world_path(name_or_path)
    try:
        text = path.read_text()
    except OSError as err:
        hint = ""
        if path.parent == WORLDS_DIR:
            hint = f" (shipped worlds: {', '.join(available_worlds())})"
        raise WorldError(f"world error: cannot read {path}: {err.strerror}{hint}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark else ""
        raise WorldError(f"world error in {path.name}:{where} not valid YAML") from None
    spec = world_from_dict(data, path.name)
    if not spec.name:
        spec = spec.model_copy(update={"name": path.stem})
    return spec
