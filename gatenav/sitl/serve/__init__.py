"""Run the SITL as a vehicle: no mission inside, only its wire protocols outside.

    python -m gatenav.sitl.serve --config configs/crazyflie_sitl.yaml --report run/sitl.json

The simulation is paced to the wall clock (unless ``--fast``) and serves what
the config enables: the CRTP server (``sitl.crtp``, for cflib and
``backend: crazyflie``), the MAVLink endpoint (``sitl.mavlink``, for
pymavlink, ``backend: mavlink`` and ground stations), the simulated
GAP8's detections on the AI-deck UART (``sitl.uart.transport: socket``) and
the AI-deck's Wi-Fi (``sitl.aideck_wifi``: CPX over TCP, ``"aideck_wifi":
"tcp://..."`` in the ready line).
A hardware backend in another process then flies it exactly as it would fly
a real drone.

On start it prints one JSON line, ``{"ready": true, "crtp": "udp://...",
"mavlink": "udpout:...", "uart": "socket://...", ...}`` (also written to
``--ready-file``), so ports chosen by the OS (``port: 0``) can be found. On
SIGTERM, SIGINT, ``--duration`` or a closed stdin (``--exit-on-eof``) it
stops and writes the ground truth the hardware side cannot see -- gates
passed (the judge), collisions, the servers' counters -- to ``--report``.
"""

from __future__ import annotations

import argparse
import json
import select
import signal
import sys
import time
from pathlib import Path

import yaml

from gatenav.config import ConfigError, load_config

_REPO_ROOT = Path(__file__).resolve().parents[3]  # where configs/ lives, for the child's relative paths


def _overrides(pairs: list[str]) -> dict:
    out = {}
    for item in pairs:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"serve: --set wants KEY=VALUE, got {item!r}")
        out[key] = yaml.safe_load(value)
    return out


def _stdin_closed() -> bool:
    try:
        r = select.select([sys.stdin], [], [], 0)[0]
    except (ValueError, OSError):
        return True
    return bool(r) and not sys.stdin.buffer.read1(4096)


def serve(config, duration_s: float | None = None, report_path: str | None = None, ready_file: str | None = None,
          exit_on_eof: bool = False, out=sys.stdout) -> dict:
    from gatenav.sitl.session import SitlSession

    stop = {"why": None}

    def _on_signal(signum, _frame):
        stop["why"] = signal.Signals(signum).name

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    session = SitlSession(config)
    try:
        sim = session.sim
        ready = {"ready": True, "realtime": config.sitl.realtime, "world": config.sitl.world, "seed": config.seed}
        for srv in sim.link_servers:
            if srv.name == "crtp":
                ready["crtp"] = srv.uri
            elif srv.name == "mavlink":
                ready["mavlink"] = srv.client_connection
            elif srv.name == "aideck_wifi":
                ready["aideck_wifi"] = srv.url
        if session.uart.url:
            ready["uart"] = session.uart.url
        line = json.dumps(ready)
        if ready_file:
            Path(ready_file).write_text(line + "\n")
        print(line, file=out, flush=True)
        wall0 = time.perf_counter()
        next_eof_check = 0.0
        while stop["why"] is None:
            sim.run_until(sim.t + 0.01)
            session.uart.flight_side.read(65536)  # our own end of the UART: nobody flies from it here
            if duration_s is not None and sim.t >= duration_s:
                stop["why"] = "duration"
            if exit_on_eof and time.perf_counter() > next_eof_check:
                next_eof_check = time.perf_counter() + 0.2
                if _stdin_closed():
                    stop["why"] = "stdin closed"
        report = session.report()
        report.update({"stopped_by": stop["why"], "sim_time_s": round(sim.t, 3),
                       "wall_time_s": round(time.perf_counter() - wall0, 3)})
        judge = report.get("judge") or {}
        report["gates_passed"] = judge.get("gates_passed", 0)
        report["n_collisions"] = len(report.get("collisions", []))
    finally:
        session.close()
        for s, h in old.items():
            signal.signal(s, h)
    if report_path:
        Path(report_path).write_text(json.dumps(report, indent=2, default=str) + "\n")
    print(json.dumps({"stopped": report["stopped_by"], "sim_time_s": report["sim_time_s"],
                      "gates_passed": report["gates_passed"], "collisions": report["n_collisions"]}), file=out, flush=True)
    return report


class ServeProcess:
    """``python -m gatenav.sitl.serve`` in a child process, for tests and benchmarks.

    ``overrides`` are dotted config keys (``{"sitl.crtp.port": 0}``); :attr:`ready` is the child's ready
    line (its URIs); :meth:`stop` ends it with SIGTERM and returns its report. The child also stops
    when this process goes away (its stdin closes).
    """

    def __init__(self, config: str | Path | None, overrides: dict | None = None, report_path: str | Path | None = None,
                 timeout_s: float = 60.0) -> None:
        import subprocess
        import tempfile

        self._tmp = None
        if report_path is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="gatenav-serve-")
            report_path = Path(self._tmp.name) / "report.json"
        self.report_path = Path(report_path)
        args = [sys.executable, "-m", "gatenav.sitl.serve", "--report", str(self.report_path), "--exit-on-eof"]
        if config is not None:
            args += ["--config", str(config)]
        for k, v in (overrides or {}).items():
            args += ["--set", f"{k}={json.dumps(v)}"]
        self.proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, cwd=str(_REPO_ROOT))
        self.ready: dict = {}
        deadline = time.monotonic() + timeout_s
        while not self.ready:
            left = deadline - time.monotonic()
            if left <= 0 or self.proc.poll() is not None:
                self.proc.kill()
                raise RuntimeError(f"serve: the SITL did not start (exit code {self.proc.poll()})")
            if select.select([self.proc.stdout], [], [], min(left, 0.5))[0]:
                line = self.proc.stdout.readline().decode(errors="replace").strip()
                if line.startswith("{") and '"ready"' in line:
                    self.ready = json.loads(line)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 20.0) -> dict:
        """SIGTERM, wait, and the report the SITL wrote (gates passed, collisions, server counters)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except Exception:  # noqa: BLE001
                self.proc.kill()
                self.proc.wait(5)
        for f in (self.proc.stdin, self.proc.stdout):
            try:
                f.close()
            except OSError:
                pass
        report = json.loads(self.report_path.read_text()) if self.report_path.exists() else {}
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
        return report

    def __enter__(self) -> "ServeProcess":
        return self

    def __exit__(self, *exc) -> None:
        if self.proc.poll() is None or self._tmp is not None:
            self.stop()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gatenav.sitl.serve", description=__doc__.split("\n")[0])
    ap.add_argument("--config", default=None, help="YAML config (default configs/sitl.yaml)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override, e.g. sitl.crtp.port=0")
    ap.add_argument("--duration", type=float, default=None, help="stop after this much simulated time, s")
    ap.add_argument("--report", default=None, help="write the SITL's report (gates passed, collisions) here")
    ap.add_argument("--ready-file", default=None, help="write the ready line (ports) here too")
    ap.add_argument("--fast", action="store_true", help="do not pace to the wall clock")
    ap.add_argument("--exit-on-eof", action="store_true", help="stop when stdin closes (the parent went away)")
    args = ap.parse_args(argv)
    ov = _overrides(args.set)
    ov["sitl.realtime"] = not args.fast
    try:
        cfg = load_config(args.config, ov)
        serve(cfg, args.duration, args.report, args.ready_file, args.exit_on_eof)
    except (ConfigError, ValueError) as err:
        print(f"serve: {err}", file=sys.stderr)
        return 2
    return 0

