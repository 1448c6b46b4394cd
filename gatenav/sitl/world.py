"""Worlds: rooms, gates and objects, described in YAML and built in PyBullet.

A world file (``gatenav/sitl/worlds/<name>.yaml``) holds::

    room:
      size_m: [lx, ly, lz]        # inner size; the floor is z = 0
      origin_m: [x, y]            # centre of the floor plan (default [0, 0])
      floor: SURFACE
      walls: SURFACE
      ceiling: SURFACE
    gates:
      - name: gate_a
        position_m: [x, y]        # centre of the opening, on the floor plan
        yaw_deg: 0                # passage direction (see below)
        opening_m: [0.8, 0.8]     # inner opening, width x height
        centre_height_m: 1.0      # height of the opening's centre
        bar_m: 0.05               # bar cross-section (thickness = depth)
        legs: true                # two legs from the frame's bottom corners to the floor
        surface: SURFACE
    objects:
      - name: cabinet
        shape: box                # box | cylinder
        position_m: [x, y, z]     # centre of the shape
        size_m: [sx, sy, sz]      # box; a cylinder takes [radius, height]
        yaw_deg: 0
        surface: SURFACE
    seed: 0                       # texture seed

    SURFACE = {color: [r, g, b] (0..1),
               texture: none|checker|noise|stripes|tiles|bricks|gradient|planks|cells,
               texture_scale_m: size of one pattern feature (checker square, stripe, tile, noise blob,
                                brick height, gradient period, plank width, cell),
               contrast: pattern contrast around its mean (default 1 = the generator's own)}

The families ``bricks``, ``gradient``, ``planks`` and ``cells`` were added
for the randomized gate datasets (``gatenav/perception/offline/datasets``); the
first four families and their cache names are unchanged by them (a
``contrast`` of 1 leaves every texture byte-identical).

Gate convention
---------------
``yaw_deg`` is the gate's *passage direction*: ``GateInfo.normal`` =
(cos yaw, sin yaw, 0). A drone passes the gate "forwards" when it flies along
``normal``; it then approaches from, and sees, the gate's *front*: the half
space ``(p - centre) . normal < 0``. "Left" and "right" are as seen by a
camera in front of the gate looking along ``normal``: right = normal x z.

``GateInfo.inner_corners_world`` is (4, 3): the inner opening's corners on
the frame's mid-plane (through ``centre``), in the fixed order
**TL, BL, BR, TR** as seen from the front (so in that camera's image they are
top-left, bottom-left, bottom-right, top-right). ``outer_corners_world`` is
the same for the frame's outer edge.

Default gate: 0.8 m x 0.8 m inner opening, 0.05 m square bars (outer
0.9 m x 0.9 m), opening centred 1.0 m above the floor (the paper's take-off
and flight height), with legs. A small lab gate; our choice, the paper gives
no dimensions.

Textures are generated procedurally (numpy, deterministic from the world's
``seed`` and the surface's place in the file), tileable, 128 x 128, cached as
PNG in ``$GATENAV_CACHE/textures`` (default ``~/.cache/gatenav/textures``)
and mapped with UVs in metres, so ``texture_scale_m`` is a physical size on
every face whatever its shape.

All bodies are static (mass 0); every PyBullet call names the client.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pybullet as p
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from gatenav.hal.config_base import ConfigError

WORLDS_DIR = Path(__file__).resolve().parent / "worlds"
TEXTURE_PX = 128  # texture images are TEXTURE_PX square: small, for render speed
_TEXTURE_VERSION = 2  # bump when the generators change (cache key)
WALL_THICKNESS_M = 0.1
CYLINDER_SEGMENTS = 24


class WorldError(ConfigError):
    """A world file that cannot be used; the message is one line naming the file and field."""


# --------------------------------------------------------------------------- spec


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _unit_interval(v: tuple[float, float, float]) -> tuple[float, float, float]:
    if any(not 0.0 <= c <= 1.0 for c in v):
        raise ValueError(f"each colour component must be in 0..1, got {list(v)}")
    return v


def _positive(v: tuple[float, ...]) -> tuple[float, ...]:
    if any(not c > 0 for c in v):
        raise ValueError(f"all sizes must be > 0, got {list(v)}")
    return v


class Surface(_M):
    color: tuple[float, float, float] = (0.7, 0.7, 0.7)
    texture: Literal["none", "checker", "noise", "stripes", "tiles", "bricks", "gradient", "planks", "cells"] = "none"
    texture_scale_m: float = Field(0.25, gt=0)
    # luminance contrast about the pattern's mean; 1 keeps the generator's pattern as it is
    contrast: float = Field(1.0, gt=0, le=4)

    _check_color = field_validator("color")(_unit_interval)


class RoomSpec(_M):
    size_m: tuple[float, float, float]
    origin_m: tuple[float, float] = (0.0, 0.0)
    floor: Surface = Surface(color=(0.45, 0.45, 0.45), texture="noise", texture_scale_m=0.1)
    walls: Surface = Surface(color=(0.8, 0.8, 0.78))
    ceiling: Surface = Surface(color=(0.9, 0.9, 0.9))

    _check_size = field_validator("size_m")(_positive)


class GateSpec(_M):
    name: str = Field(min_length=1)
    position_m: tuple[float, float]
    yaw_deg: float = 0.0
    opening_m: tuple[float, float] = (0.8, 0.8)
    centre_height_m: float = Field(1.0, gt=0)
    bar_m: float = Field(0.05, gt=0)
    legs: bool = True
    surface: Surface = Surface(color=(1.0, 0.75, 0.1))

    _check_opening = field_validator("opening_m")(_positive)


class ObjectSpec(_M):
    name: str = Field(min_length=1)
    shape: Literal["box", "cylinder"]
    position_m: tuple[float, float, float]
    size_m: tuple[float, ...]
    yaw_deg: float = 0.0
    surface: Surface = Surface(color=(0.5, 0.4, 0.3))

    _check_size = field_validator("size_m")(_positive)


class WorldSpec(_M):
    name: str = ""
    description: str = ""
    seed: int = 0
    room: RoomSpec
    gates: tuple[GateSpec, ...] = ()
    objects: tuple[ObjectSpec, ...] = ()

    def gate(self, name: str) -> GateSpec:
        for g in self.gates:
            if g.name == name:
                return g
        raise KeyError(name)


# --------------------------------------------------------------------------- loading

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


# --------------------------------------------------------------------------- textures


def texture_cache_dir() -> Path:
    base = os.environ.get("GATENAV_CACHE")
    candidates = [Path(base) / "textures"] if base else []
    candidates += [Path.home() / ".cache" / "gatenav" / "textures", Path(tempfile.gettempdir()) / "gatenav-textures"]
    for d in candidates:
        try:
            d.mkdir(parents=True, exist_ok=True)
            if os.access(d, os.W_OK):
                return d
        except OSError:
            continue
    raise WorldError("world error: no writable directory for textures (set GATENAV_CACHE)")


def _texture_periods(kind: str) -> int:
    """How many pattern features one texture image holds along each side."""
    return {"checker": 4, "stripes": 8, "tiles": 4, "noise": 8, "bricks": 8, "gradient": 1, "planks": 8, "cells": 4}[kind]


def texture_tile_m(surface: Surface) -> float:
    """Side of the square patch of surface that one texture image covers, in metres."""
    return surface.texture_scale_m * _texture_periods(surface.texture)


def _periodic_noise(rng: np.random.Generator, n: int, cycles_lo: float, cycles_hi: float) -> np.ndarray:
    """Tileable band-limited noise in [0, 1] (1/f amplitude, FFT-filtered white noise)."""
    white = rng.standard_normal((n, n))
    k = np.fft.fftfreq(n) * n
    kk = np.hypot(k[:, None], k[None, :])
    filt = np.where((kk >= cycles_lo) & (kk <= cycles_hi), 1.0 / np.maximum(kk, 1.0), 0.0)
    img = np.real(np.fft.ifft2(np.fft.fft2(white) * filt))
    lo, hi = np.percentile(img, [1, 99])
    return np.clip((img - lo) / max(hi - lo, 1e-12), 0.0, 1.0)


def make_texture(surface: Surface, key: str, seed: int = 0, px: int = TEXTURE_PX) -> np.ndarray:
    """The (px, px, 3) uint8 tileable texture of a surface; deterministic in (surface, key, seed)."""
    kind = surface.texture
    rng = np.random.default_rng([seed & 0xFFFFFFFF, zlib.crc32(key.encode())])
    n = px
    periods = _texture_periods(kind)
    cell = n // periods
    yy, xx = np.mgrid[0:n, 0:n]
    if kind == "checker":
        lum = np.where(((xx // cell) + (yy // cell)) % 2 == 0, 1.0, 0.45)
        lum = lum * (0.94 + 0.06 * _periodic_noise(rng, n, 4, n / 4))
    elif kind == "stripes":
        lum = np.where((xx // cell) % 2 == 0, 1.0, 0.5)
        lum = lum * (0.94 + 0.06 * _periodic_noise(rng, n, 4, n / 4))
    elif kind == "tiles":
        shade = rng.uniform(0.75, 1.0, size=(periods, periods))
        lum = shade[yy // cell, xx // cell]
        grout = max(1, cell // 16)
        edge = ((xx % cell) < grout) | ((yy % cell) < grout)
        lum = np.where(edge, 0.35, lum * (0.95 + 0.05 * _periodic_noise(rng, n, 4, n / 4)))
    elif kind == "noise":
        coarse = _periodic_noise(rng, n, 1, periods * 1.5)
        fine = _periodic_noise(rng, n, periods, n / 3)
        lum = 0.6 + 0.3 * coarse + 0.1 * fine
    elif kind == "bricks":
        # running bond: rows of bricks twice as long as high, every other row shifted by half a brick
        row = yy // cell
        shift = np.where(row % 2 == 1, cell, 0)
        col = ((xx + shift) % n) // (2 * cell)
        shade = rng.uniform(0.7, 1.0, size=(periods, periods // 2))
        lum = shade[row, col]
        mortar = max(1, cell // 8)
        edge = ((yy % cell) < mortar) | (((xx + shift) % (2 * cell)) < mortar)
        lum = np.where(edge, 0.55, lum * (0.92 + 0.08 * _periodic_noise(rng, n, 8, n / 3)))
    elif kind == "gradient":
        # one smooth light-to-dark ramp per tile, mirrored so it tiles (a triangle wave), random direction
        a = rng.uniform(0.0, 2.0 * math.pi)
        kx, ky = (int(round(math.cos(a) * 2)), int(round(math.sin(a) * 2))) if rng.random() < 0.5 else (1, 0)
        if kx == 0 and ky == 0:
            kx = 1
        phase = (kx * xx + ky * yy) / n  # an integer number of periods across the tile: tileable
        tri = 1.0 - 2.0 * np.abs(phase % 1.0 - 0.5)
        lum = 0.45 + 0.55 * tri
        lum = lum * (0.97 + 0.03 * _periodic_noise(rng, n, 4, n / 4))
    elif kind == "planks":
        # floorboards: long vertical strips of random shade with wood-like streaks along them
        strip = xx // cell
        shade = rng.uniform(0.6, 1.0, size=periods)
        streak = _periodic_noise(rng, n, 2, n / 3)
        streak = 0.5 * (streak + np.roll(streak, n // 2, axis=0))  # smear along the board
        lum = shade[strip] * (0.85 + 0.15 * streak)
        lum = np.where((xx % cell) < max(1, cell // 12), 0.3, lum)
        # board ends, staggered per strip
        ends = rng.integers(0, n, size=periods)
        lum = np.where(((yy - ends[strip]) % n) < max(1, cell // 12), 0.3, lum)
    elif kind == "cells":
        # Voronoi cells of random shade (periodic distance, so it tiles), dark borders
        k = periods * periods
        seeds = rng.uniform(0, n, size=(k, 2))
        shade = rng.uniform(0.55, 1.0, size=k)
        d = np.full((n, n), np.inf)
        d2 = np.full((n, n), np.inf)
        owner = np.zeros((n, n), dtype=int)
        for i, (sx, sy) in enumerate(seeds):
            dx = np.abs(xx - sx)
            dy = np.abs(yy - sy)
            dist = np.hypot(np.minimum(dx, n - dx), np.minimum(dy, n - dy))
            closer = dist < d
            d2 = np.where(closer, d, np.minimum(d2, dist))
            owner = np.where(closer, i, owner)
            d = np.where(closer, dist, d)
        lum = np.where(d2 - d < 1.5, 0.3, shade[owner])
    else:
        raise ValueError(f"no texture for {kind!r}")
    if surface.contrast != 1.0:
        mean = float(lum.mean())
        lum = mean + surface.contrast * (lum - mean)
    rgb = np.clip(lum[..., None] * np.asarray(surface.color)[None, None, :], 0.0, 1.0)
    return np.round(rgb * 255).astype(np.uint8)


def texture_file(surface: Surface, key: str, seed: int = 0, px: int = TEXTURE_PX) -> Path:
    """Generate (or reuse from the cache) the PNG of a surface's texture."""
    from PIL import Image

    parts = (_TEXTURE_VERSION, surface.texture, tuple(surface.color), key, seed, px)
    if surface.contrast != 1.0:  # only then: the names of the original textures stay as they were
        parts = parts + (float(surface.contrast),)
    ident = repr(parts).encode()
    digest = hashlib.sha1(ident).hexdigest()[:16]
    path = texture_cache_dir() / f"{surface.texture}_{digest}.png"
    if not path.exists():
        img = make_texture(surface, key, seed, px)
        fd, tmp = tempfile.mkstemp(suffix=".png", dir=path.parent)
        os.close(fd)
        try:
            Image.fromarray(img).save(tmp)
            os.replace(tmp, path)  # atomic: a render worker may build the same world at once
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return path


# --------------------------------------------------------------------------- meshes

ROOM_TILE_M = 1.0


def _box_mesh(half: np.ndarray, tile_m: float, origin: np.ndarray, only_face: tuple[int, float] | None = None):
    """Vertices/indices/uvs/normals of a box with UVs in metres / tile_m.

    ``only_face = (axis, sign)`` keeps the one face whose normal is
    ``sign`` along ``axis``: a room's walls are only ever seen from inside,
    and TinyRenderer's cost is dominated by big triangles it rasterises
    for nothing (4 wall boxes took ~3.8 of ~6 ms per 160x160 frame).

    ``origin`` (world position of the box centre, in the box's axes) offsets
    the UVs so neighbouring boxes' patterns run on continuously.
    """
    verts, uvs, normals, idx = [], [], [], []
    for axis in range(3):
        for sign in (1.0, -1.0):
            if only_face is not None and (axis, sign) != only_face:
                continue
            a, b = [i for i in range(3) if i != axis]
            # ordered so (ea x eb) points along +axis*sign: counter-clockwise seen from outside
            ea = np.zeros(3)
            eb = np.zeros(3)
            ea[a] = 1.0
            eb[b] = 1.0
            if np.dot(np.cross(ea, eb), np.eye(3)[axis] * sign) < 0:
                ea, eb = eb, ea
            n = np.zeros(3)
            n[axis] = sign
            centre = n * half
            ha = half[int(np.argmax(np.abs(ea)))]
            hb = half[int(np.argmax(np.abs(eb)))]
            # a room face is cut into ~1 m tiles: TinyRenderer is faster on many small
            # triangles than on a few that reach behind the camera (~0.4 ms per wall)
            na = max(1, math.ceil(2 * ha / ROOM_TILE_M)) if only_face is not None else 1
            nb = max(1, math.ceil(2 * hb / ROOM_TILE_M)) if only_face is not None else 1
            for ia in range(na):
                for ib in range(nb):
                    base = len(verts)
                    for ka, kb in ((0, 0), (1, 0), (1, 1), (0, 1)):
                        sa = -1.0 + 2.0 * (ia + ka) / na
                        sb = -1.0 + 2.0 * (ib + kb) / nb
                        v = centre + sa * ha * ea + sb * hb * eb
                        verts.append(v.tolist())
                        w = v + origin
                        uvs.append([float(np.dot(w, ea)) / tile_m, float(np.dot(w, eb)) / tile_m])
                        normals.append(n.tolist())
                    idx += [base, base + 1, base + 2, base, base + 2, base + 3]
    return verts, idx, uvs, normals


def _cylinder_mesh(radius: float, height: float, tile_m: float, segments: int = CYLINDER_SEGMENTS):
    verts, uvs, normals, idx = [], [], [], []
    h2 = height / 2
    for i in range(segments + 1):  # side; the seam column is duplicated for its UVs
        a = 2 * math.pi * i / segments
        c, s = math.cos(a), math.sin(a)
        for z in (-h2, h2):
            verts.append([radius * c, radius * s, z])
            uvs.append([radius * a / tile_m, (z + h2) / tile_m])
            normals.append([c, s, 0.0])
    for i in range(segments):
        b0, b1 = 2 * i, 2 * (i + 1)
        idx += [b0, b1, b1 + 1, b0, b1 + 1, b0 + 1]
    for z, nz in ((h2, 1.0), (-h2, -1.0)):  # caps
        centre = len(verts)
        verts.append([0.0, 0.0, z])
        uvs.append([0.0, 0.0])
        normals.append([0.0, 0.0, nz])
        for i in range(segments):
            a = 2 * math.pi * i / segments
            verts.append([radius * math.cos(a), radius * math.sin(a), z])
            uvs.append([radius * math.cos(a) / tile_m, radius * math.sin(a) / tile_m])
            normals.append([0.0, 0.0, nz])
        for i in range(segments):
            j0 = centre + 1 + i
            j1 = centre + 1 + (i + 1) % segments
            idx += [centre, j0, j1] if nz > 0 else [centre, j1, j0]
    return verts, idx, uvs, normals


# --------------------------------------------------------------------------- built world


@dataclass(frozen=True, eq=False)
class GateInfo:
    """A gate as built. See the module docstring for the conventions."""

    name: str
    centre: np.ndarray  # (3,) centre of the opening, on the frame's mid-plane
    normal: np.ndarray  # (3,) unit passage direction; the front is on the -normal side
    opening: tuple[float, float]  # inner (width, height), m
    bar_m: float
    inner_corners_world: np.ndarray  # (4, 3) TL, BL, BR, TR seen from the front
    outer_corners_world: np.ndarray  # (4, 3) same order, outer edge of the frame
    body_ids: tuple[int, ...] = ()

    @property
    def right(self) -> np.ndarray:
        """Unit vector to the right as seen from the front (normal x z)."""
        return np.cross(self.normal, [0.0, 0.0, 1.0])

    def seen_from_front(self, viewpoint) -> bool:
        """True if ``viewpoint`` (3,) is on the gate's front side."""
        return float(np.dot(np.asarray(viewpoint, dtype=float) - self.centre, self.normal)) < 0.0

    def corners_seen_from(self, viewpoint, outer: bool = False) -> np.ndarray:
        """(4, 3) corners in TL, BL, BR, TR order as a viewer at ``viewpoint`` sees them.

        From the front this is ``inner_corners_world``; from the back, left
        and right swap (TR, BR, BL, TL of the front order), so the order is
        always the one in that viewer's (upright) image.
        """
        corners = self.outer_corners_world if outer else self.inner_corners_world
        if self.seen_from_front(viewpoint):
            return corners.copy()
        return corners[[3, 2, 1, 0]].copy()


@dataclass
class BuiltWorld:
    client: int
    spec: WorldSpec
    room_size: tuple[float, float, float]
    room_min: np.ndarray  # (3,) inner corner (x, y, 0)
    room_max: np.ndarray  # (3,) inner corner (x, y, lz)
    floor_textured: bool
    body_kinds: dict[int, str] = field(default_factory=dict)  # floor|wall|ceiling|gate|object
    body_names: dict[int, str] = field(default_factory=dict)
    gates: list[GateInfo] = field(default_factory=list)

    def gate(self, name: str) -> GateInfo:
        for g in self.gates:
            if g.name == name:
                return g
        raise KeyError(name)


def _frozen(a) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


# Crazyflie 2.1: 92 mm motor to motor across the diagonal, props 45 mm (bitcraze datasheet); with
# a hand's placement error on top, 0.1 m from the centre is what a start must keep clear
START_CLEARANCE_M = 0.1


def start_blocked_by(spec: WorldSpec, x: float, y: float, clearance: float = START_CLEARANCE_M) -> str | None:
    """Why the drone cannot take off from (x, y) in this world (None: it can): outside the room, or
    on the footprint of an object or of a gate's frame (taking off under a gate meets its bottom bar)."""
    r = spec.room
    lx, ly, _ = r.size_m
    ox, oy = r.origin_m
    if not (ox - lx / 2 + clearance <= x <= ox + lx / 2 - clearance and oy - ly / 2 + clearance <= y <= oy + ly / 2 - clearance):
        return (f"outside the room (x {ox - lx / 2:g}..{ox + lx / 2:g}, y {oy - ly / 2:g}..{oy + ly / 2:g} m, "
                f"{clearance:g} m from the walls)")

    def local(cx: float, cy: float, yaw_deg: float) -> tuple[float, float]:
        a = math.radians(yaw_deg)
        dx, dy = x - cx, y - cy
        return math.cos(a) * dx + math.sin(a) * dy, -math.sin(a) * dx + math.cos(a) * dy

    for o in spec.objects:
        u, v = local(o.position_m[0], o.position_m[1], o.yaw_deg)
        if o.shape == "box":
            inside = abs(u) <= o.size_m[0] / 2 + clearance and abs(v) <= o.size_m[1] / 2 + clearance
        else:
            inside = math.hypot(u, v) <= o.size_m[0] + clearance  # size_m: (radius, height)
        if inside:
            return f"on object {o.name!r}"
    for g in spec.gates:
        u, v = local(g.position_m[0], g.position_m[1], g.yaw_deg)  # u: along the passage, v: across
        if abs(u) <= g.bar_m / 2 + clearance and abs(v) <= g.opening_m[0] / 2 + g.bar_m + clearance:
            return f"under gate {g.name!r}"
    return None


def gate_geometry(g: GateSpec) -> GateInfo:
    """Corners and axes of a gate from its spec (no PyBullet needed)."""
    yaw = math.radians(g.yaw_deg)
    n = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(n, up)
    c = np.array([g.position_m[0], g.position_m[1], g.centre_height_m])
    w, h = g.opening_m
    b = g.bar_m

    def corners(hw: float, hh: float) -> np.ndarray:
        return np.array([c - hw * right + hh * up, c - hw * right - hh * up, c + hw * right - hh * up, c + hw * right + hh * up])

    return GateInfo(
        name=g.name,
        centre=_frozen(c),
        normal=_frozen(n),
        opening=(float(w), float(h)),
        bar_m=float(b),
        inner_corners_world=_frozen(corners(w / 2, h / 2)),
        outer_corners_world=_frozen(corners(w / 2 + b, h / 2 + b)),
    )


class _Builder:
    def __init__(self, client: int, spec: WorldSpec):
        self.client = client
        self.spec = spec
        self.textures: dict[Path, int] = {}
        self.kinds: dict[int, str] = {}
        self.names: dict[int, str] = {}

    def _texture_id(self, surface: Surface, key: str) -> int:
        path = texture_file(surface, key, self.spec.seed)
        if path not in self.textures:
            tid = p.loadTexture(str(path), physicsClientId=self.client)
            if tid < 0:
                raise WorldError(f"world error: pybullet could not load texture {path}")
            self.textures[path] = tid
        return self.textures[path]

    def _body(self, kind: str, name: str, vis: int, col: int, pos, yaw: float = 0.0) -> int:
        quat = p.getQuaternionFromEuler([0.0, 0.0, yaw])
        body = p.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=col,
            baseVisualShapeIndex=vis,
            basePosition=list(map(float, pos)),
            baseOrientation=quat,
            physicsClientId=self.client,
        )
        self.kinds[body] = kind
        self.names[body] = name
        return body

    def box(self, kind: str, name: str, surface: Surface, key: str, centre, half, yaw: float = 0.0,
            only_face: tuple[int, float] | None = None) -> int:
        c = self.client
        half = np.asarray(half, dtype=float)
        centre = np.asarray(centre, dtype=float)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half.tolist(), physicsClientId=c)
        if surface.texture == "none" and only_face is None:
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half.tolist(), rgbaColor=[*surface.color, 1.0], physicsClientId=c)
            return self._body(kind, name, vis, col, centre, yaw)
        cy, sy = math.cos(yaw), math.sin(yaw)
        local_origin = np.array([cy * centre[0] + sy * centre[1], -sy * centre[0] + cy * centre[1], centre[2]])
        tile = texture_tile_m(surface) if surface.texture != "none" else 1.0
        v, i, uv, nr = _box_mesh(half, tile, local_origin, only_face)
        rgba = [1, 1, 1, 1] if surface.texture != "none" else [*surface.color, 1.0]
        vis = p.createVisualShape(p.GEOM_MESH, vertices=v, indices=i, uvs=uv, normals=nr, rgbaColor=rgba, physicsClientId=c)
        body = self._body(kind, name, vis, col, centre, yaw)
        if surface.texture != "none":
            p.changeVisualShape(body, -1, textureUniqueId=self._texture_id(surface, key), physicsClientId=c)
        return body

    def cylinder(self, kind: str, name: str, surface: Surface, key: str, centre, radius: float, height: float, yaw: float) -> int:
        c = self.client
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=radius, height=height, physicsClientId=c)
        if surface.texture == "none":
            vis = p.createVisualShape(
                p.GEOM_CYLINDER, radius=radius, length=height, rgbaColor=[*surface.color, 1.0], physicsClientId=c
            )
            return self._body(kind, name, vis, col, centre, yaw)
        v, i, uv, nr = _cylinder_mesh(radius, height, texture_tile_m(surface))
        vis = p.createVisualShape(
            p.GEOM_MESH, vertices=v, indices=i, uvs=uv, normals=nr, rgbaColor=[1, 1, 1, 1], physicsClientId=c
        )
        body = self._body(kind, name, vis, col, centre, yaw)
        p.changeVisualShape(body, -1, textureUniqueId=self._texture_id(surface, key), physicsClientId=c)
        return body


def build_world(client: int, spec: WorldSpec) -> BuiltWorld:
    """Create the world's static bodies in PyBullet client ``client``.

    Bodies are created in a fixed order (floor, walls +x -x +y -y, ceiling,
    gates, objects), so two clients built from the same spec have the same
    body ids and render the same images.
    """
    b = _Builder(client, spec)
    room = spec.room
    lx, ly, lz = room.size_m
    ox, oy = room.origin_m
    t = WALL_THICKNESS_M
    # floor: top face at z = 0, under the walls too
    b.box("floor", "floor", room.floor, "floor", [ox, oy, -t / 2], [lx / 2 + t, ly / 2 + t, t / 2], only_face=(2, 1.0))
    # walls: inner faces on the room's boundary, full height
    # (the last item: the inner face, the only one drawn)
    walls = [
        ("wall_px", [ox + lx / 2 + t / 2, oy, lz / 2], [t / 2, ly / 2 + t, lz / 2], (0, -1.0)),
        ("wall_nx", [ox - lx / 2 - t / 2, oy, lz / 2], [t / 2, ly / 2 + t, lz / 2], (0, 1.0)),
        ("wall_py", [ox, oy + ly / 2 + t / 2, lz / 2], [lx / 2, t / 2, lz / 2], (1, -1.0)),
        ("wall_ny", [ox, oy - ly / 2 - t / 2, lz / 2], [lx / 2, t / 2, lz / 2], (1, 1.0)),
    ]
    for name, centre, half, face in walls:
        b.box("wall", name, room.walls, "walls", centre, half, only_face=face)
    b.box("ceiling", "ceiling", room.ceiling, "ceiling", [ox, oy, lz + t / 2], [lx / 2 + t, ly / 2 + t, t / 2],
          only_face=(2, -1.0))

    gates: list[GateInfo] = []
    for gi, g in enumerate(spec.gates):
        info = gate_geometry(g)
        yaw = math.radians(g.yaw_deg)
        right, c = info.right, info.centre
        up = np.array([0.0, 0.0, 1.0])
        w, h = g.opening_m
        bar = g.bar_m
        key = f"gates.{gi}"
        # box local axes: x = normal (depth), y = left (= -right), z = up
        parts = [
            ("top", c + (h / 2 + bar / 2) * up, [bar / 2, w / 2 + bar, bar / 2]),
            ("bottom", c - (h / 2 + bar / 2) * up, [bar / 2, w / 2 + bar, bar / 2]),
            ("left", c - (w / 2 + bar / 2) * right, [bar / 2, bar / 2, h / 2]),
            ("right", c + (w / 2 + bar / 2) * right, [bar / 2, bar / 2, h / 2]),
        ]
        frame_bottom = c[2] - h / 2 - bar
        if g.legs and frame_bottom > 1e-6:
            for side, sgn in (("leg_left", -1.0), ("leg_right", 1.0)):
                foot = c + sgn * (w / 2 + bar / 2) * right
                parts.append((side, np.array([foot[0], foot[1], frame_bottom / 2]), [bar / 2, bar / 2, frame_bottom / 2]))
        ids = tuple(b.box("gate", f"{g.name}.{part}", g.surface, key, centre, half, yaw) for part, centre, half in parts)
        gates.append(
            GateInfo(
                name=info.name,
                centre=info.centre,
                normal=info.normal,
                opening=info.opening,
                bar_m=info.bar_m,
                inner_corners_world=info.inner_corners_world,
                outer_corners_world=info.outer_corners_world,
                body_ids=ids,
            )
        )

    for oi, o in enumerate(spec.objects):
        key = f"objects.{oi}"
        yaw = math.radians(o.yaw_deg)
        if o.shape == "box":
            b.box("object", o.name, o.surface, key, o.position_m, np.asarray(o.size_m) / 2, yaw)
        else:
            r, hgt = o.size_m
            b.cylinder("object", o.name, o.surface, key, o.position_m, r, hgt, yaw)

    return BuiltWorld(
        client=client,
        spec=spec,
        room_size=(float(lx), float(ly), float(lz)),
        room_min=_frozen([ox - lx / 2, oy - ly / 2, 0.0]),
        room_max=_frozen([ox + lx / 2, oy + ly / 2, lz]),
        floor_textured=room.floor.texture != "none",
        body_kinds=b.kinds,
        body_names=b.names,
        gates=gates,
    )
