"""Flight functions for tests/test_experiment.py's pool tests: module-level, so a spawned worker
imports them by name. No simulation: they exercise the pool's bookkeeping."""

from __future__ import annotations

import os


def exit_on_seed_1(task: dict) -> dict:
    """Returns an ok line, except that the process dies (as a segfault or the OOM killer would
    leave it, no exception, no line) for seed 1."""
    if task["seed"] == 1:
        os._exit(3)
    return {"index": task["index"], "cell": task["cell"], "seed": task["seed"], "config_hash": task["config_hash"],
            "run_dir": task["run_dir"], "status": "ok", "summary": {"pid": os.getpid()}, "wall_s": 0.01}


def report_cores(task: dict) -> dict:
    """An ok line saying what this flight's process was told of its cores, and what the camera's
    ``aideck_worker: auto`` makes of it."""
    from gatenav.sitl.sensors.config import CORES_ENV, CameraConfig, aideck_worker_on, usable_cores

    return {"index": task["index"], "cell": task["cell"], "seed": task["seed"], "config_hash": task["config_hash"],
            "run_dir": task["run_dir"], "status": "ok", "wall_s": 0.01,
            "summary": {"env": os.environ.get(CORES_ENV), "cores": usable_cores(),
                        "aideck_worker": aideck_worker_on(CameraConfig())}}


def report_start(task: dict) -> dict:
    """An ok line saying how this flight's process began: whether the pool's preload was already imported
    (a forkserver's child), whose child it is, and what a module global held before this flight set it."""
    import sys

    import gatenav.hal.types as marked

    seen = getattr(marked, "_experiment_test_mark", None)
    marked._experiment_test_mark = task["seed"]
    return {"index": task["index"], "cell": task["cell"], "seed": task["seed"], "config_hash": task["config_hash"],
            "run_dir": task["run_dir"], "status": "ok", "wall_s": 0.01,
            "summary": {"preloaded": all(m in sys.modules for m in ("gatenav.sitl.simulator", "numba", "onnxruntime")),
                        "ppid": os.getppid(), "pid": os.getpid(), "mark_before": seen}}
