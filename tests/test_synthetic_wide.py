"""The synthetic_wide dataset domain and its texture families: the draws cover the widened ranges, the
new textures tile and follow their seed, ``synthetic`` is unchanged, and a small dataset generates with
consistent labels (tiny, and gl where it starts)."""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest

from gatenav.perception.offline.datasets import format as fmt
from gatenav.perception.offline.datasets.domains import (
    HELD_OUT,
    UNSEEN_FAMILIES,
    UNSEEN_LIGHTING,
    WIDE_BRIGHT_ROOM_GREY,
    WIDE_DARK_GATE_GREY,
    WIDE_FRAME_MIN_ASPECT,
    WIDE_FRAME_SIDE_M,
    WIDE_LIGHT,
    WIDE_MAX_DISTRACTORS,
    WIDE_NEW_FAMILIES,
    RANDOM_SCENES,
    synthetic_scene,
    synthetic_wide_scene,
)
from gatenav.perception.offline.datasets.generate import ShardGenerator, generate_dataset, resolve_renderer
from gatenav.perception.offline.datasets.spec import PAPER_LAB_MIX, DatasetConfig, class_plan
from gatenav.sitl.camera import render_raw
from gatenav.sitl.sensors.config import CameraConfig
from gatenav.sitl.world import WorldError, make_texture, texture_file, world_from_dict
from gatenav.sitl.world.schema import Surface

from test_datasets import _check_view

# sha256 of 20 synthetic_scene draws from default_rng(123) and of the eight older texture families,
# computed with the code before synthetic_wide was added: the synthetic domain must stay byte-identical
SYNTHETIC_SCENES_SHA = "1e7f07b25378e6605b6c3f45eb3fa6039806081093c3356a627e2709efca8878"
OLD_TEXTURES_SHA = "f4c515bda6270a09ce8ab1ba90c1b5698d4320c70e2a7fa2747a09261c4e1d91"
OLD_FAMILIES = ("checker", "noise", "stripes", "tiles", "bricks", "gradient", "planks", "cells")


def _elevation_deg(direction) -> float:
    x, y, z = direction
    return math.degrees(math.atan2(z, math.hypot(x, y)))


# --------------------------------------------------------------------------- textures


@pytest.mark.parametrize("kind", WIDE_NEW_FAMILIES)
def test_new_textures_deterministic_tileable_and_seeded(kind):
    s = Surface(color=(0.8, 0.6, 0.4), texture=kind, texture_scale_m=0.2)
    a = make_texture(s, "walls", seed=3)
    assert a.shape == (128, 128, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, make_texture(s, "walls", seed=3))
    assert a.std() > 5  # there is a pattern
    assert not np.array_equal(a, make_texture(s, "walls", seed=4))
    assert not np.array_equal(a, make_texture(s, "floor", seed=3))  # each surface its own draw
    # tileable, as test_world checks the older families: the jump across the wrap is no bigger than
    # the biggest mean jump between neighbouring columns inside
    lum = a.mean(axis=2)
    for img in (lum, lum.T):
        wrap = np.abs(img[:, 0] - img[:, -1]).mean()
        inner = np.abs(np.diff(img, axis=1)).mean(axis=0).max()
        assert wrap <= 1.1 * inner, (kind, wrap, inner)
    # and not trivially: the pattern is not one constant across the seam either
    assert np.abs(np.diff(lum, axis=1)).mean() > 0.5


def test_new_families_are_distinct_cached_and_not_held_out(tmp_path, monkeypatch):
    assert not set(WIDE_NEW_FAMILIES) & set(UNSEEN_FAMILIES)
    imgs = [make_texture(Surface(texture=k, texture_scale_m=0.2), "walls", seed=1) for k in WIDE_NEW_FAMILIES]
    for i in range(len(imgs)):
        for j in range(i):
            assert not np.array_equal(imgs[i], imgs[j])
    monkeypatch.setenv("GATENAV_CACHE", str(tmp_path))
    s = Surface(texture="dots", texture_scale_m=0.2)
    f = texture_file(s, "walls", 0)
    assert f.parent == tmp_path / "textures" and f.name.startswith("dots_") and f.exists()
    mtime = f.stat().st_mtime_ns
    assert texture_file(s, "walls", 0) == f and f.stat().st_mtime_ns == mtime


def test_every_world_surface_takes_the_new_families_and_a_bad_name_is_named():
    for kind in WIDE_NEW_FAMILIES:
        surf = {"color": [0.5, 0.5, 0.5], "texture": kind, "texture_scale_m": 0.2}
        w = world_from_dict({"room": {"size_m": [6, 5, 3], "floor": surf, "walls": surf, "ceiling": surf},
                             "gates": [{"name": "g", "position_m": [0, 0], "surface": surf}],
                             "objects": [{"name": "o", "shape": "box", "position_m": [1, 1, 0.5],
                                          "size_m": [1, 1, 1], "surface": surf}]}, "test")
        assert w.gates[0].surface.texture == kind and w.objects[0].surface.texture == kind
    with pytest.raises(WorldError, match="walls.texture"):
        world_from_dict({"room": {"size_m": [6, 5, 3], "walls": {"texture": "marble"}}}, "test")


def test_older_texture_families_unchanged():
    h = hashlib.sha256()
    for k in OLD_FAMILIES:
        h.update(make_texture(Surface(color=(0.8, 0.6, 0.4), texture=k, texture_scale_m=0.2, contrast=1.3),
                              "walls", seed=9).tobytes())
    assert h.hexdigest() == OLD_TEXTURES_SHA


# --------------------------------------------------------------------------- scenes


def test_synthetic_scenes_unchanged():
    rng = np.random.default_rng(123)
    h = hashlib.sha256()
    for _ in range(20):
        s = synthetic_scene(rng)
        h.update(json.dumps(s.world.model_dump(mode="json"), sort_keys=True).encode())
        h.update(repr((s.lighting, s.shadows, s.targets, s.sensor_model)).encode())
    h.update(repr(rng.random()).encode())  # and it consumed the same number of draws
    assert h.hexdigest() == SYNTHETIC_SCENES_SHA
    assert RANDOM_SCENES == {"synthetic": synthetic_scene, "synthetic_wide": synthetic_wide_scene}


def _frames(world) -> dict[str, list]:
    """Distractor frames and doors of a world by name prefix (their bars are named <prefix>_top, ...)."""
    out: dict[str, list] = {}
    for o in world.objects:
        if "_frame_" in o.name or "_door_" in o.name:
            out.setdefault(o.name.rsplit("_", 1)[0], []).append(o)
    return out


def _footprint_gap(o, xy) -> float:
    """Distance in the floor plan from ``xy`` to the nearest point of an object's footprint."""
    x, y = o.position_m[0], o.position_m[1]
    if o.shape == "cylinder":
        return math.hypot(xy[0] - x, xy[1] - y) - o.size_m[0]
    a = math.radians(o.yaw_deg)
    du, dv = xy[0] - x, xy[1] - y
    u, v = math.cos(a) * du + math.sin(a) * dv, -math.sin(a) * du + math.cos(a) * dv
    return math.hypot(max(abs(u) - o.size_m[0] / 2, 0.0), max(abs(v) - o.size_m[1] / 2, 0.0))


@pytest.fixture(scope="module")
def wide_scenes():
    rng = np.random.default_rng(0)
    return [synthetic_wide_scene(rng) for _ in range(200)]


def test_wide_scenes_are_valid_and_cover_the_ranges(wide_scenes):
    els, amb, dif, spec, shadows = [], [], [], [], []
    dark, frames, doors, posters, far, counts, families = 0, 0, 0, 0, 0, [], set()
    for s in wide_scenes:
        w = s.world
        assert s.domain == "synthetic_wide" and s.targets == ("target",) and not s.sensor_model
        # a valid world: it survives a round trip through the schema
        assert world_from_dict(w.model_dump(mode="json"), "round trip") == w
        lx, ly, lz = w.room.size_m
        el = _elevation_deg(s.lighting.direction)
        els.append(el), amb.append(s.lighting.ambient), dif.append(s.lighting.diffuse)
        spec.append(s.lighting.specular), shadows.append(s.shadows)
        r = w.room
        families |= {r.floor.texture, r.walls.texture, r.ceiling.texture} | {o.surface.texture for o in w.objects}
        gate = w.gate("target")
        # a bright gate's mean channel is >= 0.35 x 0.88 (the tint moves each channel by <= 12 %): below 0.3
        # the gate is one of the dark ones, and then its walls and floor must be bright
        if float(np.mean(gate.surface.color)) < WIDE_DARK_GATE_GREY[1]:
            dark += 1
            for surf in (r.walls, r.floor):
                assert min(surf.color) >= WIDE_BRIGHT_ROOM_GREY[0] * 0.88 - 1e-9, surf
        far += len(w.gates) > 1
        groups = _frames(w)
        n_frames = sum(k.endswith("_frame") for k in groups)
        frames += n_frames > 0
        doors += any(k.endswith("_door") for k in groups)
        for name, bars in groups.items():
            tops = [b for b in bars if b.name.endswith("_top")]
            posts = [b for b in bars if "_post" in b.name]
            assert len(tops) == 1 and len(posts) == 2
            wid = tops[0].size_m[1] - 2 * tops[0].size_m[0]
            if name.endswith("_frame"):
                bottom = [b for b in bars if b.name.endswith("_bottom")]
                assert len(bars) == 4 and len(bottom) == 1
                hgt = (tops[0].position_m[2] - bottom[0].position_m[2]) - tops[0].size_m[0]
                lo, hi = WIDE_FRAME_SIDE_M
                assert lo - 1e-9 <= wid <= hi + 1e-9 and lo - 1e-9 <= hgt <= hi + 1e-9
                assert max(wid, hgt) / min(wid, hgt) >= WIDE_FRAME_MIN_ASPECT - 1e-9  # never the gate's 1:1
            else:
                assert len(bars) == 3
            assert tops[0].position_m[2] + tops[0].size_m[2] / 2 < lz  # under the ceiling
        # posters: thin panels flat on a wall
        for o in w.objects:
            if o.shape == "box" and min(o.size_m[:2]) <= 0.021 and o.name.count("_") == 0:
                posters += 1
                x, y, _ = o.position_m
                assert min(abs(abs(x) - lx / 2), abs(abs(y) - ly / 2)) < 0.03, o
        n_distractors = len([o for o in w.objects if o.name.count("_") == 0]) + len(groups)
        counts.append(n_distractors)
        assert n_distractors <= WIDE_MAX_DISTRACTORS
        # every distractor keeps its centre 0.9 m from the target gate (as synthetic), and no bar of a frame
        # or door and no poster comes nearer than that; none is a gate (never labelled)
        for o in w.objects:
            assert math.hypot(o.position_m[0] - gate.position_m[0], o.position_m[1] - gate.position_m[1]) >= 0.9
        for bars in groups.values():
            for o in bars:
                assert _footprint_gap(o, gate.position_m) >= 0.9 - 1e-6, (o.name, _footprint_gap(o, gate.position_m))
        assert {g.name for g in w.gates} <= {"target", "far_gate"}
        # everything inside the room
        for o in w.objects:
            assert abs(o.position_m[0]) < lx / 2 and abs(o.position_m[1]) < ly / 2
    n = len(wide_scenes)
    assert min(els) >= WIDE_LIGHT["elevation_deg"][0] and max(els) <= WIDE_LIGHT["elevation_deg"][1]
    assert sum(e < 20 for e in els) >= 5 and sum(e < 35 for e in els) > 0.2 * n  # below synthetic's 35 deg
    assert min(amb) >= 0.25 and max(amb) <= 0.9 and min(amb) < 0.35 and max(amb) > 0.85
    assert min(dif) >= 0.1 and max(dif) <= 0.85 and max(dif) > 0.75
    assert max(spec) <= 0.4 and max(spec) > 0.3
    assert 0.35 * n - 25 <= dark <= 0.35 * n + 25  # ~35 % dark gates on bright rooms
    assert 0.3 * n < sum(shadows) < 0.7 * n
    assert 0.3 * n - 25 <= far <= 0.3 * n + 25
    assert frames >= 10 and doors >= 5 and posters >= 20
    assert max(counts) >= 10 and min(counts) <= 2
    assert set(WIDE_NEW_FAMILIES) <= families and {"bricks", "gradient", "checker"} <= families
    assert not families & set(UNSEEN_FAMILIES)


def test_wide_scenes_deterministic_by_seed():
    a = [synthetic_wide_scene(np.random.default_rng(5)) for _ in range(2)]
    b = synthetic_wide_scene(np.random.default_rng(6))
    assert a[0] == a[1] and a[0].world != b.world


def test_held_out_says_the_light_is_not_held_out_from_synthetic_wide():
    lo, hi = WIDE_LIGHT["elevation_deg"]
    assert lo <= _elevation_deg(UNSEEN_LIGHTING.direction) <= hi
    assert WIDE_LIGHT["ambient"][0] <= UNSEEN_LIGHTING.ambient <= WIDE_LIGHT["ambient"][1]
    assert WIDE_LIGHT["diffuse"][0] <= UNSEEN_LIGHTING.diffuse <= WIDE_LIGHT["diffuse"][1]
    assert "lighting" not in HELD_OUT["held_out_from"]["synthetic_wide"]
    assert "lighting" in HELD_OUT["held_out_from"]["synthetic"]
    assert {"texture_families", "room", "objects"} <= set(HELD_OUT["held_out_from"]["synthetic_wide"])
    assert "synthetic_wide" in HELD_OUT["lighting"]


# --------------------------------------------------------------------------- datasets


def test_wide_visible_corners_lie_on_the_gate():
    """As test_datasets' check: each visible corner re-rendered lies on the target gate's own pixels,
    here with the darker gates and the gate-like frames of synthetic_wide."""
    # drawn by the reference renderer, which _check_view re-renders with
    cfg = DatasetConfig(domain="synthetic_wide", n=16, shard_size=16, shadows="off", camera=CameraConfig(renderer="tiny"))
    gen = ShardGenerator(cfg)
    try:
        rng = np.random.default_rng(11)
        plan = class_plan(PAPER_LAB_MIX, 0, 16)
        checked = 0
        for j in range(16):
            if j % 4 == 0:
                scene = synthetic_wide_scene(rng)
            grey, label, cam_pos, R, shadows, tidx = gen.sample(rng, scene, int(plan[j]))
            world = gen._built[1]
            assert grey.shape == (160, 160)
            _check_view(gen.client, world, tidx, cam_pos, R, label, gen.intr, shadows, scene.lighting)
            checked += label.n_visible
        assert checked > 40
    finally:
        gen.close()


def _consistent(d, n):
    m = json.loads((d / "manifest.json").read_text())
    assert m["complete"] and m["n_images"] == n and m["domain"] == "synthetic_wide"
    h = m["visibility_histogram"]
    assert h["achieved_counts"] == h["requested_counts"]
    a = {k: np.concatenate([fmt.read_shard(d / s["file"])[k] for s in m["shards"]]) for k in fmt.FIELDS}
    assert a["image"].shape == (n, 160, 160) and a["image"].std() > 5
    np.testing.assert_array_equal(a["visible"], a["corner_state"] == fmt.STATE_VISIBLE)
    np.testing.assert_array_equal(a["visible"].sum(1), a["requested"])
    np.testing.assert_array_equal(a["gate_present"], a["gate_pixels"] >= fmt.GATE_PRESENT_MIN_PX)
    uv = a["corners"][a["visible"]]
    assert ((uv >= -0.5) & (uv < 159.5)).all()
    assert (a["gate_present"][a["visible"].any(1)]).all()
    return m, a


@pytest.mark.parametrize("renderer", ["tiny", "gl"])
def test_tiny_wide_dataset_generates_with_consistent_labels(tmp_path, renderer):
    cfg = DatasetConfig(domain="synthetic_wide", n=16, shard_size=8, images_per_scene=4, seed=3,
                        camera=CameraConfig(renderer=renderer))
    if renderer != "tiny" and resolve_renderer(cfg).camera.renderer != renderer:
        pytest.skip(f"the {renderer} renderer does not start here (no EGL)")
    m, a = _consistent_after(cfg, tmp_path)
    assert m["generator"]["config"]["camera"]["renderer"] == renderer
    assert len(set(a["scene"].tolist())) == 4


def _consistent_after(cfg, d):
    generate_dataset(cfg, d, workers=1)
    return _consistent(d, cfg.n)


def test_cli_generates_synthetic_wide_with_no_gate_samples(tmp_path, capsys):
    import argparse

    from gatenav.perception.offline.datasets.cli import register

    parser = argparse.ArgumentParser(prog="gatenav")
    register(parser.add_subparsers(dest="command", required=True))
    out = tmp_path / "wide"
    args = parser.parse_args(["dataset", "generate", "--domain", "synthetic_wide", "--n", "8", "--out", str(out),
                              "--mix", "0,0,0,0,1", "--no-gate", "0.5", "--shadows", "off", "-q"])
    assert args.func(args) == 0
    assert "domain synthetic_wide" in capsys.readouterr().out
    _, a = _consistent(out, 8)
    # half the 0-visible samples show no gate: not one pixel of the target (the generator checked every gate)
    assert 2 <= int((a["gate_pixels"] == 0).sum()) <= 6
    assert int(a["gate_present"].sum()) >= 2  # the others show the bars


def test_wide_no_gate_views_show_no_gate_pixels():
    """As test_datasets' no-gate check, re-rendered with PyBullet's own renderer."""
    cfg = DatasetConfig(domain="synthetic_wide", n=8, visibility_mix=(0, 0, 0, 0, 1), no_gate_share=0.5,
                        shadows="off")
    gen = ShardGenerator(cfg)
    try:
        rng = np.random.default_rng(4)
        for j, kind in enumerate(["no_gate", "bars"] * 3):
            if j % 3 == 0:
                scene = synthetic_wide_scene(rng)
            _, label, cam_pos, R, _, tidx = gen.sample(rng, scene, 0, kind)
            world = gen._built[1]
            _, seg = render_raw(gen.client, gen.intr, cam_pos, R, shadows=False, segmentation=True,
                                lighting=scene.lighting)
            gate_ids = [b for g in world.gates for b in g.body_ids]
            if kind == "no_gate":
                assert not np.isin(seg, gate_ids).any() and not label.gate_present, j
            else:
                assert np.isin(seg, world.gates[tidx].body_ids).sum() >= fmt.GATE_PRESENT_MIN_PX, j
    finally:
        gen.close()
