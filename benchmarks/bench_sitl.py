"""Real-time factor of the SITL, with and without the camera, and where the time goes.

    python benchmarks/bench_sitl.py [--seconds 20] [--profile]

Flies the default vehicle (every sensor model, the EKF and the firmware
cascade running) in a hover-and-pattern loop through the HAL, and prints the
real-time factor (simulated seconds per wall second) for: no camera; the
160x160 camera at 30 Hz rendered in this process; and rendered by worker
processes. With ``--profile`` it also breaks the no-camera run down by module
(cProfile, own time), which is where the figures in docs/sitl.md come from.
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per case")
    ap.add_argument("--repeat", type=int, default=3, help="runs per case; the median is printed")
    ap.add_argument("--profile", action="store_true", help="also print where the time goes")
    args = ap.parse_args()
    print(
        f"machine: {os.cpu_count()} cores; SITL loop single-threaded; world two_gates; "
        f"{args.seconds:.0f} s simulated per run, median of {args.repeat} runs"
    )
    cam = {"world": "two_gates", "camera": True}
    cases = [
        ("no camera (physics, IMU, ToF, flow, EKF, firmware)", {"world": "two_gates", "camera": False}),
        ("camera 160x160 @30 Hz, rendered in-process", {**cam, "sitl.sensors.camera.render_workers": 0}),
        ("camera 160x160 @30 Hz, 1 render worker", {**cam, "sitl.sensors.camera.render_workers": 1}),
        ("camera 160x160 @30 Hz, 2 render workers (half each)", {**cam, "sitl.sensors.camera.render_workers": 2}),
    ]
    for name, ov in cases:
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
