"""What every flight's process needs before it flies, done once: the experiment pool's forkserver imports
this module, and each flight's process is forked from that server (``execute._pool_context``).

Measured in one process on the 2-core VM (2026-12-25): the imports ~1.2 s, numba's one-off set-up ~0.7 s
(its first compile or cache load in a process loads every extension registry, and with them scipy.linalg
for BLAS; after both, building a CNN flight's SITL took 0.45 s), the kernels' cache loads, and matplotlib's
pyplot for the flight's trajectory.png. Nothing here holds a PyBullet client, a GL context, an onnxruntime session or a thread: a
forked flight builds its own.
"""

from __future__ import annotations

import importlib

MODULES = ("gatenav.experiment", "gatenav.mission.runner.run", "gatenav.sitl.simulator", "gatenav.sitl.camera",
           "gatenav.perception.runtime", "gatenav.perception.registry", "onnxruntime")
# the modules of the compiled kernels a flight calls, each with its warm_up()
KERNELS = ("gatenav.sitl.vehicle_kernel", "gatenav.sitl.firmware.pid_kernel", "gatenav.sitl.estimator.kalman_kernel",
           "gatenav.sitl.oracle_kernel", "gatenav.sitl.camera.postprocess")


def warm() -> None:
    """Never raises: a server that failed here would fail every flight; a flight does all of this itself."""
    try:
        _warm()
    except Exception:
        pass


def _warm() -> None:
    for name in MODULES:
        importlib.import_module(name)
    try:  # each flight draws its trajectory.png (outputs.plot_trajectory): pyplot's import was ~0.6 s of it
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot  # noqa: F401
    except ImportError:
        pass
    # every compiled kernel a flight calls, loaded from numba's cache (or compiled) on throwaway arrays: their
    # own warm_up()s, which a flight's set-up calls anyway (no-ops once done). The first of them also sets
    # numba up for the process; the camera's also builds its read-noise table (cached, read-only use)
    for name in KERNELS:
        importlib.import_module(name).warm_up()


warm()
