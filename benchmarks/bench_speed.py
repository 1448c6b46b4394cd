"""The speed side by side in one run: gatenav against gym-pybullet-drones, renderers, datasets.

    python benchmarks/bench_speed.py [--seconds 20] [--frames 60] [--images 64] [--core 0]
    GYM_PYBULLET_DRONES=~/src/gym-pybullet-drones python benchmarks/bench_speed.py   # adds the peer

Prints, each figure with the load average at its start and end (after a header naming the
machine: cores, CPU model, load):

* gatenav's real-time factor of a ``--seconds`` gate mission with the shipped int8 CNN (the
  default config), renderers tiny and gl, on one core (this process pinned to ``--core``, as
  ``taskset -c 0``, the whole frame in this process) and on two cores (one render worker drawing
  a band of each frame, and the AI-deck worker drawing frames and running the network), with
  its ms per simulated second split as camera + detector + the rest (``bench_mission.py rtf``);
* the oracle without pixels (``render: false``) on one core;
* with ``GYM_PYBULLET_DRONES`` set to a gym-pybullet-drones checkout (imported from there, with
  its own dependencies installed): its CtrlAviary + DSLPIDControl (240 Hz physics, 48 Hz control,
  its pid.py example's obstacles) on the same core, without a camera and with its drone camera
  at 24 fps, 64x48 (its default) and 160x120; unset, or not importable, it is one line saying so;
* ms per 160x160 frame of every renderer in the two-gate room on one core (``bench_render.py``);
* dataset images per second per core (``bench_dataset.py``: one process on one core, the lab
  domain, written to a temporary directory), per renderer.

A benchmark prints figures; nothing here asserts a speed. The mission and dataset numbers are
what ``bench_mission.py`` and ``bench_dataset.py`` measure, called from here, not copied.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import platform
import sys
import tempfile
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

GYM_ENV = "GYM_PYBULLET_DRONES"
GYM_FPS = 24  # BaseAviary.IMG_FRAME_PER_SEC
GYM_RESOLUTIONS = ((64, 48), (160, 120))  # BaseAviary's IMG_RES, and one near our 160x160


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per mission (default 20)")
    ap.add_argument("--gym-seconds", type=float, default=10.0, help="simulated seconds per gym-pybullet-drones run (10)")
    ap.add_argument("--frames", type=int, default=60, help="frames per renderer timing (default 60)")
    ap.add_argument("--images", type=int, default=256, help="images per dataset timing (default 256, one shard)")
    ap.add_argument("--core", type=int, default=None,
                    help="the core of the one-core figures (default: the first allowed)")
    ap.add_argument("--renderers", nargs="+", default=None, metavar="NAME",
                    help="renderers to compare (default: every registered one, tiny and gl)")
    ap.add_argument("--only", nargs="+", choices=SECTIONS, default=list(SECTIONS), help="run only these sections")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="config override for the missions, as gatenav fly --set")
    args = ap.parse_args(argv)
    for name in ("seconds", "gym_seconds"):
        if getattr(args, name) <= 0:
            ap.error(f"--{name.replace('_', '-')} must be > 0")
    for name in ("frames", "images"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be >= 1")
    allowed = sorted(os.sched_getaffinity(0))
    if args.core is None:
        args.core = allowed[0]
    elif args.core not in allowed:
        ap.error(f"--core {args.core}: this process may run on cores {allowed}")
    return args


# ---------------------------------------------------------------- the machine


def cpu_model(cpuinfo: str | None = None) -> str:
    """The CPU's model name from /proc/cpuinfo (x86 "model name", ARM "Model"/"Hardware")."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return platform.processor() or "unknown CPU"
    for key in ("model name", "Model", "Hardware", "cpu model"):
        for line in cpuinfo.splitlines():
            k, _, v = line.partition(":")
            if k.strip() == key and v.strip():
                return v.strip()
    return platform.processor() or "unknown CPU"


def load() -> str:
    return "/".join(f"{x:.2f}" for x in os.getloadavg())


def load1() -> str:
    return f"{os.getloadavg()[0]:.2f}"  # the 1-minute average: the one a figure of seconds can move


@contextlib.contextmanager
def cores(n: int, first: int):
    """This process (and the workers it spawns, which inherit it) on ``n`` cores from ``first``."""
    old = os.sched_getaffinity(0)
    allowed = sorted(old)
    pick = allowed[allowed.index(first):] + allowed[:allowed.index(first)]
    os.sched_setaffinity(0, set(pick[:n]))
    try:
        yield len(os.sched_getaffinity(0))
    finally:
        os.sched_setaffinity(0, old)


def figure(label: str, fn, unit: str = ""):
    """Run ``fn`` (-> (value, detail)), print one line with the load at its start and end."""
    l0 = load1()
    try:
        value, detail = fn()
    except Exception as err:  # a benchmark reports a case that cannot run, and goes on
        print(f"  {label:<42} not measured: {type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}",
              flush=True)
        return None
    print(f"  {label:<42} {value:8.2f}{unit}  {detail}  [load {l0} -> {load1()}]", flush=True)
    return value


# ---------------------------------------------------------------- gatenav


def mission(seconds: float, overrides: dict):
    import bench_mission

    def run():
        s = bench_mission._run({"mission.gates.duration_s": seconds, **overrides})
        per_s, cam, det = bench_mission.ms_per_sim_second(s)
        return s["real_time_factor"], (f"({s['sim_time_s']:.0f} s sim; {per_s:.0f} ms/sim s = camera {cam:.0f} + "
                                       f"detector {det:.0f} + rest {per_s - cam - det:.0f})")
    return run


def section_gatenav(args, renderers) -> None:
    print(f"\ngatenav gate mission, default config (two_gates, int8 CNN, camera 160x160 at 30 Hz), "
          f"mission.gates.duration_s {args.seconds:g}; real-time factor", flush=True)
    for name in renderers:
        # one core: the whole frame in this process (aideck_worker "auto" is off there)
        with cores(1, args.core):
            figure(f"CNN, {name}, 1 core (in process)",
                   mission(args.seconds, {"sitl.sensors.camera.renderer": name,
                                          "sitl.sensors.camera.render_workers": 0,
                                          "sitl.sensors.camera.aideck_worker": False}), "x")
        with cores(2, args.core) as n:
            # two cores, both ways of using the second: a band of each frame drawn by a render worker
            # (the default before 2026-12-23), and the AI-deck worker (frames and network; the default, "auto")
            figure(f"CNN, {name}, {n} cores (1 render worker, bands)",
                   mission(args.seconds, {"sitl.sensors.camera.renderer": name,
                                          "sitl.sensors.camera.render_workers": 1,
                                          "sitl.sensors.camera.aideck_worker": False}), "x")
            figure(f"CNN, {name}, {n} cores (AI-deck worker)",
                   mission(args.seconds, {"sitl.sensors.camera.renderer": name,
                                          "sitl.sensors.camera.aideck_worker": True}), "x")
    with cores(1, args.core):
        figure("oracle, no pixels (render: false), 1 core",
               mission(args.seconds, {"sitl.gap8.detector": "oracle", "sitl.sensors.camera.render": False}), "x")


# ---------------------------------------------------------------- gym-pybullet-drones


def gym_skip_line(env: dict) -> str | None:
    """The one line said instead of the peer's figures, or None when a checkout is given."""
    path = env.get(GYM_ENV, "").strip()
    if not path:
        return f"gym-pybullet-drones: skipped ({GYM_ENV} is not set to a checkout)"
    if not (Path(path).expanduser() / "gym_pybullet_drones").is_dir():
        return f"gym-pybullet-drones: skipped ({GYM_ENV}={path} holds no gym_pybullet_drones package)"
    return None


def gym_rtf(path: str, seconds: float, camera: tuple[int, int] | None) -> tuple[float, str]:
    """CtrlAviary + DSLPIDControl, one CF2X flying its pid.py example's circle; with ``camera``
    its drone camera (``BaseAviary._getDroneImages``, TinyRenderer, no mask) at 24 fps."""
    import numpy as np

    if path not in sys.path:
        sys.path.insert(0, path)
    with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():  # its [INFO] lines, gymnasium's
        warnings.simplefilter("ignore")  # warnings about its own spaces' dtypes
        from gym_pybullet_drones.control.DSLPIDControl import DSLPIDControl
        from gym_pybullet_drones.envs.CtrlAviary import CtrlAviary
        from gym_pybullet_drones.utils.enums import DroneModel, Physics

        pyb_hz, ctrl_hz = 240, 48  # pid.py's DEFAULT_SIMULATION_FREQ_HZ, DEFAULT_CONTROL_FREQ_HZ
        start = np.array([[0.0, 0.0, 0.1]])
        env = CtrlAviary(drone_model=DroneModel.CF2X, num_drones=1, initial_xyzs=start, physics=Physics.PYB,
                         pyb_freq=pyb_hz, ctrl_freq=ctrl_hz, gui=False, record=False, obstacles=True,
                         user_debug_gui=False)
    try:
        ctrl = DSLPIDControl(drone_model=DroneModel.CF2X)
        obs, _ = env.reset()
        if camera is not None:
            env.IMG_RES = np.array(camera)
        every = max(1, round(ctrl_hz / GYM_FPS))
        steps = int(seconds * ctrl_hz)
        action = np.zeros((1, 4))
        frames = 0
        t = time.perf_counter()
        for i in range(steps):
            obs, *_ = env.step(action)
            if camera is not None and i % every == 0:
                env._getDroneImages(0, segmentation=False)
                frames += 1
            a = 2 * np.pi * i / (6 * ctrl_hz)  # a 0.3 m circle every 6 s at 1 m, as pid.py's waypoints
            target = np.array([0.3 * np.cos(a) - 0.3, 0.3 * np.sin(a), 1.0])
            action[0, :], _, _ = ctrl.computeControlFromState(control_timestep=env.CTRL_TIMESTEP, state=obs[0],
                                                              target_pos=target)
        wall = time.perf_counter() - t
    finally:
        env.close()
    cam = "no camera" if camera is None else f"{frames} frames {camera[0]}x{camera[1]}"
    return steps / ctrl_hz / wall, f"({steps / ctrl_hz:.0f} s sim, {cam}, z {float(obs[0][2]):.2f} m at the end)"


def section_gym(args) -> None:
    skip = gym_skip_line(dict(os.environ))
    if skip is not None:
        print(f"\n{skip}", flush=True)
        return
    path = str(Path(os.environ[GYM_ENV]).expanduser().resolve())
    print(f"\ngym-pybullet-drones ({path}): CtrlAviary + DSLPIDControl, 240 Hz, obstacles, "
          f"{args.gym_seconds:.0f} s; real-time factor", flush=True)
    with cores(1, args.core):
        for cam in (None, *GYM_RESOLUTIONS):
            label = "no camera" if cam is None else f"camera {cam[0]}x{cam[1]} at {GYM_FPS} fps"
            if figure(f"{label}, 1 core", lambda: gym_rtf(path, args.gym_seconds, cam), "x") is None and cam is None:
                print("  (gym-pybullet-drones did not run: its other cases are skipped)")
                return


# ---------------------------------------------------------------- renderers, datasets


def section_render(args, renderers) -> None:
    import bench_render

    from gatenav.sitl.world import load_world

    spec = load_world("two_gates")
    ps = bench_render.poses(args.frames)
    print(f"\nrenderer, two_gates, 160x160 grey, median of {args.frames} frames; ms per frame", flush=True)
    with cores(1, args.core):
        for name in renderers:
            def run(name=name):
                (ms,), drawn_by = bench_render.frame_ms(name, spec, ps)
                return ms, f"[{drawn_by}]"
            figure(f"{name}, 1 core", run, " ms")


def section_dataset(args, renderers) -> None:
    import bench_dataset

    from gatenav.config import CameraConfig
    from gatenav.perception.offline.datasets.spec import DatasetConfig

    print(f"\ndataset generation, lab domain, {args.images} images, one process; images per second per core",
          flush=True)
    with tempfile.TemporaryDirectory(prefix="gatenav-bench-speed-") as tmp, cores(1, args.core):
        for name in renderers:
            cfg = DatasetConfig(domain="lab", n=args.images, shard_size=args.images, seed=1,
                                camera=CameraConfig(renderer=name))

            def run(cfg=cfg):
                r, m = bench_dataset.rate(cfg, 1, tmp)
                return r, f"(drawn by {m['generator']['config']['camera']['renderer']}, {m['n_images']} images)"
            figure(f"{name}, 1 core", run, " img/s")


SECTIONS = {"gatenav": section_gatenav, "gym": section_gym, "render": section_render, "dataset": section_dataset}


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    import bench_mission

    from gatenav.cli import parse_set
    from gatenav.sitl.camera import available_renderers

    bench_mission._SETS.update(parse_set(args.set or []))
    renderers = args.renderers or available_renderers()
    print(f"machine: {os.cpu_count()} cores ({len(os.sched_getaffinity(0))} allowed), {cpu_model()}; "
          f"python {platform.python_version()}; one-core figures on core {args.core}; "
          f"load average (1/5/15 min) {load()}", flush=True)
    t = time.perf_counter()
    for name in args.only:
        SECTIONS[name](args) if name == "gym" else SECTIONS[name](args, renderers)
    print(f"\ndone in {time.perf_counter() - t:.0f} s; load average {load()}")


if __name__ == "__main__":  # required: render workers are started with the "spawn" method
    main()
