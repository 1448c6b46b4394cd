"""The simulated vehicle's MAVLink 2 endpoint: what pymavlink, MAVProxy and QGroundControl talk to.

The vehicle listens on UDP ``host:port`` (127.0.0.1:14560 by default; a
client connects with ``udpout:127.0.0.1:14560``) and sends its telemetry to
every address it has heard from in the last few seconds, plus the fixed
``outputs`` (QGroundControl listens on 127.0.0.1:14550). As a PX4/ArduPilot
vehicle, it sends, in the NED/FRD frames MAVLink uses (world x north = our
x, east = -y, down = -z; body forward-right-down):

* HEARTBEAT (MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_GENERIC) at 1 Hz, the armed flag in base_mode;
* ATTITUDE, LOCAL_POSITION_NED (only while the onboard estimate is valid),
  DISTANCE_SENSOR (the Flow-deck ToF, facing down) and OPTICAL_FLOW_RAD at
  ``telemetry_rate_hz``; SYS_STATUS and BATTERY_STATUS at ``slow_rate_hz``;
* the simulated GAP8's gate detection as LANDING_TARGET (angles of the
  gate's centre from the image centre, its angular size and a distance
  from the known opening), and the raw AI-deck UART bytes in TUNNEL
  messages (payload type ``GATE_TUNNEL_PAYLOAD_TYPE``), so a client can
  also fly from the same detections over this one link;
* POSITION_TARGET_LOCAL_NED echoing each accepted setpoint (the vehicle's
  "I now fly to this"), COMMAND_ACK, STATUSTEXT.

It accepts HEARTBEAT, COMMAND_LONG (COMPONENT_ARM_DISARM, NAV_TAKEOFF,
NAV_LAND, DO_SET_MODE) and SET_POSITION_TARGET_LOCAL_NED with velocities
(type mask 0x05C7) in MAV_FRAME_LOCAL_NED, BODY_NED, BODY_OFFSET_NED or
BODY_FRD (body velocities are yaw-aligned, as ArduPilot reads them), or
with an absolute height instead of a vertical speed in LOCAL_NED. Flying
without a client: no setpoint for ``offboard_timeout_s`` -> hold the height
if a client's heartbeat is still heard, else land (failsafe), then disarm.

With ``signing_key_file`` every outgoing message is signed and every unsigned
(or badly signed) incoming message is refused and counted. Malformed
datagrams are counted and dropped, never raised. With ``tlog`` every
message in and out is written to a MAVLink telemetry log (8-byte big-endian
microsecond wall-clock timestamp, then the packet), which MAVProxy and
QGroundControl replay.
"""

from __future__ import annotations

import math
import socket
import struct
import time
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink2

from .config import SitlMavlinkConfig
from .udp import bind_udp, datagrams
from .vehicle import SimulatedVehicle
from gatenav.hal.aideck.gate_protocol import GateDetection, GateLinkDecoder
from gatenav.hal.mavlink_signing import read_signing_key
from gatenav.hal.types import HoverSetpoint, StopSetpoint, VelocityWorldSetpoint

if TYPE_CHECKING:
    from gatenav.config import GatenavConfig

GATE_TUNNEL_PAYLOAD_TYPE = 0x8C50  # > 32767: a private payload type (MAVLink TUNNEL spec)
MASK_VELOCITY_YAWRATE = 0x05C7  # ignore position, acceleration, yaw: use vx, vy, vz and yaw rate
PEER_TIMEOUT_S = 5.0
_EPOCH_2015 = 1420070400


def signing_timestamp() -> int:
    """MAVLink signing time: 10 us units since 2015-01-01."""
    return int((max(time.time(), _EPOCH_2015) - _EPOCH_2015) * 100_000)


class _Fanout:
    """The file pymavlink writes packed messages to: sends each one to every peer."""

    def __init__(self, ep: "MavlinkEndpoint") -> None:
        self.ep = ep

    def write(self, buf: bytes) -> None:
        self.ep._send_raw(bytes(buf))


class MavlinkEndpoint:
    """MAVLink 2 over UDP for one simulated vehicle (seen through its :class:`SimulatedVehicle` view);
    polled every tick by the simulation."""

    name = "mavlink"

    def __init__(self, vehicle: SimulatedVehicle, cfg: SitlMavlinkConfig, config: GatenavConfig) -> None:
        self.vehicle = vehicle
        self.cfg = cfg
        self.config = config
        self.sock = bind_udp(cfg.host, cfg.port, "sitl.mavlink")
        self.host, self.port = self.sock.getsockname()[:2]
        self.outputs = []
        for out in cfg.outputs:
            h, _, p = out.rpartition(":")
            if not h or not p.isdigit():
                self.sock.close()
                raise ValueError(f"sitl.mavlink.outputs: want host:port, got {out!r}")
            self.outputs.append((h, int(p)))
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
        self.counts = {"rx_datagrams": 0, "rx_messages": 0, "tx_messages": 0, "malformed": 0, "silenced": 0,
                       "setpoints": 0, "setpoints_ignored": 0, "commands": 0, "landing_targets": 0, "tunnel": 0}
        self.by_type: dict[str, int] = {}
        self.armed = False
        self.mode = "idle"  # idle | guided | takeoff | hold | land
        self.failsafe: str | None = None
        self.events: list[dict] = []
        self._last_sp_t = -math.inf
        self._last_gcs_hb_t = -math.inf
        self._ground_z = vehicle.start_pose.z  # it rests on the floor at the start
        self._z_target = 0.0
        self._z_ramp = 0.0
        self._hold_z = 0.0
        self._settled_since: float | None = None
        self._next_fast = self._next_slow = self._next_hb = self._next_auto = 0.0
        self._gate_bytes = bytearray()  # the GAP8's UART bytes since the last tunnel messages
        self._gate_decoder = GateLinkDecoder(restart_after=5)
        vehicle.on_gap8_bytes(self._on_gate_bytes)
        self._camera = config.control.camera.camera_model()  # the flight side's calibration reads the corners
        self._f = self._camera.intrinsics.fx
        self._gate_w, self._gate_h = config.control.ibvs.gate_opening_m
        self._closed = False
        # set by the simulation while a link_stop fault names this link: it neither answers nor listens
        self.silenced = False

    @property
    def client_connection(self) -> str:
        return f"udpout:{self.host}:{self.port}"

    # ------------------------------------------------------------------ I/O
    def _on_gate_bytes(self, data: bytes) -> None:
        buf = self._gate_bytes
        buf.extend(data)
        if len(buf) > 65536:  # nobody drains it (no peer): keep the newest
            del buf[:-4096]

    def sockets(self) -> list[socket.socket]:
        return [] if self._closed else [self.sock]

    def _silenced(self) -> bool:
        if self.silenced:  # a link_stop fault (sitl.faults) is on
            return True
        s = self.cfg.silence_after_s
        return s is not None and self.vehicle.t >= s

    def _refuse_unsigned(self, _mav, msg_id: int) -> bool:
        cls = mavlink2.mavlink_map.get(msg_id)
        name = cls.msgname if cls is not None else str(msg_id)
        self.rejected[name] = self.rejected.get(name, 0) + 1
        return False

    def _send_raw(self, buf: bytes) -> None:
        self.counts["tx_messages"] += 1
        now = self.vehicle.t
        dests = [a for a, t in self.peers.items() if now - t < PEER_TIMEOUT_S] + self.outputs
        for addr in dests:
            try:
                self.sock.sendto(buf, addr)
            except OSError:
                pass
        self._log(buf)

    def _log(self, buf: bytes) -> None:
        if self._tlog is not None:
            self._tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + buf)

    def _count_malformed(self) -> None:
        self.counts["malformed"] += 1

    def poll(self) -> None:
        """Handle what has arrived, fly the vehicle's own modes, send what is due. Never raises."""
        if self._closed:
            return
        for data, addr in datagrams(self.sock, 4096, self._count_malformed):
            self.counts["rx_datagrams"] += 1
            if self._silenced():
                self.counts["silenced"] += 1
                continue
            self.peers[addr] = self.vehicle.t
            msgs = self._parse_datagram(data)
            for m in msgs:
                try:
                    self._handle(m)
                except Exception:  # a bad field must never take the vehicle down
                    self.counts["malformed"] += 1
        try:
            self._autopilot()  # the vehicle flies its own modes (and failsafes) even when its radio is silent
            if not self._silenced():
                self._telemetry()
        except Exception as err:  # pragma: no cover - defensive
            self.counts[f"error_{type(err).__name__}"] = self.counts.get(f"error_{type(err).__name__}", 0) + 1

    # ------------------------------------------------------------------ incoming
    def _parse_datagram(self, data: bytes) -> list:
        """One datagram holds whole packets: parse it alone, so a truncated one cannot eat the next peer's."""
        mav = self.mav
        mav.buf, mav.buf_index = bytearray(), 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:  # robust parsing returns BAD_DATA; anything else is malformed too
            self.counts["malformed"] += 1
            return []
        if mav.buf_len() > 0:  # a packet cut short
            self.counts["malformed"] += 1
        return msgs

    def _handle(self, m) -> None:
        kind = m.get_type()
        if kind == "BAD_DATA":
            if "signature" not in str(getattr(m, "reason", "")):
                self.counts["malformed"] += 1
            return
        self.counts["rx_messages"] += 1
        self.by_type[kind] = self.by_type.get(kind, 0) + 1
        self._log(bytes(m.get_msgbuf()))
        mine = (self.cfg.system_id, 0)
        if kind == "HEARTBEAT":
            if m.get_srcSystem() != self.cfg.system_id:
                self._last_gcs_hb_t = self.vehicle.t
        elif kind == "COMMAND_LONG":
            if m.target_system in mine:
                self._command(m)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if m.target_system in mine:
                self._set_target(m)

    def _ack(self, command: int, result: int) -> None:
        self.mav.command_ack_send(command, result)

    def _text(self, text: str, severity: int = mavlink2.MAV_SEVERITY_INFO) -> None:
        self.events.append({"t": round(self.vehicle.t, 3), "text": text})
        self.mav.statustext_send(severity, text.encode()[:50])

    def _flying(self) -> bool:
        return self.vehicle.thrust > 0.0 and self.vehicle.estimate().position[2] > self._ground_z + 0.05

    def _command(self, m) -> None:
        self.counts["commands"] += 1
        M = mavlink2
        cmd = m.command
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if m.param1 >= 0.5:
                if not self.armed:
                    self.armed, self.mode, self.failsafe = True, "guided", None
                    self._last_sp_t = self.vehicle.t
                    self._text("armed")
                return self._ack(cmd, M.MAV_RESULT_ACCEPTED)
            if self._flying() and int(m.param2) != 21196:
                return self._ack(cmd, M.MAV_RESULT_DENIED)  # in the air: only a forced disarm
            self._disarm("disarm command")
            return self._ack(cmd, M.MAV_RESULT_ACCEPTED)
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            if not self.armed or self.mode == "land":
                return self._ack(cmd, M.MAV_RESULT_DENIED)
            alt = m.param7 if math.isfinite(m.param7) and m.param7 > 0 else 1.0
            self._z_target = self._ground_z + float(alt)
            self._z_ramp = self.vehicle.estimate().position[2]
            self.mode = "takeoff"
            self._last_sp_t = self.vehicle.t
            self._text(f"takeoff to {alt:.2f} m")
            return self._ack(cmd, M.MAV_RESULT_ACCEPTED)
        if cmd == M.MAV_CMD_NAV_LAND:
            if not self.armed:
                return self._ack(cmd, M.MAV_RESULT_DENIED)
            self.mode = "land"
            self._text("landing")
            return self._ack(cmd, M.MAV_RESULT_ACCEPTED)
        if cmd == M.MAV_CMD_DO_SET_MODE:
            return self._ack(cmd, M.MAV_RESULT_ACCEPTED)
        self._ack(cmd, M.MAV_RESULT_UNSUPPORTED)

    def _disarm(self, why: str) -> None:
        if self.armed:
            self._text(f"disarmed ({why})")
        self.armed, self.mode = False, "idle"
        self.vehicle.submit(StopSetpoint(self.vehicle.t))

    def _set_target(self, m) -> None:
        M = mavlink2
        veh = self.vehicle
        if not self.armed or self.mode == "land":
            self.counts["setpoints_ignored"] += 1
            return
        vals = (m.vx, m.vy, m.vz, m.z, m.yaw_rate)
        if not all(math.isfinite(v) for v in vals):
            self.counts["setpoints_ignored"] += 1
            return
        mask = m.type_mask
        use_z = not mask & 0x04
        use_vel = (mask & 0x38) != 0x38
        yr = -math.degrees(m.yaw_rate) if not mask & 0x800 else 0.0  # NED yaw rate is clockwise
        frame = m.coordinate_frame
        e = veh.estimate()
        yaw = e.attitude[2]
        c, s = math.cos(yaw), math.sin(yaw)
        fx, fy, fup = m.vx, -m.vy, -m.vz  # FRD/NED -> FLU/our world
        if frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED, M.MAV_FRAME_BODY_FRD):
            bx, by = fx, fy
            wx, wy = c * fx - s * fy, s * fx + c * fy
        elif frame in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_FRD):
            wx, wy = fx, fy
            bx, by = c * fx + s * fy, -s * fx + c * fy
        else:
            self.counts["setpoints_ignored"] += 1
            return
        t = veh.t
        if use_z and frame in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_FRD):
            sp = HoverSetpoint(bx, by, yr, -m.z, t)
        elif use_vel and not use_z:
            sp = VelocityWorldSetpoint(wx, wy, fup, yr, t)
        else:
            self.counts["setpoints_ignored"] += 1
            return
        veh.submit(sp)
        self.counts["setpoints"] += 1
        self._last_sp_t = t
        self.mode = "guided"
        self.mav.position_target_local_ned_send(int(t * 1000), frame, mask, m.x, m.y, m.z, m.vx, m.vy, m.vz,
                                                0, 0, 0, 0, m.yaw_rate)

    # ------------------------------------------------------------------ the vehicle's own modes
    def _autopilot(self) -> None:
        veh = self.vehicle
        t = veh.t
        if t + 1e-9 < self._next_auto:
            return
        dt = 0.01
        self._next_auto = t + dt
        if not self.armed:
            return
        e = veh.estimate()
        z = e.position[2]
        gcs_alive = t - self._last_gcs_hb_t < self.cfg.offboard_timeout_s
        if self.mode == "guided" and t - self._last_sp_t > self.cfg.offboard_timeout_s:
            if not self._flying():
                pass  # armed on the ground with nobody commanding: stay idle
            elif gcs_alive:
                self.mode, self._hold_z = "hold", z
                self._text("setpoints stopped: holding", mavlink2.MAV_SEVERITY_WARNING)
            else:
                self.mode, self.failsafe = "land", "link lost"
                self._text("link lost: failsafe landing", mavlink2.MAV_SEVERITY_CRITICAL)
        if self.mode == "hold" and not gcs_alive and t - self._last_sp_t > self.cfg.offboard_timeout_s:
            self.mode, self.failsafe = "land", "link lost"
            self._text("link lost: failsafe landing", mavlink2.MAV_SEVERITY_CRITICAL)
        if self.mode == "takeoff":
            v = self.cfg.takeoff_speed_mps
            self._z_ramp = min(self._z_target, self._z_ramp + v * dt)
            if self._z_ramp >= self._z_target:
                self.mode, self._hold_z = "hold", self._z_target
            else:
                veh.submit(VelocityWorldSetpoint(0.0, 0.0, v + 2.0 * (self._z_ramp - z), 0.0, t))
        if self.mode == "hold":
            veh.submit(HoverSetpoint(0.0, 0.0, 0.0, self._hold_z, t))
        elif self.mode == "land":
            veh.submit(VelocityWorldSetpoint(0.0, 0.0, -self.cfg.land_speed_mps, 0.0, t))
            if z < self._ground_z + 0.03 and abs(e.velocity[2]) < 0.1:
                self._settled_since = self._settled_since if self._settled_since is not None else t
                if t - self._settled_since > 0.5:
                    self._settled_since = None
                    self._disarm("landed")
            else:
                self._settled_since = None

    # ------------------------------------------------------------------ outgoing
    def _telemetry(self) -> None:
        veh = self.vehicle
        t = veh.t
        M = mavlink2
        if not self.peers and not self.outputs:
            return
        ms = int(t * 1000) & 0xFFFFFFFF
        if t + 1e-9 >= self._next_hb:
            self._next_hb = t + 1.0
            base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
            if self.armed:
                base |= M.MAV_MODE_FLAG_SAFETY_ARMED
            status = M.MAV_STATE_CRITICAL if self.failsafe else (M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY)
            custom = ("idle", "guided", "takeoff", "hold", "land").index(self.mode)
            self.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_GENERIC, base, custom, status)
        if t + 1e-9 >= self._next_fast:
            self._next_fast = t + 1.0 / self.cfg.telemetry_rate_hz
            e = veh.estimate()
            roll, pitch, yaw = e.attitude
            p, q, r = veh.estimator.rates()
            self.mav.attitude_send(ms, roll, -pitch, -yaw, p, -q, -r)
            if e.valid:
                x, y, z = e.position
                vx, vy, vz = e.velocity
                self.mav.local_position_ned_send(ms, x, -y, -z, vx, -vy, -vz)
            rng = veh.last_range
            if rng is not None:
                max_cm = int(veh.tof_max_range_m * 100)
                cm = int(round(rng.range_m * 100)) if rng.valid and math.isfinite(rng.range_m) else max_cm + 1
                self.mav.distance_sensor_send(ms, 1, max_cm, max(0, min(65535, cm)),
                                              M.MAV_DISTANCE_SENSOR_LASER, 0, M.MAV_SENSOR_ROTATION_PITCH_270, 255)
            fl = veh.last_flow
            if fl is not None:
                rad_per_count = veh.flow_rad_per_count
                dist = rng.range_m if rng is not None and rng.valid else -1.0
                self.mav.optical_flow_rad_send(int(fl.timestamp * 1e6), 0, int(fl.dt * 1e6),
                                               fl.dpixel_x * rad_per_count, fl.dpixel_y * rad_per_count,
                                               0.0, 0.0, 0.0, 0, int(fl.squal) if fl.valid else 0, 0,
                                               float(dist) if math.isfinite(dist) else -1.0)
        if t + 1e-9 >= self._next_slow:
            self._next_slow = t + 1.0 / self.cfg.slow_rate_hz
            volt, rem = 4.2, 100
            bs = veh.battery()
            if bs is not None:
                volt, rem = bs.voltage, int(round(100 * bs.remaining))
            sensors = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                       | M.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW | M.MAV_SYS_STATUS_SENSOR_LASER_POSITION)
            self.mav.sys_status_send(sensors, sensors, sensors, 0, int(volt * 1000), -1, rem, 0, 0, 0, 0, 0, 0)
            cells = [int(volt * 1000)] + [65535] * 9
            self.mav.battery_status_send(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, cells,
                                         -1, -1, -1, rem)
        self._gate_out(t)

    def _gate_out(self, t: float) -> None:
        if not self._gate_bytes:
            return
        data = bytes(self._gate_bytes)
        self._gate_bytes.clear()
        for k in range(0, len(data), 128):
            chunk = data[k:k + 128]
            self.mav.tunnel_send(0, 0, GATE_TUNNEL_PAYLOAD_TYPE, len(chunk), list(chunk) + [0] * (128 - len(chunk)))
            self.counts["tunnel"] += 1
        for msg in self._gate_decoder.feed(data):
            if isinstance(msg, GateDetection) and any(msg.visible):
                self._landing_target(t, msg)

    def _landing_target(self, t: float, d: GateDetection) -> None:
        pts = [(u, v) for (u, v), vis in zip(d.corners_px, d.visible) if vis]
        us, vs = [p[0] for p in pts], [p[1] for p in pts]
        u, v = sum(us) / len(us), sum(vs) / len(vs)
        f = self._f
        size_x = 2 * math.atan((max(us) - min(us)) / (2 * f)) if len(pts) > 1 else 0.0
        size_y = 2 * math.atan((max(vs) - min(vs)) / (2 * f)) if len(pts) > 1 else 0.0
        dist = self._gate_w / (2 * math.tan(size_x / 2)) if size_x > 1e-3 and len(pts) == 4 else 0.0
        angle_x, angle_y = self._camera.pixel_angles(u, v)
        self.mav.landing_target_send(int(t * 1e6), 0, mavlink2.MAV_FRAME_BODY_FRD, angle_x, angle_y, dist, size_x, size_y)
        self.counts["landing_targets"] += 1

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
            "mode": self.mode,
            "failsafe": self.failsafe,
            "events": self.events[-50:],
            "tlog": self.cfg.tlog,
        }

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.sock.close()
            if self._tlog is not None:
                self._tlog.close()
                self._tlog = None
