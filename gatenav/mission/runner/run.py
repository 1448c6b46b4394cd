"""The mission runner: builds the HAL, runs the control loop, writes the summary.

The loop is the same on every backend: read the estimate and the events,
ask the mission for a setpoint, send it, log the tick, sleep on the HAL
clock. Only the wall-clock figures (``wall_time_s``, the real-time factor)
use ``time.perf_counter``; they describe the run, they never steer it.
The mission is built by the mission registry from ``mission.kind`` and
driven only through the ``Mission`` contract (``mission/base.py``): its
hooks give the log's mission columns, its summary fields and the detection
drawn on the onboard GIF.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Callable, TextIO

from gatenav.hal.interfaces import Hal
from gatenav.hal.backends.registry import build_hal
from gatenav.hal.types import HoverSetpoint, StopSetpoint, VelocityWorldSetpoint
from gatenav.mission.base import Mission
from gatenav.mission.registry import build_mission

from .flightlog import FlightLog

if TYPE_CHECKING:
    from gatenav.config import GatenavConfig

# a mission that is still flying after this much vehicle time has gone wrong
_MAX_MISSION_S = 600.0


def _send(hal: Hal, sp) -> None:
    if isinstance(sp, HoverSetpoint):
        hal.commander.send_hover(sp)
    elif isinstance(sp, VelocityWorldSetpoint):
        hal.commander.send_velocity_world(sp)
    elif isinstance(sp, StopSetpoint):
        hal.commander.send_stop()


# the onboard-camera animation: one frame in GIF_EVERY (5 fps), at most GIF_MAX_FRAMES (the first 30 s)
GIF_EVERY = 6
GIF_MAX_FRAMES = 150


def fly(hal: Hal, mission: Mission, control_rate_hz: float, out: TextIO | None = None,
        progress_every_s: float = 1.0, log: FlightLog | None = None, frames: list | None = None) -> FlightLog:
    """Run ``mission`` on ``hal`` until it is done; returns the flight log. With ``frames`` (a list),
    camera frames are appended to it (with the mission's latest detection) for the onboard GIF."""
    log = log if log is not None else FlightLog(mission_columns=mission.log_columns)
    if log.mission_columns != mission.log_columns:
        raise ValueError(f"the flight log's mission columns {log.mission_columns} are not the mission's "
                         f"{mission.log_columns}")
    dt = 1.0 / control_rate_hz
    clock = hal.clock
    next_progress = 0.0
    last_phase = None
    t0 = clock.now()
    passed = 0 if mission.flies_gates else None
    while not mission.done:
        t = clock.now()
        est = hal.estimator.read()
        for ev in hal.poll_events():
            if ev.kind == "gate_passed":
                passed = (passed or 0) + 1
            if out is not None and ev.kind != "touchdown":
                print(f"[{ev.timestamp:7.2f}s] event: {ev.kind} {ev.detail}", file=out)
            if ev.kind == "crash" and not mission.done:
                _send(hal, mission.abort(t, f"crash ({ev.detail})"))
        if mission.done:
            break
        if t - t0 > _MAX_MISSION_S:
            _send(hal, mission.abort(t, "mission timeout"))
            break
        sp = mission.step(t, est, dt)
        if frames is not None and hal.camera is not None and len(frames) < GIF_MAX_FRAMES:
            f = hal.camera.read()
            if f is not None and f.seq % GIF_EVERY == 0:
                d = mission.latest_detection()
                frames.append((f.image.copy(), None if d is None else d.corners_px, None if d is None else d.visible,
                               hal.truth.gate_corners(f) if hal.truth is not None else None))
        if sp is not None:
            _send(hal, sp)
        truth = hal.truth.read() if hal.truth is not None else None
        log.append(t, mission.phase.name, est, truth, sp, mission.log_values())
        if out is not None:
            if mission.phase.name != last_phase:
                print(f"[{t:7.2f}s] phase: {mission.phase.name}", file=out)
                last_phase = mission.phase.name
            if t >= next_progress:
                x, y, z = est.position
                v = sum(c * c for c in est.velocity) ** 0.5
                gates = f"  gates {passed}" if passed is not None else ""
                print(f"[{t:7.2f}s] {mission.phase.name:<10} est x={x:+.2f} y={y:+.2f} z={z:.2f} m  |v|={v:.2f} m/s{gates}",
                      file=out)
                next_progress = t + progress_every_s
        clock.sleep(dt)
    # let the vehicle settle after the motors stop, so the log ends at rest
    clock.sleep(0.2)
    return log


def run_mission(config: GatenavConfig, out: TextIO | None = sys.stdout, log_csv: str | Path | None = None,
                hal_factory: Callable[[GatenavConfig], Hal] = build_hal, run_dir: str | Path | None = None) -> dict:
    """Build the backend from ``config``, fly the configured mission, return the summary.

    With ``run_dir``: write summary.json, flightlog.csv, trajectory.png and (with a rendering camera)
    onboard.gif there."""
    frames: list | None = [] if run_dir is not None else None
    wall0 = time.perf_counter()
    with hal_factory(config) as hal:
        mission = build_mission(config, hal)
        if out is not None:
            print(f"gatenav: backend={config.backend} world={getattr(config.sitl, 'world', '?')} seed={config.seed}", file=out)
        sim0, wall1 = hal.clock.now(), time.perf_counter()
        log = fly(hal, mission, config.mission.control_rate_hz, out, config.mission.progress_every_s, frames=frames)
        sim_time = hal.clock.now()
        wall = time.perf_counter() - wall1
        report = hal.report()
    setup = wall1 - wall0
    # the real-time factor is over the flight loop: building the world and starting render workers
    # (setup_time_s) is a fixed cost, not a speed
    summary = {
        "backend": config.backend,
        "outcome": mission.outcome,
        "sim_time_s": round(sim_time, 4),
        "wall_time_s": round(wall, 3),
        "setup_time_s": round(setup, 3),
        "real_time_factor": round((sim_time - sim0) / wall, 2) if wall > 0 else None,
        "crashed": bool(report.get("crashed", False)) or mission.outcome.startswith("aborted: crash"),
    }
    summary.update({k: (round(v, 4) if isinstance(v, float) else v) for k, v in log.summary().items()})
    phases = [p.name for p in mission.history] + [mission.phase.name]
    # consecutive repeats collapsed: a gate mission cycles navigate/traverse/turn hundreds of times
    summary["phases"] = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]][:200]
    judge = report.get("judge")
    if judge is not None:
        summary["gates_passed"] = judge["gates_passed"]
        summary["time_per_gate_s"] = judge["time_per_gate_s"]
    summary["collisions"] = len(report.get("collisions", []))
    own = mission.summary_fields(summary, report)
    clash = sorted(set(own) & set(summary))
    if clash:  # a mission adds figures; the runner's mean the same for every mission
        raise ValueError(f"mission kind {config.mission.kind!r}: summary fields {clash} would replace the runner's")
    summary.update(own)
    summary["backend_report"] = report
    if log_csv is not None:
        log.write_csv(log_csv)
    if run_dir is not None:
        write_run(Path(run_dir), summary, log, frames or [], report, config)
    return summary


def write_run(run_dir: Path, summary: dict, log: FlightLog, frames: list, report: dict, config: GatenavConfig) -> None:
    from .outputs import plot_trajectory, write_camera_gif

    run_dir.mkdir(parents=True, exist_ok=True)
    summary["run_dir"] = str(run_dir)
    write_summary(summary, run_dir / "summary.json")
    log.write_csv(run_dir / "flightlog.csv")
    (run_dir / "config.json").write_text(config.model_dump_json(indent=2) + "\n")
    title = f"{config.mission.kind} mission, {summary.get('gates_passed', 0)} gates, {summary['sim_time_s']:.0f} s"
    plot_trajectory(log, run_dir / "trajectory.png", report.get("gates"), report.get("room"), title)
    if frames and frames[0][0].any():  # blank frames (render: false) are not worth a GIF
        write_camera_gif(frames, run_dir / "onboard.gif")


def write_summary(summary: dict, path: str | Path) -> None:
    Path(path).write_text(json.dumps(summary, indent=2) + "\n")
