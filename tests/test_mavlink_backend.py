"""backend: mavlink against the SITL's MAVLink endpoint, through the real pymavlink over UDP loopback."""

from __future__ import annotations

import io
import os
import socket
import time

os.environ.setdefault("MAVLINK20", "1")  # before mavutil: MAVLink 2 (signing)

from pymavlink import mavutil  # noqa: E402

from gatenav.config import REPO_ROOT, load_config  # noqa: E402
from gatenav.hal.backends.registry import build_hal  # noqa: E402
from gatenav.mission.runner import run_mission  # noqa: E402
from gatenav.sitl.serve import ServeProcess  # noqa: E402

CONFIG = REPO_ROOT / "configs" / "mavlink_sitl.yaml"
FREE_PORTS = {"sitl.mavlink.port": 0, "sitl.uart.port": 0}
ARMED = mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def _backend_config(ready: dict, **extra):
    return load_config(CONFIG, {"mavlink.connection": ready["mavlink"], "mavlink.aideck_uart_url": ready["uart"], **extra})


def test_gate_mission_over_mavlink_passes_gates():
    with ServeProcess(CONFIG, FREE_PORTS) as sitl:
        s = run_mission(_backend_config(sitl.ready, **{"mission.gates.duration_s": 20.0}), out=None)
        report = sitl.stop()
    assert s["backend"] == "mavlink"
    assert s["outcome"] == "landed" and s["land_reason"] == "mission time", s["phases"]
    assert report["gates_passed"] >= 1, report["judge"]
    assert report["n_collisions"] == 0 and not report["crashed"]
    mav = report["mavlink"]
    assert mav["setpoints"] > 1000 and mav["setpoints_ignored"] == 0 and mav["malformed"] == 0
    assert mav["landing_targets"] > 0  # the gate, as a standard message
    assert not mav["armed"]  # the mission's stop disarmed it
    assert s["backend_report"]["link_losses"] == 0


def _wait(conn, kind: str, timeout_s: float, cond=lambda m: True):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=kind, blocking=True, timeout=0.1)
        if m is not None and cond(m):
            return m
    return None


def test_unsigned_commands_are_refused_when_signing_is_on(tmp_path):
    key = bytes(range(32))
    (tmp_path / "mav.key").write_text(key.hex() + "\n")
    tlog = tmp_path / "sitl.tlog"
    with ServeProcess(CONFIG, {**FREE_PORTS, "sitl.sensors.camera.enabled": False,
                               "sitl.mavlink.signing_key_file": str(tmp_path / "mav.key"),
                               "sitl.mavlink.tlog": str(tlog)}) as sitl:
        conn = mavutil.mavlink_connection(sitl.ready["mavlink"], source_system=255, source_component=190)
        conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = _wait(conn, "HEARTBEAT", 5.0)
        assert hb is not None and not hb.base_mode & ARMED
        # garbage on the same port: counted, dropped, never fatal
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        host, port = sitl.ready["mavlink"].split(":")[1:]
        for junk in (b"", b"\xfd", b"\xfd\x09" + bytes(40), os.urandom(300), b"\xfe\x05" + bytes(10)):
            raw.sendto(junk, (host, int(port)))
        raw.close()
        # unsigned arm: refused, no ACK, still disarmed
        conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert _wait(conn, "COMMAND_ACK", 1.0) is None
        hb = _wait(conn, "HEARTBEAT", 2.0)
        assert hb is not None and not hb.base_mode & ARMED
        # the same command signed with the vehicle's key: accepted
        conn.setup_signing(key, sign_outgoing=True)
        conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = _wait(conn, "COMMAND_ACK", 2.0)
        assert ack is not None and ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        assert _wait(conn, "HEARTBEAT", 2.5, lambda m: m.base_mode & ARMED) is not None
        conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
        conn.close()
        assert sitl.alive()
        report = sitl.stop()
    mav = report["mavlink"]
    assert mav["signing"] and mav["rejected_unsigned"].get("COMMAND_LONG", 0) >= 1, mav["rejected_unsigned"]
    assert mav["rejected_unsigned"].get("HEARTBEAT", 0) >= 1
    assert mav["good_signatures"] >= 2 and mav["malformed"] >= 1
    assert [e["text"] for e in mav["events"]][:2] == ["armed", "disarmed (disarm command)"]
    # the telemetry log replays through pymavlink
    log = mavutil.mavlink_connection(str(tlog))
    kinds = set()
    while (m := log.recv_match()) is not None:
        kinds.add(m.get_type())
    assert {"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "COMMAND_LONG", "COMMAND_ACK"} <= kinds, kinds


def test_backend_arms_takes_off_and_lands_through_the_usual_commands():
    with ServeProcess(CONFIG, {**FREE_PORTS, "sitl.sensors.camera.enabled": False}) as sitl:
        cfg = _backend_config(sitl.ready, **{"mission.kind": "scripted", "mavlink.aideck_uart_url": None})
        with build_hal(cfg) as hal:
            t0 = hal.clock.now()
            while not hal.estimator.read().valid and hal.clock.now() - t0 < 5:
                hal.clock.sleep(0.05)
            cmd = hal.commander
            assert cmd.arm() and cmd.takeoff(0.8)
            t0 = hal.clock.now()
            while hal.estimator.read().position[2] < 0.7 and hal.clock.now() - t0 < 6:
                hal.clock.sleep(0.05)
            assert hal.estimator.read().position[2] >= 0.7
            hal.clock.sleep(1.0)  # hold: the vehicle keeps its height with nobody sending setpoints
            assert abs(hal.estimator.read().position[2] - 0.8) < 0.15
            assert cmd.land()
            t0 = hal.clock.now()
            while hal.link.armed and hal.clock.now() - t0 < 8:
                hal.clock.sleep(0.05)
            assert hal.estimator.read().position[2] < 0.1 and not hal.link.armed
        report = sitl.stop()
    assert not report["crashed"]
    texts = [e["text"] for e in report["mavlink"]["events"]]
    assert texts[0] == "armed" and texts[-1] == "disarmed (landed)", texts


def test_heartbeat_loss_makes_the_mission_land():
    # the vehicle's radio goes silent at t = 7 s: no heartbeat (and nothing else) either way
    with ServeProcess(CONFIG, {**FREE_PORTS, "sitl.mavlink.silence_after_s": 7.0}) as sitl:
        out = io.StringIO()
        s = run_mission(_backend_config(sitl.ready), out=out)
        report = sitl.stop()
    assert s["outcome"] == "landed" and s["land_reason"] == "estimate invalid", s["phases"]
    assert "event: link_lost" in out.getvalue()
    assert s["backend_report"]["link_losses"] == 1
    mav = report["mavlink"]
    assert mav["failsafe"] == "link lost" and not mav["armed"]  # and the vehicle landed itself
    assert not report["crashed"] and report["n_collisions"] == 0
