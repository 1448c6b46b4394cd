"""An experiment grid's wall time, two ways in alternating pairs: two checkouts, or one checkout's pool started two ways.

    python benchmarks/bench_grid.py --a /tmp/before --b . [--experiment approaches] [--limit 12] [--workers 2]
    python benchmarks/bench_grid.py --start spawn,forkserver [--limit 12]      # this checkout, GATENAV_POOL_START
    ... [--set KEY=VALUE]  (every flight, as gatenav experiment --set) [--pairs 2]

Each run is ``gatenav experiment EXPERIMENT --workers N --limit L`` in a fresh process importing gatenav from its
checkout, into a fresh folder, timed from its start to its exit. A then B, ``--pairs`` times (a shared VM's speed
drifts over minutes; a pair's ratio is the figure). Prints per run the wall time and the medians over its flights
of ``setup_time_s``, the flight's ``wall_time_s`` and the results line's ``wall_s``; per pair B/A; and whether the
two sides flew the same flights (every results line equal but for the wall times and folders; with two checkouts
the config hashes must match too).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_WALL = {"wall_time_s", "setup_time_s", "real_time_factor", "run_dir"}


def run_grid(checkout: Path, args: argparse.Namespace, start: str | None, out: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    if start:
        env["GATENAV_POOL_START"] = start
    cmd = [sys.executable, "-m", "gatenav.cli", "experiment", args.experiment, "--workers", str(args.workers),
           "--limit", str(args.limit), "--out", str(out)]
    for kv in args.set or []:
        cmd += ["--set", kv]
    t = time.perf_counter()
    res = subprocess.run(cmd, env=env, cwd=checkout, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t
    lines = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()] if (out / "results.jsonl").exists() else []
    if not lines:
        raise SystemExit(f"grid in {checkout} flew nothing (exit {res.returncode}):\n{res.stderr[-2000:]}")
    ok = [r for r in lines if r["status"] == "ok"]

    def med(get):
        vals = [get(r) for r in ok]
        return statistics.median(vals) if vals else float("nan")

    flights = {(r["config_hash"], r["seed"]): ({k: v for k, v in r.get("summary", {}).items() if k not in _WALL},
                                               r.get("derived"), r["status"]) for r in lines}
    return {"wall": wall, "ok": len(ok), "n": len(lines), "setup": med(lambda r: r["summary"]["setup_time_s"]),
            "flight": med(lambda r: r["summary"]["wall_time_s"]), "task": med(lambda r: r["wall_s"]),
            "flights": flights}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", type=Path, help="the 'before' checkout")
    ap.add_argument("--b", type=Path, default=Path("."), help="the 'after' checkout (default: this one)")
    ap.add_argument("--start", help="instead of two checkouts: two pool start methods of --b, 'A,B' "
                                    "(GATENAV_POOL_START: spawn, forkserver)")
    ap.add_argument("--experiment", default="approaches", help="a built-in or a file (default approaches)")
    ap.add_argument("--limit", type=int, default=12, help="flights per run (default 12)")
    ap.add_argument("--workers", type=int, default=2, help="flights at once (default 2)")
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="a config override on every flight")
    args = ap.parse_args(argv)
    if (args.a is None) == (args.start is None):
        ap.error("give --a (two checkouts) or --start A,B (one checkout, two start methods)")
    if args.start:
        starts = args.start.split(",")
        if len(starts) != 2:
            ap.error("--start takes two methods, 'A,B'")
        sides = [("A", args.b, starts[0]), ("B", args.b, starts[1])]
    else:
        sides = [("A", args.a, None), ("B", args.b, None)]
    print(f"{args.experiment}, {args.limit} flights, --workers {args.workers}; " + "; ".join(
        f"{n}: {c}{f' ({s})' if s else ''}" for n, c, s in sides) + f"; load {os.getloadavg()[0]:.2f}", flush=True)
    ratios, same = [], True
    tmp = Path(tempfile.mkdtemp(prefix="gatenav-bench-grid-"))
    try:
        for k in range(args.pairs):
            got = {}
            for name, checkout, start in sides:
                out = tmp / f"{name}{k}"
                got[name] = r = run_grid(checkout.resolve(), args, start, out)
                shutil.rmtree(out, ignore_errors=True)
                print(f"  pair {k + 1} {name}: {r['wall']:6.1f} s  ({r['ok']}/{r['n']} ok; medians per flight: "
                      f"setup {r['setup']:.2f} s, flight {r['flight']:.2f} s, whole line {r['task']:.2f} s)", flush=True)
            a, b = got["A"], got["B"]
            ratios.append(b["wall"] / a["wall"])
            # by (config hash, seed); two checkouts whose configs hash differently: by the lines alone
            equal = a["flights"] == b["flights"] or (
                not args.start and sorted(map(repr, a["flights"].values())) == sorted(map(repr, b["flights"].values())))
            same &= equal
            print(f"  pair {k + 1}: B/A {ratios[-1]:.3f}; the same flights: {equal}", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"median B/A {statistics.median(ratios):.3f} (range {min(ratios):.3f}-{max(ratios):.3f}); "
          f"every pair flew the same flights: {same}")


if __name__ == "__main__":
    main()
