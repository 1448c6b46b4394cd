"""The mission runner: builds the HAL, runs the control loop, writes the summary.

The loop is the same on every backend: read the estimate and the events,
ask the mission for a setpoint, send it, log the tick, sleep on the HAL
clock. Only the wall-clock figures (``wall_time_s``, the real-time factor)
use ``time.perf_counter``; they describe the run, they never steer it.
The mission is built by the mission registry from ``mission.kind`` and
driven only through the ``Mission`` contract (``mission/base.py``): its
hooks give the log's mission columns, its summary fields and the detection
drawn on the onboard GIF.

Nothing flown is lost: the output paths are checked before the backend is
built, the flight log is streamed to the run folder (and ``log_csv``) as it
is flown, and SIGINT / SIGTERM stop the flight at the next tick
(``interrupt.py``) and still write the run folder, with ``outcome:
interrupted``, ``interrupted_by`` and the time reached.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Callable, TextIO

from gatenav.hal.config_base import ConfigError
from gatenav.hal.interfaces import Hal
from gatenav.hal.backends.registry import build_hal
from gatenav.hal.types import HoverSetpoint, StopSetpoint, VelocityWorldSetpoint
from gatenav.mission.base import Mission
from gatenav.mission.registry import build_mission

from .flightlog import FlightLog
from .interrupt import StopSignals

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


# after a stop, the motors are given this long to run down before the log ends (as after a landing)
SETTLE_S = 0.2


def _stop_flight(hal: Hal, mission: Mission, t: float, why: str) -> None:
    """End the mission on a stop request. The SITL simply stops stepping (the vehicle is frozen
    where it was); a real vehicle gets the mission's abort setpoint, as on a crash."""
    sp = mission.abort(t, why)
    if hal.backend != "sitl":
        _send(hal, sp)
        hal.clock.sleep(SETTLE_S)


def fly(hal: Hal, mission: Mission, control_rate_hz: float, out: TextIO | None = None,
        progress_every_s: float = 1.0, log: FlightLog | None = None, frames: list | None = None,
        stop: Callable[[], str | None] | None = None) -> FlightLog:
    """Run ``mission`` on ``hal`` until it is done; returns the flight log. With ``frames`` (a list),
    camera frames are appended to it (with the mission's latest detection) for the onboard GIF.
    ``stop`` is asked every tick: a reason (a string) ends the flight there (:func:`_stop_flight`);
    an error raised once a stop was asked (a render worker killed by the same SIGTERM) ends it
    the same way instead of propagating."""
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
        why = stop() if stop is not None else None
        if why is not None:
            _stop_flight(hal, mission, t, why)
            return log
        try:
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
                    frames.append((f.image.copy(), None if d is None else d.corners_px,
                                   None if d is None else d.visible,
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
                    print(f"[{t:7.2f}s] {mission.phase.name:<10} est x={x:+.2f} y={y:+.2f} z={z:.2f} m  "
                          f"|v|={v:.2f} m/s{gates}", file=out)
                    next_progress = t + progress_every_s
            clock.sleep(dt)
        except Exception:
            why = stop() if stop is not None else None
            if why is None:
                raise
            if not mission.done:
                _stop_flight(hal, mission, clock.now(), why)
            return log
    # let the vehicle settle after the motors stop, so the log ends at rest
    clock.sleep(SETTLE_S)
    return log


def run_mission(config: GatenavConfig, out: TextIO | None = sys.stdout, log_csv: str | Path | None = None,
                hal_factory: Callable[[GatenavConfig], Hal] = build_hal, run_dir: str | Path | None = None,
                gif: bool = True) -> dict:
    """Build the backend from ``config``, fly the configured mission, return the summary.

    With ``run_dir``: write summary.json, flightlog.csv, config.json, trajectory.png and (with a
    rendering camera and ``gif``) onboard.gif there; with ``log_csv``: the flight log there too. Both are checked
    before the backend is built (a ``ConfigError`` naming ``--out`` / ``--log``), and the flight log
    and config.json are written as the flight starts, the log row by row (``FlightLog.stream_to``).
    A SIGINT or SIGTERM in flight ends it at the next tick with ``outcome: interrupted`` (the
    caller maps ``interrupted_by`` to its exit code); one before take-off raises
    :class:`~.interrupt.Interrupted`."""
    from .outputs import check_output_path

    if run_dir is not None:
        check_output_path("--out", run_dir, folder=True)
    if log_csv is not None:
        check_output_path("--log", log_csv)
    run_dir = Path(run_dir) if run_dir is not None else None
    frames: list | None = [] if run_dir is not None and gif else None
    wall0 = time.perf_counter()
    with StopSignals() as stop:
        with hal_factory(config) as hal:
            mission = build_mission(config, hal)
            if out is not None:
                print(f"gatenav: backend={config.backend} world={getattr(config.sitl, 'world', '?')} seed={config.seed}", file=out)
            # from here a signal no longer raises: it is noted, and the loop stops at its next tick
            stop.stage = "flying"
            log = FlightLog(mission_columns=mission.log_columns)
            _start_outputs(log, run_dir, log_csv, config)
            sim0, wall1 = hal.clock.now(), time.perf_counter()
            try:
                fly(hal, mission, config.mission.control_rate_hz, out, config.mission.progress_every_s, log=log,
                    frames=frames, stop=stop.reason)
            finally:
                stop.stage = "finishing"
                log.close_stream()
            sim_time = hal.clock.now()
            wall = time.perf_counter() - wall1
            report = hal.report()
        summary = _summarise(config, mission, log, report, sim_time, sim0, wall, wall1 - wall0, stop)
        if log.stream is not None and log.stream.errors:  # the flight went on; say which file is short
            summary["log_write_errors"] = {str(p): why for p, why in log.stream.errors.items()}
        if run_dir is not None:
            try:
                write_run(run_dir, summary, log, frames or [], report, config)
            except OSError as err:  # checked before take-off, so the disk or the folder changed since
                raise ConfigError(f"--out {run_dir}: cannot write {err.filename or 'the run folder'} "
                                  f"({err.strerror or err})") from None
    return summary


def _start_outputs(log: FlightLog, run_dir: Path | None, log_csv: str | Path | None, config: GatenavConfig) -> None:
    """Create the run folder (with config.json, so even a killed run says what it flew) and stream
    the flight log to its flightlog.csv and to ``log_csv`` (once, if they are the same file). What
    an earlier run left there and this one writes only at its end goes first: a killed run must not
    leave another flight's summary beside its log."""
    paths: list[Path] = []
    if run_dir is not None:
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
            for name in ("summary.json", "trajectory.png", "onboard.gif"):
                (run_dir / name).unlink(missing_ok=True)
            (run_dir / "config.json").write_text(config.model_dump_json(indent=2) + "\n")
        except OSError as err:
            raise ConfigError(f"--out {run_dir}: cannot write ({err.strerror or err})") from None
        paths.append(run_dir / "flightlog.csv")
    if log_csv is not None:
        log_path = Path(log_csv)
        if not any(p.resolve() == log_path.resolve() for p in paths):
            paths.append(log_path)
    for p in paths:
        option = "--log" if run_dir is None or p != run_dir / "flightlog.csv" else "--out"
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ConfigError(f"{option} {p}: cannot write ({err.strerror or err})") from None
    if not paths:
        return  # nobody reads it: formatting 4 kB of CSV a second would cost ~5 % of a flight's time
    try:
        log.stream_to(paths)
    except OSError as err:
        raise ConfigError(f"cannot write the flight log {err.filename} ({err.strerror or err})") from None


def _summarise(config: GatenavConfig, mission: Mission, log: FlightLog, report: dict, sim_time: float, sim0: float,
               wall: float, setup: float, stop: StopSignals) -> dict:
    # the real-time factor is over the flight loop: building the world and starting render workers
    # (setup_time_s) is a fixed cost, not a speed
    # a signal that came as the mission ended by itself (landed, crashed) did not interrupt it
    interrupted = stop.signal_name is not None and mission.outcome == f"aborted: {stop.reason()}"
    summary = {
        "backend": config.backend,
        "outcome": "interrupted" if interrupted else mission.outcome,
        "sim_time_s": round(sim_time, 4),
        "wall_time_s": round(wall, 3),
        "setup_time_s": round(setup, 3),
        "real_time_factor": round((sim_time - sim0) / wall, 2) if wall > 0 else None,
        "crashed": bool(report.get("crashed", False)) or mission.outcome.startswith("aborted: crash"),
    }
    if interrupted:
        # when it was stopped is the start of the mission's last phase (aborted)
        summary["interrupted_by"] = stop.signal_name
        summary["interrupted_at_s"] = round(mission.phase.start, 4)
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
    return summary


def write_run(run_dir: Path, summary: dict, log: FlightLog, frames: list, report: dict, config: GatenavConfig) -> None:
    """The run folder: summary.json, and flightlog.csv and config.json unless the flight streamed them
    there already (``run_mission`` does), trajectory.png, onboard.gif."""
    from .outputs import plot_trajectory, write_camera_gif

    run_dir.mkdir(parents=True, exist_ok=True)
    summary["run_dir"] = str(run_dir)
    log_path = (run_dir / "flightlog.csv").resolve()
    streamed = [p for p in (log.stream.paths if log.stream is not None else []) if p.resolve() == log_path]
    if not streamed:
        log.write_csv(run_dir / "flightlog.csv")
        (run_dir / "config.json").write_text(config.model_dump_json(indent=2) + "\n")
    elif streamed[0] in log.stream.errors:  # the stream stopped in flight: the rows are all in memory
        log.write_csv(run_dir / "flightlog.csv")
        errors = summary.get("log_write_errors", {})
        errors.pop(str(streamed[0]), None)
        if not errors:
            summary.pop("log_write_errors", None)
    write_summary(summary, run_dir / "summary.json")
    title = f"{config.mission.kind} mission, {summary.get('gates_passed', 0)} gates, {summary['sim_time_s']:.0f} s"
    if summary.get("outcome") == "interrupted":
        title += f" (interrupted by {summary.get('interrupted_by')})"
    plot_trajectory(log, run_dir / "trajectory.png", report.get("gates"), report.get("room"), title)
    if frames and frames[0][0].any():  # blank frames (render: false) are not worth a GIF
        write_camera_gif(frames, run_dir / "onboard.gif")


def write_summary(summary: dict, path: str | Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=2) + "\n")
