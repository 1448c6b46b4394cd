"""Table II: size, cost and corner RMSE of every model, float32 and int8, lab test and unseen room.

RMSE (px) is over the *visible* corners (``visible`` label) and over both
coordinates: sqrt(mean((du^2 + dv^2) / 2)), i.e. the RMSE of the 8-vector of
coordinates restricted to visible corners, the paper's "RMSE over the four
corners". It is also broken down by the number of visible corners in the
image (1..4). Besides, per split: the mean Euclidean corner error, the
visibility accuracy (per corner, our head vs the label) and the gate-present
accuracy (images with >= 10 gate pixels).

float32 runs the ``.pt`` weights in torch; int8 runs the ``_int8.onnx`` file in
onnxruntime. The models are the detector registry's (``perception/registry.py``);
one it ships in float only (the dummy) has no int8 cells.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .counting import count, receptive_field
from gatenav.perception.models.decode import VIS_THRESHOLD
from gatenav.perception.registry import build_detector, build_model, detector_names, detector_spec

PAPER = {  # the paper's Table II (real lab images), by registry name
    "frontnet": {"float": 1.40, "int8": 1.45},
    "fcnn": {"float": 6.28, "int8": 6.31},
    "crupi": {"float": 10.40, "int8": None},
    "dummy": {"float": 25.21, "int8": None},
}


def rmse_px(pred: np.ndarray, corners: np.ndarray, visible: np.ndarray) -> float:
    vis = np.asarray(visible, dtype=bool)
    if not vis.any():
        return float("nan")
    d2 = ((np.asarray(pred, dtype=np.float64) - np.asarray(corners, dtype=np.float64)) ** 2).sum(-1)
    return math.sqrt(float(d2[vis].mean()) / 2.0)


def metrics(pred, vis_prob, present_prob, labels: dict) -> dict:
    corners, visible, present = labels["corners"], labels["visible"].astype(bool), labels["gate_present"].astype(bool)
    nvis = visible.sum(1)
    d = np.sqrt(((pred - corners) ** 2).sum(-1))
    out = {
        "n_images": int(len(corners)),
        "rmse_px": rmse_px(pred, corners, visible),
        "mean_error_px": float(d[visible].mean()) if visible.any() else float("nan"),
        "rmse_by_visible": {},
        "visibility_accuracy": float(((vis_prob >= VIS_THRESHOLD) == visible).mean()),
        "gate_present_accuracy": float(((present_prob >= VIS_THRESHOLD) == present).mean()),
    }
    for k in range(5):
        sel = nvis == k
        out["rmse_by_visible"][str(k)] = {"n": int(sel.sum()),
                                         "rmse_px": rmse_px(pred[sel], corners[sel], visible[sel]) if k else None}
    return out


def evaluate_detector(det, labels: dict) -> dict:
    pred, vis, present = det.predict(labels["image"])
    return metrics(pred, vis, present, labels)


def build_table(splits: dict[str, str], models=None, weights_dir: str | Path | None = None,
                limit: int | None = None, log=None) -> dict:
    """{model: {counts, results: {split: {float: metrics, int8: metrics}}}} for the given dataset dirs;
    ``models``: registry names (default every registered one)."""
    from .data import load_arrays
    from gatenav.perception.runtime import WEIGHTS_DIR

    wd = Path(weights_dir) if weights_dir else WEIGHTS_DIR
    data = {s: load_arrays(d, limit) for s, d in splits.items()}
    table = {"splits": {s: str(d) for s, d in splits.items()}, "models": {}}
    for name in (detector_names() if models is None else models):
        m = build_model(name)
        row = {"counts": {**count(m), "params_with_aux": count(m, include_aux=True)["params"],
                          "receptive_field_px": receptive_field(m)}, "results": {}, "paper": PAPER.get(name)}
        dets = {"float": build_detector(name, wd / f"{name}.pt", "float", "torch", threads=None)}
        if "int8" in detector_spec(name).precisions and (wd / f"{name}_int8.onnx").exists():
            dets["int8"] = build_detector(name, wd / f"{name}_int8.onnx", "int8", "onnxruntime")
        for s, lab in data.items():
            row["results"][s] = {p: evaluate_detector(d, lab) for p, d in dets.items()}
            if log:
                print(f"[eval] {name} {s}: " + ", ".join(f"{p} {r['rmse_px']:.2f} px"
                                                         for p, r in row["results"][s].items()), file=log, flush=True)
        table["models"][name] = row
    return table


def _f(x, nd=2):
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"


def table_markdown(table: dict) -> str:
    splits = list(table["splits"])
    head = ["model", "params", "MMAC", "memory (MiB)"]
    for s in splits:
        head += [f"RMSE {s} float32 (px)", f"RMSE {s} int8 (px)"]
    head += ["paper float / int8 (px)"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for name, row in table["models"].items():
        c = row["counts"]
        cells = [name, f"{c['params']:,}", f"{c['macs'] / 1e6:.2f}", f"{c['memory_mib']:.2f}"]
        for s in splits:
            r = row["results"][s]
            cells += [_f(r["float"]["rmse_px"]), _f(r.get("int8", r["float"])["rmse_px"]) if "int8" in r else "-"]
        p = row.get("paper") or {}
        cells.append(f"{_f(p.get('float'))} / {_f(p.get('int8'))}")
        lines.append("| " + " | ".join(cells) + " |")
    out = ["\n".join(lines), ""]
    # breakdown by visible corners (float / int8)
    for s in splits:
        out.append(f"RMSE (px) by number of visible corners, {s}, float32 / int8:")
        out.append("")
        h = ["model"] + [f"{k} visible (n={next(iter(table['models'].values()))['results'][s]['float']['rmse_by_visible'][str(k)]['n']})"
                         for k in (4, 3, 2, 1)] + ["visibility acc.", "gate-present acc."]
        out.append("| " + " | ".join(h) + " |")
        out.append("|" + " --- |" * len(h))
        for name, row in table["models"].items():
            r = row["results"][s]
            cells = [name]
            for k in (4, 3, 2, 1):
                fl = r["float"]["rmse_by_visible"][str(k)]["rmse_px"]
                i8 = r["int8"]["rmse_by_visible"][str(k)]["rmse_px"] if "int8" in r else None
                cells.append(f"{_f(fl)} / {_f(i8)}")
            cells += [f"{r['float']['visibility_accuracy']:.3f}", f"{r['float']['gate_present_accuracy']:.3f}"]
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def write_json(table: dict, path: str | Path) -> None:
    Path(path).write_text(json.dumps(table, indent=1, default=float))
