"""Detector latency per frame (batch 1, one CPU thread) and training throughput.

    python benchmarks/bench_models.py              # ~1 min
    python benchmarks/bench_models.py --json out.json

For frontnet, fcnn and crupi: median and p90 latency of one 160x160 frame in
float torch, float onnxruntime and int8 onnxruntime (as the detectors run it: the
layers that sum few products as float sums, ``float_sums.py``; and the file's
graph as it is, the same bits) (the shipped weights when
present, else a freshly exported untrained net: same cost), one intra-op
thread; the dummy in torch. Then training throughput (images/s, batch 64,
forward + backward + Adam step, with and without the batched augmentation) on
``--train-threads`` threads. The GAP8 needs 33 ms per frame; timings on a
shared 2-core machine are noisy, relative only.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def _lat(fn, n: int) -> tuple[float, float]:
    for _ in range(10):
        fn()
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts) * 1e3), float(np.percentile(ts, 90) * 1e3)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300, help="timed frames per case")
    ap.add_argument("--train-steps", type=int, default=6)
    ap.add_argument("--train-threads", type=int, default=2)
    ap.add_argument("--json")
    args = ap.parse_args(argv)

    import torch

    from gatenav.perception.offline.data import TorchAugmenter
    from gatenav.perception.offline.export import export_onnx
    from gatenav.perception.registry import build_detector, build_model
    from gatenav.perception.offline.quantize import quantize_onnx
    from gatenav.perception.runtime import WEIGHTS_DIR, OnnxDetector, TorchDetector
    from gatenav.perception.offline.train import loss_fn

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (1, 1, 160, 160)).astype(np.float32) / 255
    calib = rng.integers(0, 256, (32, 160, 160), dtype=np.uint8)
    rows = []
    with tempfile.TemporaryDirectory() as td:
        for name in ("frontnet", "fcnn", "crupi", "dummy"):
            shipped = (WEIGHTS_DIR / f"{name}.pt").exists()
            if shipped:
                dt = build_detector(name, precision="float", runtime="torch", threads=1)
            else:
                dt = TorchDetector(build_model(name), name, threads=1)
            cases = {"float torch": dt}
            if name != "dummy":
                f = WEIGHTS_DIR / f"{name}.onnx"
                q = WEIGHTS_DIR / f"{name}_int8.onnx"
                if not (f.exists() and q.exists()):
                    f = export_onnx(dt.model, Path(td) / f"{name}.onnx", name)
                    q = quantize_onnx(f, Path(td) / f"{name}_int8.onnx", calib)
                cases["float onnxruntime"] = OnnxDetector(f, threads=1)
                cases["int8 onnxruntime"] = OnnxDetector(q, threads=1)  # few-product layers as float sums
                cases["int8 file graph"] = OnnxDetector(q, threads=1, float_sums=False)  # the same bits, slower
            for case, det in cases.items():
                med, p90 = _lat(lambda: det.raw(frame), args.n)
                rows.append({"model": name, "backend": case, "median_ms": med, "p90_ms": p90,
                             "weights": "shipped" if shipped else "untrained"})
                print(f"{name:9s} {case:18s} median {med:6.3f} ms  p90 {p90:6.3f} ms", flush=True)
    torch.set_num_threads(args.train_threads)
    train_rows = []
    x = torch.rand(64, 1, 160, 160)
    c = torch.rand(64, 4, 2) * 160
    v = torch.ones(64, 4, dtype=bool)
    p = torch.ones(64, dtype=bool)
    aug = TorchAugmenter()
    g = torch.Generator().manual_seed(0)
    for name in ("frontnet", "fcnn", "crupi"):
        m = build_model(name).train()
        opt = torch.optim.Adam(m.parameters(), lr=1e-3)
        for with_aug in (False, True):
            def step():
                xx, cc, vv = aug(x, c, v, g) if with_aug else (x, c, v)
                loss, _ = loss_fn(m.kind, m(xx), cc, vv, p)
                opt.zero_grad()
                loss.backward()
                opt.step()
            step()
            t = time.perf_counter()
            for _ in range(args.train_steps):
                step()
            ips = 64 * args.train_steps / (time.perf_counter() - t)
            train_rows.append({"model": name, "augment": with_aug, "images_per_s": ips, "threads": args.train_threads})
            print(f"train {name:9s} augment={with_aug!s:5s} {ips:6.0f} images/s ({args.train_threads} threads)",
                  flush=True)
    print("\n| model | float torch (ms) | float onnxruntime (ms) | int8 onnxruntime (ms) | int8, the file's graph (ms) |"
          "\n| --- | --- | --- | --- | --- |")
    for name in ("frontnet", "fcnn", "crupi", "dummy"):
        r = {x["backend"]: x for x in rows if x["model"] == name}
        cells = [f"{r[b]['median_ms']:.3f}" if b in r else "-" for b in ("float torch", "float onnxruntime",
                                                                          "int8 onnxruntime", "int8 file graph")]
        print(f"| {name} | " + " | ".join(cells) + " |")
    if args.json:
        Path(args.json).write_text(json.dumps({"latency": rows, "training": train_rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
