"""Running an experiment's flights: in this process, in a local process pool, or as Ray tasks;
results.jsonl written a line per flight as each ends, so a rerun resumes where one stopped.

A flight's results line is keyed by (config hash, seed). A rerun skips every key already there,
``ok`` or ``failed`` or ``crashed-process`` (a worker that died: a segfault, the OOM killer), unless
``retry_failed``, which flies the last two again (the newest line of a key wins).

The local pool gives every flight its own process (``max_tasks_per_child=1``), forked from a forkserver
that imported what a flight needs (``preload``; "spawn" where there is no forkserver, or with
``GATENAV_POOL_START=spawn``): a flight is the same whichever worker flies it, and one that kills its
process takes no other with it. A
dead worker breaks a ``ProcessPoolExecutor`` for every flight in it at that moment, so those are
flown again one at a time, each in a fresh pool: the one that dies alone is ``crashed-process``.
Each flight's process is told its share of the cores (``usable_cores() // workers``; a Ray task: 1), so
that the camera's ``aideck_worker: auto`` starts no AI-deck worker where the flights already fill the cores.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Callable, TextIO

from gatenav.hal.config_base import ConfigError

EXECUTORS = ("local", "ray")


def _in_share(fly_one: Callable[[dict], dict], task: dict) -> dict:
    """``fly_one(task)`` in a process of its own, told its share of the cores (``task["cores"]``, from
    :func:`run_flights`) through ``CORES_ENV``, which the camera's ``aideck_worker: auto`` reads."""
    cores = task.get("cores")
    if cores:
        from gatenav.hal.cores import CORES_ENV

        os.environ[CORES_ENV] = str(int(cores))
    return fly_one(task)


def read_results(path: Path) -> dict[tuple[str, int], dict]:
    """The newest line of every (config hash, seed) in results.jsonl; a torn last line (a run killed
    while writing it) is skipped."""
    out: dict[tuple[str, int], dict] = {}
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
            out[(rec["config_hash"], int(rec["seed"]))] = rec
        except (ValueError, KeyError, TypeError):
            continue
    return out


class Progress:
    """One line on ``out``: done / running / failed / ETA; rewritten in place on a TTY, a new line
    per change otherwise."""

    def __init__(self, name: str, total: int, workers: int, out: TextIO | None = sys.stderr):
        self.name, self.total, self.workers, self.out = name, total, max(1, workers), out
        self.done = self.failed = self.running = 0
        self.walls: list[float] = []
        self.tty = bool(out is not None and getattr(out, "isatty", lambda: False)())

    def update(self, final: bool = False) -> None:
        if self.out is None:
            return
        left = self.total - self.done
        eta = "?"
        if self.walls:
            s = sum(self.walls) / len(self.walls) * left / self.workers
            eta = f"{int(s // 60)}m{int(s % 60):02d}s"
        line = (f"experiment {self.name}: {self.done}/{self.total} done, {self.running} running, "
                f"{self.failed} failed, ETA {eta if left else '0m00s'}")
        if self.tty:
            print("\r" + line + ("\n" if final else ""), end="", file=self.out, flush=True)
        else:
            print(line, file=self.out, flush=True)


# what a flight's process needs before it flies (imports, numba's set-up), done once in the forkserver
PRELOAD = ("gatenav.mission.runner.experiment.preload",)


def _pool_context():
    """The start method of the flights' processes: "forkserver" where the OS has it (Linux, macOS), preloaded
    with ``PRELOAD``, else "spawn". Either way no flight is a copy of this process (its PyBullet clients,
    render workers, GL contexts): the server is a fresh interpreter that imports and nothing more, and each
    flight's process is forked from it afresh, so every flight starts from the same state."""
    import multiprocessing as mp

    if os.environ.get("GATENAV_POOL_START") == "spawn" or "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(list(PRELOAD))
    return ctx


def _local_pool(fly_one: Callable[[dict], dict], tasks: list[dict], workers: int, on_start: Callable, on_done: Callable) -> None:
    import multiprocessing as mp
    from collections import deque
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = _pool_context()

    def crashed(task: dict, err: BaseException) -> dict:
        return {"index": task["index"], "cell": task["cell"], "seed": task["seed"], "config_hash": task["config_hash"],
                "run_dir": task["run_dir"], "status": "crashed-process",
                "error": f"the worker process died ({type(err).__name__}: {err})"[:500], "wall_s": None}

    pending = deque(tasks)
    suspects: list[dict] = []
    while pending or suspects:
        if suspects:  # alone, each in a fresh pool: the one that breaks it is the one that crashed
            task = suspects.pop(0)
            with ProcessPoolExecutor(1, mp_context=ctx, max_tasks_per_child=1) as pool:
                fut = pool.submit(_in_share, fly_one, task)
                try:
                    on_done(fut.result())
                except BrokenProcessPool as err:
                    on_done(crashed(task, err))
            continue
        pool = ProcessPoolExecutor(workers, mp_context=ctx, max_tasks_per_child=1)
        running: dict = {}
        try:
            while pending or running:
                while pending and len(running) < workers:
                    t = pending.popleft()
                    running[pool.submit(_in_share, fly_one, t)] = t
                    on_start(t)
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                broken = False
                for fut in finished:
                    task = running.pop(fut)
                    try:
                        on_done(fut.result())
                    except BrokenProcessPool:
                        suspects.append(task)
                        broken = True
                if broken:
                    suspects.extend(running.values())
                    running.clear()
                    break
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _ray(fly_one: Callable[[dict], dict], tasks: list[dict], workers: int, address: str | None, on_start: Callable, on_done: Callable) -> None:
    try:
        import ray
    except ImportError:
        raise ConfigError("--executor ray: the ray package is not installed (pip install 'gatenav[ray]')") from None
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, include_dashboard=False, log_to_driver=False,
                 **({} if address else {"num_cpus": workers}))
    remote = ray.remote(num_cpus=1, max_retries=0)(_in_share)
    try:
        refs = {}
        for t in tasks:
            refs[remote.remote(fly_one, t)] = t
            on_start(t)
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for ref in ready:
                task = refs.pop(ref)
                try:
                    on_done(ray.get(ref))
                except ray.exceptions.RayError as err:  # the worker died (fly_one itself never raises)
                    on_done({"index": task["index"], "cell": task["cell"], "seed": task["seed"],
                             "config_hash": task["config_hash"], "run_dir": task["run_dir"],
                             "status": "crashed-process", "error": f"{type(err).__name__}: {' '.join(str(err).split())}"[:500],
                             "wall_s": None})
    finally:
        if started_here:
            ray.shutdown()


def run_flights(fly_one: Callable[[dict], dict], tasks: list[dict], results: Path, workers: int = 1, executor: str = "local",
                ray_address: str | None = None, progress: Progress | None = None) -> None:
    """Fly every task with ``fly_one`` (a module-level function, so a spawned process or a Ray worker
    imports it by name; it returns the task's results line and never raises) and append each one's line to ``results`` as it ends. ``workers`` 0: in this
    process, one after the other (no isolation; for debugging)."""
    results.parent.mkdir(parents=True, exist_ok=True)
    fh = results.open("a")

    def on_start(task: dict) -> None:
        if progress:
            progress.running += 1
            progress.update()

    def on_done(rec: dict) -> None:
        fh.write(json.dumps(rec, sort_keys=True) + "\n")
        fh.flush()
        if progress:
            progress.running = max(0, progress.running - 1)
            progress.done += 1
            progress.failed += rec["status"] != "ok"
            if rec.get("wall_s"):
                progress.walls.append(rec["wall_s"])
            progress.update(final=progress.done == progress.total)

    # each flight's share of the cores (CORES_ENV, read by the camera's aideck_worker "auto"): with a flight
    # per core an AI-deck worker per flight only takes turns with the flights (8 approach flights, 2 at once on
    # 2 cores: 0.82x the wall time without it); the flights are the same bytes either way. A Ray task asks
    # for one CPU; in this process (workers 0) nothing is set
    from gatenav.hal.cores import usable_cores

    share = 1 if executor == "ray" else max(1, usable_cores() // max(1, workers))
    tasks = [{**t, "cores": share} for t in tasks]
    try:
        if executor == "ray":
            _ray(fly_one, tasks, max(1, workers), ray_address, on_start, on_done)
        elif workers == 0:
            for t in tasks:
                on_start(t)
                on_done(fly_one(t))
        else:
            _local_pool(fly_one, tasks, workers, on_start, on_done)
    finally:
        fh.close()
