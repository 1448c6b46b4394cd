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
           "gatenav.perception.runtime", "gatenav.perception.registry", "onnxruntime", "gatenav.sitl.kernels")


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
    # every compiled kernel a flight calls, loaded on throwaway arrays (the SITL's own list and warm_up()s)
    importlib.import_module("gatenav.sitl.kernels").warm_up_all()


warm()
