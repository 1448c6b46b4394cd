"""Real-time factor of the SITL, with and without the camera, and where the time goes.

    python benchmarks/bench_sitl.py [--seconds 20] [--cases physics,inprocess] [--profile]

Flies the default vehicle (every sensor model, the EKF and the firmware
cascade running) in a hover-and-pattern loop through the HAL, and prints the
real-time factor (simulated seconds per wall second) for: no camera; the
160x160 camera at 30 Hz rendered in this process; and rendered by worker
processes. With ``--profile`` it also breaks the no-camera run down by module
(cProfile, own time), which is where the figures in docs/sitl.md come from;
the tick's dispatch (``gatenav/sitl/schedule.py``) is one of those modules.
The SITL loop itself is single-threaded; render workers use other cores.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from sitl_helpers import hold, sitl_hal, takeoff  # noqa: E402


def fly(seconds: float, **overrides) -> tuple[float, float, dict]:
    with sitl_hal(**overrides) as hal:
        takeoff(hal, 1.0, settle_s=0.5)  # warm-up, not timed
        t0, w0 = hal.clock.now(), time.perf_counter()
        while hal.clock.now() - t0 < seconds:
            hold(hal, 1.0, vx=0.4)
            hold(hal, 1.0, vx=-0.4, yaw_rate=20.0)
        sim, wall = hal.clock.now() - t0, time.perf_counter() - w0
        return sim, wall, hal.report().get("camera", {})


def profile(seconds: float) -> None:
    prof = cProfile.Profile()
    prof.enable()
    fly(seconds, camera=False)
    prof.disable()
    st = pstats.Stats(prof)
    groups: dict[str, float] = defaultdict(float)
    for (file, _line, func), (_cc, _nc, tt, _ct, _callers) in st.stats.items():
        name = Path(file).name
        if file == "~":
            key = "pybullet (C)" if "pybullet" in func else "builtins/numpy (C)"
        elif "filterpy" in file:
            key = "filterpy"
        elif "numpy" in file:
            key = "numpy (Python)"
        elif "gatenav" in file:
            key = "gatenav/" + "/".join(Path(file).parts[Path(file).parts.index("gatenav") + 1:])
        else:
            key = name
        groups[key] += tt
    total = sum(groups.values())
    print(f"\nwhere the time goes (no camera, cProfile own time, {total:.2f} s total under the profiler):")
    for k, v in sorted(groups.items(), key=lambda kv: -kv[1])[:14]:
        print(f"  {100 * v / total:5.1f}%  {k}")


_CAM = {"world": "two_gates", "camera": True}
CASES = {
    "physics": ("no camera (physics, IMU, ToF, flow, EKF, firmware)", {"world": "two_gates", "camera": False}),
    "inprocess": ("camera 160x160 @30 Hz, rendered in-process", {**_CAM, "sitl.sensors.camera.render_workers": 0}),
    "worker1": ("camera 160x160 @30 Hz, 1 render worker", {**_CAM, "sitl.sensors.camera.render_workers": 1}),
    "worker2": ("camera 160x160 @30 Hz, 2 render workers (half each)",
                {**_CAM, "sitl.sensors.camera.render_workers": 2}),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per case")
    ap.add_argument("--repeat", type=int, default=3, help="runs per case; the median is printed")
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    ap.add_argument("--profile", action="store_true", help="also print where the time goes")
    args = ap.parse_args()
    wanted = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = sorted(set(wanted) - set(CASES))
    if unknown:
        ap.error(f"unknown case(s) {', '.join(unknown)}; choose from {', '.join(CASES)}")
    print(
        f"machine: {os.cpu_count()} cores; SITL loop single-threaded; world two_gates; "
        f"{args.seconds:.0f} s simulated per run, median of {args.repeat} runs"
    )
    for key in wanted:
        name, ov = CASES[key]
        runs = [fly(args.seconds, **ov) for _ in range(max(1, args.repeat))]
        rtfs = sorted(sim / wall for sim, wall, _ in runs)
        rtf = statistics.median(rtfs)
        rep = runs[0][2]
        extra = ""
        if rep.get("render_ms_per_frame") is not None:
            extra = f"  render {rep['render_ms_per_frame']:.2f} ms/frame"
        elif rep.get("wait_ms_per_frame") is not None:
            extra = f"  loop waits {rep['wait_ms_per_frame']:.2f} ms/frame"
        print(f"  {name:<55} real-time factor {rtf:6.1f}x  (runs {' '.join(f'{r:.1f}' for r in rtfs)}){extra}")
    if args.profile:
        profile(args.seconds)


if __name__ == "__main__":
    main()
