"""Which gate-free frames a detector calls "gate present", by the frame's mean brightness.

    python scripts/negatives_by_brightness.py data/unseen_nogate_49 [data/lab_nogate_47 ...] [--model cnn]
        [--precision int8] [--bins 0,60,90,120,256]

For each dataset (made with ``gatenav dataset generate --no-gate ...``): its gate-free frames
(``gate_present`` false) binned by their mean pixel value (DN), and in each bin the share the detector
calls present at its own threshold (the one ``gatenav eval`` uses) with a 95 % Wilson interval, and the
bin's mean pixel standard deviation. The analysis behind docs/models.md, "which empty views the head calls
a gate".
"""

from __future__ import annotations

import argparse

import numpy as np

from gatenav.perception.offline.data import load_arrays
from gatenav.perception.offline.eval_stats import rate
from gatenav.perception.offline.evaluate import thresholds
from gatenav.perception.registry import build_detector


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("datasets", nargs="+")
    ap.add_argument("--model", default="cnn")
    ap.add_argument("--weights", default=None)
    ap.add_argument("--precision", default="int8", choices=("float", "int8"))
    ap.add_argument("--bins", default="0,60,90,120,256", help="bin edges of the mean pixel value (DN)")
    args = ap.parse_args()
    det = build_detector(args.model, args.weights, args.precision, "onnxruntime", threads=2)
    present_thr, _ = thresholds(det)
    edges = [float(x) for x in args.bins.split(",")]
    print(f"{det.name} {args.precision}, present >= {present_thr:.3f}")
    for d in args.datasets:
        a = load_arrays(d)
        _, _, present = det.predict(a["image"])
        free = ~a["gate_present"].astype(bool)
        img = a["image"].reshape(len(a["image"]), -1).astype(np.float64)
        mean, std = img.mean(axis=1), img.std(axis=1)
        called = present >= present_thr
        r = rate(called[free])
        print(f"{d}: {int(free.sum())} gate-free frames, called present {100 * r['rate']:.1f} % "
              f"[{100 * r['ci95'][0]:.1f}, {100 * r['ci95'][1]:.1f}]")
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = free & (mean >= lo) & (mean < hi)
            if not sel.any():
                continue
            r = rate(called[sel])
            print(f"  mean {lo:5.0f}..{hi:<5.0f} DN: {int(sel.sum()):4d} frames, called present "
                  f"{100 * r['rate']:5.1f} % [{100 * r['ci95'][0]:.1f}, {100 * r['ci95'][1]:.1f}], "
                  f"pixel std {std[sel].mean():5.1f}")


if __name__ == "__main__":
    main()
