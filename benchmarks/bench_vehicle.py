"""The SITL vehicle's figures behind the flight tests, printed (the tests only assert thresholds).

    python benchmarks/bench_vehicle.py

Hover 30 s at 1 m on the estimate (height RMS, horizontal drift), a 0.5 m/s
forward step (time to 90 %, tracking error after 1.5 s), a 90 deg yaw turn at
90 deg/s (final error), and the estimator's error over a 60 s pattern flight,
all on the default vehicle in the empty room, seed 0.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from sitl_helpers import hold, sitl_hal, takeoff, yaw_of  # noqa: E402


def main() -> None:
    with sitl_hal() as hal:
        takeoff(hal, 1.0)
        start = hal.truth.read().position
        zs, xy = [], []
        hold(hal, 30.0, every=lambda h: (zs.append(h.truth.read().position[2]), xy.append(h.truth.read().position[:2])))
        rms = math.sqrt(np.mean((np.array(zs) - 1.0) ** 2))
        drift = float(np.linalg.norm(np.array(xy[-1]) - np.array(start[:2])))
        print(f"hover 30 s: height RMS {100 * rms:.2f} cm (test < 3), horizontal drift {100 * drift:.1f} cm (test < 30)")
    with sitl_hal() as hal:
        takeoff(hal, 1.0)
        t0 = hal.clock.now()
        sp = []
        hold(hal, 3.0, vx=0.5, every=lambda h: sp.append((h.clock.now() - t0, h.truth.read().velocity[0])))
        sp = np.array(sp)
        reach = sp[sp[:, 1] >= 0.45, 0][0]
        err = np.max(np.abs(sp[sp[:, 0] >= 1.5, 1] - 0.5))
        print(f"forward step 0.5 m/s: 90 % at {reach:.2f} s (test <= 1), tracking error max {err:.3f} m/s (test < 0.1)")
    with sitl_hal() as hal:
        takeoff(hal, 1.0)
        y0 = yaw_of(hal.truth.read())
        hold(hal, 1.0, yaw_rate=90.0)
        hold(hal, 2.0)
        turned = (yaw_of(hal.truth.read()) - y0 + 180.0) % 360.0 - 180.0
        print(f"yaw 90 deg at 90 deg/s: turned {turned:.2f} deg (test within 5)")
    with sitl_hal() as hal:
        errs = []
        takeoff(hal, 1.0)
        pattern = [(0.5, 0, 0), (0, 0.5, 0), (-0.5, 0, 0), (0, -0.5, 0), (0, 0, 45.0), (0.3, 0.3, 0)]
        rec = lambda h: errs.append(math.dist(h.estimator.read().position, h.truth.read().position))  # noqa: E731
        while hal.clock.now() < 62.0:
            for vx, vy, yr in pattern:
                hold(hal, 2.0, vx=vx, vy=vy, yaw_rate=yr, every=rec)
                hold(hal, 1.0, every=rec)
        e = np.array(errs)
        print(f"estimator over a 60 s pattern: RMS {100 * np.sqrt(np.mean(e ** 2)):.1f} cm, max {100 * e.max():.1f} cm (test < 10)")


if __name__ == "__main__":
    main()
