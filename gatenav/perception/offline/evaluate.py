"""Table II and the statistics behind it: size, cost and corner error of every model, float32 and int8.

Splits: ``lab`` (one or several lab test sets, e.g. seeds), ``unseen`` (the
unseen room) and ``no_gate`` (frames with no visible corner: gate-free and
bars-only). Each split's metrics are over its pooled images, and each set's
RMSE is listed too (``per_set``, ``rmse_per_set``) so the spread between seeds
is in view.

RMSE (px) is over the *visible* corners (``visible`` label) and over both
coordinates: sqrt(mean((du^2 + dv^2) / 2)), i.e. the RMSE of the 8-vector of
coordinates restricted to visible corners, the paper's "RMSE over the four
corners". ``errors`` gives it with a 95 % bootstrap interval over images, with
the median and 99th percentile of the Euclidean corner error, overall and by
the number of visible corners (4..1) (``eval_stats.error_stats``). Besides, per
split: the mean Euclidean corner error, the visibility accuracy (per corner,
our head vs the label), the gate-present accuracy (images with >= 10 gate
pixels), the false-present and phantom-corner rates on frames without visible
corners (``eval_stats.negatives``) and the precision / recall of "invisible"
(``eval_stats.visibility_pr``). ``--robustness`` adds the RMSE under fixed
perturbations of the lab images (``robustness.py``).

Thresholds: a detector's ``present_threshold`` / ``visible_threshold`` where it
has them (picked on validation, read from its weight file), else the runtime's
0.5; the JSON records the ones used (``thresholds``).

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
from .datasets.format import GATE_PRESENT_MIN_PX, STATE_SELF_HIDDEN, visible_or_self_hidden
from .eval_stats import error_by_visible, error_stats, negatives, visibility_pr
from .robustness import PERTURBATIONS, perturb
from gatenav.perception.models.decode import VIS_THRESHOLD
from gatenav.perception.registry import build_detector, build_model, detector_spec, shipped_detector_names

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


def metrics(pred, vis_prob, present_prob, labels: dict, present_threshold: float = VIS_THRESHOLD,
            visible_threshold: float = VIS_THRESHOLD, seed: int = 0) -> dict:
    """Every metric of one detector on one set of images (the module doc; ``eval_stats`` for the new ones).

    ``errors``: RMSE with its bootstrap interval, median and p99 of the corner error, overall and by visible
    count; ``negatives``: false-present and phantom-corner rates; ``visibility_pr``: "invisible" precision
    and recall. The two accuracies use the same thresholds."""
    corners, visible, present = labels["corners"], labels["visible"].astype(bool), labels["gate_present"].astype(bool)
    nvis = visible.sum(1)
    d = np.sqrt(((pred - corners) ** 2).sum(-1))
    out = {
        "n_images": int(len(corners)),
        "rmse_px": rmse_px(pred, corners, visible),
        "mean_error_px": float(d[visible].mean()) if visible.any() else float("nan"),
        "rmse_by_visible": {},
        "visibility_accuracy": float(((vis_prob >= visible_threshold) == visible).mean()),
        "gate_present_accuracy": float(((present_prob >= present_threshold) == present).mean()),
        "thresholds": {"present": float(present_threshold), "visible": float(visible_threshold)},
        "errors": error_by_visible(pred, corners, visible, seed),
        "negatives": negatives(vis_prob, present_prob, labels, present_threshold, visible_threshold),
        "visibility_pr": visibility_pr(vis_prob, present_prob, labels, present_threshold, visible_threshold),
        # the same with self-hidden corners (corner_state 5: only the gate's own bar over the mid-plane corner,
        # seen obliquely) counted as visible: what a four-corner controller can use (datasets/labels.py)
        **({"in_view": in_view_rates(vis_prob, present_prob, labels, present_threshold, visible_threshold),
            # where the regressor puts them (the label's corner on the gate's mid-plane): the IBVS uses them
            "self_hidden_errors": error_stats(pred, corners, labels["corner_state"] == STATE_SELF_HIDDEN, seed)}
           if "corner_state" in labels else {}),
        # views with another gate in the frame as well (>= GATE_PRESENT_MIN_PX of its pixels), and the others
        **({"gates_in_view": two_gate_errors(pred, corners, visible, labels["other_gate_pixels"], seed,
                                             *((labels["other_gate_distance"], labels["distance"])
                                               if "other_gate_distance" in labels else ()))}
           if "other_gate_pixels" in labels else {}),
    }
    for k in range(5):
        sel = nvis == k
        out["rmse_by_visible"][str(k)] = {"n": int(sel.sum()),
                                         "rmse_px": rmse_px(pred[sel], corners[sel], visible[sel]) if k else None}
    return out


def two_gate_errors(pred, corners, visible, other_gate_pixels, seed: int = 0, other_gate_distance=None,
                    distance=None) -> dict:
    """``error_stats`` over the views with one gate in the frame (``"1"``) and with another gate in it too
    (``"2+"``: at least ``GATE_PRESENT_MIN_PX`` of its pixels; the label is still the nearest gate with a
    corner in the image, ``datasets/generate.labelled_gate``). With the distances (datasets made since
    2026-12-24, second version), ``"2+"`` is split too: ``"nearer"``, the other gate is nearer than the
    labelled one (the target seen past or through a gate whose corners are out of the image), and
    ``"farther"``."""
    two = np.asarray(other_gate_pixels) >= GATE_PRESENT_MIN_PX
    pred, corners, visible = np.asarray(pred), np.asarray(corners), np.asarray(visible, dtype=bool)
    out = {"1": error_stats(pred[~two], corners[~two], visible[~two], seed),
           "2+": error_stats(pred[two], corners[two], visible[two], seed)}
    if other_gate_distance is not None:
        nearer = two & (np.asarray(other_gate_distance) < np.asarray(distance))
        farther = two & ~nearer
        out["nearer"] = error_stats(pred[nearer], corners[nearer], visible[nearer], seed)
        out["farther"] = error_stats(pred[farther], corners[farther], visible[farther], seed)
    return out


def thresholds(det) -> tuple[float, float]:
    """(present, visible) thresholds of a detector: its own (picked on validation, from its weight file's
    metadata) where it has them, else the runtime's default."""
    return (float(getattr(det, "present_threshold", VIS_THRESHOLD)),
            float(getattr(det, "visible_threshold", VIS_THRESHOLD)))


def evaluate_detector(det, labels: dict, seed: int = 0) -> dict:
    pred, vis, present = det.predict(labels["image"])
    return metrics(pred, vis, present, labels, *thresholds(det), seed=seed)


def _concat(sets: list[dict]) -> dict:
    return {k: np.concatenate([s[k] for s in sets]) for k in sets[0]}


def evaluate_sets(det, sets: list[tuple[str, dict]], seed: int = 0) -> dict:
    """``metrics`` over the pooled images of ``sets`` [(dir, arrays)], plus ``per_set``: each set's size,
    RMSE with interval, median and p99 (the spread between seeds), and ``rmse_per_set``, their RMSEs."""
    pt, vt = thresholds(det)
    outs = [det.predict(lab["image"]) for _, lab in sets]
    pooled = metrics(*(np.concatenate(o) for o in zip(*outs)), _concat([lab for _, lab in sets]), pt, vt, seed)
    pooled["per_set"] = [{"dir": str(d), **error_stats(o[0], lab["corners"], lab["visible"].astype(bool), seed)}
                         for (d, lab), o in zip(sets, outs)]
    pooled["rmse_per_set"] = [s["rmse_px"] for s in pooled["per_set"]]
    return pooled


def _detectors(name: str, wd: Path) -> dict:
    dets = {"float": build_detector(name, wd / f"{name}.pt", "float", "torch", threads=None)}
    if "int8" in detector_spec(name).precisions and (wd / f"{name}_int8.onnx").exists():
        dets["int8"] = build_detector(name, wd / f"{name}_int8.onnx", "int8", "onnxruntime")
    return dets


def build_table(splits: dict[str, str | list[str]], models=None, weights_dir: str | Path | None = None,
                limit: int | None = None, log=None, robustness: bool = False, seed: int = 0,
                robustness_limit: int | None = None) -> dict:
    """{splits, seed, models: {model: {counts, thresholds, results: {split: {float: metrics, int8: metrics}},
    robustness?}}} for the given dataset dirs (one or several per split; ``limit``: images per set);
    ``models``: registry names (default every registered one); ``robustness``: the perturbation table on
    the pooled ``lab`` sets (``robustness_limit``: at most N of them, evenly spaced); ``seed``: of the
    bootstrap and the perturbations."""
    from .data import load_arrays
    from gatenav.perception.runtime import WEIGHTS_DIR

    wd = Path(weights_dir) if weights_dir else WEIGHTS_DIR
    splits = {s: [d] if isinstance(d, (str, Path)) else list(d) for s, d in splits.items()}
    data = {s: [(str(d), load_arrays(d, limit, extra=("corner_state", "distance"),
                                     optional=("other_gate_pixels", "other_gate_distance")))
                for d in dirs] for s, dirs in splits.items()}
    for s, sets in data.items():  # the two-gate splits only where every set of the split has the label
        for key in ("other_gate_pixels", "other_gate_distance"):
            if not all(key in lab for _, lab in sets):
                for _, lab in sets:
                    lab.pop(key, None)
    table = {"splits": {s: [str(d) for d in dirs] for s, dirs in splits.items()}, "seed": seed, "models": {}}
    if robustness:
        table["robustness"] = {"split": "lab", "perturbations": list(PERTURBATIONS), "seed": seed}
        lab = _concat([lab for _, lab in data["lab"]])
        # evenly spaced, so every set (seed) is in the subset; an image keeps its pooled index (its generator)
        keep = np.arange(len(lab["image"])) if robustness_limit is None or robustness_limit >= len(lab["image"]) \
            else np.unique(np.linspace(0, len(lab["image"]) - 1, robustness_limit).round().astype(int))
        table["robustness"]["n_images"] = int(len(keep))
    for name in (shipped_detector_names() if models is None else models):
        m = build_model(name)
        row = {"counts": {**count(m), "params_with_aux": count(m, include_aux=True)["params"],
                          "receptive_field_px": receptive_field(m)}, "results": {}, "paper": PAPER.get(name)}
        dets = _detectors(name, wd)
        row["thresholds"] = {p: dict(zip(("present", "visible"), thresholds(d))) for p, d in dets.items()}
        for s, sets in data.items():
            row["results"][s] = {p: evaluate_sets(d, sets, seed) for p, d in dets.items()}
            if log:
                print(f"[eval] {name} {s}: " + ", ".join(f"{p} {_log(r)}" for p, r in row["results"][s].items()),
                      file=log, flush=True)
        table["models"][name] = row
    if robustness:
        _robustness(table, {k: v[keep] for k, v in lab.items()}, keep, wd, seed, log)
    return table


def _log(r: dict) -> str:
    """RMSE, or for a split without corners the gate-free phantom-corner rate."""
    return f"{_f(r['rmse_px'])} px" if r["errors"]["all"]["n_corners"] else \
        f"gate-free phantom corners {_rate(r['negatives']['gate_free']['phantom_corner'])}"


def _robustness(table: dict, lab: dict, indices: np.ndarray, wd: Path, seed: int, log) -> None:
    """Each model's RMSE (with interval) on the pooled lab images under every perturbation; each perturbed
    set is made once and given to every detector (the same pixels for float32 and int8)."""
    dets = {name: _detectors(name, wd) for name in table["models"]}
    for name, by_prec in dets.items():  # the clean images themselves first: the row to compare with
        table["models"][name]["robustness"] = {"none": {p: error_stats(d.predict(lab["image"])[0], lab["corners"],
                                                                      lab["visible"], seed)
                                                        for p, d in by_prec.items()}}
    for pert in PERTURBATIONS:
        imgs, vis = perturb(pert, lab["image"], lab["corners"], lab["visible"], seed, indices)
        for name, by_prec in dets.items():
            table["models"][name]["robustness"][pert] = {
                p: error_stats(d.predict(imgs)[0], lab["corners"], vis, seed) for p, d in by_prec.items()}
        if log:
            print(f"[eval] robustness: {pert} done", file=log, flush=True)


def _f(x, nd=2):
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"


PREC = {"float": "float32", "int8": "int8"}


def _ci(e: dict) -> str:
    """"RMSE [lo, hi]" of an ``error_stats`` dict."""
    lo, hi = e["rmse_ci95"]
    return f"{_f(e['rmse_px'])} [{_f(lo)}, {_f(hi)}]" if e["rmse_px"] is not None else "-"


def _rate(r: dict) -> str:
    """"k/n = rate % [lo, hi]" of an ``eval_stats.rate`` dict."""
    if not r["n"]:
        return "- (n=0)"
    lo, hi = r["ci95"]
    return f"{r['k']}/{r['n']} = {100 * r['rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def _rows(table: dict, split: str):
    """(model, precision label, metrics) for every model and precision evaluated on ``split``."""
    for name, row in table["models"].items():
        for p, r in row["results"][split].items():
            yield name, PREC[p], r


def _md(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)] + ["| " + " | ".join(r) + " |" for r in rows]


def _has_rmse(table: dict, split: str) -> bool:
    return any(r["errors"]["all"]["n_corners"] for _, _, r in _rows(table, split))


def table_ii(table: dict) -> list[str]:
    """The paper's Table II: size, cost and RMSE per split with visible corners (float32 / int8)."""
    splits = [s for s in table["splits"] if _has_rmse(table, s)]
    head = ["model", "params", "MMAC", "memory (MiB)"]
    for s in splits:
        head += [f"RMSE {s} float32 (px)", f"RMSE {s} int8 (px)"]
    rows = []
    for name, row in table["models"].items():
        c, p = row["counts"], row.get("paper") or {}
        cells = [name, f"{c['params']:,}", f"{c['macs'] / 1e6:.2f}", f"{c['memory_mib']:.2f}"]
        for s in splits:
            r = row["results"][s]
            cells += [_f(r["float"]["rmse_px"]), _f(r["int8"]["rmse_px"]) if "int8" in r else "-"]
        rows.append(cells + [f"{_f(p.get('float'))} / {_f(p.get('int8'))}"])
    return _md(head + ["paper float / int8 (px)"], rows)


def errors_markdown(table: dict, split: str) -> list[str]:
    """RMSE [95 % bootstrap interval] / median / p99 by visible-corner count, and the RMSE of each set."""
    first_r = next(iter(table["models"].values()))["results"][split]["float"]
    first = first_r["errors"]
    head = ["model", "precision"] + [f"{'all' if k == 'all' else k + ' visible'} (n={first[k]['n_images']})"
                                     for k in ("all", "4", "3", "2", "1")] + ["RMSE per set"]
    first_sh, first_2g = first_r.get("self_hidden_errors"), first_r.get("gates_in_view")
    near = first_2g is not None and "nearer" in first_2g
    if first_2g is not None:
        head[-1:-1] = [f"one gate in view (n={first_2g['1']['n_images']})",
                       f"another gate in view too (n={first_2g['2+']['n_images']})"]
    if near:
        head[-1:-1] = [f"... the other gate nearer (n={first_2g['nearer']['n_images']})",
                       f"... farther (n={first_2g['farther']['n_images']})"]
    if first_sh is not None:
        head.insert(-1, f"self-hidden corners (n={first_sh['n_corners']})")

    def cell(e: dict) -> str:
        return f"{_ci(e)} / {_f(e['median_px'])} / {_f(e['p99_px'])}"

    rows = [[name, p] + [cell(r["errors"][k]) for k in ("all", "4", "3", "2", "1")]
            + ([cell(r["gates_in_view"]["1"]), cell(r["gates_in_view"]["2+"])] if first_2g is not None else [])
            + ([cell(r["gates_in_view"]["nearer"]), cell(r["gates_in_view"]["farther"])] if near else [])
            + ([cell(r["self_hidden_errors"])] if first_sh is not None else [])
            + [", ".join(_f(x) for x in r["rmse_per_set"])]
            for name, p, r in _rows(table, split)]
    n_sets = len(table["splits"][split])
    return [f"Corner error (px), {split} ({n_sets} set{'s' * (n_sets > 1)}): RMSE [95 % bootstrap interval over "
            "images] / median / 99th percentile of the Euclidean corner error, by visible corners in the label"
            + ("; by the gates in the frame (another gate: >= "
               f"{GATE_PRESENT_MIN_PX} of its pixels" + ("; nearer: nearer than the labelled gate, seen past or "
                                                         "through it" if near else "") + ")"
               if first_2g is not None else "")
            + ("; and over the self-hidden corners (corner_state 5, not in the other columns)" if first_sh is not None
               else "") + ":", ""] + _md(head, rows)


def in_view_rates(vis_prob, present_prob, labels: dict, present_threshold: float, visible_threshold: float) -> dict:
    """``negatives`` and ``visibility_pr`` with the self-hidden corners (``corner_state`` 5) counted as visible,
    and how many there are: a bars-only frame is then one where no corner is visible *or* self-hidden."""
    lab = {**labels, "visible": visible_or_self_hidden(labels["visible"], labels["corner_state"])}
    return {"self_hidden_corners": int((labels["corner_state"] == STATE_SELF_HIDDEN).sum()),
            "negatives": negatives(vis_prob, present_prob, lab, present_threshold, visible_threshold),
            "visibility_pr": visibility_pr(vis_prob, present_prob, lab, present_threshold, visible_threshold)}


def _in_view(r: dict) -> str:
    v = r.get("in_view")
    if v is None:
        return "-"
    pr = v["visibility_pr"]
    return (f"{_rate(v['negatives']['bars_only']['phantom_corner'])}; {_f(pr['recall'], 3)} / {_f(pr['precision'], 3)} "
            f"({v['self_hidden_corners']} self-hidden)")


def negatives_markdown(table: dict, split: str) -> list[str]:
    """False-present and phantom-corner rates (Wilson 95 % intervals), visibility precision / recall."""
    head = ["model", "precision", "thresholds present / visible", "gate-free: called present",
            "gate-free: phantom corner", "bars only: phantom corner", "invisible recall", "invisible precision",
            "self-hidden as seen: bars only phantom; invisible recall / precision", "visibility acc.", "gate-present acc."]
    rows = []
    for name, p, r in _rows(table, split):
        n, v, t = r["negatives"], r["visibility_pr"], r["thresholds"]
        rows.append([name, p, f"{t['present']:.2f} / {t['visible']:.2f}", _rate(n["gate_free"]["false_present"]),
                     _rate(n["gate_free"]["phantom_corner"]), _rate(n["bars_only"]["phantom_corner"]),
                     f"{_f(v['recall'], 3)} ({v['both']}/{v['invisible']})",
                     f"{_f(v['precision'], 3)} ({v['both']}/{v['called_invisible']})", _in_view(r),
                     f"{r['visibility_accuracy']:.3f}", f"{r['gate_present_accuracy']:.3f}"])
    return [f"Negatives and visibility, {split}: frames with no visible corner (gate-free: gate_present False; "
            "bars only: gate in view, no corner visible) and \"invisible\" as the positive class on frames with "
            "a gate (rates: k/n, 95 % Wilson interval); \"self-hidden as seen\": the same with the corners that only "
            "the gate's own bar hides (seen obliquely) counted as visible:", ""] + _md(head, rows)


def robustness_markdown(table: dict) -> list[str]:
    """RMSE [95 % interval] per perturbation and model / precision, the clean lab images first."""
    cols = [(name, p) for name, row in table["models"].items() for p in row["robustness"]["none"]]
    head = ["perturbation"] + [f"{name} {PREC[p]}" for name, p in cols]
    rows = []
    for pert in ["none"] + table["robustness"]["perturbations"]:
        rows.append([pert] + [_ci(table["models"][n]["robustness"][pert][p]) for n, p in cols])
    r = table["robustness"]
    return [f"Robustness, lab ({r['n_images']} images, seed {r['seed']}): RMSE (px) [95 % bootstrap interval] over "
            "the visible corners of the perturbed images:", ""] + _md(head, rows)


def table_markdown(table: dict) -> str:
    out = table_ii(table) + [""]
    for s in table["splits"]:
        if _has_rmse(table, s):
            out += errors_markdown(table, s) + [""]
        out += negatives_markdown(table, s) + [""]
    if "robustness" in table and any("robustness" in r for r in table["models"].values()):
        out += robustness_markdown(table) + [""]
    return "\n".join(out)


def write_json(table: dict, path: str | Path) -> None:
    Path(path).write_text(json.dumps(table, indent=1, default=float))
