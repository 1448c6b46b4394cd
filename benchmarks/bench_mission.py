"""The gate mission measured against the paper: endurance, approach angles, real-time factor.

    python benchmarks/bench_mission.py endurance [--seeds 0 1 2] [--detector cnn|oracle] [--render]
    python benchmarks/bench_mission.py approaches [--runs 5] [--distance 2.0] [--detector cnn|oracle]
                                                  [--angles 45] [--seed0 100] [-v]
    ... [--set control.ibvs.smoothing=0.6]   # any config override, on every subcommand
    python benchmarks/bench_mission.py rtf [--seconds 30] [--detector cnn|oracle]
    taskset -c 0 python benchmarks/bench_mission.py rtf --detector cnn --one-core   # the issue's "one core"

endurance: full-battery two-gate runs (the default config, ~4 min), per seed:
gates passed, distance, peak speed, collisions (paper, Table III, real flights:
CNN 13 gates on average, 15 best, 87 m average, 97 m best; 4 of 5 missions).

approaches: the paper's Table IV: start ``--distance`` from gate_a at -45, 0
and +45 deg off its axis, facing the gate, and count the runs that pass it
(forwards, inside the opening) without a collision (paper: CNN 5/5, 5/5, 4/5).

rtf: the real-time factor of the mission loop with the camera rendering
(default config) and, for the oracle, without (``render: false``). A
network detector (``--detector cnn``: the shipped int8 Frontnet in
onnxruntime, one thread) always renders. ``--one-core`` renders in the main
process (``render_workers: 0``); pin the process with ``taskset -c 0``.

Every case defaults to the main job's detector, the shipped int8 CNN
(``--detector oracle``: ground-truth corners with 1 px noise, no pixels
needed unless ``--render``).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

from gatenav.cli import parse_set
from gatenav.config import ConfigError, load_config
from gatenav.mission.runner import run_mission


_SETS: dict = {}


def _run(overrides: dict) -> dict:
    return run_mission(load_config(None, {**overrides, **_SETS}), out=None)


def endurance(args) -> None:
    render = args.render or args.detector != "oracle"
    print(f"endurance: two_gates, full battery, detector {args.detector}, render {render}")
    rows = []
    for seed in args.seeds:
        w0 = time.perf_counter()
        s = _run({"seed": seed, "sitl.gap8.detector": args.detector, "sitl.sensors.camera.render": render})
        passages = s["backend_report"]["judge"]["passages"]
        fwd = sum(1 for p in passages if p["direction"] == "forward")
        rows.append((s["gates_passed"], fwd, s["distance_m"], s["peak_speed_mps"], s["collisions"]))
        print(
            f"  seed {seed}: {s['outcome']} ({s['land_reason']}) after {s['sim_time_s']:.0f} s: "
            f"{s['gates_passed']} gate passages ({fwd} front-to-back), {s['distance_m']:.1f} m, "
            f"peak {s['peak_speed_mps']:.2f} m/s, {s['collisions']} collisions, "
            f"time per gate {s['time_per_gate_s']} s  [wall {time.perf_counter() - w0:.0f} s]"
        )
    g = [r[0] for r in rows]
    print(f"  mean {statistics.mean(g):.1f} gates (best {max(g)}), mean {statistics.mean(r[2] for r in rows):.1f} m, "
          f"collisions {sum(r[4] for r in rows)}  (paper CNN: 13 avg, 15 best, 87 m avg)")


def approaches(args) -> None:
    gx, gy = 1.5, 0.0  # gate_a in two_gates.yaml, passage direction +x
    print(f"approaches: start {args.distance} m from gate_a, facing it; {args.runs} runs per angle")
    total = ok_total = 0
    for ang in args.angles:
        ok = runs = 0
        for k in range(args.runs):
            a = math.radians(ang)
            x, y = gx - args.distance * math.cos(a), gy - args.distance * math.sin(a)
            yaw = math.degrees(math.atan2(gy - y, gx - x))
            try:
                s = _run({
                    "seed": args.seed0 + k, "sitl.start.position_m": [x, y], "sitl.start.yaw_deg": yaw,
                    "mission.gates.duration_s": 25.0,
                    "sitl.sensors.camera.render": args.render or args.detector != "oracle",
                    "sitl.gap8.detector": args.detector,
                })
            except ConfigError as err:  # e.g. the start is on an object: no run, not a failure
                print(f"  {ang:+5.0f} deg: not flown: {err}")
                break
            runs += 1
            passed = [p for p in s["backend_report"]["judge"]["passages"]
                      if p["gate"] == "gate_a" and p["direction"] == "forward"]
            good = bool(passed) and s["collisions"] == 0
            ok += good
            if args.verbose:
                print(f"    seed {args.seed0 + k}: passed {bool(passed)}, {s['collisions']} collisions, "
                      f"{s['gates_passed']} passages in 25 s")
        total += runs
        ok_total += ok
        if runs:
            print(f"  {ang:+5.0f} deg: {ok}/{runs} traversals without collision")
    paper = "  (paper CNN: 14/15)" if sorted(args.angles) == [-45.0, 0.0, 45.0] and args.runs == 5 else ""
    print(f"  all: {ok_total}/{total}{paper}")


def rtf(args) -> None:
    base = {"sitl.gap8.detector": args.detector}
    if args.one_core:
        base["sitl.sensors.camera.render_workers"] = 0
    cases = [(f"{args.detector}, camera rendering", {})]
    if args.detector == "oracle":
        cases.append(("oracle, render: false", {"sitl.sensors.camera.render": False}))
    for label, ov in cases:
        s = _run({"mission.gates.duration_s": args.seconds, **base, **ov})
        print(f"  {label:<30} real-time factor {s['real_time_factor']:6.2f}x  ({s['sim_time_s']:.0f} s sim, "
              f"setup {s['setup_time_s']:.2f} s)")
        per_s, render, infer = ms_per_sim_second(s)
        print(f"  {'':<30} per simulated second: {per_s:5.0f} ms = camera {render:4.0f} (render, wait, post) + detector {infer:3.0f}"
              f" + the rest {per_s - render - infer:4.0f} (physics, firmware, estimator, sensors, mission, UART)")


def ms_per_sim_second(s: dict) -> tuple[float, float, float]:
    """Wall ms per simulated second of a mission summary, and its camera (render, wait, post) and
    detector shares, in this process (a render worker's share runs alongside); the rest is the loop."""
    br = s["backend_report"]
    cam, gap8 = br.get("camera", {}), br.get("gap8", {})
    per_s = 1e3 / s["real_time_factor"]
    fps = cam.get("frames", 0) / s["sim_time_s"]
    render = sum(cam.get(k) or 0.0 for k in ("render_ms_per_frame", "wait_ms_per_frame", "postprocess_ms_per_frame")) * fps
    infer = (gap8.get("host_inference_ms_per_frame") or 0.0) * gap8.get("inferences", 0) / s["sim_time_s"]
    return per_s, render, infer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    e = sub.add_parser("endurance")
    e.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    e.add_argument("--render", action="store_true", help="render the camera (the oracle does not need it)")
    e.add_argument("--detector", default="cnn")
    a = sub.add_parser("approaches")
    a.add_argument("--runs", type=int, default=5)
    a.add_argument("--distance", type=float, default=2.0)
    a.add_argument("--render", action="store_true")
    a.add_argument("--detector", default="cnn")
    a.add_argument("--angles", type=float, nargs="+", default=[-45.0, 0.0, 45.0])
    a.add_argument("--seed0", type=int, default=100, help="runs use seeds seed0, seed0 + 1, ...")
    a.add_argument("-v", "--verbose", action="store_true", help="one line per run")
    r = sub.add_parser("rtf")
    r.add_argument("--seconds", type=float, default=30.0)
    r.add_argument("--detector", default="cnn")
    r.add_argument("--one-core", action="store_true", help="render in the main process (render_workers 0)")
    for sp in (e, a, r):
        sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="config override, as gatenav fly --set")
    args = ap.parse_args()
    _SETS.update(parse_set(args.set or []))
    {"endurance": endurance, "approaches": approaches, "rtf": rtf}[args.what](args)


if __name__ == "__main__":
    main()
