"""The SITL behind the HAL: each HAL interface reads or drives the Simulation.

``build_sitl_hal(config)`` is what the registry calls for ``backend: sitl``.
The clock is the simulation's: ``hal.clock.sleep(dt)`` runs the physics,
sensors, estimator and firmware for ``dt`` of simulated time (lockstep).
"""

from __future__ import annotations

import time
from typing import Any

from gatenav.config import GatenavConfig, UartConfig
from gatenav.hal.bytepipe import pipe_pair
from gatenav.hal.serial_link import PtyPair, TcpFanout, open_stream
from gatenav.hal.interfaces import Battery, Camera, Clock, Commander, FlowDeck, Hal, Imu, Motors, StateEstimator, TruthSource
from gatenav.hal.types import (
    BatteryState,
    FlowDeckSample,
    Frame,
    HoverSetpoint,
    ImuSample,
    MotorCommand,
    StateEstimate,
    StopSetpoint,
    TruthState,
    VelocityWorldSetpoint,
)

from .simulator import Simulation


class SitlClock(Clock):
    def __init__(self, sim: Simulation) -> None:
        self._sim = sim

    def now(self) -> float:
        return self._sim.t

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self._sim.run_until(self._sim.t + seconds)


class SitlCommander(Commander):
    def __init__(self, sim: Simulation) -> None:
        self._sim = sim

    def send_hover(self, sp: HoverSetpoint) -> None:
        self._sim.commander.submit(sp, self._sim.t)

    def send_velocity_world(self, sp: VelocityWorldSetpoint) -> None:
        self._sim.commander.submit(sp, self._sim.t)

    def send_stop(self) -> None:
        self._sim.commander.submit(StopSetpoint(self._sim.t), self._sim.t)


class SitlEstimator(StateEstimator):
    def __init__(self, sim: Simulation) -> None:
        self._sim = sim

    def read(self) -> StateEstimate:
        return self._sim.estimate()


class SitlTruth(TruthSource):
    def __init__(self, sim: Simulation) -> None:
        self._sim = sim

    def read(self) -> TruthState:
        return self._sim.truth()

    def gate_corners(self, frame: Frame):
        """True (4, 2) corners and (4,) in-image mask of the gate the oracle would report in ``frame``
        (None when unknown): for drawing truth beside predictions, never for control."""
        if getattr(self._sim, "gap8", None) is None:
            return None
        return self._sim.true_corners(frame)


class SitlImu(Imu):
    def __init__(self, sim: Simulation) -> None:
        self._sim = sim

    def read(self) -> ImuSample | None:
        return self._sim.last_imu


class SitlFlowDeck(FlowDeck):
    def __init__(self, sim: Simulation) -> None:
        self._sim = sim

    def read(self) -> FlowDeckSample:
        return FlowDeckSample(self._sim.last_range, self._sim.last_flow)


class SitlMotors(Motors):
    def __init__(self, sim: Simulation) -> None:
        self._sim = sim

    def read(self) -> MotorCommand:
        return MotorCommand(self._sim.t, self._sim.pwm)

    def set_override(self, pwm: tuple[int, int, int, int] | None) -> None:
        if pwm is not None:
            if len(pwm) != 4 or any(not 0 <= int(v) <= 65535 for v in pwm):
                raise ValueError(f"motor override must be four PWMs in 0..65535, got {pwm!r}")
            pwm = tuple(int(v) for v in pwm)
        self._sim.motor_override = pwm


class SitlBattery(Battery):
    def __init__(self, sim: Simulation) -> None:
        self._sim = sim

    def read(self) -> BatteryState:
        return self._sim.battery.read()


class SitlCamera(Camera):
    def __init__(self, sim: Simulation) -> None:
        self._sim = sim
        self._last_seq = -1

    def read(self) -> Frame | None:
        f = self._sim.latest_frame()
        if f is None or f.seq == self._last_seq:
            return None
        self._last_seq = f.seq
        return f


class _SitlLifetime:
    """Closes the simulation and the UART transport, and reports their figures for the summary."""

    def __init__(self, sim: Simulation, link: "_UartLink") -> None:
        self.sim = sim
        self.link = link
        self.wall_start = time.perf_counter()

    def report(self) -> dict[str, Any]:
        sim = self.sim
        rep: dict[str, Any] = {
            "crashed": sim.crashed,
            "collisions": [
                {"t": round(e.timestamp, 3), "what": e.detail, "speed_mps": e.data.get("speed_mps")} for e in sim.collisions
            ],
            "world": sim.sc.world,
            "gates": [
                {"name": g.name, "centre": [round(float(v), 4) for v in g.centre],
                 "normal": [round(float(v), 4) for v in g.normal], "opening_m": list(g.opening), "bar_m": g.bar_m}
                for g in sim.world.gates
            ],
            "room": {"min": [float(v) for v in sim.world.room_min], "max": [float(v) for v in sim.world.room_max]},
            "estimator_dropped": dict(getattr(sim.estimator, "dropped", {}) or {}),
        }
        if sim.camera is not None:
            rep["camera"] = sim.camera.report()
        if sim.gap8 is not None:
            rep["gap8"] = sim.gap8.report()
        rep["judge"] = sim.judge.report()
        if sim.battery is not None:
            bs = sim.battery.read()
            rep["battery"] = {"voltage": round(bs.voltage, 3), "remaining": round(bs.remaining, 4), "low": bs.low}
        rep["uart"] = self.link.describe()
        for srv in self.sim.link_servers:  # issue 7: CRTP server / MAVLink endpoint figures
            rep[srv.name] = srv.report()
        return rep

    def close(self) -> None:
        try:
            for srv in self.sim.link_servers:  # issue 7
                srv.close()
            self.sim.close()
        finally:
            self.link.close()


class _UartLink:
    """The two ends of the simulated AI-deck UART, per ``sitl.uart.transport``."""

    def __init__(self, cfg: UartConfig) -> None:
        self.cfg = cfg
        self._closers: list[Any] = []
        self.url: str | None = None
        if cfg.transport == "pipe":
            self.flight_side, self.gap8_side = pipe_pair()
        elif cfg.transport == "pty":
            pty = PtyPair()
            self._closers.append(pty)
            self.gap8_side = pty.master
            self.flight_side = pty.open_slave(cfg.baud)
            self._closers.insert(0, self.flight_side)
            self.url = pty.slave_path
        else:  # socket
            server = TcpFanout(cfg.host, cfg.port)
            self._closers.append(server)
            self.gap8_side = server
            self.flight_side = open_stream(server.url, cfg.baud)
            self._closers.insert(0, self.flight_side)
            self.url = server.url

    def describe(self) -> dict[str, Any]:
        return {"transport": self.cfg.transport, "url": self.url, "baud": self.cfg.baud}

    def close(self) -> None:
        for c in self._closers:
            try:
                c.close()
            except OSError:
                pass
        self._closers = []


def build_sitl_hal(config: GatenavConfig) -> Hal:
    hal_ref: list[Hal] = []
    link = _UartLink(config.sitl.uart)
    try:
        sim = Simulation(
            config, on_event=lambda e: hal_ref[0].post_event(e) if hal_ref else None, gap8_uart=link.gap8_side
        )
    except BaseException:
        link.close()
        raise
    try:  # issue 7 hook: the simulated vehicle's CRTP server and MAVLink endpoint, when enabled
        _start_link_servers(config, sim)
    except BaseException:
        for srv in sim.link_servers:
            srv.close()
        sim.close()
        link.close()
        raise
    hal = Hal(
        backend="sitl",
        clock=SitlClock(sim),
        commander=SitlCommander(sim),
        estimator=SitlEstimator(sim),
        imu=SitlImu(sim),
        flow_deck=SitlFlowDeck(sim),
        motors=SitlMotors(sim),
        camera=SitlCamera(sim) if sim.camera is not None else None,
        aideck_uart=link.flight_side,
        truth=SitlTruth(sim),
        battery=SitlBattery(sim) if sim.battery is not None else None,
    )
    hal._closers.append(_SitlLifetime(sim, link))
    hal.sim = sim  # for tests and tools; flight code must not use it
    hal_ref.append(hal)
    return hal


def _start_link_servers(config: GatenavConfig, sim: Simulation) -> None:
    """Issue 7: bind the wire-protocol servers the config enables; the simulation polls them."""
    if config.sitl.crtp.enabled:
        from .crtp_server import CrtpServer

        sim.link_servers.append(CrtpServer(sim, config.sitl.crtp))
    if config.sitl.mavlink.enabled:
        from .mavlink_endpoint import MavlinkEndpoint

        sim.link_servers.append(MavlinkEndpoint(sim, config.sitl.mavlink, config))
