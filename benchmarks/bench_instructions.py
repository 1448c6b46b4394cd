"""Two checkouts' instructions per simulated second, counted by valgrind: a speed change measured where
wall clocks cannot tell it (a shared VM whose speed moves by +-30 % between runs).

    python benchmarks/bench_instructions.py --a /tmp/before --b . [--case oracle1|cnn1] [--short 8] [--long 30] [--log]
    git worktree add /tmp/before <commit>      # the "before" checkout

Flies the gate mission twice per checkout under ``valgrind --tool=cachegrind --cache-sim=no``, for
``--short`` and ``--long`` seconds airborne (the oracle without pixels by default; ``cnn1`` is the
camera and the int8 CNN in one process, ~50x slower under valgrind than natively; ``--log``: each flight
streams its flight log to a file, as ``gatenav fly`` and experiment flights do), and takes the
difference: the instructions of the simulated seconds between the two flights, without the start-up
(imports, PyBullet's world, numba's cache loads). A checkout's short flight is run once under valgrind
first, so that numba's cache for valgrind's CPU is written before anything is counted. The count is the same on a busy and on a
quiet machine (the four counted runs go two at a time); it is not the wall time: a cache miss costs
cycles, not instructions, so a change that shrinks the code a tick runs can gain more wall time than
instructions (docs/sitl.md). Needs valgrind (``apt install valgrind``); ~10 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_ab import CASES as _AB_CASES  # noqa: E402  (the same flights as bench_ab's cases of one process)

CASES = {name: _AB_CASES[name][1] for name in ("oracle1", "cnn1")}

_CHILD = """
import json, os, sys, tempfile
from gatenav.config import load_config
from gatenav.mission.runner import run_mission
if __name__ == "__main__":
    log = os.path.join(tempfile.mkdtemp(), "flightlog.csv") if sys.argv[2] == "log" else None
    s = run_mission(load_config(None, json.loads(sys.argv[1])), out=None, log_csv=log)
    print("RESULT " + json.dumps({"sim": s["sim_time_s"], "gates": s["gates_passed"]}))
"""


def _run(checkout: Path, overrides: dict, counted: bool, log: bool = False) -> tuple[float, int | None]:
    """(simulated seconds, instructions or None) of one flight of ``checkout`` (``log``: with its flight
    log streamed to a file)."""
    # one hash seed: str hashing otherwise moves set and dict layouts, and the count, by ~1-2 % run to run
    env = {**os.environ, "PYTHONPATH": str(checkout), "PYTHONHASHSEED": "0"}
    cmd = [sys.executable, "-c", _CHILD, json.dumps(overrides), "log" if log else "-"]
    if counted:
        cmd = ["valgrind", "--tool=cachegrind", "--cache-sim=no", "--cachegrind-out-file=/dev/null", *cmd]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=checkout)
    line = next((x for x in out.stdout.splitlines() if x.startswith("RESULT ")), None)
    if out.returncode != 0 or line is None:
        raise SystemExit(f"flight of {checkout} failed (exit {out.returncode}):\n{out.stderr[-2000:]}")
    sim = json.loads(line[len("RESULT "):])["sim"]
    if not counted:
        return sim, None
    m = re.search(r"I\s+refs:\s+([\d,]+)", out.stderr)
    if m is None:
        raise SystemExit(f"no instruction count in valgrind's output:\n{out.stderr[-2000:]}")
    return sim, int(m.group(1).replace(",", ""))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", type=Path, required=True, help="the 'before' checkout")
    ap.add_argument("--b", type=Path, default=Path("."), help="the 'after' checkout (default: this one)")
    ap.add_argument("--case", choices=sorted(CASES), default="oracle1")
    ap.add_argument("--short", type=float, default=8.0, help="mission seconds airborne, the shorter flight")
    ap.add_argument("--long", type=float, default=30.0, help="mission seconds airborne, the longer flight")
    ap.add_argument("--log", action="store_true", help="stream each flight's log to a file (gatenav fly does)")
    args = ap.parse_args(argv)
    if shutil.which("valgrind") is None:
        raise SystemExit("valgrind is not installed (apt install valgrind)")
    sides = {"A": args.a.resolve(), "B": args.b.resolve()}
    flights = {(side, d): {**CASES[args.case], "mission.gates.duration_s": d}
               for side in sides for d in (args.short, args.long)}
    with ThreadPoolExecutor(2) as pool:
        # numba's cache written before anything is counted, by a flight under valgrind itself: numba keys
        # its cache on the CPU, and valgrind's CPU is not this one's, so a native run's cache is not used
        # there. Without this each counted flight compiled what no earlier one had left it (~5 G
        # instructions, depending on which of two flights running at once finished first)
        list(pool.map(lambda side: _run(sides[side], flights[(side, args.short)], True, args.log), sides))
    with ThreadPoolExecutor(2) as pool:
        res = dict(zip(flights, pool.map(lambda k: _run(sides[k[0]], flights[k], True, args.log), flights)))
    per_s = {}
    for side, path in sides.items():
        (s0, i0), (s1, i1) = res[(side, args.short)], res[(side, args.long)]
        per_s[side] = (i1 - i0) / (s1 - s0)
        print(f"{side} {path}: {i0:,} instructions for {s0:.2f} s simulated, {i1:,} for {s1:.2f} s: "
              f"{per_s[side] / 1e6:.1f} M instructions per simulated second")
    print(f"B/A {per_s['B'] / per_s['A']:.3f} ({args.case}{', log streamed' if args.log else ''}; the flights' simulated times "
          f"{'match' if res[('A', args.long)][0] == res[('B', args.long)][0] else 'DIFFER'})")


if __name__ == "__main__":
    main()
