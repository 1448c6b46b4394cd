"""Two checkouts' real-time factors, measured in alternating pairs: a speed change's ratio on a noisy machine.

    python benchmarks/bench_ab.py --a /tmp/before --b . [--pairs 8] [--case oracle1|cnn2|cnn1] [--seconds 30]
    git worktree add /tmp/before <commit>      # the "before" checkout

Each run is a fresh process importing gatenav from its checkout (``PYTHONPATH``), flying the gate
mission for ``--seconds`` airborne: ``oracle1`` the oracle without pixels on one core (``taskset -c
<core>``), ``cnn1`` the shipped int8 CNN with the camera on one core (everything in process),
``cnn2`` the default config (the AI-deck worker on the second core). A then B, ``--pairs`` times:
a machine whose speed drifts by 1.5x over minutes (a shared VM does) moves both runs of a pair
alike, so the ratio B/A of each pair and its median are the figure to quote, not two medians taken
apart. Prints every pair, each side's median, and the median paired ratio with its range.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

CASES = {
    "oracle1": (True, {"sitl.gap8.detector": "oracle", "sitl.sensors.camera.render": False,
                       "sitl.sensors.camera.render_workers": 0}),
    "cnn1": (True, {"sitl.sensors.camera.render_workers": 0, "sitl.sensors.camera.aideck_worker": False}),
    "cnn2": (False, {}),
}

_CHILD = """
import json, sys
from gatenav.config import load_config
from gatenav.mission.runner import run_mission
if __name__ == "__main__":
    s = run_mission(load_config(None, json.loads(sys.argv[1])), out=None)
    import gatenav
    print(json.dumps({"rtf": s["real_time_factor"], "gates": s["gates_passed"], "sim": s["sim_time_s"],
                      "from": gatenav.__file__}))
"""


def run_one(checkout: Path, overrides: dict, core: int | None, child: str = _CHILD) -> dict:
    """One flight of ``checkout`` in a fresh process (``child``: the script, which prints a JSON line with
    ``from``, gatenav's file), with ``wall``: the process's seconds from its spawn to its exit."""
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    cmd = [sys.executable, "-c", child, json.dumps(overrides)]
    if core is not None:
        cmd = ["taskset", "-c", str(core)] + cmd
    t = time.perf_counter()
    out = subprocess.run(cmd, env=env, cwd=checkout, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    if out.returncode != 0 or not lines:
        raise SystemExit(f"run in {checkout} failed (exit {out.returncode}):\n{out.stderr[-2000:]}")
    res = json.loads(lines[-1])
    if not res["from"].startswith(str(checkout.resolve())):
        raise SystemExit(f"{checkout}: imported gatenav from {res['from']}, not the checkout")
    return {**res, "wall": wall}


def add_pair_arguments(ap: argparse.ArgumentParser, pairs: int, case: str, seconds: float, core: int) -> None:
    """The options of a two-checkout comparison in alternating pairs (this script's, bench_startup's)."""
    ap.add_argument("--a", required=True, type=Path, help="the 'before' checkout")
    ap.add_argument("--b", type=Path, default=Path("."), help="the 'after' checkout (default: this one)")
    ap.add_argument("--pairs", type=int, default=pairs)
    ap.add_argument("--case", choices=sorted(CASES), default=case)
    ap.add_argument("--seconds", type=float, default=seconds, help=f"mission.gates.duration_s (default {seconds:g})")
    ap.add_argument("--core", type=int, default=core, help=f"the core of the one-core cases (default {core})")


def pair_flight(args: argparse.Namespace) -> tuple[dict, int | None]:
    """The config overrides and the core (None: not pinned) of ``add_pair_arguments``' parsed options."""
    one_core, overrides = CASES[args.case]
    return {**overrides, "mission.gates.duration_s": args.seconds}, (args.core if one_core else None)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_pair_arguments(ap, pairs=8, case="oracle1", seconds=30.0, core=1)
    args = ap.parse_args(argv)
    overrides, core = pair_flight(args)
    a, b = args.a.resolve(), args.b.resolve()
    print(f"case {args.case}: A {a}, B {b}; {args.pairs} pairs, A then B; load {os.getloadavg()[0]:.2f}")
    ra, rb = [], []
    for k in range(args.pairs):
        x = run_one(a, overrides, core)
        y = run_one(b, overrides, core)
        ra.append(x["rtf"])
        rb.append(y["rtf"])
        print(f"  pair {k + 1}: A {x['rtf']:6.2f}x  B {y['rtf']:6.2f}x  B/A {y['rtf'] / x['rtf']:.2f}  "
              f"(gates {x['gates']} / {y['gates']}, sim {x['sim']:.1f} / {y['sim']:.1f} s)")
    ratios = [y / x for x, y in zip(ra, rb)]
    print(f"median A {statistics.median(ra):.2f}x, B {statistics.median(rb):.2f}x; "
          f"median paired B/A {statistics.median(ratios):.2f} (range {min(ratios):.2f}-{max(ratios):.2f}); "
          f"load {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
