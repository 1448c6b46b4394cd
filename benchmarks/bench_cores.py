"""What the second core is worth: one core's speed alone and beside a busy neighbour.

    python benchmarks/bench_cores.py [--rounds 3]

The same fixed piece of the SITL's work (the camera frame: render with ``gl``, post-process, the int8
Frontnet; and the oracle mission's 500 Hz loop without pixels) is timed on core 0 with core 1 idle, then
with core 1 running a competitor: a pure-Python spin loop (the flight loop's kind of work), the same
frame work (what the AI-deck worker does beside the flight loop) and ``numpy`` matrix products. On a
machine whose two "cores" are two hardware threads of one physical core (or share one with other tenants),
the work on core 0 slows down when core 1 is busy, and two processes buy less than 2x: the ratio printed
is that slowdown; the two-process speed-up is at most 2 / slowdown. Rounds start at a different case
each (the first run of a round was slower on this VM whatever it was), medians over rounds; every run
is printed, since a shared VM's neighbour effect moves between sittings.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_FRAME_WORK = """
import sys, time, math, statistics
import numpy as np
import pybullet as p
from gatenav.config import CameraConfig
from gatenav.sitl.camera import HimaxCamera
from gatenav.sitl.world import load_world
from gatenav.perception.runtime import OnnxDetector
from gatenav.perception.model_files import WEIGHTS_DIR
spec = load_world("two_gates")
cam = HimaxCamera(CameraConfig(), np.random.default_rng(0), spec, renderer="gl")
r = cam.make_renderer()
det = OnnxDetector(WEIGHTS_DIR / "frontnet_int8.onnx")
rng = np.random.default_rng(1)
poses = [([rng.uniform(-2, 1), rng.normal(0, 0.3), 1.0], p.getQuaternionFromEuler([0, 0, (i % 2) * math.pi]))
         for i in range(60)]
def frame(pos, q):
    img = cam.postprocess(cam.render_raw(r, pos, q))
    det.raw(img.astype(np.float32)[None, None] / np.float32(255))
for pos, q in poses[:10]:
    frame(pos, q)
forever = len(sys.argv) > 1 and sys.argv[1] == "forever"
while True:
    ts = []
    for pos, q in poses:
        t0 = time.perf_counter(); frame(pos, q); ts.append(time.perf_counter() - t0)
    if not forever:
        print(statistics.median(ts) * 1e3)
        break
"""

_LOOP_WORK = """
from gatenav.config import load_config
from gatenav.mission.runner import run_mission
s = run_mission(load_config(None, {"sitl.gap8.detector": "oracle", "sitl.sensors.camera.render": False,
                                   "sitl.sensors.camera.render_workers": 0, "mission.gates.duration_s": 8}), out=None)
print(1e3 / s["real_time_factor"])  # ms of wall per simulated second
"""

COMPETITORS = {
    "python spin": [sys.executable, "-c", "while True: pass"],
    "frame work": [sys.executable, "-c", _FRAME_WORK, "forever"],
    "numpy matmul": [sys.executable, "-c", "import numpy as np\na = np.random.rand(600, 600)\nwhile True: a @ a"],
}


def _timed(code: str) -> float:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    out = subprocess.run(["taskset", "-c", "0", sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, check=True, cwd=ROOT).stdout
    return float(out.strip().splitlines()[-1])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    if (os.cpu_count() or 1) < 2:
        sys.exit("bench_cores: needs two cores")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    for label, code, unit in (("camera frame (gl + post + int8 Frontnet)", _FRAME_WORK, "ms a frame"),
                              ("oracle mission loop, no pixels", _LOOP_WORK, "ms a simulated s")):
        alone: list[float] = []
        beside: dict[str, list[float]] = {k: [] for k in COMPETITORS}
        cases = [None, *COMPETITORS]
        for r in range(args.rounds):
            for name in cases[r % len(cases):] + cases[:r % len(cases)]:  # each round starts elsewhere
                if name is None:
                    alone.append(_timed(code))
                    continue
                comp = subprocess.Popen(["taskset", "-c", "1", *COMPETITORS[name]], env=env, cwd=ROOT,
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                try:
                    time.sleep(3.0 if name == "frame work" else 0.5)  # (the frame worker builds its scene first)
                    beside[name].append(_timed(code))
                finally:
                    comp.kill()
                    comp.wait()
        a = statistics.median(alone)
        print(f"{label}: core 1 idle {a:.2f} {unit}  (runs {', '.join(f'{x:.2f}' for x in alone)})")
        for name, v in beside.items():
            m = statistics.median(v)
            print(f"    core 1 busy with {name:<13} {m:7.2f} {unit}  slowdown x{m / a:.2f}  "
                  f"(two such processes: at most x{2 * a / m:.2f} of one)  (runs {', '.join(f'{x:.2f}' for x in v)})")


if __name__ == "__main__":
    main()
