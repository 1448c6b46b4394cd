"""The interfaces the flight software talks to, one per device.

A backend (the PyBullet SITL, a real Crazyflie over cflib, a MAVLink
vehicle) implements these and hands them over as one :class:`Hal` object,
as ArduPilot's ``AP_HAL`` does. Code above the HAL never calls
``time.time()`` or ``time.sleep()``: it asks ``hal.clock``. That is what
lets the SITL run in lockstep, faster than real time, and bit-for-bit
repeatable.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from .types import (
    BatteryState,
    FlowDeckSample,
    Frame,
    HoverSetpoint,
    ImuSample,
    MotorCommand,
    StateEstimate,
    TruthState,
    VehicleEvent,
    VelocityWorldSetpoint,
)

if TYPE_CHECKING:
    import numpy as np


class Clock(abc.ABC):
    """Vehicle time. In the SITL, ``sleep`` is what advances the simulation."""

    @abc.abstractmethod
    def now(self) -> float:
        """Seconds since the backend started."""

    @abc.abstractmethod
    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` of vehicle time pass."""

    def sleep_until(self, t: float) -> None:
        dt = t - self.now()
        if dt > 0:
            self.sleep(dt)


class Camera(abc.ABC):
    @abc.abstractmethod
    def read(self) -> Frame | None:
        """The newest frame not yet returned, or None if none arrived since the last call."""


class ByteStream(abc.ABC):
    """A UART-like byte stream (the AI-deck's GAP8 <-> STM32 link)."""

    @abc.abstractmethod
    def write(self, data: bytes) -> int: ...

    @abc.abstractmethod
    def read(self, max_bytes: int = 4096) -> bytes:
        """Whatever is buffered, up to ``max_bytes``; never blocks."""

    @property
    @abc.abstractmethod
    def in_waiting(self) -> int: ...


class FlowDeck(abc.ABC):
    @abc.abstractmethod
    def read(self) -> FlowDeckSample:
        """The newest ToF range and flow sample (each None before the first)."""


class Imu(abc.ABC):
    @abc.abstractmethod
    def read(self) -> ImuSample | None: ...


class Motors(abc.ABC):
    @abc.abstractmethod
    def read(self) -> MotorCommand:
        """The PWM the firmware is sending to the four motors now."""

    @abc.abstractmethod
    def set_override(self, pwm: tuple[int, int, int, int] | None) -> None:
        """Drive the motors directly (a motor test, like the firmware's
        ``motorPowerSet`` parameters); None hands them back to the controller."""


class Commander(abc.ABC):
    """Setpoints for the firmware's controller, as cflib's ``Commander``."""

    @abc.abstractmethod
    def send_hover(self, sp: HoverSetpoint) -> None: ...

    @abc.abstractmethod
    def send_velocity_world(self, sp: VelocityWorldSetpoint) -> None: ...

    @abc.abstractmethod
    def send_stop(self) -> None: ...


class StateEstimator(abc.ABC):
    @abc.abstractmethod
    def read(self) -> StateEstimate:
        """The vehicle's own onboard estimate (never ground truth)."""


class Battery(abc.ABC):
    @abc.abstractmethod
    def read(self) -> BatteryState: ...


class TruthSource(abc.ABC):
    """Where the vehicle really is: physics in the SITL, a mocap on hardware.

    Only for logging and judging a flight, never for control.
    """

    @abc.abstractmethod
    def read(self) -> TruthState: ...

    def gate_corners(self, frame: Frame) -> tuple[np.ndarray, np.ndarray] | None:
        """The true (4, 2) corners (network-input pixels) and (4,) in-image mask of the gate a detector
        should report in ``frame``, drawn beside the predictions on the onboard GIF. None where this
        source does not know the gates (the default: a mocap tracks the drone, not the course)."""
        return None


@dataclass
class Hal:
    """Everything the flight software may touch, built by :func:`build_hal`."""

    backend: str
    clock: Clock
    commander: Commander
    estimator: StateEstimator
    imu: Imu
    flow_deck: FlowDeck
    motors: Motors
    camera: Camera | None = None
    aideck_uart: ByteStream | None = None
    battery: Battery | None = None
    truth: TruthSource | None = None
    _events: list[VehicleEvent] = field(default_factory=list)
    _closers: list[Any] = field(default_factory=list)

    def post_event(self, event: VehicleEvent) -> None:
        self._events.append(event)

    def poll_events(self) -> list[VehicleEvent]:
        """Events since the last call (collisions, watchdog trips, link loss)."""
        out, self._events = self._events, []
        return out

    def report(self) -> dict[str, Any]:
        """Backend-specific figures for the flight summary."""
        for c in self._closers:
            rep = getattr(c, "report", None)
            if rep is not None:
                return rep()
        return {}

    def close(self) -> None:
        for c in reversed(self._closers):
            c.close()
        self._closers.clear()

    def __enter__(self) -> "Hal":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
