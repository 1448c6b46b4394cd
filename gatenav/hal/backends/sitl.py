"""The SITL behind the HAL: each HAL interface reads or drives the Simulation.

``build_sitl_hal(config)`` is what the registry calls for ``backend: sitl``.
The clock is the simulation's: ``hal.clock.sleep(dt)`` runs the physics,
sensors, estimator and firmware for ``dt`` of simulated time (lockstep).
The events are the simulation's too: :class:`SitlHal` posts to and drains the
simulation's one event queue, so they come out in the order and with the
timestamps the simulation gave them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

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
    VehicleEvent,
    VelocityWorldSetpoint,
)

from gatenav.sitl.session import SitlSession
from gatenav.sitl.simulator import Simulation

if TYPE_CHECKING:
    from gatenav.config import GatenavConfig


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


class _SessionCloser:
    """The session's report and teardown, as the Hal's closer."""

    def __init__(self, session: SitlSession) -> None:
        self.session = session

    def report(self) -> dict[str, Any]:
        return self.session.report()

    def close(self) -> None:
        self.session.close()


@dataclass
class SitlHal(Hal):
    """The HAL over a :class:`SitlSession`: its events are the simulation's own queue."""

    sim: Simulation | None = None  # for tests and tools; flight code must not use it

    def post_event(self, event: VehicleEvent) -> None:
        self.sim.events.post(event)

    def poll_events(self) -> list[VehicleEvent]:
        return self.sim.events.drain()


def build_sitl_hal(config: "GatenavConfig") -> Hal:
    session = SitlSession(config)
    sim = session.sim
    hal = SitlHal(
        backend="sitl",
        clock=SitlClock(sim),
        commander=SitlCommander(sim),
        estimator=SitlEstimator(sim),
        imu=SitlImu(sim),
        flow_deck=SitlFlowDeck(sim),
        motors=SitlMotors(sim),
        camera=SitlCamera(sim) if sim.camera is not None else None,
        aideck_uart=session.uart.flight_side,
        truth=SitlTruth(sim),
        battery=SitlBattery(sim) if sim.battery is not None else None,
        sim=sim,
    )
    hal._closers.append(_SessionCloser(session))
    return hal
