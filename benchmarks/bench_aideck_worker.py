"""Real-time factor of a CNN flight with the simulated AI-deck in-process or in its worker process.

    python benchmarks/bench_aideck_worker.py [--duration 30] [--repeat 2] [--renderer gl]
        [--modes inprocess,worker,worker:0,worker:3,inprocess_1core,bands]

Flies ``gatenav fly`` (the default gate mission with the shipped int8 CNN) for ``--duration`` seconds
airborne, once per mode per round, the modes alternating so that a machine's changing load falls on
all of them; each run in a fresh process. Modes: ``inprocess`` (``render_workers: 0``: the frame, its
noise and the network in the loop's process), ``worker`` (``aideck_worker: true``, the default
``main_network_every``: every network in the worker), ``worker:N`` (the worker leaving every N-th frame's
network to the loop's process, ``main_network_every`` N), ``inprocess_1core``
(as inprocess, under ``taskset -c 0``), ``bands`` (``render_workers: 1``). Prints, per run, the
real-time factor, the wall and CPU time the simulation loop (``Simulation.run_until``) took per
simulated second in the main process, the workers' CPU per simulated second, and the loop's wait for
the worker per frame. Say the machine's load with the numbers (it is printed): on a machine whose
cores are busy the worker has no core of its own and the flight is not faster.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's gatenav, also in the flights' processes (PYTHONPATH below)
MODES = {
    # aideck_worker false: "auto" would start the worker on two cores
    "inprocess": ([], {"sitl.sensors.camera.render_workers": 0, "sitl.sensors.camera.aideck_worker": "false"}),
    "worker": ([], {"sitl.sensors.camera.render_workers": 0, "sitl.sensors.camera.aideck_worker": "true"}),
    "inprocess_1core": (["taskset", "-c", "0"], {"sitl.sensors.camera.render_workers": 0,
                                                  "sitl.sensors.camera.aideck_worker": "false"}),
    "bands": ([], {"sitl.sensors.camera.render_workers": 1}),
}


def one(argv: list[str]) -> None:
    """In this process: fly, timing the simulation loop; print one JSON line."""
    from gatenav.cli import main
    from gatenav.sitl import simulator

    acc = {"cpu": 0.0, "wall": 0.0, "sim": 0.0}
    run_until = simulator.Simulation.run_until

    def timed(self, t_end):
        c0, w0, s0 = time.process_time(), time.perf_counter(), self.t
        run_until(self, t_end)
        acc["cpu"] += time.process_time() - c0
        acc["wall"] += time.perf_counter() - w0
        acc["sim"] += self.t - s0

    simulator.Simulation.run_until = timed
    out = Path(argv[argv.index("--json") + 1])
    code = main(argv)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    s = json.loads(out.read_text())
    cam, g8 = s["backend_report"]["camera"], s["backend_report"]["gap8"]
    sim = acc["sim"]
    print(json.dumps({
        "exit": code, "rtf": s["real_time_factor"], "sim_s": s["sim_time_s"], "gates": s["gates_passed"],
        "loop_wall_ms_per_sim_s": 1e3 * acc["wall"] / sim, "loop_cpu_ms_per_sim_s": 1e3 * acc["cpu"] / sim,
        "workers_cpu_ms_per_sim_s": 1e3 * (kids.ru_utime + kids.ru_stime) / sim,
        "wait_ms_per_frame": cam.get("wait_ms_per_frame"), "worker_ms_per_frame": cam.get("worker_ms_per_frame"),
        "main_ms_per_frame": {"render": cam.get("render_ms_per_frame"), "postprocess": cam.get("postprocess_ms_per_frame"),
                              "network": g8.get("host_inference_ms_per_frame")},
    }))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="seconds airborne per flight")
    ap.add_argument("--repeat", type=int, default=2, help="rounds (each mode once per round)")
    ap.add_argument("--renderer", default="gl")
    ap.add_argument("--modes", default=",".join(MODES), help=f"comma-separated, of {', '.join(MODES)}")
    ap.add_argument("--one", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one is not None:
        one(args.one)
        return
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    for m in modes:  # worker:N: the worker with main_network_every N (worker:0, every network in the worker)
        if m.startswith("worker:") and m[7:].isdigit():
            MODES[m] = ([], {**MODES["worker"][1], "sitl.sensors.camera.main_network_every": int(m[7:])})
    if set(modes) - set(MODES):
        ap.error(f"unknown mode(s) {', '.join(sorted(set(modes) - set(MODES)))}; choose from {', '.join(MODES)}"
                 ", worker:N")
    tmp = Path(tempfile.mkdtemp(prefix="bench_aideck_"))
    rtfs: dict[str, list[float]] = {m: [] for m in modes}
    print(f"machine: {os.cpu_count()} cores; renderer {args.renderer}; {args.duration:.0f} s airborne per flight")
    try:
        for r in range(max(1, args.repeat)):
            for mode in modes:
                prefix, sets = MODES[mode]
                sets = {**sets, "sitl.sensors.camera.renderer": args.renderer}
                fly = ["fly", "--quiet", "--duration", str(args.duration), "--seed", "0",
                       "--json", str(tmp / "summary.json"), "--out", str(tmp / "run")]
                fly += [a for k, v in sets.items() for a in ("--set", f"{k}={v}")]
                load = os.getloadavg()[0]
                env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
                proc = subprocess.run([*prefix, sys.executable, __file__, "--one", *fly], cwd=ROOT, env=env,
                                      capture_output=True, text=True, timeout=900)
                line = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
                if proc.returncode != 0 or not line.startswith("{"):
                    raise SystemExit(f"{mode}: the flight failed:\n{proc.stdout[-2000:]}{proc.stderr[-2000:]}")
                s = json.loads(line)
                rtfs[mode].append(s["rtf"])
                print(f"  {mode:<16} load {load:4.2f}  RTF {s['rtf']:5.2f}  loop {s['loop_wall_ms_per_sim_s']:4.0f} ms wall "
                      f"{s['loop_cpu_ms_per_sim_s']:4.0f} ms CPU per sim s, workers {s['workers_cpu_ms_per_sim_s']:4.0f} ms CPU; "
                      f"wait {s['wait_ms_per_frame']} ms/frame; main {s['main_ms_per_frame']}"
                      + (f"; worker {s['worker_ms_per_frame']}" if s["worker_ms_per_frame"] else ""))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print("median RTF: " + ", ".join(f"{m} {statistics.median(v):.2f}" for m, v in rtfs.items()))


if __name__ == "__main__":
    main()
