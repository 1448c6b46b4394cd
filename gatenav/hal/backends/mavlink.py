"""backend: mavlink -- the HAL over pymavlink (PX4, ArduPilot, or the SITL's MAVLink endpoint).

* Setpoints: SET_POSITION_TARGET_LOCAL_NED. Hover setpoints go in the body
  frame (``mavlink.frame``: MAV_FRAME_BODY_NED 8 or BODY_FRD 12) with type
  mask 0x05C7 (velocities and yaw rate); their absolute height becomes a
  vertical speed on this side, ``vz = height_kp (z* - z)`` clamped to
  ``max_vz_mps``. Velocity-world setpoints go in MAV_FRAME_LOCAL_NED. Stop
  is a forced disarm (MAV_CMD_COMPONENT_ARM_DISARM, 21196), as a Crazyflie's
  stop setpoint cuts the motors.
* Arming (``auto_arm``: before the first setpoint), take-off and landing:
  MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_LAND
  (:meth:`MavCommander.arm`, ``takeoff``, ``land``).
* State: LOCAL_POSITION_NED and ATTITUDE (NED/FRD converted to gatenav's
  z-up world and FLU body), DISTANCE_SENSOR, OPTICAL_FLOW_RAD, SYS_STATUS /
  BATTERY_STATUS.
* Heartbeats both ways (``heartbeat_rate_hz``, 1 Hz as MAVProxy and QGC). No
  vehicle heartbeat for ``heartbeat_timeout_s``: a ``link_lost`` event and an
  invalid estimate, so the mission lands. The vehicle's own failsafes (PX4's,
  and the SITL endpoint's alike) act if our side falls silent: setpoints
  stopped in OFFBOARD for COM_OF_LOSS_T (1 s) -> COM_OBL_RC_ACT; nothing at
  all from us for COM_DL_LOSS_T (10 s) -> NAV_DLL_ACT. A 1 Hz heartbeat is far
  inside the second; the setpoint stream must not pause longer than the first.
* Arming is asked again while the vehicle answers TEMPORARILY_REJECTED (its
  estimator still initialising, as PX4's preflight checks answer).
* Optional MAVLink 2 signing (``signing_key_file``): outgoing signed,
  unsigned incoming refused.
* Gate detections: ``aideck_uart_url`` as a pyserial URL, or ``tunnel`` for
  the raw AI-deck UART bytes in TUNNEL messages from the vehicle.
"""

from __future__ import annotations

import math
import os
import threading
import time
from typing import TYPE_CHECKING, Any

from gatenav.hal.backends.config import MavlinkConfig
from gatenav.hal.config_base import ConfigError
from gatenav.hal.interfaces import Battery, ByteStream, Commander, FlowDeck, Hal, Imu, Motors, StateEstimator
from gatenav.hal.mavlink_signing import read_signing_key
from gatenav.hal.types import (
    BatteryState,
    FlowDeckSample,
    FlowSample,
    HoverSetpoint,
    ImuSample,
    MotorCommand,
    RangeSample,
    StateEstimate,
    VelocityWorldSetpoint,
)

from .assembly import EventBridge, HardwareParts, StaleWatch, WallClock, assemble_hardware_hal

if TYPE_CHECKING:
    from gatenav.config import GatenavConfig

GATE_TUNNEL_PAYLOAD_TYPE = 0x8C50  # the SITL endpoint's private TUNNEL payload type
MASK_VELOCITY_YAWRATE = 0x05C7
FORCE_DISARM = 21196
FLOW_RAD_PER_COUNT = 0.1 * 0.71674 / 35.0  # PMW3901 (mm_flow.c): 0.1 px per count, 42 deg over 35 px
_NAN = float("nan")


def _mavutil():
    """pymavlink's mavutil with the MAVLink 2 wire protocol (needed for signing)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    if getattr(mavutil.mavlink, "WIRE_PROTOCOL_VERSION", "1.0") != "2.0":  # imported before we set MAVLINK20
        mavutil.set_dialect(getattr(mavutil, "current_dialect", "ardupilotmega"))
    return mavutil


class TunnelStream(ByteStream):
    """The AI-deck UART bytes the vehicle forwards in TUNNEL messages, as a ByteStream."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._lock = threading.Lock()

    def feed(self, data: bytes) -> None:
        with self._lock:
            self._buf.extend(data)
            if len(self._buf) > 1 << 20:
                del self._buf[: len(self._buf) - (1 << 16)]

    def write(self, data: bytes) -> int:
        return len(data)  # nothing goes back to the GAP8 over this path

    def read(self, max_bytes: int = 4096) -> bytes:
        with self._lock:
            out = bytes(self._buf[:max_bytes])
            del self._buf[:max_bytes]
        return out

    @property
    def in_waiting(self) -> int:
        with self._lock:
            return len(self._buf)


class MavlinkLink:
    """The pymavlink connection, a reader thread, and what it heard last."""

    def __init__(self, cfg: MavlinkConfig, clock: WallClock, events: EventBridge, tunnel: TunnelStream | None) -> None:
        self.mavutil = _mavutil()
        self.cfg = cfg
        self.clock = clock
        self.events = events
        self.tunnel = tunnel
        self.lock = threading.Lock()  # pymavlink connections are not thread-safe: one writer at a time
        self.msgs: dict[str, Any] = {}
        self.rx_t: dict[str, float] = {}
        self.acks: dict[int, int] = {}
        self.counts = {"rx": 0, "tx_setpoints": 0, "tx_heartbeats": 0, "commands": 0, "statustext": 0}
        self.texts: list[str] = []
        self.watch = StaleWatch(events, cfg.heartbeat_timeout_s, "heartbeat from the vehicle")
        key = None
        if cfg.signing_key_file:  # read before connecting: a bad key file leaves nothing open
            try:
                key = read_signing_key(cfg.signing_key_file)
            except (OSError, ValueError) as err:
                raise ConfigError(f"mavlink.signing_key_file: {err}") from None
        try:
            self.conn = self.mavutil.mavlink_connection(cfg.connection, baud=cfg.baud, source_system=cfg.source_system,
                                                        source_component=cfg.source_component)
        except Exception as err:  # noqa: BLE001 - pymavlink raises many kinds
            raise ConnectionError(f"mavlink: cannot open {cfg.connection!r}: {err}") from None
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)
        self.M = self.conn.mav
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="gatenav-mavlink-rx", daemon=True)
        self._thread.start()
        self._wait_heartbeat()

    # ------------------------------------------------------------------ threads
    def send(self, fn: str, *args) -> None:
        with self.lock:
            getattr(self.conn.mav, fn)(*args)

    def _heartbeat(self) -> None:
        mv = self.mavutil.mavlink
        self.send("heartbeat_send", mv.MAV_TYPE_GCS, mv.MAV_AUTOPILOT_INVALID, 0, 0, mv.MAV_STATE_ACTIVE)
        self.counts["tx_heartbeats"] += 1

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0 / self.cfg.heartbeat_rate_hz
                try:
                    self._heartbeat()
                except Exception:  # noqa: BLE001 - a dead serial port: the watch reports the silence
                    pass
            try:
                m = self.conn.recv_match(blocking=True, timeout=0.05)
            except Exception:  # noqa: BLE001
                m = None
                time.sleep(0.01)
            if m is None:
                continue
            self._on_message(m)

    def _on_message(self, m) -> None:
        kind = m.get_type()
        if kind == "BAD_DATA":
            return
        if m.get_srcSystem() != self.cfg.target_system:
            return
        now = self.clock.now()
        self.counts["rx"] += 1
        if kind == "TUNNEL":
            if self.tunnel is not None and m.payload_type == GATE_TUNNEL_PAYLOAD_TYPE:
                self.tunnel.feed(bytes(m.payload[: m.payload_length]))
            return
        if kind == "COMMAND_ACK":
            self.acks[m.command] = m.result
        elif kind == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else bytes(m.text).decode(errors="replace")
            self.texts.append(text)
            self.counts["statustext"] += 1
            self.events.put("vehicle_text", text.rstrip("\0"))
        elif kind == "HEARTBEAT" and m.get_srcComponent() != self.cfg.target_component:
            return  # a camera or gimbal on the same vehicle
        self.msgs[kind] = m
        self.rx_t[kind] = now

    def _wait_heartbeat(self) -> None:
        deadline = time.monotonic() + self.cfg.connect_timeout_s
        while "HEARTBEAT" not in self.rx_t:
            if time.monotonic() > deadline:
                self.close()
                raise ConnectionError(f"mavlink: no heartbeat from system {self.cfg.target_system} on "
                                      f"{self.cfg.connection} within {self.cfg.connect_timeout_s:.0f} s")
            time.sleep(0.02)

    # ------------------------------------------------------------------ state
    def age(self, kind: str) -> float:
        t = self.rx_t.get(kind)
        return math.inf if t is None else self.clock.now() - t

    def check(self) -> bool:
        """Checks the heartbeat (posting link_lost / link_restored); True while it keeps coming."""
        return self.watch.check(self.age("HEARTBEAT"))

    @property
    def armed(self) -> bool:
        hb = self.msgs.get("HEARTBEAT")
        return bool(hb is not None and hb.base_mode & self.mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def command(self, command: int, *params: float, wait_s: float = 0.0) -> int | None:
        """COMMAND_LONG to the vehicle; with wait_s, wait that long for its COMMAND_ACK result."""
        p = list(params) + [0.0] * (7 - len(params))
        self.acks.pop(command, None)
        self.send("command_long_send", self.cfg.target_system, self.cfg.target_component, command, 0, *p)
        self.counts["commands"] += 1
        deadline = time.monotonic() + wait_s
        while wait_s > 0 and time.monotonic() < deadline:
            if command in self.acks:
                return self.acks[command]
            time.sleep(0.005)
        return self.acks.get(command)

    def report(self) -> dict[str, Any]:
        sig = self.conn.mav.signing
        return {
            "backend": "mavlink",
            "connection": self.cfg.connection,
            **self.counts,
            "link_losses": self.watch.losses,
            "events": dict(self.events.posted),
            "signing": sig.secret_key is not None,
            "good_signatures": sig.goodsig_count,
            "vehicle_texts": self.texts[-20:],
            "armed": self.armed,
        }

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(1.0)
        try:
            self.conn.close()
        except Exception:  # noqa: BLE001
            pass


class MavCommander(Commander):
    def __init__(self, link: MavlinkLink) -> None:
        self.link = link
        mv = link.mavutil.mavlink
        self.mv = mv
        self.body_frame = mv.MAV_FRAME_BODY_FRD if link.cfg.frame == "body_frd" else mv.MAV_FRAME_BODY_NED
        self._last_arm_try = -math.inf
        self._last_stop = -math.inf

    # the usual commands ----------------------------------------------------
    def arm(self, wait_s: float = 2.0) -> bool:
        """Arm; a vehicle still initialising (MAV_RESULT_TEMPORARILY_REJECTED: its estimator is not ready, as
        PX4's preflight checks answer) is asked again until ``wait_s`` is spent."""
        deadline = time.monotonic() + wait_s
        while True:
            left = max(0.05, deadline - time.monotonic())
            r = self.link.command(self.mv.MAV_CMD_COMPONENT_ARM_DISARM, 1, wait_s=left)
            if r != self.mv.MAV_RESULT_TEMPORARILY_REJECTED or time.monotonic() + 0.2 > deadline:
                return r == self.mv.MAV_RESULT_ACCEPTED
            time.sleep(0.2)

    def disarm(self, force: bool = False, wait_s: float = 0.0) -> int | None:
        return self.link.command(self.mv.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_DISARM if force else 0, wait_s=wait_s)

    def takeoff(self, altitude_m: float, wait_s: float = 2.0) -> bool:
        r = self.link.command(self.mv.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, _NAN, _NAN, _NAN, altitude_m, wait_s=wait_s)
        return r == self.mv.MAV_RESULT_ACCEPTED

    def land(self, wait_s: float = 2.0) -> bool:
        r = self.link.command(self.mv.MAV_CMD_NAV_LAND, 0, 0, 0, _NAN, _NAN, _NAN, 0, wait_s=wait_s)
        return r == self.mv.MAV_RESULT_ACCEPTED

    # setpoints ----------------------------------------------------------------
    def _ensure_armed(self) -> None:
        if not self.link.cfg.auto_arm or self._armed_by_us():
            return
        now = time.monotonic()
        if now - self._last_arm_try > 1.0:
            self._last_arm_try = now
            self._armed = self.arm(wait_s=2.0)

    def _armed_by_us(self) -> bool:
        return getattr(self, "_armed", False) or self.link.armed

    def _target(self, frame: int, vx: float, vy: float, vz: float, yaw_rate_dps: float) -> None:
        """vx, vy, vz in gatenav's axes (FLU body / z-up world); sent in MAVLink's FRD/NED."""
        self._ensure_armed()
        ms = int(self.link.clock.now() * 1000) & 0xFFFFFFFF
        self.link.send("set_position_target_local_ned_send", ms, self.link.cfg.target_system,
                       self.link.cfg.target_component, frame, MASK_VELOCITY_YAWRATE, 0, 0, 0,
                       vx, -vy, -vz, 0, 0, 0, 0, -math.radians(yaw_rate_dps))
        self.link.counts["tx_setpoints"] += 1

    def send_hover(self, sp: HoverSetpoint) -> None:
        lp = self.link.msgs.get("LOCAL_POSITION_NED")
        z = -lp.z if lp is not None else sp.z
        cfg = self.link.cfg
        vz = max(-cfg.max_vz_mps, min(cfg.max_vz_mps, cfg.height_kp * (sp.z - z)))
        self._target(self.body_frame, sp.vx, sp.vy, vz, sp.yaw_rate_dps)

    def send_velocity_world(self, sp: VelocityWorldSetpoint) -> None:
        self._target(self.mv.MAV_FRAME_LOCAL_NED, sp.vx, sp.vy, sp.vz, sp.yaw_rate_dps)

    def send_stop(self) -> None:
        now = time.monotonic()
        if now - self._last_stop > 0.2:  # the mission may send stop every tick
            self._last_stop = now
            self.disarm(force=True)
            self._armed = False


class MavEstimator(StateEstimator):
    def __init__(self, link: MavlinkLink, on_read) -> None:
        self.link = link
        self.on_read = on_read

    def read(self) -> StateEstimate:
        alive = self.link.check()
        self.on_read()
        lp = self.link.msgs.get("LOCAL_POSITION_NED")
        att = self.link.msgs.get("ATTITUDE")
        ds = self.link.msgs.get("DISTANCE_SENSOR")
        now = self.link.clock.now()
        if lp is None:
            return StateEstimate(now, (_NAN,) * 3, (_NAN,) * 3, (0.0, 0.0, 0.0), _NAN, False)
        pos = (lp.x, -lp.y, -lp.z)
        vel = (lp.vx, -lp.vy, -lp.vz)
        rpy = (att.roll, -att.pitch, -att.yaw) if att is not None else (0.0, 0.0, 0.0)
        height = ds.current_distance / 100.0 if ds is not None and ds.min_distance <= ds.current_distance <= ds.max_distance else _NAN
        age = self.link.age("LOCAL_POSITION_NED")
        valid = alive and age < self.link.cfg.telemetry_timeout_s
        why = ""
        if not alive:
            why = f"link lost: no vehicle heartbeat for {self.link.age('HEARTBEAT'):.2f} s"
        elif not valid:
            why = f"link lost: no LOCAL_POSITION_NED for {age:.2f} s"
        # the time the values were measured (their message's arrival): a stale estimate says how stale, and
        # a landing flown on it ends as "link lost", not "landed" (mission/phases.py), as on the crazyflie side
        t = self.link.rx_t.get("LOCAL_POSITION_NED", now)
        return StateEstimate(t, pos, vel, rpy, height, valid, invalid_reason=why)


class MavImu(Imu):
    def __init__(self, link: MavlinkLink) -> None:
        self.link = link

    def read(self) -> ImuSample | None:
        att = self.link.msgs.get("ATTITUDE")
        imu = self.link.msgs.get("SCALED_IMU") or self.link.msgs.get("HIGHRES_IMU")
        if att is None:
            return None
        acc = (0.0, 0.0, 9.81)
        if imu is not None and imu.get_type() == "HIGHRES_IMU":
            acc = (imu.xacc, -imu.yacc, -imu.zacc)
        elif imu is not None:
            acc = (imu.xacc * 9.81e-3, -imu.yacc * 9.81e-3, -imu.zacc * 9.81e-3)  # mG
        return ImuSample(self.link.rx_t["ATTITUDE"], (att.rollspeed, -att.pitchspeed, -att.yawspeed), acc)


class MavFlowDeck(FlowDeck):
    def __init__(self, link: MavlinkLink) -> None:
        self.link = link

    def read(self) -> FlowDeckSample:
        ds = self.link.msgs.get("DISTANCE_SENSOR")
        of = self.link.msgs.get("OPTICAL_FLOW_RAD")
        rng = flow = None
        if ds is not None:
            ok = ds.min_distance <= ds.current_distance <= ds.max_distance
            rng = RangeSample(self.link.rx_t["DISTANCE_SENSOR"], ds.current_distance / 100.0 if ok else _NAN, ok)
        if of is not None:
            flow = FlowSample(self.link.rx_t["OPTICAL_FLOW_RAD"], of.integration_time_us * 1e-6,
                              of.integrated_x / FLOW_RAD_PER_COUNT, of.integrated_y / FLOW_RAD_PER_COUNT,
                              int(of.quality), of.quality > 0)
        return FlowDeckSample(rng, flow)


class MavMotors(Motors):
    def __init__(self, link: MavlinkLink) -> None:
        self.link = link

    def read(self) -> MotorCommand:
        so = self.link.msgs.get("SERVO_OUTPUT_RAW")
        if so is None:
            return MotorCommand(self.link.clock.now(), (0, 0, 0, 0))
        # PWM microseconds (1000..2000) as the HAL's 16-bit ratio
        pwm = tuple(int(max(0, min(65535, (us - 1000) * 65.535))) for us in
                    (so.servo1_raw, so.servo2_raw, so.servo3_raw, so.servo4_raw))
        return MotorCommand(self.link.rx_t["SERVO_OUTPUT_RAW"], pwm)  # type: ignore[arg-type]

    def set_override(self, pwm: tuple[int, int, int, int] | None) -> None:
        raise NotImplementedError("mavlink backend: motor overrides are not sent (use the autopilot's motor test)")


class MavBattery(Battery):
    def __init__(self, link: MavlinkLink, low_v: float = 3.3) -> None:
        self.link = link
        self.low_v = low_v
        self._warned = False

    def read(self) -> BatteryState:
        bs = self.link.msgs.get("BATTERY_STATUS")
        ss = self.link.msgs.get("SYS_STATUS")
        volt, rem, t = _NAN, _NAN, self.link.clock.now()
        if bs is not None and bs.voltages[0] != 65535:
            volt, t = bs.voltages[0] / 1000.0, self.link.rx_t["BATTERY_STATUS"]
            rem = bs.battery_remaining / 100.0 if bs.battery_remaining >= 0 else _NAN
        elif ss is not None:
            volt, t = ss.voltage_battery / 1000.0, self.link.rx_t["SYS_STATUS"]
            rem = ss.battery_remaining / 100.0 if ss.battery_remaining >= 0 else _NAN
        low = math.isfinite(volt) and 0 < volt < self.low_v
        if low and not self._warned:
            self._warned = True
            self.link.events.put("battery_low", f"{volt:.2f} V")
        return BatteryState(t, volt, rem, low)


def build_mavlink_hal(config: GatenavConfig) -> Hal:
    cfg = config.mavlink
    return assemble_hardware_hal(
        "mavlink",
        uart_url=cfg.aideck_uart_url,
        uart_baud=cfg.aideck_uart_baud,
        uart_sources={"tunnel": TunnelStream},  # the detections in the vehicle's TUNNEL messages
        open_link=lambda clock, events, uart: MavlinkLink(
            cfg, clock, events, uart if isinstance(uart, TunnelStream) else None),
        parts=lambda link, on_read: HardwareParts(
            commander=MavCommander(link),
            estimator=MavEstimator(link, on_read),
            imu=MavImu(link),
            flow_deck=MavFlowDeck(link),
            motors=MavMotors(link),
            battery=MavBattery(link),
        ),
    )
