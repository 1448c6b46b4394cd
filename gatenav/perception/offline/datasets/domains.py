"""The dataset domains as scene specs: randomized synthetic rooms (two widths), the lab, an unseen room.

The paper pretrains on ~600k Webots images, fine-tunes on ~70k lab images, tests
on ~20k lab images and flies in a room it never saw. We mirror that:

* **synthetic** (pretraining): every scene a new random room (6..11 x 5..9 x
  2.6..3.6 m) with walls, floor and ceiling drawn from the texture families
  ``none, checker, noise, stripes, tiles, bricks, gradient`` at random scale,
  contrast, brightness and a slight tint; one target gate of the project's gate
  model (0.8 m opening, 5 cm bars, legs in 85 % of scenes) at a random place
  and heading, bar brightness 0.35..1 with a random tint and finish (plain,
  noise or stripes); 0..6 distractors (boxes, short cylinders, thin poles, and
  with p = 0.3 a second gate at least 2.5 m away); one directional light with
  elevation 35..85 deg, any azimuth, ambient 0.45..0.85, diffuse 0.15..0.55,
  specular 0..0.3; shadows on in half the scenes.
* **synthetic_wide** (pretraining for rooms never seen): the synthetic room
  widened; what is not listed here is drawn as in ``synthetic``. ``synthetic``
  itself is unchanged (its own function, its own draws: old recipes reproduce).

  - light: elevation 12..85 deg, any azimuth, ambient 0.25..0.9, diffuse
    0.1..0.85, specular 0..0.4 (ranges from the issue); shadows in half the
    scenes.
  - contrast polarity: in 35 % of scenes (the issue's share) the gate is darker
    than its room: bar grey 0.03..0.3, walls and floor grey 0.55..0.95
    (ranges from the issue); otherwise bars 0.35..1 and the room as synthetic.
    The far gate, if any, takes the target's polarity.
  - surfaces: the synthetic families plus ``dots``, ``waves``, ``veins`` and
    ``grid`` (``gatenav/sitl/world/textures.py``) on walls and floor; the
    ceiling adds ``dots`` and ``grid``; distractors and posters draw from
    ``WIDE_OBJECT_FAMILIES`` (our choice). Never ``planks`` or ``cells``.
  - clutter: 0..12 distractors (our choice of mix: boxes 0.26, short cylinders
    0.16, thin poles 0.14, wall posters/panels 0.2, gate-like frames 0.16, door
    frames 0.08). A poster is a 2 cm panel 0.3..1.5 x 0.3..1.2 m flat on a wall,
    0.4..2.2 m up (clipped to the room), textured. A gate-like frame is four
    bars (3..8 cm) round an opening 0.4..1.5 m wide and high whose longer side
    is at least 1.2 x the shorter (the gate is 1:1; the issue asks for aspect
    outside 1 +- 0.15), on legs in 70 % of them, else hanging, at a random
    heading. A door frame is three bars: two posts from the floor and a
    lintel, 0.6..1.2 m wide, 1.6..2.2 m high (clipped below the ceiling).
    Distractors are objects, not gates: never labelled. Every one keeps its
    centre 0.9 m from the target gate and the others (frames and doors: 0.9 m
    plus half their width, so no bar comes nearer); the second gate (p = 0.3,
    >= 2.5 m away) as in synthetic.
  - held out: what ``unseen`` holds out, except the light (``HELD_OUT``).

* **lab** (fine-tuning and testing): the SITL's ``two_gates`` world exactly as
  the missions fly it (its textures, its objects, the SITL's default light, no
  shadows), targets ``gate_a`` and ``gate_b``, and the camera model's vignetting
  and read noise applied (it stands in for the real lab images).
* **unseen** (testing only): one fixed hall, 12 x 7 x 4.5 m, built so that none
  of these appear in synthetic or lab data (``HELD_OUT``): the texture families
  ``planks`` (floor) and ``cells`` (walls, ceiling); a room taller than any
  synthetic one; floor-to-ceiling columns (r = 0.25 m) and a row of low benches;
  a low, raking light (elevation 18 deg) with ambient 0.35 and diffuse 0.75,
  outside the synthetic ranges, and shadows on (inside synthetic_wide's
  ranges: for that domain the light is not held out). The gate is the lab's gate (the
  same physical gate is carried to the new room), and the camera model's
  vignetting and noise are applied as in the lab.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gatenav.sitl.camera import DEFAULT_LIGHTING, Lighting
from gatenav.sitl.world import WorldError, WorldSpec, load_world, world_from_dict

from .spec import DatasetError

SYNTH_ROOM_FAMILIES = ("none", "checker", "noise", "stripes", "tiles", "bricks", "gradient")
SYNTH_CEILING_FAMILIES = ("none", "noise", "tiles", "gradient")
SYNTH_GATE_FINISHES = ("none", "noise", "stripes")
UNSEEN_FAMILIES = ("planks", "cells")
SYNTH_ROOM_M = ((6.0, 11.0), (5.0, 9.0), (2.6, 3.6))
SYNTH_LIGHT = {"elevation_deg": (35.0, 85.0), "ambient": (0.45, 0.85), "diffuse": (0.15, 0.55), "specular": (0.0, 0.3)}
# synthetic_wide (the module docstring): ranges from the issue, unless marked "our choice"
WIDE_NEW_FAMILIES = ("dots", "waves", "veins", "grid")
WIDE_ROOM_FAMILIES = SYNTH_ROOM_FAMILIES + WIDE_NEW_FAMILIES
WIDE_CEILING_FAMILIES = SYNTH_CEILING_FAMILIES + ("dots", "grid")  # our choice: calm patterns overhead
WIDE_OBJECT_FAMILIES = ("none", "noise", "stripes", "tiles", "checker") + WIDE_NEW_FAMILIES  # our choice
WIDE_LIGHT = {"elevation_deg": (12.0, 85.0), "ambient": (0.25, 0.9), "diffuse": (0.1, 0.85), "specular": (0.0, 0.4)}
WIDE_DARK_GATE_P = 0.35
WIDE_DARK_GATE_GREY = (0.03, 0.3)
WIDE_BRIGHT_ROOM_GREY = (0.55, 0.95)
WIDE_MAX_DISTRACTORS = 12
# our choice: distractor kinds and their shares (frames and posters often enough to be learnt as "not a gate")
WIDE_DISTRACTORS = {"box": 0.26, "cylinder": 0.16, "pole": 0.14, "poster": 0.2, "frame": 0.16, "door": 0.08}
WIDE_FRAME_SIDE_M = (0.4, 1.5)
WIDE_FRAME_MIN_ASPECT = 1.2  # longer / shorter side; the gate is 1:1, the issue wants outside 1 +- 0.15
WIDE_FRAME_BAR_M = (0.03, 0.08)  # our choice: around the gate's 5 cm
WIDE_CLEARANCE_M = 0.9  # from the target gate, as synthetic
# the gate model of the project (gatenav/sitl/world/schema.py GateSpec defaults): 0.8 m opening, 5 cm bars
GATE_OPENING_M = (0.8, 0.8)
GATE_BAR_M = 0.05
LAB_GATE_COLOR = (1.0, 0.75, 0.1)  # two_gates.yaml

HELD_OUT = {
    "texture_families": list(UNSEEN_FAMILIES),
    "room": "12 x 7 x 4.5 m hall: taller than any synthetic room (max 3.6 m) and not the lab's 9 x 5 x 3 m",
    "objects": "floor-to-ceiling columns r = 0.25 m (synthetic cylinders are <= 1.5 m tall, poles r <= 0.05 m), "
    "a row of low benches",
    "lighting": "elevation 18 deg (synthetic 35..85 deg), ambient 0.35 (synthetic 0.45..0.85), "
    "diffuse 0.75 (synthetic 0.15..0.55); held out from synthetic only: synthetic_wide's light "
    "(elevation 12..85 deg, ambient 0.25..0.9, diffuse 0.1..0.85) contains it",
    "not_held_out": "the gate (the lab's gate), the camera model and the pose distribution",
    # per training domain: what it never draws of the hall (the texture families, the hall's shape,
    # columns and benches stay held out for both; synthetic_wide's frames, posters and doors are not the hall's)
    "held_out_from": {
        "synthetic": ["texture_families", "room", "objects", "lighting"],
        "synthetic_wide": ["texture_families", "room", "objects"],
        "lab": ["texture_families", "room", "objects", "lighting"],
    },
}

# (low, high) of texture_scale_m per family: one pattern feature, in metres (our choice: lab-like sizes)
_SCALE_M = {"checker": (0.15, 0.6), "noise": (0.05, 0.4), "stripes": (0.05, 0.4), "tiles": (0.2, 0.6),
            "bricks": (0.06, 0.15), "gradient": (1.0, 4.0), "planks": (0.12, 0.25), "cells": (0.3, 0.8), "none": (0.25, 0.25),
            "dots": (0.08, 0.4), "waves": (0.05, 0.4), "veins": (0.3, 1.5), "grid": (0.05, 0.3)}


@dataclass(frozen=True)
class Scene:
    """One world to render a run of samples in."""

    world: WorldSpec
    targets: tuple[str, ...]  # gates that may be labelled (one per sample)
    lighting: Lighting
    shadows: bool
    sensor_model: bool  # apply the camera model's vignetting and read noise (lab, unseen)
    domain: str


def _surface(rng: np.random.Generator, families, grey=(0.3, 0.95)) -> dict:
    kind = str(rng.choice(families))
    g = rng.uniform(*grey)
    tint = 1.0 + rng.uniform(-0.12, 0.12, 3)  # a slight colour cast: greyscale luminance barely moves
    color = np.clip(g * tint, 0.0, 1.0)
    lo, hi = _SCALE_M[kind]
    return {
        "color": [round(float(c), 3) for c in color],
        "texture": kind,
        "texture_scale_m": round(float(math.exp(rng.uniform(math.log(lo), math.log(hi)))), 3),
        "contrast": round(float(rng.uniform(0.4, 1.6)), 2) if kind != "none" else 1.0,
    }


def _far_enough(xy, others, d) -> bool:
    return all(math.hypot(xy[0] - o[0], xy[1] - o[1]) >= d for o in others)


def synthetic_scene(rng: np.random.Generator) -> Scene:
    """A random room with one target gate (see the module docstring)."""
    lx, ly, lz = (float(rng.uniform(*r)) for r in SYNTH_ROOM_M)
    seed = int(rng.integers(0, 2**31))
    # the target gate: at least 1.5 m from the walls, so spawns fit on both sides
    gx = float(rng.uniform(-lx / 2 + 1.5, lx / 2 - 1.5))
    gy = float(rng.uniform(-ly / 2 + 1.5, ly / 2 - 1.5))
    gate_surface = _gate_surface(rng, (0.35, 1.0))
    gates = [{
        "name": "target",
        "position_m": [gx, gy],
        "yaw_deg": float(rng.uniform(-180, 180)),
        "opening_m": list(GATE_OPENING_M),
        "centre_height_m": float(rng.uniform(0.85, min(1.4, lz - 0.6))),
        "bar_m": GATE_BAR_M,
        "legs": bool(rng.random() < 0.85),
        "surface": gate_surface,
    }]
    placed = [(gx, gy)]
    objects = []
    if rng.random() < 0.3:  # another gate, far away: the network must label the near one only
        for _ in range(20):
            xy = (float(rng.uniform(-lx / 2 + 0.6, lx / 2 - 0.6)), float(rng.uniform(-ly / 2 + 0.6, ly / 2 - 0.6)))
            if _far_enough(xy, placed, 2.5):
                gates.append({**gates[0], "name": "far_gate", "position_m": list(xy),
                              "yaw_deg": float(rng.uniform(-180, 180)), "centre_height_m": 1.0,
                              "surface": _surface(rng, SYNTH_GATE_FINISHES, grey=(0.35, 1.0))})
                placed.append(xy)
                break
    for i in range(int(rng.integers(0, 7))):
        kind = str(rng.choice(["box", "cylinder", "pole"], p=[0.5, 0.3, 0.2]))
        for _ in range(20):
            xy = (float(rng.uniform(-lx / 2 + 0.4, lx / 2 - 0.4)), float(rng.uniform(-ly / 2 + 0.4, ly / 2 - 0.4)))
            if _far_enough(xy, placed, 0.9):
                break
        else:
            continue
        placed.append(xy)
        surf = _surface(rng, ("none", "noise", "stripes", "tiles", "checker"), grey=(0.1, 0.9))
        if kind == "box":
            sx, sy, sz = (float(rng.uniform(0.2, 1.2)), float(rng.uniform(0.2, 1.0)), float(rng.uniform(0.2, 1.6)))
            objects.append({"name": f"obj{i}", "shape": "box", "position_m": [xy[0], xy[1], sz / 2],
                            "size_m": [sx, sy, sz], "yaw_deg": float(rng.uniform(0, 90)), "surface": surf})
        elif kind == "cylinder":
            r, h = float(rng.uniform(0.1, 0.3)), float(rng.uniform(0.3, 1.5))
            objects.append({"name": f"obj{i}", "shape": "cylinder", "position_m": [xy[0], xy[1], h / 2],
                            "size_m": [r, h], "surface": surf})
        else:
            r, h = float(rng.uniform(0.02, 0.05)), float(rng.uniform(1.0, lz))
            objects.append({"name": f"obj{i}", "shape": "cylinder", "position_m": [xy[0], xy[1], h / 2],
                            "size_m": [r, h], "surface": surf})
    return _random_room_scene(rng, "synthetic", seed, (lx, ly, lz), SYNTH_ROOM_FAMILIES, SYNTH_CEILING_FAMILIES,
                              (0.2, 0.8), (0.3, 0.95), gates, objects, SYNTH_LIGHT)


def _random_room_scene(rng: np.random.Generator, domain: str, seed: int, size, room_families, ceiling_families,
                       floor_grey, wall_grey, gates: list, objects: list, light_ranges: dict) -> Scene:
    """The room's surfaces, the light and the shadow flag drawn in this order (the datasets' bytes depend on it),
    around the gates and objects already drawn."""
    spec = {
        "name": domain,
        "seed": seed,
        "room": {
            "size_m": list(size),
            "floor": _surface(rng, room_families, grey=floor_grey),
            "walls": _surface(rng, room_families, grey=wall_grey),
            "ceiling": _surface(rng, ceiling_families, grey=(0.6, 1.0)),
        },
        "gates": gates,
        "objects": objects,
    }
    el = math.radians(rng.uniform(*light_ranges["elevation_deg"]))
    az = rng.uniform(0, 2 * math.pi)
    light = Lighting(
        direction=(math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)),
        distance=2.5,
        ambient=float(rng.uniform(*light_ranges["ambient"])),
        diffuse=float(rng.uniform(*light_ranges["diffuse"])),
        specular=float(rng.uniform(*light_ranges["specular"])),
    )
    try:
        world = world_from_dict(spec, f"{domain} scene")
    except WorldError as err:  # a bug here, not a user error: say which scene
        raise DatasetError(f"dataset error: generated an invalid {domain} scene: {err}") from None
    return Scene(world, ("target",), light, bool(rng.random() < 0.5), sensor_model=False, domain=domain)


def _gate_surface(rng: np.random.Generator, grey) -> dict:
    surf = _surface(rng, SYNTH_GATE_FINISHES, grey=grey)
    if surf["texture"] != "none":
        surf["texture_scale_m"] = round(float(rng.uniform(0.02, 0.1)), 3)
        surf["contrast"] = round(float(rng.uniform(0.3, 0.8)), 2)  # tape and paint, not a pattern
    return surf


def _bar(name: str, centre, size, yaw_deg: float, surf: dict) -> dict:
    return {"name": name, "shape": "box", "position_m": [float(c) for c in centre], "size_m": [float(v) for v in size],
            "yaw_deg": yaw_deg, "surface": surf}


def _frame_bars(name: str, xy, yaw_deg: float, w: float, h: float, bottom: float, t: float, legs: bool,
                sides: int, surf: dict) -> list[dict]:
    """Boxes of a rectangular frame standing in the plane across ``yaw_deg`` (as a gate's frame): opening
    w x h with its lower edge ``bottom`` m up, bars t thick; posts down to the floor when ``legs``; ``sides``
    4 (closed frame) or 3 (a door: no bottom bar, posts from the floor)."""
    a = math.radians(yaw_deg)
    right = np.array([-math.sin(a), math.cos(a), 0.0])
    c = np.array([xy[0], xy[1], 0.0])
    top_z = bottom + h + t / 2
    bars = [_bar(f"{name}_top", c + [0, 0, top_z], (t, w + 2 * t, t), yaw_deg, surf)]
    if sides == 4:
        bars.append(_bar(f"{name}_bottom", c + [0, 0, bottom - t / 2], (t, w + 2 * t, t), yaw_deg, surf))
    post_lo = 0.0 if (legs or sides == 3) else bottom
    post_h = bottom + h - post_lo
    for k, sgn in enumerate((-1.0, 1.0)):
        at = c + sgn * (w / 2 + t / 2) * right + [0, 0, post_lo + post_h / 2]
        bars.append(_bar(f"{name}_post{k}", at, (t, t, post_h), yaw_deg, surf))
    return bars


def _wide_frame_size(rng: np.random.Generator) -> tuple[float, float]:
    while True:  # accepted in ~60 % of draws
        w, h = (float(v) for v in rng.uniform(*WIDE_FRAME_SIDE_M, size=2))
        if max(w, h) / min(w, h) >= WIDE_FRAME_MIN_ASPECT:
            return w, h


def synthetic_wide_scene(rng: np.random.Generator) -> Scene:
    """A random room with one target gate, randomized wider than ``synthetic_scene`` (the module docstring)."""
    lx, ly, lz = (float(rng.uniform(*r)) for r in SYNTH_ROOM_M)
    seed = int(rng.integers(0, 2**31))
    dark_gate = bool(rng.random() < WIDE_DARK_GATE_P)
    gate_grey = WIDE_DARK_GATE_GREY if dark_gate else (0.35, 1.0)
    gx = float(rng.uniform(-lx / 2 + 1.5, lx / 2 - 1.5))
    gy = float(rng.uniform(-ly / 2 + 1.5, ly / 2 - 1.5))
    gates = [{
        "name": "target",
        "position_m": [gx, gy],
        "yaw_deg": float(rng.uniform(-180, 180)),
        "opening_m": list(GATE_OPENING_M),
        "centre_height_m": float(rng.uniform(0.85, min(1.4, lz - 0.6))),
        "bar_m": GATE_BAR_M,
        "legs": bool(rng.random() < 0.85),
        "surface": _gate_surface(rng, gate_grey),
    }]
    placed = [(gx, gy, 0.0)]  # (x, y, half width): clearances are measured from the nearest bar

    def clear(xy, half: float, d: float) -> bool:
        return all(math.hypot(xy[0] - o[0], xy[1] - o[1]) >= d + half + o[2] for o in placed)

    if rng.random() < 0.3:  # another gate, far away: the network must label the near one only
        for _ in range(20):
            xy = (float(rng.uniform(-lx / 2 + 0.6, lx / 2 - 0.6)), float(rng.uniform(-ly / 2 + 0.6, ly / 2 - 0.6)))
            if clear(xy, 0.0, 2.5):
                gates.append({**gates[0], "name": "far_gate", "position_m": list(xy),
                              "yaw_deg": float(rng.uniform(-180, 180)), "centre_height_m": 1.0,
                              "surface": _gate_surface(rng, gate_grey)})
                placed.append((*xy, 0.0))
                break
    objects = []
    kinds = list(WIDE_DISTRACTORS)
    shares = np.asarray(list(WIDE_DISTRACTORS.values()))
    for i in range(int(rng.integers(0, WIDE_MAX_DISTRACTORS + 1))):
        kind = str(rng.choice(kinds, p=shares / shares.sum()))
        surf = _surface(rng, WIDE_OBJECT_FAMILIES, grey=(0.1, 0.9))
        name = f"obj{i}"
        if kind == "poster":
            pw, ph = float(rng.uniform(0.3, 1.5)), float(rng.uniform(0.3, 1.2))
            pz = float(np.clip(rng.uniform(0.4, 2.2), ph / 2 + 0.05, lz - ph / 2 - 0.05))
            wall = int(rng.integers(0, 4))
            along = lx if wall < 2 else ly
            u = float(rng.uniform(-along / 2 + pw / 2 + 0.1, along / 2 - pw / 2 - 0.1))
            t = 0.02
            # walls 0/1: y = -+ly/2 (the panel runs along x), walls 2/3: x = -+lx/2 (along y)
            if wall < 2:
                xy = (u, (-1 if wall == 0 else 1) * (ly / 2 - t / 2 - 0.005))
                size = (pw, t, ph)
            else:
                xy = ((-1 if wall == 2 else 1) * (lx / 2 - t / 2 - 0.005), u)
                size = (t, pw, ph)
            if not clear(xy, pw / 2, WIDE_CLEARANCE_M):
                continue
            placed.append((*xy, pw / 2))
            objects.append(_bar(name, (xy[0], xy[1], pz), size, 0.0, surf))
            continue
        if kind in ("frame", "door"):
            if kind == "frame":
                w, h = _wide_frame_size(rng)
                legs = bool(rng.random() < 0.7)
                bottom = float(rng.uniform(0.1, max(0.1, min(1.0, lz - h - 0.3))))
            else:
                w, h = float(rng.uniform(0.6, 1.2)), float(min(rng.uniform(1.6, 2.2), lz - 0.2))
                legs, bottom = True, 0.0
            t = float(rng.uniform(*WIDE_FRAME_BAR_M))
            half = w / 2 + t
            margin = 0.4 + half
        else:
            half, margin = 0.0, 0.4
        for _ in range(20):
            xy = (float(rng.uniform(-lx / 2 + margin, lx / 2 - margin)),
                  float(rng.uniform(-ly / 2 + margin, ly / 2 - margin)))
            if clear(xy, half, WIDE_CLEARANCE_M):
                break
        else:
            continue
        placed.append((*xy, half))
        if kind == "box":
            sx, sy, sz = (float(rng.uniform(0.2, 1.2)), float(rng.uniform(0.2, 1.0)), float(rng.uniform(0.2, 1.6)))
            objects.append({"name": name, "shape": "box", "position_m": [xy[0], xy[1], sz / 2],
                            "size_m": [sx, sy, sz], "yaw_deg": float(rng.uniform(0, 90)), "surface": surf})
        elif kind == "cylinder":
            r, h = float(rng.uniform(0.1, 0.3)), float(rng.uniform(0.3, 1.5))
            objects.append({"name": name, "shape": "cylinder", "position_m": [xy[0], xy[1], h / 2],
                            "size_m": [r, h], "surface": surf})
        elif kind == "pole":
            r, h = float(rng.uniform(0.02, 0.05)), float(rng.uniform(1.0, lz))
            objects.append({"name": name, "shape": "cylinder", "position_m": [xy[0], xy[1], h / 2],
                            "size_m": [r, h], "surface": surf})
        else:
            # frames are painted like gates: a plain or taped finish, either polarity, so colour alone
            # cannot tell them from the gate
            fsurf = _gate_surface(rng, WIDE_DARK_GATE_GREY if rng.random() < WIDE_DARK_GATE_P else (0.35, 1.0))
            objects += _frame_bars(f"{name}_{kind}", xy, float(rng.uniform(-180, 180)), w, h, bottom, t, legs,
                                   4 if kind == "frame" else 3, fsurf)
    wall_grey, floor_grey = ((WIDE_BRIGHT_ROOM_GREY, WIDE_BRIGHT_ROOM_GREY) if dark_gate else ((0.3, 0.95), (0.2, 0.8)))
    return _random_room_scene(rng, "synthetic_wide", seed, (lx, ly, lz), WIDE_ROOM_FAMILIES, WIDE_CEILING_FAMILIES,
                              floor_grey, wall_grey, gates, objects, WIDE_LIGHT)


RANDOM_SCENES = {"synthetic": synthetic_scene, "synthetic_wide": synthetic_wide_scene}


def lab_scene() -> Scene:
    """The two-gate SITL world, as the missions see it."""
    return Scene(load_world("two_gates"), ("gate_a", "gate_b"), DEFAULT_LIGHTING, False, sensor_model=True, domain="lab")


def unseen_world() -> WorldSpec:
    lx, ly, lz = 12.0, 7.0, 4.5
    objects = []
    for i, (x, y) in enumerate([(-3.0, 2.0), (3.0, 2.0), (-3.0, -2.0), (3.0, -2.0)]):
        objects.append({"name": f"column{i}", "shape": "cylinder", "position_m": [x, y, lz / 2], "size_m": [0.25, lz],
                        "surface": {"color": [0.8, 0.78, 0.74], "texture": "cells", "texture_scale_m": 0.4, "contrast": 0.5}})
    for i, x in enumerate([-4.5, -2.5, -0.5, 1.5]):
        objects.append({"name": f"bench{i}", "shape": "box", "position_m": [x, -3.1, 0.225], "size_m": [1.5, 0.4, 0.45],
                        "surface": {"color": [0.35, 0.25, 0.18], "texture": "planks", "texture_scale_m": 0.1}})
    return world_from_dict({
        "name": "unseen_hall",
        "description": "held-out test room: textures, light and layout never used for training",
        "seed": 7,
        "room": {
            "size_m": [lx, ly, lz],
            "floor": {"color": [0.55, 0.42, 0.3], "texture": "planks", "texture_scale_m": 0.18},
            "walls": {"color": [0.75, 0.74, 0.7], "texture": "cells", "texture_scale_m": 0.6},
            "ceiling": {"color": [0.9, 0.9, 0.88], "texture": "cells", "texture_scale_m": 0.8, "contrast": 0.4},
        },
        "gates": [{"name": "gate_u", "position_m": [0.5, 0.3], "yaw_deg": 155.0, "opening_m": list(GATE_OPENING_M),
                   "centre_height_m": 1.0, "bar_m": GATE_BAR_M, "legs": True,
                   "surface": {"color": list(LAB_GATE_COLOR), "texture": "none"}}],
        "objects": objects,
    }, "unseen hall")


UNSEEN_LIGHTING = Lighting(
    direction=(math.cos(math.radians(18)) * math.cos(2.3), math.cos(math.radians(18)) * math.sin(2.3), math.sin(math.radians(18))),
    distance=3.5,
    ambient=0.35,
    diffuse=0.75,
    specular=0.1,
)


def unseen_scene() -> Scene:
    return Scene(unseen_world(), ("gate_u",), UNSEEN_LIGHTING, True, sensor_model=True, domain="unseen")


def fixed_scene(domain: str) -> Scene | None:
    """The one scene of a fixed domain (lab, unseen); None for the random ones (``RANDOM_SCENES``: a new
    scene per run of images)."""
    if domain == "lab":
        return lab_scene()
    if domain == "unseen":
        return unseen_scene()
    return None
