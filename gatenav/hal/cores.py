"""How many cores this process may use: its affinity, and its share where it runs beside others.

Not the SITL's alone: any backend's process pool (an experiment's) tells each process its share through
``CORES_ENV``, and whatever decides whether to start helper processes (the SITL camera's
``aideck_worker: auto``) reads it here.
"""

from __future__ import annotations

import os

from .config_base import ConfigError

# this process's share of the cores where it runs beside others that share them: an experiment's pool sets
# it in each flight's process (cores // flights at once; a Ray task: its one CPU), so that "auto" starts no
# AI-deck worker where the cores are already all busy with flights
CORES_ENV = "GATENAV_CORES"


def usable_cores() -> int:
    """The cores this process may run on: its affinity where the OS has one (Linux: ``taskset``, a
    container's cpuset), else the machine's count (macOS and Windows have no ``sched_getaffinity``);
    at most ``$GATENAV_CORES`` where that is set (``CORES_ENV``)."""
    getaffinity = getattr(os, "sched_getaffinity", None)
    n = len(getaffinity(0)) if getaffinity is not None else (os.cpu_count() or 1)
    share = os.environ.get(CORES_ENV)
    if share is None:
        return n
    try:
        k = int(share)
    except ValueError:
        k = 0
    if k < 1:
        raise ConfigError(f"config error: {CORES_ENV}={share!r}: a whole number of cores, at least 1")
    return min(n, k)
