"""Statistics of a dataset and a contact sheet with the labels drawn (numpy + Pillow only).

Corner marks on the sheet: TL red, BL green, BR blue, TR yellow (the label
order), a filled dot when visible, a hollow ring when labelled but not visible
(hidden, or unconfirmed); the gate outline joins the corners in label order. A
thin white frame means "gate present".

With ``check`` (the default) the shards are verified against the manifest
first (``format.verify``) and the statistics cover only the shards that pass:
the bad ones are listed under ``problems``, so a damaged shard is reported,
not a read error that hides the others.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from gatenav.hal.camera_model import CORNER_ORDER

from . import format as fmt
from .format import DatasetReader, verify, visibility_histogram
from .spec import DatasetError

CORNER_COLOURS = ((255, 60, 60), (60, 220, 60), (70, 110, 255), (255, 220, 0))  # in CORNER_ORDER: TL, BL, BR, TR
CORNER_NAMES = CORNER_ORDER


def statistics(directory: str | os.PathLike, check: bool = True) -> dict:
    """Counts, histograms and label ranges, read from the shards (and the sha256 checks if ``check``:
    then only the shards that pass them are read)."""
    reader = DatasetReader(directory)
    m = reader.manifest
    problems = verify(directory, m) if check else []
    bad = {p.split(":", 1)[0] for p in problems}
    n = 0
    vis_hist = np.zeros(5, dtype=int)
    states = np.zeros(fmt.N_STATES, dtype=int)
    present = 0
    dist = []
    shadows = 0
    front = 0
    per_corner = np.zeros(4, dtype=int)
    two_gate = nearer = None  # views with another gate in view, and those whose other gate is nearer (newer sets)
    for i, sh in enumerate(reader.shards):
        if sh["file"] in bad:
            continue
        a = reader.load_shard(i)
        n += len(a["image"])
        vis_hist += visibility_histogram(a["visible"])
        states += np.bincount(a["corner_state"].ravel(), minlength=fmt.N_STATES)[:fmt.N_STATES]
        present += int(a["gate_present"].sum())
        dist.append(a["distance"])
        shadows += int(a["shadows"].sum())
        front += int(a["from_front"].sum())
        per_corner += a["visible"].sum(axis=0)
        if "other_gate_pixels" in a:
            two = a["other_gate_pixels"] >= fmt.GATE_PRESENT_MIN_PX
            two_gate = (two_gate or 0) + int(two.sum())
            if "other_gate_distance" in a:
                nearer = (nearer or 0) + int((two & (a["other_gate_distance"] < a["distance"])).sum())
    d = np.concatenate(dist) if dist else np.zeros(0)
    stats = {
        "directory": str(directory),
        "domain": m["domain"],
        "seed": m["seed"],
        "complete": bool(m.get("complete")),
        "n_images": n,
        "n_requested": m["n_requested"],
        "shards": len(reader.shards),
        "visibility_histogram": vis_hist.tolist(),
        "visibility_mix": [round(x / n, 4) if n else 0.0 for x in vis_hist],
        "requested_mix": m["visibility_histogram"]["requested_mix"],
        "corner_states": states.tolist(),
        "visible_per_corner": per_corner.tolist(),
        "gate_present": present,
        "from_front": front,
        "shadows": shadows,
        "two_gate_views": two_gate,
        "other_gate_nearer_views": nearer,
        "distance_m": [float(d.min()), float(np.median(d)), float(d.max())] if len(d) else [],
        "intrinsics": m["intrinsics"],
    }
    if check:
        stats["problems"] = problems
    return stats


def format_statistics(s: dict) -> str:
    def pct(xs):
        return " ".join(f"{100 * x:6.2f}%" for x in xs)

    lines = [
        f"dataset {s['directory']}: domain {s['domain']}, seed {s['seed']}, {s['n_images']} images in {s['shards']} shards"
        + ("" if s["complete"] else f" (incomplete: {s['n_requested']} requested)"),
        f"visible corners       4       3       2       1       0",
        f"  count         {' '.join(f'{x:7d}' for x in s['visibility_histogram'])}",
        f"  achieved      {pct(s['visibility_mix'])}",
        f"  requested     {pct(s['requested_mix'])}",
        f"corner states: visible {s['corner_states'][0]}, behind {s['corner_states'][1]}, outside {s['corner_states'][2]}, "
        f"hidden {s['corner_states'][3]}, unconfirmed {s['corner_states'][4]}, self-hidden {s['corner_states'][5]}",
        f"visible per corner (TL BL BR TR): {s['visible_per_corner']}",
        f"gate present: {s['gate_present']}; seen from the front: {s['from_front']}; with shadows: {s['shadows']}",
    ]
    if s.get("two_gate_views") is not None:
        lines.append(f"another gate in view: {s['two_gate_views']}"
                     + (f" (nearer than the labelled one: {s['other_gate_nearer_views']})"
                        if s.get("other_gate_nearer_views") is not None else ""))
    if s["distance_m"]:
        lines.append(f"distance to gate (m): min {s['distance_m'][0]:.2f}, median {s['distance_m'][1]:.2f}, max {s['distance_m'][2]:.2f}")
    i = s["intrinsics"]
    lines.append(f"input {i['width']}x{i['height']}, fx {i['fx']}, fy {i['fy']}, cx {i['cx']}, cy {i['cy']}")
    if "problems" in s:
        lines.append("checksums: ok" if not s["problems"] else f"checksums: {len(s['problems'])} bad (left out of "
                     f"the counts above): {'; '.join(s['problems'][:3])}")
    return "\n".join(lines)


def draw_labels(image: np.ndarray, corners: np.ndarray, visible: np.ndarray, gate_present: bool = True, scale: int = 2):
    """An RGB uint8 image (scaled up by ``scale``) with the corners and outline drawn."""
    from PIL import Image, ImageDraw

    h, w = image.shape
    img = Image.fromarray(image).convert("RGB").resize((w * scale, h * scale), Image.NEAREST)
    dr = ImageDraw.Draw(img)
    # pixel centre (u, v) is at ((u + 0.5) * scale, (v + 0.5) * scale) in the scaled image
    pts = [((u + 0.5) * scale, (v + 0.5) * scale) if np.isfinite(u) else None for u, v in corners]
    for a, b in zip(range(4), (1, 2, 3, 0)):
        if pts[a] is not None and pts[b] is not None:
            dr.line([pts[a], pts[b]], fill=(255, 255, 255), width=1)
    r = max(2, scale + 1)
    for k, pt in enumerate(pts):
        if pt is None:
            continue
        box = [pt[0] - r, pt[1] - r, pt[0] + r, pt[1] + r]
        if visible[k]:
            dr.ellipse(box, fill=CORNER_COLOURS[k])
        else:
            dr.ellipse(box, outline=CORNER_COLOURS[k])
    if gate_present:
        dr.rectangle([0, 0, w * scale - 1, h * scale - 1], outline=(255, 255, 255))
    return np.asarray(img)


def contact_sheet(directory: str | os.PathLike, out_png: str | os.PathLike, n: int = 48, cols: int = 8, scale: int = 1,
                  seed: int = 0) -> Path:
    """Write a grid of ``n`` samples (spread over the dataset) with labels drawn; returns the PNG's path.

    A shard that cannot be read is left out of the sheet (``dataset inspect`` has reported it)."""
    from PIL import Image

    reader = DatasetReader(directory)
    total = len(reader)
    if total == 0:
        raise ValueError("the dataset has no images yet")
    n = min(n, total)
    want = set(np.linspace(0, total - 1, n).round().astype(int).tolist())
    tiles = []
    offset = 0
    for i, sh in enumerate(reader.shards):
        idx = [k - offset for k in sorted(want) if offset <= k < offset + sh["n"]]
        if idx:
            try:
                a = reader.load_shard(i)
            except DatasetError:
                offset += sh["n"]
                continue
            for k in idx:
                tiles.append(draw_labels(a["image"][k], a["corners"][k], a["visible"][k], bool(a["gate_present"][k]),
                                         scale=2 * scale))
        offset += sh["n"]
    if not tiles:
        raise DatasetError(f"dataset error: {directory}: no readable shard holds the sheet's samples")
    th, tw, _ = tiles[0].shape
    rows = (len(tiles) + cols - 1) // cols
    sheet = np.zeros((rows * (th + 2), cols * (tw + 2), 3), dtype=np.uint8)
    for t, tile in enumerate(tiles):
        r, c = divmod(t, cols)
        sheet[r * (th + 2) : r * (th + 2) + th, c * (tw + 2) : c * (tw + 2) + tw] = tile
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(sheet).save(out)
    return out
