"""Camera rendering cost: a renderer in-process, and the RenderWorker pipeline.

    python benchmarks/bench_render.py [--world two_gates] [--frames 100] [--busy-ms 6] [--renderer tiny]

First every registered renderer ("tiny", "gl", ...) side by side in this sitting: median ms per
frame at 160x160 and 324x244 (and 160x160 with the segmentation mask), and each one's speed-up over
"tiny" (run it under ``taskset -c 0`` for one core). Then the median ms per frame of the renderer (``gatenav.sitl.camera.make_renderer``, TinyRenderer
by default) at 160x160 (crop) and
324x244 (full sensor), with and without shadows, the cost of the
post-processing, and the throughput of the RenderWorker pipeline: one main
thread that submits frame i+1, does ``--busy-ms`` of other work (standing in
for physics and control), then collects frame i, against the same loop
rendering in-process.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time

import numpy as np
import pybullet as p

from gatenav.config import CameraConfig
from gatenav.sitl.camera import DEFAULT_RENDERER, HimaxCamera, RenderWorker, available_renderers, make_renderer
from gatenav.sitl.world import load_world


def poses(n: int, seed: int = 0):
    """Poses along the two-gate circuit: near the x axis at ~1 m, facing +x or -x, a little tilted."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        x = rng.uniform(-2.0, 1.0)
        yaw = 0.0 if i % 2 == 0 else math.pi
        q = p.getQuaternionFromEuler([rng.normal(0, 0.05), rng.normal(0, 0.05), yaw + rng.normal(0, 0.2)])
        out.append(([x, rng.normal(0, 0.3), 1.0 + rng.normal(0, 0.1)], q))
    return out


def busy(ms: float) -> None:
    end = time.perf_counter() + ms / 1000.0
    while time.perf_counter() < end:
        pass


def median_ms(fn, items) -> float:
    times = []
    for it in items:
        t = time.perf_counter()
        fn(it)
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def frame_ms(name: str, spec, ps, cases=(("crop", False),)) -> tuple[list[float], str]:
    """Median ms per frame of renderer ``name`` over poses ``ps``, one per (output, segmentation) case,
    and what drew (a renderer that cannot start falls back, and says so)."""
    with make_renderer(name, spec) as renderer:
        drawn_by = type(renderer).__name__ + (f" on {renderer.device}" if hasattr(renderer, "device") else "")
        row = []
        for output, seg in cases:
            cam = HimaxCamera(CameraConfig(output=output), np.random.default_rng(0), spec)
            cam.render_raw(renderer, *ps[0], segmentation=seg)  # warm-up
            row.append(median_ms(lambda pq: cam.render_raw(renderer, *pq, segmentation=seg), ps))
    return row, drawn_by


def compare_renderers(spec, ps) -> None:
    """Every renderer on the same poses, one after the other in this process: comparable numbers."""
    print("\nrenderers side by side (this sitting), median ms/frame; x: tiny's time / this one's")
    rows = {}
    for name in available_renderers():
        row, drawn_by = frame_ms(name, spec, ps, (("crop", False), ("full", False), ("crop", True)))
        rows[name] = row
        base = rows.get("tiny", row)
        cells = "  ".join(f"{label} {ms:6.2f} ms (x{b / ms:4.1f})"
                          for label, ms, b in zip(("160x160", "324x244", "160x160+seg"), row, base))
        print(f"  {name:5s} {cells}  [{drawn_by}]")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="two_gates")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--busy-ms", type=float, default=6.0)
    ap.add_argument("--renderer", default=DEFAULT_RENDERER, choices=available_renderers())
    args = ap.parse_args()

    spec = load_world(args.world)
    ps = poses(args.frames)
    print(f"world {spec.name}, {args.frames} frames, renderer {args.renderer}, pid {os.getpid()}")
    compare_renderers(spec, ps)

    print("\nin-process render, median ms/frame")
    for shadows in (False, True):
        with make_renderer(args.renderer, spec, shadows=shadows) as renderer:
            for output, size in (("crop", "160x160"), ("full", "324x244")):
                cam = HimaxCamera(CameraConfig(output=output, shadows=shadows), np.random.default_rng(0), spec)
                cam.render_raw(renderer, *ps[0])  # warm-up
                ms = median_ms(lambda pq: cam.render_raw(renderer, *pq), ps)
                print(f"  {size:8s} shadows={'on ' if shadows else 'off'}  {ms:6.2f} ms")

    cfg = CameraConfig()
    cam = HimaxCamera(cfg, np.random.default_rng(0), spec, renderer=args.renderer)
    renderer = cam.make_renderer()
    for output in ("crop", "full"):
        post = HimaxCamera(CameraConfig(output=output, motion_blur=True), np.random.default_rng(0), spec)
        raw = post.render_raw(renderer, *ps[0])
        ms = median_ms(lambda pq: post.postprocess(raw, pq[1], [0.5, 0.2, 0.0], [0.0, 0.0, 1.5]), ps)
        print(f"  postprocess {output} (blur, vignetting, noise): {ms:.2f} ms")

    n = args.frames
    print(f"\npipeline at 160x160, main loop busy {args.busy_ms:.1f} ms per frame (one main thread)")

    t = time.perf_counter()
    for pq in ps:
        busy(args.busy_ms)
        cam.render_raw(renderer, *pq)
    serial = (time.perf_counter() - t) / n * 1e3
    print(f"  in-process, serial:        {serial:6.2f} ms/frame  ({1000 / serial:6.1f} frames/s)")
    renderer.close()

    t0 = time.perf_counter()
    with RenderWorker(cfg, spec, renderer=args.renderer) as worker:
        worker.wait_ready()
        start = (time.perf_counter() - t0) * 1e3
        worker.submit(0, *ps[0])
        worker.collect(0)
        for busy_ms in (args.busy_ms, 0.0):
            waits = []
            t = time.perf_counter()
            worker.submit(1, *ps[0])
            for i in range(1, n + 1):
                if i < n:
                    worker.submit(i + 1, *ps[i % n])
                busy(busy_ms)
                tw = time.perf_counter()
                worker.collect(i)
                waits.append((time.perf_counter() - tw) * 1e3)
            per = (time.perf_counter() - t) / n * 1e3
            label = f"worker, overlapped, busy {busy_ms:.0f} ms"
            print(
                f"  {label:27s} {per:6.2f} ms/frame  ({1000 / per:6.1f} frames/s), "
                f"median wait in collect {statistics.median(waits):.2f} ms"
            )
    print(f"  worker start-up (spawn + world build): {start:.0f} ms")


if __name__ == "__main__":  # required: the worker is started with the "spawn" method
    main()
