"""Dataset generation: shards rendered in parallel worker processes, resumable, deterministic by seed.

Each shard is a pure function of (config, shard index): its random stream is
``numpy.random.default_rng([seed, shard])``, and it builds its own scenes, so
the bytes do not depend on the number of workers or on which worker drew it.
Workers are "spawn" processes (``multiprocessing.get_context("spawn")``, never
fork: a forked PyBullet client is not safe), each with its own PyBullet DIRECT
client holding the current scene (for the labels' rays and the gates' body ids)
and a renderer of that scene (``gatenav.sitl.camera.make_renderer``, the one named by
``cfg.camera.renderer``, as in flight; "tiny", the default, draws that very client),
writing their shards themselves (atomically, ``format.write_shard``);
the parent collects (sha256, counts) and rewrites the manifest after each.
``workers=1`` generates in the calling process.

Per sample: the class plan (``spec.class_plan``) fixes how many corners must be
visible; poses are drawn (``poses.PoseSampler.draw``) until the geometric label
(``labels.geometric_label``: projection + rays, ~30 us) agrees, then the view is
rendered with its segmentation mask (the renderer's ``render(...,
segmentation=True)``) and confirmed
(``labels.confirm_with_mask``); if the mask disagrees (rare) the sample is
redrawn, up to ``MASK_RETRIES`` times. A class that cannot be reached in
``max_tries`` draws is given up for that sample (the manifest's achieved
histogram then says so).

Synthetic scenes use fresh random colours, so their textures are written to a
per-process temporary directory (``GATENAV_CACHE``) and deleted once PyBullet
has loaded them, instead of filling the user's texture cache.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import shutil
import sys
import tempfile
import time
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Callable

import numpy as np
import pybullet as p

from gatenav.hal.camera_model import CORNER_ORDER
from gatenav.hal.camera_model import camera_pose as hal_camera_pose
from gatenav.sitl.camera import (
    camera_intrinsics,
    camera_mount,
    crop_offset,
    make_renderer,
    postprocess,
    renderer_class,
    vignetting_gain,
)
from gatenav.sitl.camera.registry import FALLBACKS
from gatenav.sitl.world import build_world, load_world
from gatenav.sitl.world.textures import textures_in_memory

from . import format as fmt
from .domains import HELD_OUT, RANDOM_SCENES, Scene, fixed_scene
from .labels import confirm_with_mask, corners_in_image, geometric_label, max_visible, project_corners
from .poses import PoseSampler
from .spec import DatasetConfig, DatasetError, class_plan, no_gate_plan

MASK_RETRIES = 3
# renders of a 0-visible sample before its no-gate / bars-only requirement is given up (the mask decides
# it; the poses aim for it, so most samples need one or two)
ZERO_RETRIES = 40
DEFAULT_POSE_SOURCE = {"synthetic": "random", "synthetic_wide": "random", "lab": "mixed", "unseen": "random"}

LABEL_CONVENTIONS = {
    "corners": f"target gate inner corners on the frame mid-plane, order {', '.join(CORNER_ORDER)} as the viewer sees them "
    "(GateInfo.corners_seen_from), (u, v) in network-input pixels, u right, v down, integer = pixel centre",
    "visible": "in the image and not hidden (corner_state 0); see gatenav/perception/offline/datasets/labels.py",
    "corner_state": {"0": "visible", "1": "behind the camera", "2": "outside the image", "3": "hidden (line of sight blocked)",
                     "4": "not confirmed by the segmentation mask",
                     "5": "self-hidden (seen obliquely, only the gate's own bar covers the mid-plane corner)"},
    "gate_present": f">= {fmt.GATE_PRESENT_MIN_PX} target-gate pixels in view",
    "other_gate_pixels": "pixels of every other gate in view (the segmentation mask): a second gate in the frame "
    f"from {fmt.GATE_PRESENT_MIN_PX}",
    "other_gate_distance": f"m, camera to the centre of the nearest other gate with >= {fmt.GATE_PRESENT_MIN_PX} pixels "
    "in view (inf: none); below distance: the target is seen past or through a nearer gate",
    "camera_frame": "x right, y down, z forward (optical)",
    "histogram_order": "samples with 4, 3, 2, 1, 0 visible corners",
}


@contextmanager
def _env(key: str, value: str):
    old = os.environ.get(key)
    os.environ[key] = value
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = old


def labelled_gate(world, target, intr, cam_pos, R):
    """The gate a view is labelled with: the nearest gate with all corners in front of the camera and at
    least one in the image (``gatenav.sitl.oracle``'s rule), else the pose's target. Labelling the drawn
    target instead made two-gate views ambiguous: with a corner of the near gate and the far gate in view,
    some samples said one and some the other, and the CNN learnt to report a gate that is not there."""
    return _labelled_gate(world, target, intr, cam_pos, R)[0]


def _labelled_gate(world, target, intr, cam_pos, R):
    """(``labelled_gate``, its ``labels.project_corners`` for this view): the label starts from the same
    projection, so it is computed once."""
    best, best_d, best_proj, target_proj = None, np.inf, None, None
    for g in world.gates:
        v = g.centre - cam_pos
        d = math.sqrt(v.dot(v))  # np.linalg.norm of a vector, without its checks
        if d >= best_d:
            continue
        proj = project_corners(g, intr, cam_pos, R)
        if g is target:
            target_proj = proj
        if proj[2].all() and corners_in_image(intr, proj).any():
            best, best_d, best_proj = g, d, proj
    if best is not None:
        return best, best_proj
    return target, project_corners(target, intr, cam_pos, R) if target_proj is None else target_proj


def _zero_ok(zero: str | None, label, seg: np.ndarray, world) -> bool:
    """A 0-visible view meets its requirement: "no_gate" no pixel of any gate in the mask, "bars" the
    labelled gate present (``labels.ViewLabel.gate_present``)."""
    if zero is None:
        return True
    if zero == "bars":
        return label.gate_present
    for g in world.gates:
        for body in g.body_ids:
            if (seg == body).any():
                return False
    return True


class ShardGenerator:
    """Renders shards of one dataset: one PyBullet client (one per process) and a renderer per scene.

    ``renderer`` names the renderer (``gatenav.sitl.camera.registry``); default ``cfg.camera.renderer``.
    """

    def __init__(self, cfg: DatasetConfig, *, renderer: str | None = None) -> None:
        self.cfg = cfg
        self.renderer_name = cfg.camera.renderer if renderer is None else renderer
        self.client = p.connect(p.DIRECT)
        self.intr = camera_intrinsics(cfg.camera)
        self.gain = vignetting_gain(cfg.camera)
        self._mount = camera_mount(cfg.camera)  # camera_pose(cfg, ...) rebuilds it on every call
        self.source = DEFAULT_POSE_SOURCE[cfg.domain] if cfg.pose_source == "domain" else cfg.pose_source
        self._fixed = fixed_scene(cfg.domain)
        self._built = None  # (scene, BuiltWorld) now in the client
        self._renderer = None  # draws the scene now in the client
        self._tex_dir = tempfile.mkdtemp(prefix="gatenav-ds-tex-") if self._fixed is None else None
        self._samplers: dict = {}
        self.stats = {"draws": 0, "mask_rejects": 0, "given_up": 0, "zero_rejects": 0}

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        try:
            p.disconnect(physicsClientId=self.client)
        except Exception:
            pass
        if self._tex_dir:
            shutil.rmtree(self._tex_dir, ignore_errors=True)

    def _build(self, scene: Scene):
        if self._built is not None and self._built[0] is scene:
            return self._built[1]
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        p.resetSimulation(physicsClientId=self.client)
        # the label rays need only collision shapes: the visuals (meshes, textures as PNG files) only for a
        # renderer that draws this client (tiny); a random room's textures are drawn once, kept in memory
        visuals = renderer_class(self.renderer_name).draws_client
        with nullcontext() if self._tex_dir is None else _env("GATENAV_CACHE", self._tex_dir), \
                nullcontext() if self._fixed is not None else textures_in_memory():
            world = build_world(self.client, scene.world, visuals=visuals)
            self._renderer = make_renderer(self.renderer_name, scene.world, shadows=self._shadows(scene),
                                           lighting=scene.lighting, client=self.client)
            if self._renderer.draws_client and not visuals:  # fell back to one that draws the client
                p.resetSimulation(physicsClientId=self.client)
                world = build_world(self.client, scene.world)
        if self._tex_dir is not None:
            for f in Path(self._tex_dir, "textures").glob("*.png"):  # loaded by the renderer: not needed on disk
                f.unlink()
        self._built = (scene, world)
        return world

    def _shadows(self, scene: Scene) -> bool:
        return scene.shadows if self.cfg.shadows == "domain" else self.cfg.shadows == "on"

    def sample(self, rng: np.random.Generator, scene: Scene, want: int, zero: str | None = None):
        """(image, label, cam_pos, R, shadows, target index) of one sample that should show ``want`` corners;
        ``zero`` ("no_gate", "bars" or None) what a 0-visible sample must show besides (``_zero_ok``)."""
        # the pose is drawn around a random target, but the label is the gate the mission servoes on: the
        # nearest gate with a corner in view (``labelled_gate``, the oracle's rule)
        world = self._build(scene)
        name = scene.targets[int(rng.integers(len(scene.targets)))] if len(scene.targets) > 1 else scene.targets[0]
        target = world.gate(name)
        key = (id(world), name)
        sampler = self._samplers.get(key)
        if sampler is None:  # one per (world, gate): its grid is computed once
            self._samplers = {key: PoseSampler(self.cfg, world, target, self.intr)} if len(self._samplers) > 8 else self._samplers
            sampler = self._samplers.setdefault(key, PoseSampler(self.cfg, world, target, self.intr))
        shadows = self._shadows(scene)
        best = None
        zero = zero if want == 0 else None
        for attempt in range(MASK_RETRIES + 1 if zero is None else ZERO_RETRIES):
            found = None
            for _ in range(self.cfg.max_tries):
                pose = sampler.draw(rng, want, self.source, zero)
                self.stats["draws"] += 1
                if pose is None:
                    continue
                cam_pos, R = hal_camera_pose(self._mount, pose.position, pose.quat)
                gate, proj = _labelled_gate(world, target, self.intr, cam_pos, R)
                if found is not None and max_visible(self.intr, proj) < want:
                    continue  # rays only hide corners: this view cannot be the one kept, so skip casting them
                label = geometric_label(self.client, gate, self.intr, cam_pos, R, projected=proj)
                hit = label.n_visible == want
                if found is None or hit:
                    found = (cam_pos, R, label, gate)
                if hit:
                    break
            if found is None:
                raise DatasetError(f"dataset error: no free camera pose found around gate {target.name!r}")
            cam_pos, R, label, gate = found
            if label.n_visible != want:
                self.stats["given_up"] += 1
            grey, seg = self._renderer.render(self.intr, cam_pos, R, segmentation=True)
            label = confirm_with_mask(label, seg, gate, tuple(g for g in world.gates if g is not gate), cam_pos)
            view = (grey, label, cam_pos, R, gate)
            if label.n_visible != want:
                self.stats["mask_rejects"] += 1
                # the latest view is kept, but not over an earlier one of the right count that missed
                # only the no-gate / bars requirement
                if best is None or zero is None or best[1].n_visible != want:
                    best = view
                continue
            best = view
            if _zero_ok(zero, label, seg, world):
                break
            self.stats["zero_rejects"] += 1
        grey, label, cam_pos, R, gate = best
        if scene.sensor_model:
            grey = postprocess(self.cfg.camera, grey, rng, self.gain)
        return grey, label, cam_pos, R, shadows, world.gates.index(gate)

    def shard(self, index: int, progress: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
        cfg = self.cfg
        start, stop = cfg.shard_range(index)
        rng = np.random.default_rng([cfg.seed, index])
        plan = class_plan(cfg.visibility_mix, start, stop)
        no_gate = no_gate_plan(cfg.no_gate_share, start, stop)
        n = stop - start
        h, w = self.intr.height, self.intr.width
        out = {name: np.zeros((n, *[(h if s == "H" else w if s == "W" else s) for s in shape]), dtype=dt)
               for name, (dt, shape) in fmt.FIELDS.items()}
        scenes_per_shard = math.ceil(cfg.shard_size / cfg.images_per_scene)
        scene = self._fixed
        for j in range(n):
            if self._fixed is None and j % cfg.images_per_scene == 0:
                scene = RANDOM_SCENES[cfg.domain](rng)
            zero = None if cfg.no_gate_share is None else "no_gate" if no_gate[j] else "bars"
            grey, lab, cam_pos, R, shadows, target = self.sample(rng, scene, int(plan[j]), zero)
            out["image"][j] = grey
            out["corners"][j] = lab.corners
            out["visible"][j] = lab.visible
            out["corner_state"][j] = lab.state
            out["gate_present"][j] = lab.gate_present
            out["gate_pixels"][j] = lab.gate_pixels
            out["other_gate_pixels"][j] = lab.other_gate_pixels
            out["other_gate_distance"][j] = lab.other_gate_distance
            out["distance"][j] = lab.distance
            out["gate_in_cam"][j] = lab.gate_in_cam
            out["gate_normal_in_cam"][j] = lab.gate_normal_in_cam
            out["from_front"][j] = lab.from_front
            out["cam_pos"][j] = cam_pos
            out["cam_R"][j] = R
            out["requested"][j] = plan[j]
            out["index"][j] = start + j
            out["scene"][j] = 0 if self._fixed is not None else index * scenes_per_shard + j // cfg.images_per_scene
            out["shadows"][j] = shadows
            out["target"][j] = target
            if progress is not None:
                progress(1)
        return out

    def write_shard(self, index: int, directory: Path, progress=None) -> dict:
        arrays = self.shard(index, progress)
        path = Path(directory) / fmt.shard_name(index)
        sha, size = fmt.write_shard(path, arrays, compress=self.cfg.compress)
        start, stop = self.cfg.shard_range(index)
        return {"index": index, "file": path.name, "start": start, "n": stop - start, "bytes": size, "sha256": sha,
                "visibility_histogram": fmt.visibility_histogram(arrays["visible"]),
                "gate_present": int(arrays["gate_present"].sum()),
                "zero_visible_gate_present": int((~arrays["visible"].any(1) & arrays["gate_present"]).sum())}


# --------------------------------------------------------------------------- worker processes

_WORKER: ShardGenerator | None = None


def _worker_init(cfg_data: dict) -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it terminates the pool
    global _WORKER
    _WORKER = ShardGenerator(DatasetConfig.model_validate(cfg_data))
    import atexit

    atexit.register(_WORKER.close)


def _worker_shard(args) -> dict:
    index, directory = args
    return _WORKER.write_shard(index, Path(directory))


# --------------------------------------------------------------------------- the run


def resolve_renderer(cfg: DatasetConfig) -> DatasetConfig:
    """``cfg`` with ``camera.renderer`` set to what will draw here: a renderer that cannot start
    (gl without EGL) is replaced by its fallback, said in one line by this process, so that the
    manifest names what drew the images and spawned workers do not each say it again."""
    name = cfg.camera.renderer
    if name not in FALLBACKS:  # it starts, or it raises when the generator builds it
        return cfg
    # the smallest shipped world: only whether the renderer starts here matters
    with make_renderer(name, load_world("empty_room")) as renderer:
        drawn = renderer.name
    if drawn == name:
        return cfg
    return cfg.model_copy(update={"camera": cfg.camera.model_copy(update={"renderer": drawn})})


def _base_manifest(cfg: DatasetConfig) -> dict:
    intr = camera_intrinsics(cfg.camera)
    x0, y0 = crop_offset(cfg.camera)
    return {
        "format": fmt.FORMAT_NAME,
        "format_version": fmt.FORMAT_VERSION,
        "generator": {"module": "gatenav.perception.offline.datasets.generate", "config": cfg.model_dump(mode="json")},
        "seed": cfg.seed,
        "domain": cfg.domain,
        "held_out": HELD_OUT if cfg.domain == "unseen" else None,
        "intrinsics": {"width": intr.width, "height": intr.height, "fx": intr.fx, "fy": intr.fy, "cx": intr.cx,
                       "cy": intr.cy, "name": intr.name},
        "crop": {"output": cfg.camera.output, "sensor_size": list(cfg.camera.sensor_size),
                 "size": [intr.width, intr.height], "offset_on_sensor": [x0, y0]},
        "labels": LABEL_CONVENTIONS,
        "n_requested": cfg.n,
        "shard_size": cfg.shard_size,
        "n_shards": cfg.n_shards,
    }


def _finish_manifest(manifest: dict, cfg: DatasetConfig, shards: dict[int, dict]) -> dict:
    listed = [shards[i] for i in sorted(shards)]
    hist = [sum(s["visibility_histogram"][k] for s in listed) for k in range(5)]
    n = sum(s["n"] for s in listed)
    requested = np.bincount(4 - class_plan(cfg.visibility_mix, 0, cfg.n), minlength=5).tolist()
    manifest = dict(manifest)
    manifest.update({
        "shards": listed,
        "n_images": n,
        "complete": len(listed) == cfg.n_shards,
        "visibility_histogram": {
            "order": "4, 3, 2, 1, 0 visible corners",
            "requested_mix": list(cfg.visibility_mix),
            "requested_counts": requested,
            "achieved_counts": hist,
            "achieved_mix": [round(h / n, 6) if n else 0.0 for h in hist],
        },
        "gate_present": sum(s["gate_present"] for s in listed),
        # 0-visible samples showing the gate's bars; the other 0-visible ones show no labelled-gate pixel
        # (with ``no_gate_share`` set: no pixel of any gate). Shards of older versions lack the count
        "zero_visible_gate_present": sum(s.get("zero_visible_gate_present", 0) for s in listed),
    })
    return manifest


def _existing_shards(directory: Path, cfg: DatasetConfig, manifest_base: dict) -> dict[int, dict]:
    """Shards a previous run of the same config completed (listed in its manifest, file intact by size)."""
    path = directory / fmt.MANIFEST
    if not path.exists():
        return {}
    old = fmt.read_manifest(directory)
    old_cfg = old.get("generator", {}).get("config", {})
    # a field missing from an older manifest was then None (``no_gate_share``): the same dataset
    diff = sorted(k for k in set(old_cfg) | set(manifest_base["generator"]["config"])
                  if old_cfg.get(k) != manifest_base["generator"]["config"].get(k))
    if diff:
        raise DatasetError(f"dataset error: {directory} holds a different dataset (differs in {', '.join(diff[:4])}); "
                           "use another --out or remove it")
    done = {}
    for sh in old.get("shards", []):
        f = directory / sh["file"]
        if f.exists() and f.stat().st_size == sh["bytes"] and fmt.sha256_file(f) == sh["sha256"]:
            done[int(sh["index"])] = sh
    return done


class Progress:
    """A one-line progress bar on a stream (stderr): count, rate, eta."""

    def __init__(self, total: int, stream=None, initial: int = 0, width: int = 30) -> None:
        self.total, self.done, self.width = total, initial, width
        self.stream = sys.stderr if stream is None else stream
        self.t0 = time.monotonic()
        self.start_done = initial
        self._last = 0.0
        self.draw(force=True)

    def __call__(self, k: int = 1) -> None:
        self.done += k
        self.draw()

    def draw(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last < 0.2 and self.done < self.total:
            return
        self._last = now
        frac = self.done / self.total if self.total else 1.0
        rate = (self.done - self.start_done) / max(now - self.t0, 1e-9)
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        bar = "#" * int(frac * self.width)
        eta_s = f"{eta:5.0f}s" if math.isfinite(eta) else "    ?"
        self.stream.write(f"\r[{bar:<{self.width}}] {self.done}/{self.total} images {rate:6.1f} img/s eta {eta_s}")
        self.stream.flush()

    def close(self) -> None:
        self.draw(force=True)
        self.stream.write("\n")
        self.stream.flush()


def generate_dataset(cfg: DatasetConfig, out_dir: str | os.PathLike, workers: int = 1, progress: bool | object = False,
                     stop_after_shards: int | None = None) -> dict:
    """Generate (or resume) the dataset ``cfg`` in ``out_dir``; returns the final manifest.

    ``progress``: False, True (bar on stderr) or a stream. ``stop_after_shards``
    ends the run after that many new shards (used to test resuming).
    """
    if workers < 1:
        raise DatasetError(f"dataset error: --workers must be >= 1, got {workers}")
    cfg = resolve_renderer(cfg)
    directory = Path(out_dir)
    directory.mkdir(parents=True, exist_ok=True)
    for tmp in directory.glob("*.tmp"):  # a previous run stopped while writing: never part of the dataset
        tmp.unlink()
    base = _base_manifest(cfg)
    shards = _existing_shards(directory, cfg, base)
    todo = [i for i in range(cfg.n_shards) if i not in shards]
    if stop_after_shards is not None:
        todo = todo[:stop_after_shards]
    fmt.write_manifest(directory, _finish_manifest(base, cfg, shards))
    bar = None
    if progress:
        bar = Progress(cfg.n, stream=None if progress is True else progress, initial=sum(s["n"] for s in shards.values()))

    def done(info: dict) -> None:
        shards[info["index"]] = info
        fmt.write_manifest(directory, _finish_manifest(base, cfg, shards))

    try:
        if workers == 1 or len(todo) <= 1:
            gen = ShardGenerator(cfg)
            try:
                for i in todo:
                    done(gen.write_shard(i, directory, progress=bar))
            finally:
                gen.close()
        else:
            ctx = mp.get_context("spawn")
            with ctx.Pool(min(workers, len(todo)), initializer=_worker_init, initargs=(cfg.model_dump(mode="json"),)) as pool:
                for info in pool.imap_unordered(_worker_shard, [(i, str(directory)) for i in todo]):
                    done(info)
                    if bar is not None:
                        bar(info["n"])
                pool.close()
                pool.join()
    finally:
        if bar is not None:
            bar.close()
    return fmt.read_manifest(directory)
