"""The simulated vehicle's MAVLink 2 endpoint: a PX4-like vehicle for pymavlink, MAVProxy and QGroundControl.

The vehicle listens on UDP ``host:port`` (127.0.0.1:14560 by default; a client connects with
``udpout:127.0.0.1:14560``) and sends its telemetry once to every address it has heard from in the
last few seconds and to the fixed ``outputs`` (QGroundControl listens on 127.0.0.1:14550); an address
that is both gets one copy. Frames are MAVLink's NED/FRD (world x north = our x, east = -y, down = -z;
yaw clockwise from north = -our yaw).

Identity and modes: HEARTBEAT MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, PX4's custom main/sub modes
(:mod:`.modes`: POSCTL, OFFBOARD, TAKEOFF, LOITER, RTL, LAND), switched by SET_MODE and
MAV_CMD_DO_SET_MODE. AUTOPILOT_VERSION on REQUEST_MESSAGE / REQUEST_AUTOPILOT_CAPABILITIES.

Streams (``SET_MESSAGE_INTERVAL`` changes each: microseconds, -1 stops, 0 restores the default;
``REQUEST_MESSAGE`` sends one now): HEARTBEAT 1 Hz; ATTITUDE, LOCAL_POSITION_NED (from the first
finite estimate), DISTANCE_SENSOR, OPTICAL_FLOW_RAD at ``telemetry_rate_hz``; SYS_STATUS,
BATTERY_STATUS, EXTENDED_SYS_STATE at ``slow_rate_hz``; GLOBAL_POSITION_INT 10 Hz (from the
``origin_*`` fields); HOME_POSITION 0.5 Hz (the start point). Also LANDING_TARGET and TUNNEL from the
simulated GAP8, POSITION_TARGET_LOCAL_NED echoing what is flown, COMMAND_ACK, STATUSTEXT.

Commands, in COMMAND_LONG or COMMAND_INT alike: COMPONENT_ARM_DISARM, NAV_TAKEOFF, NAV_LAND,
NAV_RETURN_TO_LAUNCH, DO_SET_MODE, REQUEST_MESSAGE, SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL,
REQUEST_AUTOPILOT_CAPABILITIES; anything else is MAV_RESULT_UNSUPPORTED. The parameter protocol
(:mod:`.params`) and an empty mission protocol (MISSION_COUNT 0; uploads refused with MISSION_ACK).

SET_POSITION_TARGET_LOCAL_NED by its type mask: position (x, y, z), velocity, yaw or yaw rate, in
LOCAL_NED / LOCAL_FRD (absolute), LOCAL_OFFSET_NED (offset from here) or BODY_NED / BODY_OFFSET_NED /
BODY_FRD (offsets and velocities yaw-aligned). Acceleration/force fields are refused (a STATUSTEXT
once, counted). A setpoint while armed switches to OFFBOARD (``offboard_on_setpoint``).

Link loss, as PX4's commander: OFFBOARD without a setpoint for ``offboard_timeout_s``
(COM_OF_LOSS_T, 1 s) -> ``offboard_loss_action`` (COM_OBL_RC_ACT); no valid message at all from a
ground station for ``datalink_timeout_s`` (COM_DL_LOSS_T, 10 s) -> ``datalink_loss_action``
(NAV_DLL_ACT). A ground station's 1 Hz heartbeat (gatenav's mavlink backend: ``heartbeat_rate_hz``
1.0) keeps the data link alive with 9 s to spare.

Robustness: parsing has a time budget that refills with the wall clock (``rx_cpu_share`` of it, at
most ``rx_budget_ms`` and ``rx_max_datagrams`` a poll); in a flood the excess is read and dropped
(``rx_dropped``) so the simulation keeps its pace (``benchmarks/bench_mavlink_flood.py``). Peers are
capped (``MAX_PEERS``), unknown message ids share one ``by_type`` bucket, a parameter list goes out
paced, so no input grows a table or multiplies into replies. Malformed datagrams
are counted once each and never raised. With ``signing_key_file`` every outgoing message is signed and
unsigned incoming ones are refused and counted; with ``tlog`` every message in and out is logged.
"""

from __future__ import annotations

import math
import socket
import struct
import time
from typing import TYPE_CHECKING, Any, Callable

from pymavlink.dialects.v20 import common as mavlink2

from gatenav.hal.aideck.gate_protocol import GateLinkDecoder
from gatenav.hal.mavlink_signing import read_signing_key
from gatenav.hal.types import StopSetpoint, VelocityWorldSetpoint
from gatenav.sitl.firmware.commander import ABS, ControlSetpoint

from ..config import SitlMavlinkConfig
from ..server import LinkServer
from ..udp import bind_udp
from ..vehicle import SimulatedVehicle
from . import modes as px4
from .commands import CommandsMixin
from .params import INT32, REAL32, MavParam, ParamServer, encode_value
from .telemetry import GATE_TUNNEL_PAYLOAD_TYPE, TelemetryMixin

if TYPE_CHECKING:
    from gatenav.config import GatenavConfig

M = mavlink2
MASK_VELOCITY_YAWRATE = 0x05C7  # ignore position, acceleration, yaw: use vx, vy, vz and yaw rate
PEER_TIMEOUT_S = 5.0
FLOOD_POLLS = 3  # polls in a row over the parse budget before the excess is dropped
FLOOD_MIN_PARSED = 4  # ... each with at least this many datagrams parsed
MAX_DROP_PER_POLL = 2048
MAX_PEERS = 16  # ground stations at once; a flood from many ports cannot grow the table
_EPOCH_2015 = 1420070400
__all__ = ["GATE_TUNNEL_PAYLOAD_TYPE", "MavlinkEndpoint", "signing_timestamp"]


def signing_timestamp() -> int:
    """MAVLink signing time: 10 us units since 2015-01-01."""
    return int((max(time.time(), _EPOCH_2015) - _EPOCH_2015) * 100_000)


class _Fanout:
    """The file pymavlink writes packed messages to: sends each one to every destination."""

    def __init__(self, ep: "MavlinkEndpoint") -> None:
        self.ep = ep

    def write(self, buf: bytes) -> None:
        self.ep._send_raw(bytes(buf))


class MavlinkEndpoint(CommandsMixin, TelemetryMixin, LinkServer):
    """MAVLink 2 over UDP for one simulated vehicle (seen through its :class:`SimulatedVehicle` view);
    polled every tick by the simulation."""

    name = "mavlink"

    def __init__(self, vehicle: SimulatedVehicle, cfg: SitlMavlinkConfig, config: GatenavConfig) -> None:
        LinkServer.__init__(self, vehicle, cfg.silence_after_s)
        self.cfg = cfg
        self.config = config
        self.sock = bind_udp(cfg.host, cfg.port, "sitl.mavlink")
        self.host, self.port = self.sock.getsockname()[:2]
        self.outputs: list[tuple[str, int]] = []
        for out in cfg.outputs:
            h, _, p = out.rpartition(":")
            try:
                self.outputs.append((socket.gethostbyname(h), int(p)))  # as recvfrom names a peer: one copy each
            except (OSError, ValueError):
                self.sock.close()
                raise ValueError(f"sitl.mavlink.outputs: want host:port, got {out!r}") from None
        self.peers: dict[tuple, float] = {}
        self.mav = mavlink2.MAVLink(_Fanout(self), srcSystem=cfg.system_id, srcComponent=cfg.component_id)
        self.mav.robust_parsing = True
        self.rejected: dict[str, int] = {}
        self.signing = False
        if cfg.signing_key_file:
            try:
                key = read_signing_key(cfg.signing_key_file)
            except (OSError, ValueError) as err:
                self.sock.close()
                raise ValueError(f"sitl.mavlink.signing_key_file: {err}") from None
            s = self.mav.signing
            s.secret_key = key
            s.sign_outgoing = True
            s.link_id = 0
            s.timestamp = signing_timestamp()
            s.allow_unsigned_callback = self._refuse_unsigned
            self.signing = True
        self._tlog = open(cfg.tlog, "ab") if cfg.tlog else None
        self.counts = {"rx_datagrams": 0, "rx_dropped": 0, "rx_messages": 0, "tx_messages": 0, "tx_datagrams": 0,
                       "malformed": 0, "silenced": 0, "setpoints": 0, "setpoints_ignored": 0, "fields_refused": 0,
                       "commands": 0, "commands_unsupported": 0, "param_sets": 0, "param_refused": 0,
                       "landing_targets": 0, "tunnel": 0, "errors": 0}
        self.by_type: dict[str, int] = {}
        self.armed = False
        self.mode = "posctl"
        self.failsafe: str | None = None
        self.events: list[dict] = []
        # link-loss settings: live, PARAM_SET writes them (COM_OF_LOSS_T, COM_OBL_RC_ACT, COM_DL_LOSS_T, NAV_DLL_ACT)
        self.of_loss_t = cfg.offboard_timeout_s
        self.of_loss_action = cfg.offboard_loss_action
        self.dl_loss_t = cfg.datalink_timeout_s
        self.dl_loss_action = cfg.datalink_loss_action
        self.takeoff_alt = cfg.takeoff_height_m
        self.takeoff_speed = cfg.takeoff_speed_mps
        self.land_speed = cfg.land_speed_mps
        self._last_sp_t = -math.inf
        self._last_gcs_t: float | None = None  # any valid message from a ground station
        self._dl_lost = False
        self._ground_z = vehicle.start_pose.z  # it rests on the floor at the start
        self._z_target = self._z_ramp = 0.0
        self._hold: tuple[float, float, float, float] | None = None  # x, y, z, yaw (rad) while holding
        self._settled_since: float | None = None
        self._next_auto = 0.0
        self._warned: set[str] = set()
        self._param_queue: list[int] = []
        self._flown: tuple | None = None  # the last accepted position target, for POSITION_TARGET_LOCAL_NED
        self._gate_bytes = bytearray()  # the GAP8's UART bytes since the last tunnel messages
        self._gate_decoder = GateLinkDecoder(restart_after=5)
        vehicle.on_gap8_bytes(self._on_gate_bytes)
        self._camera = config.control.camera.camera_model()  # the flight side's calibration reads the corners
        self._f = self._camera.intrinsics.fx
        self._gate_w, self._gate_h = config.control.ibvs.gate_opening_m
        self._rxbuf = bytearray(4096)
        self._flood_polls = 0
        self._rx_tokens = cfg.rx_budget_ms * 1e-3
        self._rx_last = time.perf_counter()
        self._stop_until = -math.inf
        self.params = ParamServer(self._own_params(), vehicle.parameters)
        fast, slow = 1.0 / cfg.telemetry_rate_hz, 1.0 / cfg.slow_rate_hz
        # message id -> [default interval s, interval s (None: stopped), next due, sender]
        self.streams: dict[int, list] = {}
        for msg_id, period, fn in (
                (M.MAVLINK_MSG_ID_HEARTBEAT, 1.0, self._send_heartbeat),
                (M.MAVLINK_MSG_ID_ATTITUDE, fast, self._send_attitude),
                (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, fast, self._send_local_position),
                (M.MAVLINK_MSG_ID_DISTANCE_SENSOR, fast, self._send_distance),
                (M.MAVLINK_MSG_ID_OPTICAL_FLOW_RAD, fast, self._send_flow),
                (M.MAVLINK_MSG_ID_SYS_STATUS, slow, self._send_sys_status),
                (M.MAVLINK_MSG_ID_BATTERY_STATUS, slow, self._send_battery),
                (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, slow, self._send_extended_state),
                (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 0.1, self._send_global_position),
                (M.MAVLINK_MSG_ID_HOME_POSITION, 2.0, self._send_home)):  # PX4 streams HOME_POSITION at 0.5 Hz
            self.streams[msg_id] = [period, period, 0.0, fn]
        self.on_request: dict[int, Callable[[], None]] = {k: v[3] for k, v in self.streams.items()}
        self.on_request[M.MAVLINK_MSG_ID_AUTOPILOT_VERSION] = self._send_version
        self.on_request[M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED] = self._send_target

    @property
    def client_connection(self) -> str:
        return f"udpout:{self.host}:{self.port}"

    # ------------------------------------------------------------------ parameters
    def _own_params(self) -> list[MavParam]:
        def setter(attr: str, conv=float):
            return lambda v: setattr(self, attr, conv(v))

        def obl(v: float) -> None:
            self.of_loss_action = px4.OBL_FROM_PX4[int(v)]

        def dll(v: float) -> None:
            self.dl_loss_action = px4.DLL_FROM_PX4[int(v)]

        cfg = self.cfg
        return [
            MavParam("COM_OF_LOSS_T", REAL32, lambda: self.of_loss_t, setter("of_loss_t"), 0.01, 60.0),
            MavParam("COM_OBL_RC_ACT", INT32, lambda: px4.OBL_ACTIONS[self.of_loss_action], obl, 0, 7),
            MavParam("COM_DL_LOSS_T", INT32, lambda: round(self.dl_loss_t), setter("dl_loss_t"), 1, 300),
            MavParam("NAV_DLL_ACT", INT32, lambda: px4.DLL_ACTIONS[self.dl_loss_action], dll, 0, 6),
            MavParam("MIS_TAKEOFF_ALT", REAL32, lambda: self.takeoff_alt, setter("takeoff_alt"), 0.1, 3.0),
            MavParam("MPC_TKO_SPEED", REAL32, lambda: self.takeoff_speed, setter("takeoff_speed"), 0.05, 2.0),
            MavParam("MPC_LAND_SPEED", REAL32, lambda: self.land_speed, setter("land_speed"), 0.05, 2.0),
            MavParam("MAV_SYS_ID", INT32, lambda: cfg.system_id, None),
            MavParam("MAV_COMP_ID", INT32, lambda: cfg.component_id, None),
        ]

    def _param_value(self, index: int, p: MavParam, count: int) -> None:
        self.mav.param_value_send(p.name.encode(), encode_value(p.get(), p.mav_type), p.mav_type, count, index)

    # ------------------------------------------------------------------ I/O
    def _on_gate_bytes(self, data: bytes) -> None:
        buf = self._gate_bytes
        buf.extend(data)
        if len(buf) > 65536:  # nobody drains it (no peer): keep the newest
            del buf[:-4096]


    def _refuse_unsigned(self, _mav, msg_id: int) -> bool:
        cls = mavlink2.mavlink_map.get(msg_id)
        name = cls.msgname if cls is not None else "unknown"  # bounded: one bucket for unknown ids
        self.rejected[name] = self.rejected.get(name, 0) + 1
        return False

    def _destinations(self) -> set[tuple]:
        now = self.vehicle.t
        return {a for a, t in self.peers.items() if now - t < PEER_TIMEOUT_S} | set(self.outputs)

    def _send_raw(self, buf: bytes) -> None:
        self.counts["tx_messages"] += 1
        for addr in self._destinations():
            try:
                self.sock.sendto(buf, addr)
                self.counts["tx_datagrams"] += 1
            except OSError:
                pass
        self._log(buf)

    def _log(self, buf: bytes) -> None:
        if self._tlog is not None:
            self._tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + buf)

    def poll(self) -> None:
        """Handle what has arrived (within the budget), fly the vehicle's own modes, send what is due. Never raises."""
        if self._closed:
            return
        self._receive()
        try:
            self._autopilot()  # the vehicle flies its own modes (and failsafes) even when its radio is silent
            if not self._silenced():
                self._telemetry()
        except Exception:  # pragma: no cover - defensive
            self.counts["errors"] += 1

    def _receive(self) -> None:
        """Parse what waits, within a time budget that refills with the wall clock: at most ``rx_cpu_share``
        of the time passing (at most ``rx_budget_ms`` at once), and at most ``rx_max_datagrams`` a poll.
        Over budget, the rest waits for the next poll; only after ``FLOOD_POLLS`` polls in a row over
        budget (a flood, not a burst) is the excess read and dropped (``rx_dropped``, from the same
        budget), so the queue -- and a good packet's latency behind it -- stays short, and the
        simulation keeps its pace whatever arrives."""
        cfg = self.cfg
        now = time.perf_counter()
        self._rx_tokens = min(cfg.rx_budget_ms * 1e-3, self._rx_tokens + cfg.rx_cpu_share * (now - self._rx_last))
        self._rx_last = now
        if self._rx_tokens <= 0:
            return
        parse_until = now + 0.75 * self._rx_tokens  # the last quarter: for dropping, in a flood
        parsed = 0
        sock, buf = self.sock, self._rxbuf
        try:
            while parsed < cfg.rx_max_datagrams and time.perf_counter() < parse_until:
                try:
                    n, addr = sock.recvfrom_into(buf)
                except (BlockingIOError, InterruptedError):
                    self._flood_polls = 0
                    return
                except OSError:
                    self.counts["malformed"] += 1
                    continue
                parsed += 1
                self.counts["rx_datagrams"] += 1
                self._heard()
                if self._silenced():
                    self.counts["silenced"] += 1
                    continue
                self._datagram(bytes(buf[:n]), addr)
            if parsed < FLOOD_MIN_PARSED:  # a slow packet (a parameter list to send), not a flood
                return
            self._flood_polls += 1
            if self._flood_polls < FLOOD_POLLS:
                return
            drop_until = now + self._rx_tokens
            for _ in range(MAX_DROP_PER_POLL):
                if time.perf_counter() > drop_until:
                    return
                try:
                    sock.recvfrom_into(buf)
                except (BlockingIOError, InterruptedError):
                    return
                except OSError:
                    continue
                self.counts["rx_datagrams"] += 1
                self.counts["rx_dropped"] += 1
        finally:
            self._rx_tokens -= time.perf_counter() - now

    # ------------------------------------------------------------------ incoming
    def _datagram(self, data: bytes, addr) -> None:
        """One datagram holds whole packets: parse it alone, so a truncated one cannot eat the next peer's."""
        mav = self.mav
        mav.buf, mav.buf_index = bytearray(), 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False
        bad = False
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:  # robust parsing returns BAD_DATA; anything else is malformed too
            msgs, bad = [], True
        if mav.buf_len() > 0:  # a packet cut short
            bad = True
        heard = False  # a whole packet of our dialect (signed, or refused as unsigned): the sender is a peer
        for m in msgs:
            kind = m.get_type()
            if kind == "BAD_DATA":
                if "signature" in str(getattr(m, "reason", "")):
                    heard = True
                else:
                    bad = True
                continue
            if kind.startswith("UNKNOWN"):  # a message id this dialect lacks: one bucket, not one key each
                self.by_type["unknown"] = self.by_type.get("unknown", 0) + 1
                continue
            heard = True
            try:
                self._handle(m)
            except Exception:  # a bad field must never take the vehicle down
                bad = True
        if bad:
            self.counts["malformed"] += 1  # once per datagram: malformed <= rx_datagrams
        if heard and not bad:
            self._add_peer(addr)

    def _add_peer(self, addr) -> None:
        now = self.vehicle.t
        peers = self.peers
        if addr not in peers and len(peers) >= MAX_PEERS:  # forget the stale, then the oldest
            for a in [a for a, t in peers.items() if now - t >= PEER_TIMEOUT_S] or [min(peers, key=peers.get)]:
                del peers[a]
        peers[addr] = now

    def _handle(self, m) -> None:
        kind = m.get_type()
        self.counts["rx_messages"] += 1
        self.by_type[kind] = self.by_type.get(kind, 0) + 1
        self._log(bytes(m.get_msgbuf()))
        if m.get_srcSystem() == self.cfg.system_id:
            return  # our own echo (or another vehicle claiming our id): not a ground station
        self._last_gcs_t = self.vehicle.t  # the data link: any valid message counts (PX4 telemetry_status)
        if self._dl_lost:
            self._dl_lost = False
            self._text("data link regained")
        target = getattr(m, "target_system", None)
        if target is not None and target not in (self.cfg.system_id, 0):
            return
        handler = self._handlers().get(kind)
        if handler is not None:
            handler(m)

    def _handlers(self) -> dict[str, Callable]:
        return {
            "COMMAND_LONG": lambda m: self._command(m.command, (m.param1, m.param2, m.param3, m.param4, m.param5,
                                                                m.param6, m.param7), None),
            "COMMAND_INT": lambda m: self._command(m.command, (m.param1, m.param2, m.param3, m.param4, m.x, m.y,
                                                               m.z), m.frame),
            "SET_MODE": lambda m: self._set_mode_msg(m),
            "SET_POSITION_TARGET_LOCAL_NED": self._set_target,
            "PARAM_REQUEST_LIST": self._param_list,
            "PARAM_REQUEST_READ": self._param_read,
            "PARAM_SET": self._param_set,
            "MISSION_REQUEST_LIST": lambda m: self.mav.mission_count_send(m.get_srcSystem(), m.get_srcComponent(), 0,
                                                                          m.mission_type),
            "MISSION_COUNT": self._mission_upload,
            "MISSION_CLEAR_ALL": lambda m: self.mav.mission_ack_send(m.get_srcSystem(), m.get_srcComponent(),
                                                                     M.MAV_MISSION_ACCEPTED, m.mission_type),
        }

    def _ack(self, command: int, result: int) -> None:
        self.mav.command_ack_send(command, result)

    def _text(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        self.events.append({"t": round(self.vehicle.t, 3), "text": text})
        del self.events[:-200]
        self.mav.statustext_send(severity, text.encode()[:50])

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self._text(text, M.MAV_SEVERITY_WARNING)

    def _flying(self) -> bool:
        return self.vehicle.thrust > 0.0 and self.vehicle.estimate().position[2] > self._ground_z + 0.05

    # ------------------------------------------------------------------ the vehicle's own modes
    def _autopilot(self) -> None:
        veh = self.vehicle
        t = veh.t
        if t + 1e-9 < self._next_auto:
            return
        dt = 0.01
        self._next_auto = t + dt
        if not self.armed:
            if t < self._stop_until:  # disarmed: motors off, said again until the supervisor has seen it land
                veh.submit(StopSetpoint(t))
            return
        e = veh.estimate()
        z = e.position[2]
        if self.mode == "offboard" and t - self._last_sp_t > self.of_loss_t:
            self._failsafe("offboard lost", self.of_loss_action)
        if (not self._dl_lost and self._last_gcs_t is not None and t - self._last_gcs_t > self.dl_loss_t
                and self.dl_loss_action != "none"):
            self._dl_lost = True
            self._failsafe("link lost", self.dl_loss_action)
        if not self.armed:
            return
        if self.mode == "takeoff":
            v = self.takeoff_speed
            self._z_ramp = min(self._z_target, self._z_ramp + v * dt)
            if self._z_ramp >= self._z_target:
                self._enter("loiter")  # PX4 COM_TAKEOFF_ACT 0: Hold after take-off
                x, y = e.position[0], e.position[1]
                self._hold = (x, y, self._z_target, e.attitude[2])
            else:
                veh.submit(VelocityWorldSetpoint(0.0, 0.0, v + 2.0 * (self._z_ramp - z), 0.0, t))
        if self.mode in px4.HOLDING:
            if self._hold is None:
                if not self._flying():
                    return  # armed on the ground with nobody commanding: stay idle
                self._hold = (e.position[0], e.position[1], z, e.attitude[2])
            hx, hy, hz, hyaw = self._hold
            veh.submit_control(ControlSetpoint(mode_xy=ABS, mode_z=ABS, x=hx, y=hy, z=hz, mode_yaw=ABS,
                                               yaw_deg=math.degrees(hyaw)))
        elif self.mode == "rtl":
            if self._hold is None:
                sp0 = veh.start_pose
                self._hold = (sp0.x, sp0.y, max(z, self._ground_z + 0.3), e.attitude[2])
            hx, hy, hz, hyaw = self._hold
            veh.submit_control(ControlSetpoint(mode_xy=ABS, mode_z=ABS, x=hx, y=hy, z=hz, mode_yaw=ABS,
                                               yaw_deg=math.degrees(hyaw)))
            if math.hypot(e.position[0] - hx, e.position[1] - hy) < 0.1 and math.hypot(*e.velocity[:2]) < 0.1:
                self._enter("land")  # PX4 RTL: over home, then land
        elif self.mode == "land":
            veh.submit(VelocityWorldSetpoint(0.0, 0.0, -self.land_speed, 0.0, t))
            if z < self._ground_z + 0.03 and abs(e.velocity[2]) < 0.1:
                self._settled_since = self._settled_since if self._settled_since is not None else t
                if t - self._settled_since > 0.5:
                    self._disarm("landed")
            else:
                self._settled_since = None

    def _failsafe(self, why: str, action: str) -> None:
        self.failsafe = why
        if action == "disarm":
            self._text(f"{why}: disarming", M.MAV_SEVERITY_CRITICAL)
            self._disarm(why)
            return
        key = px4.ACTION_MODE[action]
        self._text(f"{why}: {px4.MODES[key].name}", M.MAV_SEVERITY_CRITICAL)
        if key != self.mode:
            self._enter(key)

    # ------------------------------------------------------------------ lifetime
    def report(self) -> dict[str, Any]:
        s = self.mav.signing
        return {
            "connection": self.client_connection,
            **self.counts,
            "by_type": dict(self.by_type),
            "signing": self.signing,
            "rejected_unsigned": dict(self.rejected),
            "rejected_total": sum(self.rejected.values()),
            "good_signatures": s.goodsig_count,
            "armed": self.armed,
            "mode": px4.MODES[self.mode].name,
            "failsafe": self.failsafe,
            "events": self.events[-50:],
            "tlog": self.cfg.tlog,
        }

    def close(self) -> None:
        if not self._closed:
            LinkServer.close(self)
            if self._tlog is not None:
                self._tlog.close()
                self._tlog = None
