"""The three dataset domains as scene specs: randomized synthetic rooms, the lab, an unseen room.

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
* **lab** (fine-tuning and testing): the SITL's ``two_gates`` world exactly as
  the missions fly it (its textures, its objects, the SITL's default light, no
  shadows), targets ``gate_a`` and ``gate_b``, and the camera model's vignetting
  and read noise applied (it stands in for the real lab images).
* **unseen** (testing only): one fixed hall, 12 x 7 x 4.5 m, built so that none
  of these appear in synthetic or lab data (``HELD_OUT``): the texture families
  ``planks`` (floor) and ``cells`` (walls, ceiling); a room taller than any
  synthetic one; floor-to-ceiling columns (r = 0.25 m) and a row of low benches;
  a low, raking light (elevation 18 deg) with ambient 0.35 and diffuse 0.75,
  outside the synthetic ranges, and shadows on. The gate is the lab's gate (the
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
    "diffuse 0.75 (synthetic 0.15..0.55)",
    "not_held_out": "the gate (the lab's gate), the camera model and the pose distribution",
}

# (low, high) of texture_scale_m per family: one pattern feature, in metres (our choice: lab-like sizes)
_SCALE_M = {"checker": (0.15, 0.6), "noise": (0.05, 0.4), "stripes": (0.05, 0.4), "tiles": (0.2, 0.6),
            "bricks": (0.06, 0.15), "gradient": (1.0, 4.0), "planks": (0.12, 0.25), "cells": (0.3, 0.8), "none": (0.25, 0.25)}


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
    gate_surface = _surface(rng, SYNTH_GATE_FINISHES, grey=(0.35, 1.0))
    if gate_surface["texture"] != "none":
        gate_surface["texture_scale_m"] = round(float(rng.uniform(0.02, 0.1)), 3)
        gate_surface["contrast"] = round(float(rng.uniform(0.3, 0.8)), 2)  # tape and paint, not a pattern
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
    spec = {
        "name": "synthetic",
        "seed": seed,
        "room": {
            "size_m": [lx, ly, lz],
            "floor": _surface(rng, SYNTH_ROOM_FAMILIES, grey=(0.2, 0.8)),
            "walls": _surface(rng, SYNTH_ROOM_FAMILIES, grey=(0.3, 0.95)),
            "ceiling": _surface(rng, SYNTH_CEILING_FAMILIES, grey=(0.6, 1.0)),
        },
        "gates": gates,
        "objects": objects,
    }
    el = math.radians(rng.uniform(*SYNTH_LIGHT["elevation_deg"]))
    az = rng.uniform(0, 2 * math.pi)
    light = Lighting(
        direction=(math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)),
        distance=2.5,
        ambient=float(rng.uniform(*SYNTH_LIGHT["ambient"])),
        diffuse=float(rng.uniform(*SYNTH_LIGHT["diffuse"])),
        specular=float(rng.uniform(*SYNTH_LIGHT["specular"])),
    )
    try:
        world = world_from_dict(spec, "synthetic scene")
    except WorldError as err:  # a bug here, not a user error: say which scene
        raise DatasetError(f"dataset error: generated an invalid synthetic scene: {err}") from None
    return Scene(world, ("target",), light, bool(rng.random() < 0.5), sensor_model=False, domain="synthetic")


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
    """The one scene of a fixed domain (lab, unseen); None for synthetic (a new scene per run of images)."""
    if domain == "lab":
        return lab_scene()
    if domain == "unseen":
        return unseen_scene()
    return None
