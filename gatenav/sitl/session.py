"""One simulated vehicle and everything it is wired to: the simulation, the AI-deck UART, the link servers.

``SitlSession(config)`` builds them in order and tears them down in reverse (also when a step
fails half-way), and reports the figures only the simulator knows (collisions, the judge, the
camera, the GAP8, the servers' counters). The HAL adapter (``gatenav.hal.backends.sitl``) and
``python -m gatenav.sitl.serve`` both stand on it. The link servers see the simulation only
through :class:`VehicleView`, the ``SimulatedVehicle`` interface of ``gatenav.sitl.links.vehicle``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from gatenav.hal.aideck.bytepipe import pipe_pair
from gatenav.hal.aideck.serial_link import PtyPair, TcpFanout, open_stream
from gatenav.hal.config_base import ConfigError

from .config import UartConfig
from .simulator import Simulation
from .vehicle_view import VehicleView

if TYPE_CHECKING:
    from gatenav.config import GatenavConfig


class SitlSession:
    """The simulation, both ends of its AI-deck UART and its enabled link servers."""

    def __init__(self, config: "GatenavConfig") -> None:
        self.config = config
        self.uart = UartLink(config.sitl.uart)
        try:
            self.sim = Simulation(config, gap8_uart=self.uart.gap8_side)
        except BaseException:
            self.uart.close()
            raise
        try:
            _start_link_servers(config, self.sim)
        except BaseException as err:
            for srv in self.sim.link_servers:
                srv.close()
            self.sim.close()
            self.uart.close()
            if type(err) is ValueError:  # the servers' one-line "sitl.crtp: cannot bind ...": the user's to fix
                raise ConfigError(str(err)) from None
            raise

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
            # steps of the surface under the drone the ToF gate gave in to (estimator/base.py on_range)
            "estimator_surface_steps": int(getattr(sim.estimator, "updates", {}).get("surface_step", 0)),
        }
        if sim.sc.realtime:  # wall time let go by while the machine stalled (beyond the catch-up cap)
            rep["realtime_slip_s"] = round(sim.realtime_slip_s, 3)
        if sim.camera is not None:
            rep["camera"] = sim.camera.report()
        if sim.gap8 is not None:
            rep["gap8"] = sim.gap8.report()
        rep["judge"] = sim.judge.report()
        if sim.world_motion:  # the moving gates' paths, every 0.5 s, and how long the drone held each still
            rep["gate_motion"] = sim.world_motion.report()
            rep["gate_held_s"] = sim.world_motion.held_report()
        if sim.battery is not None:
            bs = sim.battery.read()
            rep["battery"] = {"voltage": round(bs.voltage, 3), "remaining": round(bs.remaining, 4), "low": bs.low}
        rep["uart"] = self.uart.describe()
        if sim.faults:  # what sitl.faults injected, and when
            rep["faults"] = sim.faults.report()
        for srv in sim.link_servers:
            rep[srv.name] = srv.report()
        return rep

    def close(self) -> None:
        try:
            for srv in self.sim.link_servers:
                srv.close()
            self.sim.close()
        finally:
            self.uart.close()


class UartLink:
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
            try:
                server = TcpFanout(cfg.host, cfg.port)
            except ValueError as err:  # a port in use: one line naming the field (exit 2)
                raise ConfigError(f"sitl.uart: {err}") from None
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


def _start_link_servers(config: GatenavConfig, sim: Simulation) -> None:
    """Bind the wire-protocol servers the config enables, each over the vehicle's narrow view; the
    simulation's "links" device polls them every tick."""
    if config.sitl.crtp.enabled:
        from .links.crtp_server import CrtpServer

        sim.add_link_server(CrtpServer(VehicleView(sim), config.sitl.crtp))
    if config.sitl.mavlink.enabled:
        from .links.mavlink import MavlinkEndpoint

        sim.add_link_server(MavlinkEndpoint(VehicleView(sim), config.sitl.mavlink, config))
    if config.sitl.aideck_wifi.enabled:
        from .links.cpx_wifi import CpxWifiServer

        sim.add_link_server(CpxWifiServer(VehicleView(sim), config.sitl.aideck_wifi))
