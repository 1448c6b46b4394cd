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

    python benchmarks/bench_dataset.py --a /tmp/before [--b .] [--pairs 2] [--domains lab synthetic unseen]

compares two checkouts instead, in alternating pairs: per domain and side, one fresh process (``taskset -c
--core``, gatenav from that checkout) generates the same ``--images``-image, one-shard dataset (the gl
renderer) three times and reports the median of the last two runs' images/s (the first pays the process's
one-off set-up) and the shard's sha256: the two sides must write the same bytes.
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


_CHILD = """
import json, sys, tempfile, time
from gatenav.config import CameraConfig
from gatenav.perception.offline.datasets.spec import DatasetConfig
from gatenav.perception.offline.datasets.generate import generate_dataset
import gatenav
if __name__ == "__main__":
    job = json.loads(sys.argv[1])
    domain, n = job["domain"], int(job["n"])
    cfg = DatasetConfig(domain=domain, n=n, shard_size=n, seed=1, camera=CameraConfig(renderer="gl"))
    rates, sha = [], None
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(3):
            t = time.perf_counter()
            m = generate_dataset(cfg, f"{tmp}/{k}", workers=1)
            rates.append(n / (time.perf_counter() - t))
            sha = sha or m["shards"][0]["sha256"]
            assert m["shards"][0]["sha256"] == sha
    print(json.dumps({"rates": rates, "sha": sha, "from": gatenav.__file__}))
"""


def compare(args) -> None:
    """Two checkouts' images/s in alternating pairs, and whether they write the same shard bytes."""
    import statistics
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_ab import run_one  # a checkout's child in a fresh process, checked to import that checkout

    sides = (("A", Path(args.a)), ("B", Path(args.b)))
    print(f"{args.images} images a run, one shard, gl, one process on core {args.core}; A: {args.a}, B: {args.b}; "
          f"load {os.getloadavg()[0]:.2f}", flush=True)
    ratios: dict[str, list] = {d: [] for d in args.domains}
    same = True
    for k in range(args.pairs):
        for domain in args.domains:
            got = {}
            for name, checkout in sides:
                got[name] = run_one(checkout.resolve(), {"domain": domain, "n": args.images}, args.core, child=_CHILD)
            a, b = (statistics.median(got[x]["rates"][1:]) for x in ("A", "B"))
            equal = got["A"]["sha"] == got["B"]["sha"]
            same &= equal
            ratios[domain].append(b / a)
            print(f"  pair {k + 1} {domain:14s} A {a:6.1f}  B {b:6.1f} img/s  B/A {b / a:.3f}  same bytes: {equal}",
                  flush=True)
    for domain, r in ratios.items():
        print(f"{domain:14s} median B/A {statistics.median(r):.3f} (range {min(r):.3f}-{max(r):.3f})")
    print(f"every pair wrote the same shard bytes: {same}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", help="compare two checkouts: the 'before' one (see the module docstring)")
    ap.add_argument("--b", default=".", help="with --a: the 'after' checkout (default: this one)")
    ap.add_argument("--pairs", type=int, default=2, help="with --a: alternating pairs (default 2)")
    ap.add_argument("--domains", nargs="+", default=["lab", "synthetic", "unseen"],
                    choices=("synthetic", "synthetic_wide", "lab", "unseen"), help="with --a: the domains")
    ap.add_argument("--images", type=int, default=256, help="with --a: images a run (default 256)")
    ap.add_argument("--core", type=int, default=1, help="with --a: the core (default 1)")
    ap.add_argument("--n", type=int, default=2000, help="images in the histogram run (default 2000)")
    ap.add_argument("--rate-n", type=int, default=384, help="images per throughput run (default 384)")
    ap.add_argument("--domain", default="lab", choices=("synthetic", "synthetic_wide", "lab", "unseen"), help="domain of the histogram run")
    ap.add_argument("--workers", type=int, default=2, help="workers of the histogram run (default 2)")
    args = ap.parse_args()
    if args.a:
        compare(args)
        return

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
