"""backend: crazyflie -- the HAL over cflib (Crazyradio, USB, or the SITL's CRTP server over udp://).

* Setpoints: cflib's ``Commander`` -- hover (generic type 10: body vx, vy,
  yaw rate, absolute z), velocity-world (type 8), stop. The firmware's
  commander watchdog protects a silent link: level out after 0.5 s, motors
  off after 2 s.
* State: cflib log blocks at ``log_period_ms`` -- ``stateEstimate.*``
  (the firmware's legacy pitch sign converted to gatenav's), ``gyro.*``,
  ``acc.*`` (g -> m/s^2), ``range.zrange`` (mm), ``motion.*``, ``pm.*``,
  ``motor.*``, ``kalman.varP*``. Variables the firmware does not have are
  left out of the blocks.
* Parameters: ``crazyflie.params`` are set through cflib after connecting;
  ``kalman.resetEstimation`` is pulsed before flight (``reset_estimator``);
  a motor override uses the firmware's ``motorPowerSet`` parameters.
* Gate detections (``aideck``): ``uart``, the AI-deck UART through any pyserial
  URL (``aideck_uart_url``: a USB-UART adapter on the GAP8's UART, or the SITL's
  ``socket://``); or ``wifi``, CPX over TCP to the deck's ESP32
  (``aideck_wifi_address``) through cflib's CPX client, either the GAP8's own
  detections or its camera stream with the detector run here
  (``aideck_wifi_mode``; ``aideck_wifi.py``). Both give the mission the same
  byte stream of gate-protocol frames.
* The estimate is valid while log packets are fresh (``link_timeout_s``)
  and the Kalman position variances are below ``max_position_variance``;
  its timestamp is when its log packet arrived, so a stale estimate says
  how old it is, and ``invalid_reason`` says why it is invalid. A silent
  link posts ``link_lost`` (the mission then sees an invalid estimate and
  lands, and a landing it could not see end is reported as ``link lost``
  with the last height heard, not as landed); cflib's connection-lost
  callback posts ``link_lost`` too; the firmware's low-power state or ``pm.vbat`` under
  ``low_battery_v`` make ``battery.read().low`` true (the mission lands)
  and post ``battery_low``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from gatenav.hal.backends.config import CrazyflieConfig
from gatenav.hal.interfaces import Battery, Commander, FlowDeck, Hal, Imu, Motors, StateEstimator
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
from gatenav.hal.geometry import GRAVITY

from .assembly import EventBridge, HardwareParts, StaleWatch, WallClock, assemble_hardware_hal

if TYPE_CHECKING:
    from gatenav.config import GatenavConfig

PM_LOW_POWER, PM_SHUTDOWN = 3, 4
_NAN = float("nan")

# log blocks: (name, period multiplier, [(variable, fetch type)]); each <= 26 bytes
_BLOCKS = (
    ("gn_pos", 1, [(f"stateEstimate.{n}", "float") for n in ("x", "y", "z", "vx", "vy", "vz")]),
    ("gn_att", 1, [("stateEstimate.roll", "float"), ("stateEstimate.pitch", "float"), ("stateEstimate.yaw", "float"),
                   ("range.zrange", "uint16_t"), ("motion.deltaX", "int16_t"), ("motion.deltaY", "int16_t"),
                   ("motion.squal", "uint8_t"), ("pm.vbat", "float"), ("pm.state", "int8_t")]),
    ("gn_imu", 1, [(f"gyro.{n}", "float") for n in "xyz"] + [(f"acc.{n}", "float") for n in "xyz"]),
    ("gn_misc", 10, [("kalman.varPX", "float"), ("kalman.varPY", "float"), ("kalman.varPZ", "float"),
                     ("motor.m1", "uint16_t"), ("motor.m2", "uint16_t"), ("motor.m3", "uint16_t"),
                     ("motor.m4", "uint16_t"), ("pm.batteryLevel", "uint8_t")]),
)


@dataclass
class _State:
    """What the log blocks said last; written on cflib's thread, read on the flight code's."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    values: dict[str, float] = field(default_factory=dict)
    rx_t: dict[str, float] = field(default_factory=dict)  # block -> host time of its last packet
    packets: int = 0
    first_rx: float | None = None


class CrazyflieLink:
    """The cflib connection and everything read from it."""

    def __init__(self, cfg: CrazyflieConfig, clock: WallClock, events: EventBridge, aideck=None) -> None:
        import cflib.crtp
        from cflib.crazyflie import Crazyflie
        from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

        self.cfg = cfg
        self.clock = clock
        self.events = events
        self.aideck = aideck  # the AI-deck's link (its figures go into the report)
        self.state = _State()
        self.watch = StaleWatch(events, cfg.link_timeout_s, "log data from the Crazyflie")
        self.setpoints_sent = 0
        self.connection_lost = False
        self._battery_warned = False
        cflib.crtp.init_drivers()
        self.cf = Crazyflie(rw_cache=cfg.rw_cache)
        self.scf = SyncCrazyflie(cfg.uri, cf=self.cf)
        self._connect()
        self.cf.connection_lost.add_callback(self._on_connection_lost)
        self._configure()
        self._start_logs()

    # ------------------------------------------------------------------ connection
    def _connect(self) -> None:
        err: list[BaseException] = []

        def _open():
            try:
                self.scf.open_link()
                self.scf.wait_for_params()
            except BaseException as e:  # noqa: BLE001 - reported below
                err.append(e)

        th = threading.Thread(target=_open, name="gatenav-cflib-connect", daemon=True)
        th.start()
        th.join(self.cfg.connect_timeout_s)
        if th.is_alive() or err or not self.scf.is_link_open():
            why = str(err[0]) if err else f"no answer within {self.cfg.connect_timeout_s:.0f} s"
            try:
                self.cf.close_link()
            except Exception:  # noqa: BLE001
                pass
            raise ConnectionError(f"crazyflie: cannot connect to {self.cfg.uri}: {why}")

    def _on_connection_lost(self, uri: str, msg: str) -> None:
        self.connection_lost = True
        self.events.put("link_lost", f"cflib: connection to {uri} lost: {msg.splitlines()[0] if msg else ''}")

    def _has(self, name: str) -> bool:
        return self.cf.log.toc.get_element_by_complete_name(name) is not None

    def _configure(self) -> None:
        p = self.cf.param
        for name, value in self.cfg.params.items():
            p.set_value(name, str(value))
        if self.cfg.reset_estimator and self.cf.param.toc.get_element_by_complete_name("kalman.resetEstimation"):
            p.set_value("kalman.resetEstimation", "1")
            time.sleep(0.1)
            p.set_value("kalman.resetEstimation", "0")

    def _start_logs(self) -> None:
        from cflib.crazyflie.log import LogConfig

        self.log_configs = []
        for name, mult, variables in _BLOCKS:
            present = [(v, t) for v, t in variables if self._has(v)]
            if not present:
                continue
            lc = LogConfig(name=name, period_in_ms=self.cfg.log_period_ms * mult)
            for v, t in present:
                lc.add_variable(v, t)
            self.cf.log.add_config(lc)
            lc.data_received_cb.add_callback(self._on_log)
            lc.start()
            self.log_configs.append(lc)
        if not self.log_configs or not self._has("stateEstimate.z"):
            raise ConnectionError(f"crazyflie: {self.cfg.uri} has no stateEstimate log variables")

    def _on_log(self, _timestamp: int, data: dict, logconf) -> None:
        now = self.clock.now()
        st = self.state
        with st.lock:
            st.values.update(data)
            st.rx_t[logconf.name] = now
            st.packets += 1
            if st.first_rx is None:
                st.first_rx = now

    # ------------------------------------------------------------------ reading
    def snapshot(self) -> tuple[dict[str, float], dict[str, float]]:
        st = self.state
        with st.lock:
            return dict(st.values), dict(st.rx_t)

    def check(self) -> bool:
        """Checks the link (posting link_lost / link_restored); True while log data keeps coming."""
        last = self.last_heard()
        if last is None:
            return False
        return self.watch.check(self.clock.now() - last) and not self.connection_lost

    def last_heard(self) -> float | None:
        """HAL-clock time of the last log packet (None before the first)."""
        st = self.state
        with st.lock:
            return max(st.rx_t.values()) if st.rx_t else None

    def check_battery(self, low: bool, vbat: float) -> None:
        if low and not self._battery_warned:
            self._battery_warned = True
            self.events.put("battery_low", f"vbat {vbat:.2f} V")

    # ------------------------------------------------------------------ lifetime
    def report(self) -> dict[str, Any]:
        v, rx = self.snapshot()
        return {
            "backend": "crazyflie",
            "uri": self.cfg.uri,
            "log_packets": self.state.packets,
            "log_blocks": [lc.name for lc in self.log_configs],
            "setpoints_sent": self.setpoints_sent,
            "link_losses": self.watch.losses,
            "connection_lost": self.connection_lost,
            # what was last heard, for a flight that ended with the link gone
            "last_heard_s": None if rx.get("gn_pos") is None else round(rx["gn_pos"], 3),
            "last_z_m": None if v.get("stateEstimate.z") is None else round(v["stateEstimate.z"], 3),
            "events": dict(self.events.posted),
            "vbat": v.get("pm.vbat"),
            **({"aideck_wifi": self.aideck.stats()} if hasattr(self.aideck, "stats") else {}),
        }

    def close(self) -> None:
        try:
            if self.scf.is_link_open():
                self.cf.commander.send_stop_setpoint()
                for lc in self.log_configs:
                    try:
                        lc.stop()
                    except Exception:  # noqa: BLE001
                        pass
                time.sleep(0.05)
        finally:
            try:
                self.scf.close_link()
            except Exception:  # noqa: BLE001
                logging.getLogger(__name__).debug("close_link failed", exc_info=True)


class CfCommander(Commander):
    def __init__(self, link: CrazyflieLink) -> None:
        self.link = link
        self.cmd = link.cf.commander

    def send_hover(self, sp: HoverSetpoint) -> None:
        self.cmd.send_hover_setpoint(sp.vx, sp.vy, sp.yaw_rate_dps, sp.z)
        self.link.setpoints_sent += 1

    def send_velocity_world(self, sp: VelocityWorldSetpoint) -> None:
        self.cmd.send_velocity_world_setpoint(sp.vx, sp.vy, sp.vz, sp.yaw_rate_dps)
        self.link.setpoints_sent += 1

    def send_stop(self) -> None:
        self.cmd.send_stop_setpoint()
        self.link.setpoints_sent += 1


class CfEstimator(StateEstimator):
    def __init__(self, link: CrazyflieLink, on_read) -> None:
        self.link = link
        self.on_read = on_read
        self._converged = False

    def read(self) -> StateEstimate:
        fresh = self.link.check()
        self.on_read()
        v, _rx = self.link.snapshot()
        g = v.get
        pos = (g("stateEstimate.x", _NAN), g("stateEstimate.y", _NAN), g("stateEstimate.z", _NAN))
        vel = (g("stateEstimate.vx", _NAN), g("stateEstimate.vy", _NAN), g("stateEstimate.vz", _NAN))
        # firmware: degrees, legacy pitch positive nose-up; gatenav: radians, positive pitch nose-down
        att = (math.radians(g("stateEstimate.roll", 0.0)), -math.radians(g("stateEstimate.pitch", 0.0)),
               math.radians(g("stateEstimate.yaw", 0.0)))
        zr = g("range.zrange")
        height = zr / 1000.0 if zr is not None and 0 < zr < 5000 else _NAN
        if not self._converged:  # once, before flight: with flow alone the position variance grows in the air
            variances = [g(f"kalman.varP{a}") for a in "XYZ"]
            self._converged = "gn_misc" in _rx and all(
                x is None or (math.isfinite(x) and x < self.link.cfg.max_position_variance) for x in variances)
        finite = all(math.isfinite(c) for c in pos)
        valid = fresh and self._converged and finite
        now = self.link.clock.now()
        why = ""
        if not fresh:
            heard = self.link.last_heard()
            why = ("link lost: cflib lost the connection" if self.link.connection_lost else
                   "link lost: no log data yet" if heard is None else
                   f"link lost: no log data for {now - heard:.2f} s")
        elif not self._converged:
            why = "Kalman position variance not yet below crazyflie.max_position_variance"
        elif not finite:
            why = "position not finite"
        # the time the values were measured (their packet's arrival): a stale estimate says how stale
        t = _rx.get("gn_pos", now)
        return StateEstimate(t, pos, vel, att, height, valid, invalid_reason=why)


class CfImu(Imu):
    def __init__(self, link: CrazyflieLink) -> None:
        self.link = link

    def read(self) -> ImuSample | None:
        v, rx = self.link.snapshot()
        if "gn_imu" not in rx:
            return None
        gyro = tuple(math.radians(v[f"gyro.{a}"]) for a in "xyz")
        acc = tuple(v[f"acc.{a}"] * GRAVITY for a in "xyz")
        return ImuSample(rx["gn_imu"], gyro, acc)  # type: ignore[arg-type]


class CfFlowDeck(FlowDeck):
    def __init__(self, link: CrazyflieLink) -> None:
        self.link = link

    def read(self) -> FlowDeckSample:
        v, rx = self.link.snapshot()
        t = rx.get("gn_att")
        if t is None:
            return FlowDeckSample(None, None)
        rng = flow = None
        zr = v.get("range.zrange")
        if zr is not None:
            ok = 0 < zr < 5000  # zranger2.c: readings of 5 m and more are rejected
            rng = RangeSample(t, zr / 1000.0 if ok else _NAN, ok)
        if "motion.deltaX" in v:
            squal = int(v.get("motion.squal", 0))
            flow = FlowSample(t, self.link.cfg.log_period_ms / 1000.0, float(v["motion.deltaX"]),
                              float(v["motion.deltaY"]), squal, squal > 0)
        return FlowDeckSample(rng, flow)


class CfMotors(Motors):
    def __init__(self, link: CrazyflieLink) -> None:
        self.link = link

    def read(self) -> MotorCommand:
        v, rx = self.link.snapshot()
        pwm = tuple(int(v.get(f"motor.m{i}", 0)) for i in range(1, 5))
        return MotorCommand(rx.get("gn_misc", 0.0), pwm)  # type: ignore[arg-type]

    def set_override(self, pwm: tuple[int, int, int, int] | None) -> None:
        p = self.link.cf.param
        if pwm is None:
            p.set_value("motorPowerSet.enable", "0")
            return
        if len(pwm) != 4 or any(not 0 <= int(x) <= 65535 for x in pwm):
            raise ValueError(f"motor override must be four PWMs in 0..65535, got {pwm!r}")
        for i, x in enumerate(pwm, start=1):
            p.set_value(f"motorPowerSet.m{i}", str(int(x)))
        p.set_value("motorPowerSet.enable", "1")


class CfBattery(Battery):
    def __init__(self, link: CrazyflieLink) -> None:
        self.link = link

    def read(self) -> BatteryState:
        v, rx = self.link.snapshot()
        vbat = float(v.get("pm.vbat", _NAN))
        state = int(v.get("pm.state", 0))
        level = v.get("pm.batteryLevel")
        remaining = float(level) / 100.0 if level is not None else _NAN
        low = state in (PM_LOW_POWER, PM_SHUTDOWN) or (math.isfinite(vbat) and 0 < vbat < self.link.cfg.low_battery_v)
        self.link.check_battery(low, vbat)
        return BatteryState(rx.get("gn_att", 0.0), vbat, remaining, low)


def open_aideck_wifi(config: GatenavConfig, clock: WallClock):
    """``crazyflie.aideck: wifi``: the deck's CPX server, as the mode asks (module doc, ``aideck_wifi.py``)."""
    from gatenav.hal.config_base import ConfigError

    from .aideck_wifi import WifiDetections, WifiStream, open_cpx
    from .config import wifi_host_port

    cfg = config.crazyflie
    address = wifi_host_port(cfg.aideck_wifi_address)
    detector = None
    if cfg.aideck_wifi_mode == "stream":  # the weights first: a missing file fails before any connection
        from gatenav.perception.registry import build_detector

        try:
            detector = build_detector(cfg.aideck_wifi_detector, cfg.aideck_wifi_weights, cfg.aideck_wifi_precision)
        except ConfigError as err:
            raise ConfigError(f"crazyflie.aideck_wifi_detector: {err}") from None
    cpx, transport = open_cpx(address, cfg.connect_timeout_s, "crazyflie.aideck_wifi_address")
    if detector is None:
        return WifiDetections(cpx, transport, address)
    return WifiStream(cpx, transport, address, detector, clock.now,
                      config.control.camera.camera_model().intrinsics)


def build_crazyflie_hal(config: GatenavConfig) -> Hal:
    cfg = config.crazyflie
    wifi = cfg.aideck == "wifi"
    return assemble_hardware_hal(
        "crazyflie",
        uart_url=None if wifi else cfg.aideck_uart_url,
        uart_baud=cfg.aideck_uart_baud,
        open_aideck=(lambda clock: open_aideck_wifi(config, clock)) if wifi else None,
        open_link=lambda clock, events, uart: CrazyflieLink(cfg, clock, events, aideck=uart),
        parts=lambda link, on_read: HardwareParts(
            commander=CfCommander(link),
            estimator=CfEstimator(link, on_read),
            imu=CfImu(link),
            flow_deck=CfFlowDeck(link),
            motors=CfMotors(link),
            battery=CfBattery(link),
        ),
    )
