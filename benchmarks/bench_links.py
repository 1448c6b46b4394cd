"""Setpoint round-trip latency over each link on loopback, against the SITL in another process.

    python benchmarks/bench_links.py [--samples 200] [--out runs/bench_links.json]

For each link the SITL (``python -m gatenav.sitl.serve``, paced to the wall clock) is started, and:

* CRTP transport: a link-echo packet (port 15, channel 0) out and back on a raw UDP socket;
* CRTP setpoint: cflib ``send_hover_setpoint`` with a unique height, until a log block (10 ms, the
  shortest cflib period) reports it as ``ctrltarget.z`` -- what a cflib user can observe;
* MAVLink transport: COMMAND_LONG (MAV_CMD_DO_SET_MODE) until its COMMAND_ACK;
* MAVLink setpoint: SET_POSITION_TARGET_LOCAL_NED (body frame, mask 0x05C7) with a unique vx, until
  the vehicle's POSITION_TARGET_LOCAL_NED echoes it.

Figures are wall-clock milliseconds (median, p90, max). The vehicle sits on the ground throughout.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import struct
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MAVLINK20", "1")

from gatenav.config import REPO_ROOT  # noqa: E402
from gatenav.sitl.serve import ServeProcess  # noqa: E402

OFF = {"sitl.sensors.camera.enabled": False}


def _stats(ms: list[float]) -> dict:
    ms = sorted(ms)
    if not ms:
        return {"n": 0}
    return {"n": len(ms), "median_ms": round(statistics.median(ms), 3),
            "p90_ms": round(ms[int(0.9 * (len(ms) - 1))], 3), "max_ms": round(ms[-1], 3)}


def bench_crtp(n: int) -> dict:
    import cflib.crtp
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.log import LogConfig
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

    cfg = REPO_ROOT / "configs" / "crazyflie_sitl.yaml"
    out = {}
    with ServeProcess(cfg, {"sitl.crtp.port": 0, "sitl.uart.port": 0, **OFF}) as sitl:
        host, port = sitl.ready["crtp"][len("udp://"):].split(":")
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.settimeout(1.0)
        echo = []
        for k in range(n):
            t0 = time.perf_counter()
            s.sendto(bytes([0xFC]) + struct.pack("<d", t0), (host, int(port)))
            s.recv(64)
            echo.append(1e3 * (time.perf_counter() - t0))
            time.sleep(0.005)
        s.close()
        out["crtp_echo"] = _stats(echo)

        cflib.crtp.init_drivers()
        with SyncCrazyflie(sitl.ready["crtp"], cf=Crazyflie(rw_cache=None)) as scf:
            cf = scf.cf
            seen: dict[float, float] = {}
            cond = threading.Condition()

            def on_log(_ts, data, _lc):
                with cond:
                    seen[round(data["ctrltarget.z"], 5)] = time.perf_counter()
                    cond.notify_all()

            lc = LogConfig("lat", 10)
            lc.add_variable("ctrltarget.z", "float")
            lc.data_received_cb.add_callback(on_log)
            cf.log.add_config(lc)
            lc.start()
            time.sleep(0.5)
            sp = []
            for k in range(n):
                z = round(0.001 + 1e-5 * (k + 1), 5)  # below the resting height: it stays on the ground
                t0 = time.perf_counter()
                cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, z)
                with cond:
                    cond.wait_for(lambda: z in seen, timeout=1.0)
                if z in seen:
                    sp.append(1e3 * (seen[z] - t0))
                time.sleep(0.013)
            cf.commander.send_stop_setpoint()
            lc.stop()
        out["crtp_setpoint_to_log"] = _stats(sp)
        sitl.stop()
    return out


def bench_mavlink(n: int) -> dict:
    from pymavlink import mavutil

    cfg = REPO_ROOT / "configs" / "mavlink_sitl.yaml"
    M = mavutil.mavlink
    out = {}
    with ServeProcess(cfg, {"sitl.mavlink.port": 0, "sitl.uart.port": 0, **OFF}) as sitl:
        conn = mavutil.mavlink_connection(sitl.ready["mavlink"], source_system=255, source_component=190)
        conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5)

        def until(kind, cond, timeout=1.0):
            deadline = time.perf_counter() + timeout
            while time.perf_counter() < deadline:
                m = conn.recv_match(type=kind, blocking=True, timeout=0.05)
                if m is not None and cond(m):
                    return time.perf_counter()
            return None

        ack = []
        for _ in range(n):
            t0 = time.perf_counter()
            conn.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 0, 0, 0, 0, 0, 0)
            t1 = until("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_SET_MODE)
            if t1 is not None:
                ack.append(1e3 * (t1 - t0))
        out["mavlink_command_ack"] = _stats(ack)
        conn.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        until("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_COMPONENT_ARM_DISARM)
        sp = []
        for k in range(n):
            vx = round(1e-4 * (k + 1), 6)  # creeping, with a downward vz: it stays on the ground
            t0 = time.perf_counter()
            conn.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_BODY_NED, 0x05C7, 0, 0, 0,
                                                        vx, 0, 0.2, 0, 0, 0, 0, 0)
            t1 = until("POSITION_TARGET_LOCAL_NED", lambda m: abs(m.vx - vx) < 1e-7)
            if t1 is not None:
                sp.append(1e3 * (t1 - t0))
            time.sleep(0.01)
        out["mavlink_setpoint_echo"] = _stats(sp)
        conn.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0)
        conn.close()
        sitl.stop()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    res = {"samples": args.samples, **bench_crtp(args.samples), **bench_mavlink(args.samples)}
    text = json.dumps(res, indent=2)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
