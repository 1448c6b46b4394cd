"""Dataset generation throughput and the visibility histogram against the requested mix.

    python benchmarks/bench_dataset.py                 # ~1 min on 2 cores
    python benchmarks/bench_dataset.py --n 10000       # the issue's 10k-image histogram run

Prints, at 160 x 160 (the network input):
* images/s on one core (``workers=1``, in this process) in the textured
  synthetic domain with shadows off and on, and in the lab domain,
  plus the render-only cost of the same views (the ceiling);
* images/s with 2 worker processes (wall clock, start-up included);
* the visible-corner histogram of an ``--n``-image run against the requested mix.
Datasets are written to a temporary directory and deleted.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np


def rate(cfg, workers: int, tmp: str) -> tuple[float, dict]:
    from gatenav.perception.offline.datasets.generate import generate_dataset

    out = tempfile.mkdtemp(dir=tmp)
    t = time.perf_counter()
    m = generate_dataset(cfg, out, workers=workers)
    return m["n_images"] / (time.perf_counter() - t), m


def render_only(domain: str, shadows: bool, n: int = 150) -> float:
    """Images/s of the renderer alone (grey + segmentation) over the poses of a small dataset."""
    from gatenav.config import CameraConfig
    from gatenav.perception.offline.datasets.domains import RANDOM_SCENES, fixed_scene
    from gatenav.sitl.camera import DEFAULT_RENDERER, camera_intrinsics, make_renderer
    from gatenav.sitl.world import gate_geometry

    scene = fixed_scene(domain) or RANDOM_SCENES[domain](np.random.default_rng(0))
    renderer = make_renderer(DEFAULT_RENDERER, scene.world, shadows=shadows, lighting=scene.lighting)
    intr = camera_intrinsics(CameraConfig())
    g = gate_geometry(scene.world.gates[0])
    rng = np.random.default_rng(0)
    poses = []
    for _ in range(n):
        eye = g.centre - g.normal * rng.uniform(1, 4) + g.right * rng.uniform(-1, 1)
        eye[2] = rng.uniform(0.5, 1.5)
        z = g.centre - eye
        z /= np.linalg.norm(z)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        poses.append((eye, np.column_stack([x, np.cross(z, x), z])))
    t = time.perf_counter()
    for eye, r in poses:
        renderer.render(intr, eye, r, segmentation=True)
    dt = time.perf_counter() - t
    renderer.close()
    return n / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="images in the histogram run (default 2000)")
    ap.add_argument("--rate-n", type=int, default=384, help="images per throughput run (default 384)")
    ap.add_argument("--domain", default="lab", choices=("synthetic", "synthetic_wide", "lab", "unseen"), help="domain of the histogram run")
    ap.add_argument("--workers", type=int, default=2, help="workers of the histogram run (default 2)")
    args = ap.parse_args()

    from gatenav.perception.offline.datasets.spec import DatasetConfig

    print(f"cores: {os.cpu_count()}; 160x160; throughput runs of {args.rate_n} images (shards of 64)")
    with tempfile.TemporaryDirectory(prefix="gatenav-bench-ds-") as tmp:
        base = dict(n=args.rate_n, shard_size=64, seed=1)
        for domain, shadows in (("synthetic", "off"), ("synthetic", "on"), ("lab", "off"), ("unseen", "off")):
            r, m = rate(DatasetConfig(domain=domain, shadows=shadows, **base), 1, tmp)
            ceiling = render_only(domain, shadows == "on")
            print(f"  {domain:9s} shadows {shadows:3s}  1 core: {r:6.1f} img/s   render only (grey+mask): {ceiling:6.1f} img/s")
        for domain in ("synthetic", "lab"):
            r, _ = rate(DatasetConfig(domain=domain, shadows="off", **{**base, "n": 2 * args.rate_n}), 2, tmp)
            print(f"  {domain:9s} shadows off  2 workers: {r:6.1f} img/s (wall clock, start-up included)")

        cfg = DatasetConfig(domain=args.domain, n=args.n, seed=0)
        t = time.perf_counter()
        _, m = rate(cfg, args.workers, tmp)
        h = m["visibility_histogram"]
        print(f"histogram run: {args.domain}, {m['n_images']} images, {args.workers} workers, "
              f"{m['n_images'] / (time.perf_counter() - t):.1f} img/s")
        print("  visible corners      4        3        2        1        0")
        print("  requested  " + " ".join(f"{100 * x:7.2f}%" for x in h["requested_mix"]))
        print("  achieved   " + " ".join(f"{100 * x:7.2f}%" for x in h["achieved_mix"]))
        print("  counts     " + " ".join(f"{x:8d}" for x in h["achieved_counts"]))


if __name__ == "__main__":
    main()
