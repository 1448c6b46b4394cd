"""What a flight costs before and after it flies: two checkouts' start-up, measured in alternating pairs.

    python benchmarks/bench_startup.py --a /tmp/before --b . [--pairs 6] [--case cnn2|cnn1|oracle1] [--seconds 1]
    git worktree add /tmp/before <commit>      # the "before" checkout

An experiment grid (``gatenav experiment``) runs each flight in a fresh process (and, by default, an
AI-deck worker process beside it), so a grid of short flights pays the start-up once per flight: the
interpreter, the imports, PyBullet's world, numba's cache loads, the worker's renderer and network. Each
run here is such a process (``bench_ab``'s cases and child, ``--seconds`` airborne: ~11 s simulated with
the take-off and landing at the default 1 s), timed from its spawn to its exit. Prints, per side, the
medians of the whole process's wall time, of the summary's ``setup_time_s`` (``run_mission``'s start to
the first tick: the backend's imports and set-up, the worker's start), of the flight (simulated time over
the real-time factor) and of the rest (the outputs and shutdown, the imports before ``run_mission``, the
interpreter's start and exit), then the median paired ratio B/A of the process wall time
with its range: a machine whose speed drifts moves both runs of a pair alike. Each side flies once first,
not counted (a fresh checkout compiles numba's kernels into its cache).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_ab import add_pair_arguments, pair_flight, run_one  # noqa: E402  (bench_ab's flights, its child's runner)

_CHILD = """
import json, sys, time
t0 = time.perf_counter()
from gatenav.config import load_config
from gatenav.mission.runner import run_mission
if __name__ == "__main__":
    t1 = time.perf_counter()
    s = run_mission(load_config(None, json.loads(sys.argv[1])), out=None)
    import gatenav
    print(json.dumps({"setup": s["setup_time_s"], "sim": s["sim_time_s"], "imports": t1 - t0,
                      "flight": s["sim_time_s"] / s["real_time_factor"],
                      "run": time.perf_counter() - t1, "gates": s["gates_passed"], "from": gatenav.__file__}))
"""


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_pair_arguments(ap, pairs=6, case="cnn2", seconds=1.0, core=0)
    args = ap.parse_args(argv)
    overrides, core = pair_flight(args)
    sides = {"A": args.a.resolve(), "B": args.b.resolve()}
    print(f"case {args.case}, {args.seconds:g} s airborne; A = {sides['A']}, B = {sides['B']}; "
          f"load {os.getloadavg()[0]:.2f}", flush=True)
    for path in sides.values():  # not counted: a fresh checkout compiles numba's kernels into its cache once
        run_one(path, overrides, core, _CHILD)
    runs: dict[str, list[dict]] = {"A": [], "B": []}
    ratios = []
    for k in range(args.pairs):
        pair = {side: run_one(path, overrides, core, _CHILD) for side, path in sides.items()}
        for side, r in pair.items():
            runs[side].append(r)
        ratios.append(pair["B"]["wall"] / pair["A"]["wall"])
        print(f"  pair {k + 1}: " + "; ".join(
            f"{s} wall {r['wall']:.2f} s (setup {r['setup']:.2f}, {r['sim']:.1f} s simulated)" for s, r in pair.items())
            + f"; B/A {ratios[-1]:.3f}", flush=True)
    for side, rs in runs.items():
        med = {key: statistics.median(r[key] for r in rs) for key in ("wall", "setup", "imports", "run", "flight")}
        print(f"{side}: median process wall {med['wall']:.2f} s = imports before run_mission {med['imports']:.2f} + "
              f"set-up {med['setup']:.2f} + flight {med['flight']:.2f} + the rest of run_mission (outputs, "
              f"shutdown) {med['run'] - med['setup'] - med['flight']:.2f} + the interpreter's start and exit "
              f"{med['wall'] - med['imports'] - med['run']:.2f}")
    print(f"B/A process wall: median {statistics.median(ratios):.3f} (range {min(ratios):.3f}-{max(ratios):.3f}) "
          f"over {len(ratios)} pairs; load {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
