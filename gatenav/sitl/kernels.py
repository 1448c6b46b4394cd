"""The SITL's compiled (numba) kernels, by module: each module has a ``warm_up()`` that loads its kernels
from numba's cache (or compiles them) on throwaway arrays, which a simulation's set-up calls anyway. A new
kernel module goes into ``KERNELS``, so that whoever prepares processes ahead of flights (the experiment
pool's forkserver) loads it too.

Each module's kernels call only kernels of the same file (small sums such as hal.geometry's R^T v are written
out again where two modules need them): numba's cache is invalidated when a function's own file changes, not
when a kernel it calls from another file does (numba's "Notes on Caching": cache invalidation fails to
recognize changes in symbols defined in a different file), and a stale cache would fly the old arithmetic."""

from __future__ import annotations

import importlib

KERNELS = ("gatenav.sitl.vehicle_kernel", "gatenav.sitl.firmware.pid_kernel", "gatenav.sitl.estimator.kalman_kernel",
           "gatenav.sitl.estimator.front_kernel", "gatenav.sitl.sensors.imu_kernel", "gatenav.sitl.oracle_kernel",
           "gatenav.sitl.camera.postprocess")


def warm_up_all() -> None:
    """Every kernel module's ``warm_up()`` (no-ops once done). The first also sets numba up for the process
    (its registries, ~0.7 s once); the camera's also builds its read-noise table (cached, used read-only)."""
    for name in KERNELS:
        importlib.import_module(name).warm_up()
