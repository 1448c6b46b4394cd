"""Two configurations flown on the same seeds, compared flight by flight (``gatenav compare``).

    gatenav compare runs/a runs/b                     # two experiment folders (or results.jsonl files)
    gatenav compare runs/grid --axis detector         # one folder: its cells that differ in one axis
    gatenav compare A B --field gates_passed --field backend_report.gap8.in_flight_median_frame_rmse_px

Why paired: a grid's flights differ far more from seed to seed than two configurations differ on the same
seed. The moving-gates grid's passes spread over +-2.7 a flight; two runs of the same detector whose frames
drew their noise differently were 1.6 passes apart on average over 10 seeds (per seed -6 to +4), the size of
the difference once taken for a detector's loss (docs/models.md). A flight of A and a flight of B pair when
they have the same seed and the same value of every axis that is not compared; the figure is the mean of B - A
over the pairs with a 95 % percentile-bootstrap interval (``report.bootstrap_ci``: seeded resampling of the
pairs), and how many pairs B is above, level with or below A.

Which axes are compared: with two sources, every axis whose values differ between them (``detector=cnn`` in one,
``detector=frontnet_hm`` in the other); with one source, ``--axis`` (its first two values in the file's order,
or ``--a`` / ``--b``). A field is read from a flight's record (``summary``, then ``derived``, as the tables
do), else from its run folder's ``summary.json`` by a dotted path. Failed flights pair with nothing and are
counted. Errors (no results, an unknown axis, nothing pairing) are one line naming what is wrong.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gatenav.hal.config_base import ConfigError

from .report import _num, bootstrap_ci, metric_value

DEFAULT_FIELDS = ("gates_passed", "collisions")


class CompareError(ConfigError):
    """A comparison that cannot be made: one line naming the problem."""


@dataclass
class Comparison:
    label: str  # what differs, e.g. "detector: cnn -> frontnet_hm"
    cells: dict = field(default_factory=dict)  # cell key (the axes not compared) -> [(record A, record B)]
    unpaired: tuple[int, int] = (0, 0)  # ok flights of A and of B without a partner
    failed: tuple[int, int] = (0, 0)  # flights of A and of B that did not finish


def load_records(source: str | Path) -> list[dict]:
    """The records of an experiment folder's results.jsonl (or of that file)."""
    p = Path(source)
    path = p / "results.jsonl" if p.is_dir() else p
    if not path.is_file():
        raise CompareError(f"compare: no results.jsonl at {source}")
    out: dict[tuple, dict] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            rec["_axes"] = _axes(rec["cell"])
            key = (rec.get("config_hash", rec["cell"]), int(rec["seed"]))
        except (ValueError, KeyError, TypeError) as err:
            raise CompareError(f"compare: {path}, line {n}: not a flight record ({err})") from None
        out[key] = rec  # a flight flown again (--retry-failed) counts once: its newest line, as read_results
    out = list(out.values())
    if not out:
        raise CompareError(f"compare: {path} holds no flights")
    return out


def _axes(cell: str) -> dict[str, str]:
    axes = {}
    for part in str(cell).split("/"):
        key, sep, value = part.partition("=")
        axes[key if sep else "cell"] = value if sep else key
    return axes


def _split(records: list[dict], axis: str, a: str | None, b: str | None) -> tuple[list[dict], list[dict]]:
    values = list(dict.fromkeys(r["_axes"].get(axis) for r in records if axis in r["_axes"]))
    if not values:
        names = sorted({k for r in records for k in r["_axes"]})
        raise CompareError(f"compare: --axis {axis!r} is not an axis of these flights (axes: {', '.join(names)})")
    a = values[0] if a is None else a
    b = (values[1] if len(values) > 1 else None) if b is None else b
    for which, v in (("--a", a), ("--b", b)):
        if v is None or v not in values:
            raise CompareError(f"compare: {which}: axis {axis!r} has the values {', '.join(values)}; need two of them")
    if a == b:
        raise CompareError(f"compare: --a and --b are both {a!r}")
    return [r for r in records if r["_axes"].get(axis) == a], [r for r in records if r["_axes"].get(axis) == b]


def pair_flights(a_recs: list[dict], b_recs: list[dict], compared: set[str] | None = None) -> Comparison:
    """Pairs of flights with the same seed and the same values of every axis not in ``compared`` (None: the
    axes whose values differ between the two sets)."""
    keys = sorted({k for r in a_recs + b_recs for k in r["_axes"]})
    if compared is None:
        compared = {k for k in keys
                    if {r["_axes"].get(k) for r in a_recs} != {r["_axes"].get(k) for r in b_recs}}
    fixed = [k for k in keys if k not in compared]

    def key(r):
        return tuple((k, r["_axes"].get(k)) for k in fixed)

    ok_a = [r for r in a_recs if r.get("status") == "ok"]
    ok_b = {(key(r), int(r["seed"])): r for r in b_recs if r.get("status") == "ok"}
    label = "; ".join(f"{k}: {'/'.join(sorted({str(r['_axes'].get(k)) for r in a_recs}))} -> "
                      f"{'/'.join(sorted({str(r['_axes'].get(k)) for r in b_recs}))}" for k in sorted(compared))
    cmp = Comparison(label or "the two sources (no axis differs)")
    used = set()
    for r in ok_a:
        k = (key(r), int(r["seed"]))
        partner = ok_b.get(k)
        if partner is None:
            continue
        used.add(k)
        cell = "/".join(f"{a}={v}" for a, v in k[0]) or "all"
        cmp.cells.setdefault(cell, []).append((r, partner))
    n_pairs = sum(len(v) for v in cmp.cells.values())
    cmp.unpaired = (len(ok_a) - n_pairs, len(ok_b) - len(used))
    cmp.failed = (len(a_recs) - len(ok_a), len(b_recs) - len(ok_b))
    if not n_pairs:
        raise CompareError(f"compare: no flight of the first pairs with one of the second (the same seed and "
                           f"the same {', '.join(fixed) or 'cell'}); compared: {cmp.label}")
    return cmp


class _Values:
    """A field of a flight: its record's, else its summary.json's by a dotted path (read once a flight)."""

    def __init__(self) -> None:
        self._summaries: dict[str, dict | None] = {}

    def __call__(self, rec: dict, name: str) -> float | None:
        v = _num(metric_value(rec, name))
        if v is not None or not rec.get("run_dir"):
            return v
        run_dir = str(rec["run_dir"])
        if run_dir not in self._summaries:
            try:
                self._summaries[run_dir] = json.loads((Path(run_dir) / "summary.json").read_text())
            except (OSError, ValueError):
                self._summaries[run_dir] = None
        node = self._summaries[run_dir]
        for part in name.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        return _num(node)


def paired_table(cmp: Comparison, fields=DEFAULT_FIELDS, resamples: int = 2000, seed: int = 0) -> list[dict]:
    """Per cell and field: pairs, mean A, mean B, mean of B - A, its interval, B above / level / below A."""
    value = _Values()
    rows = []
    for cell, pairs in cmp.cells.items():
        for name in fields:
            both = [(value(a, name), value(b, name)) for a, b in pairs]
            both = [(x, y) for x, y in both if x is not None and y is not None]
            row = {"cell": cell, "field": name, "pairs": len(both)}
            if both:
                x, y = np.array(both).T
                d = y - x
                row.update(a=float(x.mean()), b=float(y.mean()), diff=float(d.mean()),
                           ci95=list(bootstrap_ci(d, "mean", resamples, seed)),
                           above=int((d > 0).sum()), level=int((d == 0).sum()), below=int((d < 0).sum()))
            rows.append(row)
    return rows


def format_table(cmp: Comparison, rows: list[dict]) -> str:
    def f(v):
        return "-" if v is None else f"{v:.3g}"

    out = [f"compared: {cmp.label}; {sum(len(p) for p in cmp.cells.values())} pairs of flights "
           f"(unpaired: {cmp.unpaired[0]} / {cmp.unpaired[1]}; failed: {cmp.failed[0]} / {cmp.failed[1]})", "",
           "| cell | field | pairs | A | B | B - A [95 % bootstrap] | B above / level / below A |",
           "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        if not r["pairs"]:
            out.append(f"| {r['cell']} | {r['field']} | 0 | - | - | - | - |")
            continue
        lo, hi = r["ci95"]
        out.append(f"| {r['cell']} | {r['field']} | {r['pairs']} | {f(r['a'])} | {f(r['b'])} | "
                   f"{r['diff']:+.3g} [{lo:+.3g}, {hi:+.3g}] | {r['above']} / {r['level']} / {r['below']} |")
    return "\n".join(out) + "\n"


def compare(a: str | Path, b: str | Path | None = None, axis: str | None = None, a_value: str | None = None,
            b_value: str | None = None, fields=DEFAULT_FIELDS) -> tuple[Comparison, list[dict]]:
    """``gatenav compare``'s work: the pairs and their table rows."""
    if b is None:
        if axis is None:
            raise CompareError("compare: one source needs --axis (the axis whose two values are compared)")
        a_recs, b_recs = _split(load_records(a), axis, a_value, b_value)
        cmp = pair_flights(a_recs, b_recs, {axis})
    else:
        if a_value is not None or b_value is not None:
            raise CompareError("compare: --a / --b choose an axis's values within one source")
        a_recs, b_recs = load_records(a), load_records(b)
        cmp = pair_flights(a_recs, b_recs, None if axis is None else {axis})
    return cmp, paired_table(cmp, tuple(fields))
