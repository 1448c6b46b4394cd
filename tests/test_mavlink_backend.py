"""backend: mavlink against the SITL's MAVLink endpoint, through the real pymavlink over UDP loopback."""

from __future__ import annotations

import io
import os
import socket
import time

import pytest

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
        s = run_mission(_backend_config(sitl.ready, **{"mission.gates.duration_s": 14.0}), out=None)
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
        assert _wait(conn, "COMMAND_ACK", 2.0) is not None  # heard before the SIGTERM below, not raced with it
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
    texts = [e["text"] for e in report["mavlink"]["events"] if not e["text"].startswith("arming denied")]
    assert texts[0] == "armed" and texts[-1] == "disarmed (landed)", texts  # (denied while the estimator calibrates)


def test_heartbeat_loss_makes_the_mission_land():
    # the vehicle's radio goes silent 3 s after it rose (the take-off's clock, not the SITL's: a slow client
    # would otherwise meet the silence on the floor): no heartbeat (and nothing else) either way; its data-link
    # loss (COM_DL_LOSS_T, shortened here from PX4's 10 s) makes it land itself (NAV_DLL_ACT land)
    silence = [{"at_s": 3.0, "kind": "link_stop", "link": "mavlink", "after": "takeoff"}]
    with ServeProcess(CONFIG, {**FREE_PORTS, "sitl.faults.inject": silence,
                               "sitl.mavlink.datalink_timeout_s": 2.0}) as sitl:
        out = io.StringIO()
        s = run_mission(_backend_config(sitl.ready), out=out)
        time.sleep(6.0)  # the vehicle's own landing (2 s to notice, then ~3 s down): nothing reports it but the end
        report = sitl.stop()
    # the flight side flew its landing blind: it cannot claim a landing it never saw
    assert s["outcome"].startswith("link lost: landing not seen"), (s["outcome"], s["phases"])
    assert s["land_reason"].startswith("estimate lost: link lost: no "), s["land_reason"]
    assert "event: link_lost" in out.getvalue()
    assert s["backend_report"]["link_losses"] == 1
    mav = report["mavlink"]
    assert mav["failsafe"] == "link lost" and not mav["armed"]  # and the vehicle landed itself
    assert not report["crashed"] and report["n_collisions"] == 0


def test_mavlink_endpoint_serves_a_vehicle_it_sees_only_through_the_narrow_view():
    """The endpoint against a fake that is the SimulatedVehicle interface and nothing else (no simulation):
    arming, a setpoint, the telemetry and the GAP8's bytes (a subscription, not a swapped UART) all work."""
    from fake_vehicle import FakeVehicle

    from gatenav.hal.aideck.gate_protocol import GateDetection, encode_message
    from gatenav.hal.types import VelocityWorldSetpoint
    from gatenav.sitl.links.config import SitlMavlinkConfig
    from gatenav.sitl.links.mavlink import GATE_TUNNEL_PAYLOAD_TYPE, MavlinkEndpoint

    M = mavutil.mavlink
    veh = FakeVehicle()
    ep = MavlinkEndpoint(veh, SitlMavlinkConfig(enabled=True, port=0), load_config(CONFIG))
    assert len(veh.listeners) == 1  # subscribed to the GAP8's bytes
    conn = mavutil.mavlink_connection(ep.client_connection, source_system=255, source_component=190)
    seen: dict[str, object] = {}

    def pump(kind: str, steps: int = 400):
        for _ in range(steps):
            ep.poll()
            veh.advance(0.01)
            while (m := conn.recv_match(blocking=False)) is not None:
                seen.setdefault(m.get_type(), m)
            if kind in seen:
                return seen.pop(kind)
            time.sleep(0.001)
        raise AssertionError(f"no {kind}; got {sorted(seen)}")

    try:
        conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert not pump("HEARTBEAT").base_mode & ARMED
        conn.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert pump("COMMAND_ACK").result == M.MAV_RESULT_ACCEPTED
        conn.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x05C7, 0, 0, 0,
                                                    0.3, 0.0, -0.2, 0, 0, 0, 0, 0)
        pump("POSITION_TARGET_LOCAL_NED")
        sp = veh.submitted[-1]
        assert isinstance(sp, VelocityWorldSetpoint) and (sp.vx, sp.vy, sp.vz) == pytest.approx((0.3, 0.0, 0.2))
        pos = pump("LOCAL_POSITION_NED")
        assert (pos.x, pos.y, pos.z) == pytest.approx((1.0, -2.0, -0.75))  # NED of the fake's estimate
        att = pump("ATTITUDE")
        assert (att.yaw, att.rollspeed, att.pitchspeed) == pytest.approx((-0.5, 0.1, 0.2))
        dist = pump("DISTANCE_SENSOR")
        assert (dist.current_distance, dist.max_distance) == (75, 400)
        flow = pump("OPTICAL_FLOW_RAD")
        assert (flow.integrated_x, flow.integrated_y) == pytest.approx((0.003, -0.002))
        assert pump("BATTERY_STATUS").voltages[0] == 3900
        det = GateDetection(7, veh.t, ((60.0, 60.0), (100.0, 60.0), (100.0, 100.0), (60.0, 100.0)),
                            (True, True, True, True), 0.9, 3)
        veh.listeners[0](encode_message(det))  # as the GAP8 puts it on its UART
        tunnel = pump("TUNNEL")
        assert tunnel.payload_type == GATE_TUNNEL_PAYLOAD_TYPE
        target = pump("LANDING_TARGET")
        assert abs(target.angle_x) < 0.05 and target.size_x > 0 and target.distance > 0
        counts = ep.report()
        assert counts["malformed"] == 0 and not any(k.startswith("error_") for k in counts), counts
    finally:
        conn.close()
        ep.close()
