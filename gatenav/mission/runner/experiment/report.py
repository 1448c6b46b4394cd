"""The experiment's tables and plots, from results.jsonl alone (so they can be remade any time):
per cell and metric, n, the statistic, the standard deviation and a 95 % percentile-bootstrap
interval of the statistic (seeded resampling of the cell's flights)."""

from __future__ import annotations

import csv
import json
import math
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


def slug(cell: str) -> str:
    return "".join(c if c.isalnum() or c in "-_.=+" else "_" for c in cell.replace("/", "__"))


def plot_cells(records: list[dict], out_dir: Path) -> str | None:
    """One top-view overlay per cell (plots/<cell>.png) of every ok flight's true path, with the
    gates of the first one's summary; returns a note when matplotlib is missing."""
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
        gates = room = None
        for r in sorted(recs, key=lambda r: r["seed"]):
            run = Path(r["run_dir"])
            try:
                with (run / "flightlog.csv").open() as fh:
                    rows = list(csv.DictReader(fh))
                xs = [float(row["true_x"]) for row in rows]
                ys = [float(row["true_y"]) for row in rows]
            except (OSError, KeyError, ValueError):
                continue
            ax.plot(xs, ys, lw=0.9, alpha=0.8, label=f"seed {r['seed']}")
            if gates is None:
                try:
                    rep = json.loads((run / "summary.json").read_text()).get("backend_report", {})
                    gates, room = rep.get("gates"), rep.get("room")
                except (OSError, ValueError):
                    pass
        for g in gates or []:
            c, n = np.array(g["centre"]), np.array(g["normal"])
            r_ = np.cross(n, [0.0, 0.0, 1.0]) * g["opening_m"][0] / 2
            ax.plot([c[0] - r_[0], c[0] + r_[0]], [c[1] - r_[1], c[1] + r_[1]], color="orange", lw=4)
            ax.annotate(g["name"], (c[0], c[1]), textcoords="offset points", xytext=(4, 8), fontsize=8)
        if room:
            ax.set_xlim(room["min"][0], room["max"][0])
            ax.set_ylim(room["min"][1], room["max"][1])
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(cell, fontsize=9)
        if len(recs) <= 10:
            ax.legend(fontsize=7, loc="upper right")
        fig.tight_layout()
        fig.savefig(out_dir / "plots" / f"{slug(cell)}.png", dpi=100)
        plt.close(fig)
    return None
