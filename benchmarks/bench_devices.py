"""Where a simulated second goes, device by device: each schedule entry timed in the loop itself.

    python benchmarks/bench_devices.py [--seconds 30] [--case oracle|cnn] [--set KEY=VALUE ...]
    taskset -c 0 python benchmarks/bench_devices.py          # the issue-11 figures are on one core

Flies the gate mission (``oracle``: the oracle without pixels; ``cnn``: the default config) with the
schedule's ``run`` replaced by one that reads ``perf_counter_ns`` around every device it calls, then
prints, per device, its calls, its per-call median and median x calls per simulated second (a
median is what a burst on a shared VM moves least; the mean beside it shows the bursts and, for
the GAP8, the waits for the AI-deck worker). The wrapper adds ~0.1 us a call; the real-time factor
printed is the instrumented run's. What the devices leave out (the mission, IBVS, the HAL reads
and the flight log, between the loop's calls) is the rest of the wall time: the last line, the
instrumented wall time less the devices' means.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

CASES = {
    "oracle": {"sitl.gap8.detector": "oracle", "sitl.sensors.camera.render": False,
               "sitl.sensors.camera.render_workers": 0},
    "cnn": {},
}


def _name(fn) -> str:
    name = getattr(fn, "__qualname__", repr(fn))
    if name.endswith("_TimeGate.poll"):  # a device on simulated time: name the one it runs
        name = f"{fn.__self__.run.__name__} (by time)"
    return name.replace("Simulation.", "")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="mission time airborne")
    ap.add_argument("--case", choices=sorted(CASES), default="oracle")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)

    from gatenav.cli import parse_set
    from gatenav.config import load_config
    from gatenav.mission.runner import run_mission
    from gatenav.sitl import schedule

    samples: dict = defaultdict(list)
    clock = time.perf_counter_ns

    def run(self, tick: int, t: float) -> None:  # Schedule.run, timed
        self.now = t
        fns = self._cycle[tick % self._hyper] if tick >= self._n_prefix else self._prefix[tick]
        for fn in fns:
            t0 = clock()
            fn()
            samples[fn].append(clock() - t0)

    schedule.Schedule.run = run
    overrides = {**CASES[args.case], **parse_set(args.set)}
    overrides["mission.gates.duration_s"] = args.seconds
    summary = run_mission(load_config(None, overrides), out=None)
    sim = summary["sim_time_s"]
    rows = []
    for fn, v in samples.items():
        med = statistics.median(v)
        rows.append((med * len(v) / sim / 1e6, _name(fn), len(v), med / 1e3, sum(v) / sim / 1e6))
    print(f"{args.case}: real-time factor {summary['real_time_factor']:.2f}x (instrumented), {sim:.1f} s simulated")
    print(f"{'device':34s} {'calls':>7s} {'median us':>10s} {'ms per sim s':>13s} {'(mean)':>8s}")
    total = 0.0
    for est, name, n, med, mean in sorted(rows, reverse=True):
        total += est
        print(f"{name:34s} {n:7d} {med:10.2f} {est:13.2f} {mean:8.2f}")
    print(f"{'sum of the medians':34s} {'':7s} {'':10s} {total:13.2f}")
    # the rest of the wall time: the mission, IBVS, the HAL's reads and the flight log between the loop's
    # calls, plus the loop's own dispatch (the instrumented run's: the wrapper's ~0.1 us a call is in it)
    wall = 1e3 / summary["real_time_factor"]
    means = sum(r[4] for r in rows)
    print(f"{'the devices (their means)':34s} {'':7s} {'':10s} {means:13.2f}")
    print(f"{'everything else':34s} {'':7s} {'':10s} {wall - means:13.2f}   (of {wall:.1f} ms per sim s)")


if __name__ == "__main__":
    main()
