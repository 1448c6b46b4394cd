"""The experiment's tables and plots, from results.jsonl alone (so they can be remade any time):
per cell and metric, n, the statistic, the standard deviation and a 95 % percentile-bootstrap
interval of the statistic (seeded resampling of the cell's flights)."""

from __future__ import annotations

import csv
import gzip
import json
import math
import os
from pathlib import Path

import numpy as np


_STAT = {"mean": np.mean, "rate": np.mean, "median": np.median, "max": np.max, "min": np.min, "sum": np.sum}


def bootstrap_ci(values, stat: str = "mean", resamples: int = 2000, seed: int = 0,
                 level: float = 0.95) -> tuple[float, float] | None:
    """The percentile bootstrap interval of ``stat`` over ``values``: ``resamples`` resamples with
    replacement drawn by ``numpy.random.default_rng(seed)``; None for no values."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return None
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, size=(resamples, x.size))
    stats = _STAT[stat](x[idx], axis=1)
    lo, hi = np.quantile(stats, [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(lo), float(hi)


def metric_value(rec: dict, field: str):
    for part in ("summary", "derived"):
        v = (rec.get(part) or {}).get(field)
        if v is not None:
            return v
    return None


def _num(v) -> float | None:
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, (int, float)) and math.isfinite(v):
        return float(v)
    return None


def tabulate(name: str, metrics: list, bootstrap: dict, records: list[dict]) -> dict:
    """Per cell (in the records' order) and metric (``.field``, ``.stat``, ``.name``): n, the
    statistic, std and the bootstrap interval (``bootstrap``: ``resamples``, ``seed``)."""
    cells: dict[str, list[dict]] = {}
    for r in records:
        cells.setdefault(r["cell"], []).append(r)
    out = {"experiment": name, "bootstrap": {"method": "percentile", "level": 0.95, **bootstrap}, "cells": []}
    for cell, recs in cells.items():
        ok = [r for r in recs if r["status"] == "ok"]
        row = {"cell": cell, "flights": len(recs), "ok": len(ok), "failed": len(recs) - len(ok), "metrics": {}}
        for m in metrics:
            # a missing figure (no first gate reached) counts as a failure for a rate, and is left out otherwise
            vals = [_num(metric_value(r, m.field)) for r in ok]
            vals = [0.0 if v is None else v for v in vals] if m.stat == "rate" else [v for v in vals if v is not None]
            entry = {"field": m.field, "stat": m.stat, "n": len(vals)}
            if vals:
                x = np.asarray(vals)
                ci = bootstrap_ci(x, m.stat, bootstrap["resamples"], bootstrap["seed"])
                entry.update(value=float(_STAT[m.stat](x)), std=float(x.std(ddof=1)) if x.size > 1 else 0.0,
                             ci95=list(ci))
            else:
                entry.update(value=None, std=None, ci95=None)
            row["metrics"][m.name] = entry
        out["cells"].append(row)
    return out


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.3g}"


def write_tables(table: dict, metrics: list, out_dir: Path, description: str = "") -> None:
    (out_dir / "table.json").write_text(json.dumps(table, indent=2) + "\n")
    b = table["bootstrap"]
    lines = [f"# Experiment {table['experiment']}", ""]
    if description:
        lines += [description.strip(), ""]
    lines += [f"Each entry: statistic ± std [95 % percentile-bootstrap interval, {b['resamples']} resamples, "
              f"seed {b['seed']}] (n flights).", ""]
    names = [m.name for m in metrics]
    lines.append("| cell | flights (ok) | " + " | ".join(names) + " |")
    lines.append("|---|---|" + "---|" * len(names))
    for row in table["cells"]:
        vals = []
        for n in names:
            e = row["metrics"][n]
            if e["value"] is None:
                vals.append("-")
            else:
                lo, hi = e["ci95"]
                vals.append(f"{_fmt(e['value'])} ± {_fmt(e['std'])} [{_fmt(lo)}, {_fmt(hi)}] (n={e['n']})")
        lines.append(f"| {row['cell']} | {row['flights']} ({row['ok']}) | " + " | ".join(vals) + " |")
    (out_dir / "table.md").write_text("\n".join(lines) + "\n")


LOG = "flightlog.csv"
LOG_GZ = LOG + ".gz"


def compress_log(run_dir: str | Path) -> Path | None:
    """Replace ``run_dir``/flightlog.csv by flightlog.csv.gz (gzip level 6, no name or time in the
    header: the same log gives the same bytes); None when there is no log. A full-battery log is
    ~9 MB of 9-digit decimals at 100 Hz and gzips ~3x; the .gz is written beside it and
    renamed, so a kill leaves one whole file or the other."""
    src = Path(run_dir) / LOG
    if not src.exists():
        return None
    dst, tmp = src.with_name(LOG_GZ), src.with_name(LOG_GZ + ".part")
    try:
        with src.open("rb") as fin, tmp.open("wb") as raw, \
                gzip.GzipFile(filename="", mode="wb", fileobj=raw, compresslevel=6, mtime=0) as fout:
            while chunk := fin.read(1 << 20):
                fout.write(chunk)
        os.replace(tmp, dst)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    src.unlink()
    return dst


def read_log(run_dir: str | Path) -> list[dict]:
    """A run folder's flight log rows (``csv.DictReader``), from flightlog.csv or flightlog.csv.gz."""
    run = Path(run_dir)
    if (run / LOG).exists():
        fh = (run / LOG).open(newline="")
    else:
        fh = gzip.open(run / LOG_GZ, "rt", newline="")
    with fh:
        return list(csv.DictReader(fh))


def _draw_gate(ax, centre, normal, width: float, **style) -> None:
    c, n = np.asarray(centre, dtype=float)[:2], np.asarray(normal, dtype=float)[:2]
    r_ = np.array([n[1], -n[0]]) * width / 2  # the gate's bar: across its passage axis
    ax.plot([c[0] - r_[0], c[0] + r_[0]], [c[1] - r_[1], c[1] + r_[1]], **style)


def _draw_motion(ax, motion: dict, widths: dict, color) -> None:
    """Each moving gate's centre path (thin, dotted) and its pose at the last sample; ``motion``:
    ``{gate: [[t, x, y, yaw_deg, z], ...]}`` (the SITL's ``backend_report["gate_motion"]``; z, the
    height, is not drawn in this top view)."""
    for name, samples in (motion or {}).items():
        try:
            a = np.asarray(samples, dtype=float)
            a = a.reshape(len(a), -1) if a.size else a.reshape(0, 4)
        except (TypeError, ValueError):
            continue
        if a.shape[1] < 4:
            continue
        if not len(a):
            continue
        ax.plot(a[:, 1], a[:, 2], ls=":", lw=0.8, color=color, alpha=0.9)
        yaw = math.radians(a[-1, 3])
        # a gate missing from the t = 0 list: the shipped gates' 0.8 m opening
        _draw_gate(ax, a[-1, 1:3], (math.cos(yaw), math.sin(yaw)), widths.get(name, 0.8), color=color, lw=2.5,
                   alpha=0.6, solid_capstyle="butt")


def slug(cell: str) -> str:
    return "".join(c if c.isalnum() or c in "-_.=+" else "_" for c in cell.replace("/", "__"))


def draw_cell(ax, recs: list[dict], title: str = "") -> None:
    """Draw one cell's overlay on ``ax``: every flight's true path (from flightlog.csv or .csv.gz,
    in seed order), the gates of the first one's summary at t = 0 (``backend_report["gates"]``) and,
    where a flight's summary has ``backend_report["gate_motion"]``, each moving gate's centre path
    (dotted, in the flight's colour: a random walk differs from seed to seed) and its pose at the end."""
    gates = room = None
    motions = []
    for r in sorted(recs, key=lambda r: r["seed"]):
        run = Path(r["run_dir"])
        try:
            rows = read_log(run)
            xs = [float(row["true_x"]) for row in rows]
            ys = [float(row["true_y"]) for row in rows]
        except (OSError, EOFError, KeyError, ValueError):
            continue
        (line,) = ax.plot(xs, ys, lw=0.9, alpha=0.8, label=f"seed {r['seed']}")
        try:
            rep = json.loads((run / "summary.json").read_text()).get("backend_report", {})
        except (OSError, ValueError):
            rep = {}
        if gates is None:
            gates, room = rep.get("gates"), rep.get("room")
        if rep.get("gate_motion"):
            motions.append((rep["gate_motion"], line.get_color()))
    for g in gates or []:  # at t = 0
        _draw_gate(ax, g["centre"], g["normal"], g["opening_m"][0], color="orange", lw=4)
        ax.annotate(g["name"], (g["centre"][0], g["centre"][1]), textcoords="offset points", xytext=(4, 8),
                    fontsize=8)
    widths = {g["name"]: g["opening_m"][0] for g in gates or []}
    for motion, color in motions:
        _draw_motion(ax, motion, widths, color)
    if room:
        ax.set_xlim(room["min"][0], room["max"][0])
        ax.set_ylim(room["min"][1], room["max"][1])
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title, fontsize=9)
    if len(recs) <= 10:
        ax.legend(fontsize=7, loc="upper right")


def plot_cells(records: list[dict], out_dir: Path) -> str | None:
    """One top-view overlay per cell (plots/<cell>.png) of its ok flights (:func:`draw_cell`);
    returns a note when matplotlib is missing."""
    try:
        import matplotlib
    except ImportError:
        return "matplotlib is not installed: no trajectory overlays (pip install matplotlib)"
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells: dict[str, list[dict]] = {}
    for r in records:
        if r["status"] == "ok":
            cells.setdefault(r["cell"], []).append(r)
    (out_dir / "plots").mkdir(exist_ok=True)
    for cell, recs in cells.items():
        fig, ax = plt.subplots(figsize=(7, 5))
        draw_cell(ax, recs, cell)
        fig.tight_layout()
        fig.savefig(out_dir / "plots" / f"{slug(cell)}.png", dpi=100)
        plt.close(fig)
    return None
