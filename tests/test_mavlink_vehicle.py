"""The SITL as a PX4-like MAVLink vehicle, flown by an independent pymavlink client over UDP loopback.

One ``python -m gatenav.sitl.serve`` is shared by the module; every test starts and ends with the vehicle
disarmed on the floor. Times asserted are the vehicle's own (``time_boot_ms`` of its messages), never
the wall clock.
"""

from __future__ import annotations

import os
import socket
import struct
import time
from collections import Counter

import pytest

os.environ.setdefault("MAVLINK20", "1")  # before mavutil: MAVLink 2

from pymavlink import mavutil  # noqa: E402

from gatenav.config import REPO_ROOT  # noqa: E402
from gatenav.sitl.serve import ServeProcess  # noqa: E402

M = mavutil.mavlink
CONFIG = REPO_ROOT / "configs" / "mavlink_sitl.yaml"
ARMED = M.MAV_MODE_FLAG_SAFETY_ARMED
POS_ONLY = 0x0FF8  # x, y, z (no velocity, acceleration, yaw, yaw rate)
POS_YAW = 0x0BF8  # x, y, z and yaw


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Gcs:
    """A ground station: pymavlink, a heartbeat slower than 1 Hz (1.05 s), and the vehicle's clock."""

    def __init__(self, url: str, heartbeat_s: float | None = 1.05) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        self.heartbeat_s = heartbeat_s
        self.next_hb = 0.0
        self.t = 0.0  # the vehicle's time (s): the newest time_boot_ms heard
        self.texts: list[tuple[float, str]] = []
        self.counts: Counter = Counter()
        self.last: dict[str, object] = {}
        self.seqs: list[tuple[str, int]] = []

    def send_heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)

    def pump(self, wall_s: float, until=None):
        deadline = time.monotonic() + wall_s
        while time.monotonic() < deadline:
            now = time.monotonic()
            if self.heartbeat_s is not None and now >= self.next_hb:
                self.next_hb = now + self.heartbeat_s
                self.send_heartbeat()
            m = self.conn.recv_match(blocking=True, timeout=0.02)
            if m is None or m.get_type() == "BAD_DATA":
                continue
            kind = m.get_type()
            if getattr(m, "time_boot_ms", None) is not None:
                self.t = max(self.t, m.time_boot_ms / 1000.0)
            self.counts[kind] += 1
            self.last[kind] = m
            self.seqs.append((kind, m.get_seq()))
            if kind == "STATUSTEXT":
                self.texts.append((self.t, m.text))
            if until is not None and until(m):
                return m
        return None

    def wait(self, kind: str, wall_s: float = 3.0, cond=lambda m: True):
        return self.pump(wall_s, lambda m: m.get_type() == kind and cond(m))

    def until_t(self, t_end: float, wall_s: float = 30.0) -> None:
        self.pump(wall_s, lambda m: self.t >= t_end)

    def cmd(self, command: int, *params: float, use_int: bool = False, wall_s: float = 2.0) -> int | None:
        """Send a command and wait for its ACK, resending (confirmation + 1) as the MAVLink command protocol
        has a ground station do when an ACK does not come (a loaded test machine can starve the vehicle)."""
        p = list(params) + [0.0] * (7 - len(params))
        for confirmation in range(3):
            if use_int:
                self.conn.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, command, 0, 0, *p[:4],
                                               int(p[4]), int(p[5]), p[6])
            else:
                self.conn.mav.command_long_send(1, 1, command, confirmation, *p)
            ack = self.wait("COMMAND_ACK", wall_s, lambda m: m.command == command)
            if ack is not None:
                return ack.result
        return None

    def mode(self) -> str:
        hb = self.request("HEARTBEAT")
        return mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode)

    def request(self, name: str):
        msg_id = getattr(M, f"MAVLINK_MSG_ID_{name}")
        assert self.cmd(M.MAV_CMD_REQUEST_MESSAGE, msg_id) == M.MAV_RESULT_ACCEPTED
        return self.wait(name, 2.0)

    def param(self, name: str, value: float | None = None, ptype: int = M.MAV_PARAM_TYPE_REAL32):
        if value is None:
            self.conn.mav.param_request_read_send(1, 1, name.encode(), -1)
        else:
            raw = value if ptype == M.MAV_PARAM_TYPE_REAL32 else struct.unpack("<f", struct.pack("<i", int(value)))[0]
            self.conn.mav.param_set_send(1, 1, name.encode(), raw, ptype)
        return self.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == name)

    def position(self) -> tuple[float, float, float]:
        lp = self.last["LOCAL_POSITION_NED"]
        return lp.x, lp.y, lp.z

    def target(self, x: float, y: float, z: float, mask: int = POS_ONLY, yaw: float = 0.0, wall_s: float = 0.0,
               frame: int = M.MAV_FRAME_LOCAL_NED) -> None:
        """Stream a position target at 20 Hz for ``wall_s`` (once if 0)."""
        deadline = time.monotonic() + wall_s
        while True:
            self.conn.mav.set_position_target_local_ned_send(0, 1, 1, frame, mask, x, y, z, 0, 0, 0, 0, 0, 0, yaw, 0)
            self.pump(0.05)
            if time.monotonic() >= deadline:
                return

    def takeoff(self, alt: float, use_int: bool = False) -> None:
        deadline = time.monotonic() + 5.0
        while self.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) != M.MAV_RESULT_ACCEPTED:  # the estimator calibrates first
            assert time.monotonic() < deadline, "the vehicle never armed"
            self.pump(0.3)
        assert self.cmd(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, alt, use_int=use_int) == M.MAV_RESULT_ACCEPTED
        assert self.pump(10.0, lambda m: m.get_type() == "LOCAL_POSITION_NED" and -m.z > alt - 0.05) is not None
        self.pump(0.5)

    def land_and_disarm(self, use_int: bool = False) -> None:
        if self.last.get("HEARTBEAT") is not None and not self.request("HEARTBEAT").base_mode & ARMED:
            return
        assert self.cmd(M.MAV_CMD_NAV_LAND, use_int=use_int) == M.MAV_RESULT_ACCEPTED
        self.disarmed(15.0)

    def disarmed(self, wall_s: float):
        return self.wait("HEARTBEAT", wall_s, lambda m: not m.base_mode & ARMED)

    def close(self) -> None:
        self.conn.close()


@pytest.fixture(scope="module")
def sitl():
    out_port = _free_udp_port()
    with ServeProcess(CONFIG, {"sitl.mavlink.port": 0, "sitl.uart.port": 0, "sitl.sensors.camera.enabled": False,
                               "sitl.mavlink.outputs": [f"127.0.0.1:{out_port}"]}) as s:
        s.out_port = out_port
        yield s
        s.stop()


@pytest.fixture
def gcs(sitl):
    g = Gcs(sitl.ready["mavlink"])
    assert g.wait("HEARTBEAT", 5.0) is not None
    yield g
    try:
        if sitl.alive():
            g.land_and_disarm()
    finally:
        g.close()


def test_identity_streams_and_the_empty_mission_protocol(gcs):
    hb = gcs.last["HEARTBEAT"]
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.type == M.MAV_TYPE_QUADROTOR
    assert mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode) == "POSCTL"
    ver = gcs.request("AUTOPILOT_VERSION")
    for bit in ("PARAM_FLOAT", "PARAM_ENCODE_BYTEWISE", "COMMAND_INT", "SET_POSITION_TARGET_LOCAL_NED", "MAVLINK2",
                "MISSION_INT"):
        assert ver.capabilities & getattr(M, f"MAV_PROTOCOL_CAPABILITY_{bit}"), bit
    assert not ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP  # not answered, so not claimed
    assert gcs.cmd(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == M.MAV_RESULT_ACCEPTED
    home = gcs.request("HOME_POSITION")
    assert abs(home.latitude / 1e7 - 47.397742) < 1e-5 and abs(home.longitude / 1e7 - 8.545594) < 1e-5
    gp = gcs.wait("GLOBAL_POSITION_INT")
    assert abs(gp.lat - home.latitude) < 20 and abs(gp.relative_alt) < 50  # on the floor at the start
    assert gcs.wait("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_ON_GROUND
    ss = gcs.wait("SYS_STATUS")
    assert not ss.onboard_control_sensors_present & M.MAV_SYS_STATUS_GEOFENCE
    assert ss.onboard_control_sensors_present & M.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW
    assert gcs.wait("LOCAL_POSITION_NED") is not None
    gcs.conn.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
    assert gcs.wait("MISSION_COUNT").count == 0
    gcs.conn.mav.mission_count_send(1, 1, 3, M.MAV_MISSION_TYPE_MISSION)
    ack = gcs.wait("MISSION_ACK")
    assert ack is not None and ack.type == M.MAV_MISSION_UNSUPPORTED
    assert gcs.cmd(M.MAV_CMD_DO_SET_SERVO, 1, 1500) == M.MAV_RESULT_UNSUPPORTED


def test_parameters_list_read_and_set_in_px4_encoding(gcs):
    gcs.conn.mav.param_request_list_send(1, 1)
    got = {}
    first = gcs.wait("PARAM_VALUE")
    got[first.param_id] = first
    while len(got) < first.param_count:
        m = gcs.wait("PARAM_VALUE", 2.0)
        assert m is not None, f"only {len(got)} of {first.param_count}"
        assert m.param_count == first.param_count and m.param_index not in {v.param_index for v in got.values()}
        got[m.param_id] = m
    assert {"COM_OF_LOSS_T", "COM_DL_LOSS_T", "COM_OBL_RC_ACT", "NAV_DLL_ACT", "MAV_SYS_ID"} <= set(got)
    assert {"MC_ROLLRATE_P", "MPC_Z_P", "MPC_XY_VEL_P_ACC"} <= set(got), sorted(got)  # the firmware's gains
    assert got["COM_OF_LOSS_T"].param_value == pytest.approx(1.0)
    dl = got["COM_DL_LOSS_T"]
    assert dl.param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", dl.param_value))[0] == 10  # PX4: an int32's bytes in the float
    # read by index and by name
    gcs.conn.mav.param_request_read_send(1, 1, b"", dl.param_index)
    assert gcs.wait("PARAM_VALUE").param_id == "COM_DL_LOSS_T"
    assert gcs.param("MC_ROLLRATE_P").param_value == pytest.approx(got["MC_ROLLRATE_P"].param_value)
    # set: the echo is the value now held
    assert gcs.param("COM_OF_LOSS_T", 1.5).param_value == pytest.approx(1.5)
    assert gcs.param("COM_OF_LOSS_T", 1.0).param_value == pytest.approx(1.0)
    v = gcs.param("NAV_DLL_ACT", 2, M.MAV_PARAM_TYPE_INT32)
    assert struct.unpack("<i", struct.pack("<f", v.param_value))[0] == 2
    v = gcs.param("NAV_DLL_ACT", 3, M.MAV_PARAM_TYPE_INT32)
    assert struct.unpack("<i", struct.pack("<f", v.param_value))[0] == 3
    sysid = gcs.param("MAV_SYS_ID", 7, M.MAV_PARAM_TYPE_INT32)  # read-only: echoed unchanged
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 1
    assert gcs.param("COM_OF_LOSS_T", -5.0).param_value == pytest.approx(1.0)  # out of range: unchanged
    assert any("read-only" in text for _, text in gcs.texts)


def test_a_1hz_ground_station_never_trips_a_failsafe_in_a_10s_hover(gcs):
    gcs.takeoff(0.8, use_int=True)  # COMMAND_INT take-off
    assert gcs.mode() == "LOITER"
    t0 = gcs.t
    zs = []
    while gcs.t < t0 + 10.0:
        gcs.pump(0.5)
        zs.append(-gcs.position()[2])
    assert gcs.mode() == "LOITER" and gcs.request("HEARTBEAT").base_mode & ARMED
    assert not [text for t, text in gcs.texts if t >= t0 and "lost" in text], gcs.texts
    assert max(abs(z - 0.8) for z in zs) < 0.1
    assert gcs.wait("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_IN_AIR
    assert gcs.cmd(M.MAV_CMD_NAV_LAND, use_int=True) == M.MAV_RESULT_ACCEPTED
    assert gcs.disarmed(15.0) is not None


def test_position_target_then_offboard_loss_then_data_link_loss(gcs):
    gcs.takeoff(0.8)
    x0, y0, _ = gcs.position()
    # x/y/z and yaw by the type mask: flown, and echoed as flown
    gcs.target(0.4, -0.3, -0.9, POS_YAW, yaw=0.3, wall_s=5.0)
    echo = gcs.last["POSITION_TARGET_LOCAL_NED"]
    assert echo.type_mask & 0x7 == 0 and echo.type_mask & 0x38 == 0x38 and not echo.type_mask & 0x400
    x, y, z = gcs.position()
    assert abs(x - 0.4) < 0.05 and abs(y + 0.3) < 0.05 and abs(z + 0.9) < 0.05, (x, y, z)
    assert abs(gcs.last["ATTITUDE"].yaw - 0.3) < 0.05
    assert gcs.mode() == "OFFBOARD"
    # acceleration is not flown: refused, said once, not echoed as accepted
    gcs.target(0.4, -0.3, -0.9, POS_YAW & ~0x1C0, yaw=0.3, wall_s=0.3)
    assert gcs.last["POSITION_TARGET_LOCAL_NED"].type_mask & 0x1C0 == 0x1C0
    assert sum("acceleration" in text for _, text in gcs.texts) == 1
    # setpoints stop, heartbeats go on: offboard loss after COM_OF_LOSS_T -> hold (the default action)
    gcs.pump(0.1)
    t_last = gcs.last["POSITION_TARGET_LOCAL_NED"].time_boot_ms / 1000.0  # the vehicle's time of the last setpoint
    lost = gcs.pump(5.0, lambda m: m.get_type() == "STATUSTEXT" and "offboard lost" in m.text)
    assert lost is not None and lost.text.endswith("LOITER")
    assert 0.97 <= gcs.t - t_last <= 1.1, gcs.t - t_last  # (gcs.t: the newest telemetry before the text)
    assert gcs.mode() == "LOITER"
    # the ground station falls silent: data link loss after COM_DL_LOSS_T -> return (NAV_DLL_ACT 2)
    assert struct.unpack("<i", struct.pack("<f", gcs.param("COM_DL_LOSS_T", 2, M.MAV_PARAM_TYPE_INT32).param_value))[0] == 2
    gcs.heartbeat_s = None
    gcs.param("NAV_DLL_ACT", 2, M.MAV_PARAM_TYPE_INT32)  # the last message the vehicle hears
    t_quiet = gcs.t
    dl = gcs.pump(6.0, lambda m: m.get_type() == "STATUSTEXT" and "link lost" in m.text)
    assert dl is not None and dl.text.endswith("RTL"), gcs.texts
    assert 1.95 <= gcs.t - t_quiet <= 2.25, gcs.t - t_quiet
    gcs.heartbeat_s = 1.05  # heard again: the vehicle stays in its failsafe (PX4 does) and lands at the start
    assert gcs.disarmed(20.0) is not None
    x, y, z = gcs.position()
    assert abs(x - x0) < 0.15 and abs(y - y0) < 0.15 and z > -0.1, (x, y, z)
    gcs.param("COM_DL_LOSS_T", 10, M.MAV_PARAM_TYPE_INT32)
    gcs.param("NAV_DLL_ACT", 3, M.MAV_PARAM_TYPE_INT32)


def test_modes_switch_by_set_mode_and_do_set_mode(gcs):
    px4 = mavutil.px4_map
    base, main, sub = px4["LOITER"]
    assert gcs.cmd(M.MAV_CMD_DO_SET_MODE, base, main, sub) == M.MAV_RESULT_ACCEPTED
    assert gcs.mode() == "LOITER"
    base, main, sub = px4["POSCTL"]
    gcs.conn.mav.set_mode_send(1, base, (main << 16) | (sub << 24))
    gcs.pump(0.3)
    assert gcs.mode() == "POSCTL"
    base, main, sub = px4["OFFBOARD"]
    assert gcs.cmd(M.MAV_CMD_DO_SET_MODE, base, main, sub) == M.MAV_RESULT_DENIED  # no setpoint stream
    base, main, sub = px4["MANUAL"]
    assert gcs.cmd(M.MAV_CMD_DO_SET_MODE, base, main, sub) == M.MAV_RESULT_DENIED  # not a mode the SITL flies
    assert gcs.mode() == "POSCTL"


def test_message_intervals_change_the_rates(gcs, sitl):
    def rate(kind: str, span_s: float = 2.0) -> float:
        gcs.pump(0.2)
        n0, t0 = gcs.counts[kind], gcs.t
        gcs.until_t(t0 + span_s)
        return (gcs.counts[kind] - n0) / (gcs.t - t0)

    att = M.MAVLINK_MSG_ID_ATTITUDE
    assert 45 <= rate("ATTITUDE") <= 55
    assert gcs.cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, att, 100_000) == M.MAV_RESULT_ACCEPTED  # 10 Hz
    assert 8 <= rate("ATTITUDE") <= 12
    assert gcs.cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, att, -1) == M.MAV_RESULT_ACCEPTED  # stopped
    assert rate("ATTITUDE", 1.0) == 0
    assert gcs.cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, att, 0) == M.MAV_RESULT_ACCEPTED  # the default again
    assert 45 <= rate("ATTITUDE") <= 55
    # a listener on an `outputs` address that also talks (a peer too) gets every message once
    out = mavutil.mavlink_connection(f"udpin:127.0.0.1:{sitl.out_port}", source_system=254, source_component=190)
    try:
        seen = []
        deadline = time.monotonic() + 3.0
        sent = False
        while time.monotonic() < deadline:
            m = out.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            if not sent:  # now it is a peer as well as an output
                out.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                sent, seen = True, []
                continue
            if getattr(m, "time_boot_ms", None) is not None:  # (type, seq, time): seq alone wraps at 256
                seen.append((m.get_type(), m.get_seq(), m.time_boot_ms))
        assert len(seen) > 50
        assert len(seen) == len(set(seen)), "a message arrived twice"
    finally:
        out.close()


def test_a_gain_written_over_mavlink_changes_the_flight(gcs):
    kp = gcs.param("MPC_Z_P").param_value

    def climb(dz: float = 0.3, after_s: float = 0.4) -> float:
        x, y, z = gcs.position()
        gcs.target(x, y, z, wall_s=1.5)  # settle where it is, in offboard
        z0, t0 = gcs.position()[2], gcs.t
        while gcs.t < t0 + after_s:
            gcs.target(x, y, z0 - dz)
        return z0 - gcs.position()[2]

    gcs.takeoff(0.6)
    try:
        fast = climb()
        gcs.target(*gcs.position()[:2], -0.6, wall_s=2.0)
        assert gcs.param("MPC_Z_P", kp / 4).param_value == pytest.approx(kp / 4)  # the shared table holds it
        slow = climb()
    finally:
        gcs.param("MPC_Z_P", kp)
    assert fast > 0.08 and slow < 0.6 * fast, (fast, slow)


def test_hostile_datagrams_are_counted_in_bounded_buckets(gcs, sitl):
    host, port = sitl.ready["mavlink"].split(":")[1:]
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    n = 0
    for k in range(600):
        junk = os.urandom(1 + k % 200)
        # a well-formed MAVLink 2 frame with a message id no dialect has (CRC extra unknown): one bucket
        frame = struct.pack("<BBBBBBBHB", 0xFD, 1, 0, 0, k & 0xFF, 66, 1, 40000 + k, 0) + b"\x00" + b"\x00\x00"
        for d in (junk, frame, b"\xfd\x09" + bytes(5)):
            raw.sendto(d, (host, int(port)))
            n += 1
        if k % 40 == 39:  # bursts, not a flood: each datagram is parsed (a flood's excess is dropped, counted)
            # the ACK to a command sent behind a burst says the vehicle has read it: a starved vehicle's socket
            # buffer (not the endpoint) would otherwise drop what a fixed pause leaves queued
            assert gcs.cmd(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HEARTBEAT, wall_s=5.0) == M.MAV_RESULT_ACCEPTED
    raw.close()
    gcs.pump(0.5)  # what a flood leaves queued is dropped (rx_dropped); then the vehicle answers again
    assert gcs.cmd(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HEARTBEAT) == M.MAV_RESULT_ACCEPTED
    report = sitl.stop()["mavlink"]
    assert report["malformed"] <= report["rx_datagrams"] - report["rx_dropped"]  # once per datagram at most
    assert report["malformed"] >= 600, report
    assert len(report["by_type"]) < 40 and not any(k.startswith("UNKNOWN") for k in report["by_type"])
    assert report["errors"] == 0
