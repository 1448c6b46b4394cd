"""Fault suite: an interrupted or killed flight keeps what it flew; a bad output path is found before take-off.

``gatenav fly`` runs as a real subprocess (the SITL with the oracle detector and no rendering, so a
flight is quick) and gets real signals: SIGINT and SIGTERM stop it at the next tick with a run
folder (exit 130 / 143), SIGKILL leaves the flight log streamed so far, with whole rows only. In
process, ``run_mission`` is stopped by a signal it sends itself from its progress output (a known
moment of the flight), on the SITL and on the crazyflie backend (cflib against the SITL's CRTP
server), and the signal handlers it replaced are back afterwards.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from gatenav.config import REPO_ROOT, load_config
from gatenav.hal.config_base import ConfigError
from gatenav.hal.backends.registry import build_hal
from gatenav.mission.registry import build_mission
from gatenav.mission.runner import Interrupted, fly, run_mission
from gatenav.mission.runner.flightlog import VEHICLE_COLUMNS, FlightLog
from gatenav.mission.runner.run import SETTLE_S

ROOT = Path(__file__).resolve().parents[1]
FAST = ["--detector", "oracle", "--set", "sitl.sensors.camera.render=false"]
FAST_SETS = {"sitl.gap8.detector": "oracle", "sitl.sensors.camera.render": False}
CONTROL_DT = 0.01  # mission.control_rate_hz: 100 Hz
PROGRESS = re.compile(r"^\[\s*([0-9.]+)s\]")


def _start_flight(run: Path, *extra: str) -> tuple[subprocess.Popen, queue.Queue]:
    """A long gate flight (300 s of mission, far longer than any test waits) with its stdout read
    line by line on a thread."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "gatenav.cli", "fly", "--duration", "300", *FAST, "--out", str(run), *extra],
        cwd=ROOT, env={**os.environ, "PYTHONUNBUFFERED": "1"}, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    lines: queue.Queue = queue.Queue()

    def pump() -> None:
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    return proc, lines


def _wait_until_flown(proc: subprocess.Popen, lines: queue.Queue, sim_s: float, timeout_s: float = 300.0) -> list[str]:
    """The stdout lines up to the first progress line at or after ``sim_s`` of simulated time (the
    flight is under way and its log is on disk up to the flush before). The timeout bounds a hang."""
    seen: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=1.0)
        except queue.Empty:
            continue
        if line is None:
            break
        seen.append(line)
        m = PROGRESS.match(line)
        if m and float(m.group(1)) >= sim_s:
            return seen
    proc.kill()
    raise AssertionError(f"the flight never reached {sim_s} s (exit {proc.poll()}): {''.join(seen)[-2000:]}")


def _finish(proc: subprocess.Popen, lines: queue.Queue) -> tuple[int, str, str]:
    rc = proc.wait(timeout=300)
    rest = []
    while (line := lines.get(timeout=30)) is not None:
        rest.append(line)
    return rc, "".join(rest), proc.stderr.read()


def _read_log(path: Path) -> tuple[list[str], list[list[str]]]:
    """The header and the rows of a flight log, every row checked whole: as many fields as the
    header, a finite time, numbers where the columns hold numbers."""
    text = path.read_bytes().decode()
    assert text.endswith("\r\n"), repr(text[-80:])  # the last row is complete
    header, *rows = list(csv.reader(io.StringIO(text, newline="")))
    assert tuple(header[: len(VEHICLE_COLUMNS)]) == VEHICLE_COLUMNS
    numeric = [i for i, c in enumerate(header) if c not in ("phase", "sp_kind")]
    for row in rows:
        assert len(row) == len(header), row
        values = [float(row[i]) for i in numeric]  # every number parses ("nan" included)
        assert math.isfinite(values[0])
    return header, rows


def _assert_no_gaps(rows: list[list[str]]) -> None:
    """One row per control tick from take-off on: nothing lost in the middle."""
    t = [float(r[0]) for r in rows]
    steps = [b - a for a, b in zip(t, t[1:])]
    assert steps and max(steps) < 1.5 * CONTROL_DT and min(steps) > 0.5 * CONTROL_DT, (min(steps), max(steps))


# ---------------------------------------------------------------------------- signals to gatenav fly


@pytest.mark.parametrize(
    "signals, code, name",
    [
        ([signal.SIGINT], 130, "SIGINT"),
        ([signal.SIGTERM], 143, "SIGTERM"),
        ([signal.SIGINT, signal.SIGINT, signal.SIGINT], 130, "SIGINT"),  # Ctrl-C again while it shuts down
    ],
    ids=["sigint", "sigterm", "sigint-thrice"],
)
def test_a_signal_in_flight_stops_it_and_writes_the_run_folder(tmp_path, signals, code, name):
    run = tmp_path / "run"
    proc, lines = _start_flight(run, "--log", str(tmp_path / "log.csv"), "--json", str(tmp_path / "s.json"))
    seen = _wait_until_flown(proc, lines, sim_s=6.0)
    for s in signals:
        proc.send_signal(s)
        time.sleep(0.05)
    rc, out, err = _finish(proc, lines)
    assert rc == code, err[-2000:]
    assert "Traceback" not in err and f"gatenav: {name}: stopping the flight" in err, err[-2000:]
    if len(signals) > 1:
        assert "still writing the run folder" in err
    summary = json.loads((run / "summary.json").read_text())
    assert summary["outcome"] == "interrupted" and summary["interrupted_by"] == name
    assert summary["crashed"] is False and summary["mission_success"] is False
    assert summary["phases"][-1] == "aborted"
    assert json.loads((tmp_path / "s.json").read_text()) == summary
    # the flight got at least as far as the progress line the test waited for
    last_seen = max(float(m.group(1)) for ln in seen if (m := PROGRESS.match(ln)))
    assert summary["sim_time_s"] >= last_seen
    assert "outcome: interrupted" in out and f"interrupted_by: {name}" in out
    header, rows = _read_log(run / "flightlog.csv")
    _assert_no_gaps(rows)
    assert float(rows[0][0]) == 0.0
    # the log runs to where the flight stopped: the last row is the last tick before it
    assert abs(float(rows[-1][0]) - summary["sim_time_s"]) <= 2 * CONTROL_DT, (rows[-1][0], summary["sim_time_s"])
    assert abs(summary["interrupted_at_s"] - summary["sim_time_s"]) <= CONTROL_DT
    assert (tmp_path / "log.csv").read_bytes() == (run / "flightlog.csv").read_bytes()
    for name_ in ("trajectory.png", "config.json"):
        assert (run / name_).stat().st_size > 1000, name_


def test_sigkill_leaves_the_log_streamed_so_far_in_whole_rows(tmp_path):
    run = tmp_path / "run"
    proc, lines = _start_flight(run)
    _wait_until_flown(proc, lines, sim_s=4.0)
    proc.kill()
    assert proc.wait(timeout=60) == -signal.SIGKILL
    assert not (run / "summary.json").exists()  # nothing after the kill ran
    header, rows = _read_log(run / "flightlog.csv")
    assert "det_visible" in header
    _assert_no_gaps(rows)
    # flushed every simulated second: with 4 s printed, the rows reach at least the flush at 3 s
    assert float(rows[0][0]) == 0.0 and float(rows[-1][0]) >= 2.9, rows[-1][0]
    assert json.loads((run / "config.json").read_text())["sitl"]["gap8"]["detector"] == "oracle"


# ---------------------------------------------------------------------------- bad output paths


def _bad_path_cases(tmp: Path) -> list[tuple[list[str], str, str]]:
    """(arguments, the option named, the path named)."""
    a_file = tmp / "a_file"
    a_file.write_text("not a folder\n")
    return [
        (["--out", str(a_file)], "--out", str(a_file)),  # an existing file
        (["--out", str(a_file / "run")], "--out", str(a_file / "run")),  # its parent is a file
        (["--out", "/proc/gatenav-run"], "--out", "/proc/gatenav-run"),  # no files can be made there
        (["--out", "/sys/gatenav-run"], "--out", "/sys/gatenav-run"),  # unwritable (root included)
        (["--out", ""], "--out", ""),
        (["--out", str(tmp / "run"), "--json", str(a_file / "s.json")], "--json", str(a_file / "s.json")),
        (["--out", str(tmp / "run"), "--json", str(tmp)], "--json", str(tmp)),  # a folder
        (["--out", str(tmp / "run"), "--json", "/proc/x/s.json"], "--json", "/proc/x/s.json"),
        (["--out", str(tmp / "run"), "--log", "/proc/x"], "--log", "/proc/x"),
        (["--out", str(tmp / "run"), "--log", "/sys/gatenav.csv"], "--log", "/sys/gatenav.csv"),
        (["--out", str(tmp / "run"), "--log", str(a_file / "x" / "log.csv")], "--log", str(a_file / "x" / "log.csv")),
        (["--out", str(tmp / "run"), "--json", str(tmp / "run" / "flightlog.csv")], "--json",
         str(tmp / "run" / "flightlog.csv")),  # would overwrite the streamed log
        (["--out", str(tmp / "run"), "--log", str(tmp / "x.csv"), "--json", str(tmp / "x.csv")], "--log",
         str(tmp / "x.csv")),  # the same file twice
    ]


def test_every_bad_output_path_is_a_usage_error_before_take_off(tmp_path):
    for args, option, path in _bad_path_cases(tmp_path):
        before = sorted(p.name for p in tmp_path.iterdir())
        proc = subprocess.run([sys.executable, "-m", "gatenav.cli", "fly", *FAST, *args], cwd=ROOT,
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 2, (args, proc.stderr[-2000:])
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"gatenav: {option} {path}:"), (args, proc.stderr)
        # nothing was built: no progress, PyBullet never imported, no run folder, no probe file left
        assert proc.stdout == "" and "pybullet" not in proc.stderr, args
        assert sorted(p.name for p in tmp_path.iterdir()) == before, args


def _gatenav_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if not ln.startswith("pybullet build time")]


def test_a_full_disk_in_flight_does_not_stop_the_flight_and_is_reported(tmp_path):
    """/dev/full takes the open and fails every write (ENOSPC), as a disk that fills in flight."""
    base = [sys.executable, "-m", "gatenav.cli", "fly", "--quiet", "--duration", "4", *FAST]
    proc = subprocess.run([*base, "--out", str(tmp_path / "a"), "--log", "/dev/full"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr[-2000:]  # landed, but the log it was asked for is short
    assert _gatenav_lines(proc.stderr) == [
        "gatenav: --log /dev/full: the flight log stopped being written in flight (No space left on device)"]
    s = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert s["outcome"] == "landed" and s["log_write_errors"] == {"/dev/full": "No space left on device"}
    _, rows = _read_log(tmp_path / "a" / "flightlog.csv")  # the run folder's copy is whole
    assert len(rows) == round((s["sim_time_s"] - SETTLE_S) / CONTROL_DT)  # the settle after landing is not logged
    proc = subprocess.run([*base, "--out", str(tmp_path / "b"), "--json", "/dev/full"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert _gatenav_lines(proc.stderr) == ["gatenav: --json /dev/full: cannot write (No space left on device)"]
    assert json.loads((tmp_path / "b" / "summary.json").read_text())["outcome"] == "landed"


def test_run_mission_checks_its_paths_before_building_anything(tmp_path):
    (tmp_path / "f").write_text("")
    built = []
    for kwargs, option in (({"run_dir": tmp_path / "f"}, "--out"), ({"log_csv": tmp_path / "f" / "l.csv"}, "--log")):
        with pytest.raises(ConfigError, match=f"^{option} "):
            run_mission(load_config(None, FAST_SETS), out=None, hal_factory=lambda c: built.append(c), **kwargs)
    assert built == []


# ---------------------------------------------------------------------------- in process


class _SignalAt(io.StringIO):
    """Progress output that sends ``sig`` to this process when a line reaches ``t_s`` of mission time."""

    def __init__(self, t_s: float, sig: int) -> None:
        super().__init__()
        self.t_s, self.sig, self.sent_at = t_s, sig, None

    def write(self, s: str) -> int:
        m = PROGRESS.match(s)
        if m and self.sent_at is None and float(m.group(1)) >= self.t_s:
            self.sent_at = float(m.group(1))
            os.kill(os.getpid(), self.sig)
        return super().write(s)


def test_run_mission_interrupted_in_process_writes_the_folder_and_restores_the_handlers(tmp_path):
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    out = _SignalAt(5.0, signal.SIGTERM)
    cfg = load_config(None, {**FAST_SETS, "mission.gates.duration_s": 300.0})
    s = run_mission(cfg, out=out, run_dir=tmp_path / "run", log_csv=tmp_path / "log.csv")
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    assert s["outcome"] == "interrupted" and s["interrupted_by"] == "SIGTERM"
    # stopped at the next tick after the signal: the SITL does not step on
    assert out.sent_at <= s["sim_time_s"] <= out.sent_at + 2 * CONTROL_DT
    _, rows = _read_log(tmp_path / "run" / "flightlog.csv")
    assert len(rows) == round(s["sim_time_s"] / CONTROL_DT)
    assert (tmp_path / "log.csv").read_bytes() == (tmp_path / "run" / "flightlog.csv").read_bytes()
    assert "stopping the flight" not in out.getvalue()  # that line goes to stderr


def test_a_signal_before_take_off_raises_and_writes_nothing(tmp_path):
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)

    def factory(cfg):
        os.kill(os.getpid(), signal.SIGINT)  # while the backend is being built
        return build_hal(cfg)

    with pytest.raises(Interrupted) as err:
        run_mission(load_config(None, FAST_SETS), out=None, run_dir=tmp_path / "run", hal_factory=factory)
    assert err.value.exit_code == 130 and err.value.signal_name == "SIGINT"
    assert not (tmp_path / "run").exists()
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_the_streamed_log_is_on_disk_in_flight_and_equals_the_one_written_after(tmp_path):
    cfg = load_config(None, {**FAST_SETS, "mission.gates.duration_s": 8.0})
    on_disk: list[tuple[float, int]] = []
    with build_hal(cfg) as hal:
        mission = build_mission(cfg, hal)
        log = FlightLog(mission_columns=mission.log_columns)
        log.stream_to([tmp_path / "a.csv", tmp_path / "b.csv"])

        def look() -> None:  # asked every tick: how much of the log is on disk while flying
            t = hal.clock.now()
            if not on_disk or t - on_disk[-1][0] >= 2.0:
                on_disk.append((t, (tmp_path / "a.csv").read_bytes().count(b"\r\n") - 1))
            return None

        fly(hal, mission, cfg.mission.control_rate_hz, log=log, stop=look)
        log.close_stream()
    assert mission.outcome == "landed"
    log.write_csv(tmp_path / "after.csv")
    after = (tmp_path / "after.csv").read_bytes()
    assert (tmp_path / "a.csv").read_bytes() == after == (tmp_path / "b.csv").read_bytes()
    assert after.count(b"\r\n") == len(log.rows) + 1 and len(log.rows) > 1000
    # in flight, the file held every row up to the last whole simulated second
    for t, n in on_disk[1:]:
        assert n >= (t - 1.0) / CONTROL_DT - 2, (t, n)


def test_a_hardware_backend_gets_the_abort_stop_setpoint_when_interrupted():
    """The crazyflie backend (cflib, real UDP) against the SITL's CRTP server: SIGINT in flight
    sends the stop setpoint the mission's abort gives, and the summary says interrupted."""
    from gatenav.sitl.serve import ServeProcess

    config = REPO_ROOT / "configs" / "crazyflie_sitl.yaml"
    with ServeProcess(config, {"sitl.crtp.port": 0, "sitl.uart.port": 0, "sitl.sensors.camera.enabled": False}) as sitl:
        cfg = load_config(config, {"crazyflie.uri": sitl.ready["crtp"], "crazyflie.aideck_uart_url": sitl.ready["uart"],
                                   "mission.gates.duration_s": 300.0})
        out = _SignalAt(4.0, signal.SIGINT)
        s = run_mission(cfg, out=out)
        report = sitl.stop()
    assert s["backend"] == "crazyflie" and out.sent_at is not None
    assert s["outcome"] == "interrupted" and s["interrupted_by"] == "SIGINT"
    assert s["phases"][-1] == "aborted"
    assert report["crtp"]["setpoints"]["stop"] >= 1
    # the vehicle was given the settle time after the stop, as after a landing
    assert s["sim_time_s"] >= s["interrupted_at_s"] + 0.2
