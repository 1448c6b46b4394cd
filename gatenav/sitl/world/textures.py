"""Procedural surface textures: tileable numpy patterns, cached as PNG (no PyBullet).

Textures are generated procedurally (numpy, deterministic from the world's
``seed`` and the surface's place in the file), tileable, 128 x 128, cached as
PNG in ``$GATENAV_CACHE/textures`` (default ``~/.cache/gatenav/textures``)
and mapped with UVs in metres, so ``texture_scale_m`` is a physical size on
every face whatever its shape.

``texture_tile_m`` is the patch of surface one texture image covers, which the meshes' UVs use.

The families ``dots``, ``waves``, ``veins`` and ``grid`` were added for the
``synthetic_wide`` dataset domain (``gatenav/perception/offline/datasets/domains.py``).
They are built only from integer-period components (periodic distances, whole
cycles per tile, FFT noise), so they tile like the others. New family names get
new cache names, so ``_TEXTURE_VERSION`` did not change and no existing texture
moved by a byte.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
import zlib
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .schema import Surface, WorldError

TEXTURE_PX = 128  # texture images are TEXTURE_PX square: small, for render speed
_TEXTURE_VERSION = 2  # bump when the generators change (cache key)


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
    return {"checker": 4, "stripes": 8, "tiles": 4, "noise": 8, "bricks": 8, "gradient": 1, "planks": 8, "cells": 4,
            "dots": 4, "waves": 8, "veins": 2, "grid": 8}[kind]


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
    elif kind == "dots":
        # random discs on a light ground, about one per cell; distances wrap around the tile, so discs
        # cut by an edge continue on the other side (our choice: radii 0.15..0.45 of a cell, shades 0.3..0.7)
        k = periods * periods
        centres = rng.uniform(0, n, size=(k, 2))
        radii = rng.uniform(0.15, 0.45, size=k) * cell
        shade = rng.uniform(0.3, 0.7, size=k)
        lum = np.full((n, n), 1.0)
        for (sx, sy), r, g in zip(centres, radii, shade):
            # only the disc's bounding window, its indices wrapped around the tile (not a full-image pass per disc)
            reach = int(math.ceil(r)) + 1
            rows = np.arange(int(sy) - reach, int(sy) + reach + 1)
            cols = np.arange(int(sx) - reach, int(sx) + reach + 1)
            inside = np.hypot(rows[:, None] - sy, cols[None, :] - sx) <= r
            win = np.ix_(rows % n, cols % n)
            lum[win] = np.where(inside, g, lum[win])
        lum = lum * (0.95 + 0.05 * _periodic_noise(rng, n, 4, n / 4))
    elif kind == "waves":
        # sinusoidal bands at a random orientation, bent by low-frequency noise so the orientation drifts
        # across the tile; the wave vector is a whole number of cycles per tile in x and y (tileable)
        a = rng.uniform(0.0, math.pi)
        kx, ky = int(round(periods * math.cos(a))), int(round(periods * math.sin(a)))
        if kx == 0 and ky == 0:
            kx = periods
        bend = _periodic_noise(rng, n, 1, 3)
        phase = 2.0 * math.pi * (kx * xx + ky * yy) / n + rng.uniform(1.0, 3.0) * 2.0 * math.pi * bend
        lum = 0.5 + 0.5 * (0.5 + 0.5 * np.sin(phase))
    elif kind == "veins":
        # marble: turbulence (summed |noise - 1/2| over octaves) distorting a whole-cycle sine; thin dark veins
        turb = np.zeros((n, n))
        for octave in range(4):
            f = 2 ** octave
            turb += np.abs(_periodic_noise(rng, n, f, 2 * f + 1) - 0.5) / f
        a = rng.uniform(0.0, math.pi)
        kx, ky = int(round(periods * math.cos(a))), int(round(periods * math.sin(a)))
        if kx == 0 and ky == 0:
            kx = periods
        # |sin| of a half-cycle phase: one vein per feature, and |sin(t + pi m)| = |sin t| keeps it tileable
        band = np.abs(np.sin(math.pi * (kx * xx + ky * yy) / n + 3.0 * turb))
        lum = 1.0 - 0.6 * (1.0 - band) ** 6  # near 1 off the veins, down to 0.4 on them
    elif kind == "grid":
        # graph paper: thin minor lines every cell, bolder major lines every 4 cells, at a random offset
        # (whole pixels, so still tileable) on a faintly mottled ground
        ox, oy = (int(v) for v in rng.integers(0, n, size=2))
        gx, gy = (xx + ox) % n, (yy + oy) % n
        minor = ((gx % cell) == 0) | ((gy % cell) == 0)
        major = ((gx % (4 * cell)) < 2) | ((gy % (4 * cell)) < 2)
        lum = 0.92 + 0.08 * _periodic_noise(rng, n, 2, n / 4)
        lum = np.where(minor, 0.62, lum)
        lum = np.where(major, 0.3, lum)
    else:
        raise ValueError(f"no texture for {kind!r}")
    if surface.contrast != 1.0:
        mean = float(lum.mean())
        lum = mean + surface.contrast * (lum - mean)
    rgb = np.clip(lum[..., None] * np.asarray(surface.color)[None, None, :], 0.0, 1.0)
    return np.round(rgb * 255).astype(np.uint8)


def texture_name(surface: Surface, key: str, seed: int, px: int) -> str:
    """The cache name of a surface's texture: equal names, equal pixels."""
    parts = (_TEXTURE_VERSION, surface.texture, tuple(surface.color), key, seed, px)
    if surface.contrast != 1.0:  # only then: the names of the original textures stay as they were
        parts = parts + (float(surface.contrast),)
    return f"{surface.texture}_{hashlib.sha1(repr(parts).encode()).hexdigest()[:16]}"


def _cached_path(surface: Surface, key: str, seed: int, px: int) -> Path:
    return texture_cache_dir() / f"{texture_name(surface, key, seed, px)}.png"


def _write_png(path: Path, img: np.ndarray) -> None:
    from PIL import Image

    fd, tmp = tempfile.mkstemp(suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        Image.fromarray(img).save(tmp)
        os.replace(tmp, path)  # atomic: a render worker may build the same world at once
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def texture_file(surface: Surface, key: str, seed: int = 0, px: int = TEXTURE_PX) -> Path:
    """Generate (or reuse from the cache) the PNG of a surface's texture."""
    path = _cached_path(surface, key, seed, px)
    if not path.exists():
        _write_png(path, make_texture(surface, key, seed, px))
    return path


_files_for_pixels = [True]  # texture_pixels writes the PNG it generates (textures_in_memory: not)


@contextmanager
def textures_in_memory():
    """Inside, ``texture_pixels`` generates what is not cached without writing its PNG: for scenes drawn once
    and never again (the dataset generator's random rooms), where encoding it cost more than generating it."""
    _files_for_pixels.append(False)
    try:
        yield
    finally:
        _files_for_pixels.pop()


def texture_pixels(surface: Surface, key: str, seed: int = 0, px: int = TEXTURE_PX) -> np.ndarray:
    """The (px, px, 3) uint8 pixels of a surface's texture (``texture_name`` says which): those of
    ``texture_file``'s PNG (lossless), read from the cache where it is there, else generated (and, outside
    ``textures_in_memory``, cached for the next process). For renderers that take pixels, not files."""
    from PIL import Image

    path = _cached_path(surface, key, seed, px)
    if path.exists():
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"), dtype=np.uint8)
    img = make_texture(surface, key, seed, px)
    if _files_for_pixels[-1]:
        _write_png(path, img)  # generated once: the pixels are returned, not read back from the file
    return img
