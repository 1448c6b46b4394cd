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


def direct(dispatcher, *example_args):
    """``dispatcher``'s compiled function for the argument types of ``example_args``, called without numba's
    per-call dispatch (the arguments' type fingerprint and the lookup of the overload: ~0.7 us a call on
    the 2-core VM, against ~1 us for the call itself; the simulation's 500 Hz tick makes five such calls).
    Loads the overload from numba's cache (or compiles it) now; it is the code a call through the dispatcher
    runs for such arguments, so the results are the same bits.

    Every later call must pass arguments of the example's types, and only some are checked: a float32 array
    where the example has float64, a list, or a tuple of another length raises TypeError, but an array of
    another rank, layout (a strided view) or 8-byte dtype (int64) is read as if it were the example's, and
    a float where the example has an int is truncated. So only the hot path's own calls use it, whose arrays
    are the callers' own buffers (allocated once, C-contiguous, the example's rank) and whose ints are ints;
    tests/test_kernel_calls.py flies with and without it. Where numba's internals are not as expected the
    dispatcher itself comes back (slower, never wrong)."""
    try:
        sig = tuple(dispatcher.typeof_pyval(a) for a in example_args)
        fn = dispatcher.compile(sig)
    except Exception:  # pragma: no cover - another numba: the dispatcher does the same work per call
        return dispatcher
    return fn if callable(fn) else dispatcher
