"""What the hardware backends share: the wall clock, the event bridge, link staleness, the HAL assembly.

The hardware backends (cflib, pymavlink) run on the wall clock:
``hal.clock.sleep`` is ``time.sleep``, so the flight code's loop paces itself
as it does in the SITL, only in real time. They have no truth source
(``hal.truth`` is None): on hardware a mocap or the SITL's own judge
(``python -m gatenav.sitl.serve``) says where the vehicle really was.

Link callbacks arrive on the client libraries' threads; they never touch the
:class:`~gatenav.hal.interfaces.Hal` directly. Events are queued here and
handed to the HAL on the flight code's thread, each time it reads the
estimate or sleeps on the clock.

:func:`assemble_hardware_hal` is the one assembly of such a HAL: a backend
brings its link (a :class:`HardwareLink`) and its adapters of the HAL
interfaces over that link (:class:`HardwareParts`); the clock, the event
bridge, the AI-deck UART, the tick hook and the closing order are here.
"""

from __future__ import annotations

import queue
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Protocol, TypeVar

from gatenav.hal.aideck.serial_link import open_stream
from gatenav.hal.config_base import ConfigError
from gatenav.hal.interfaces import Battery, ByteStream, Clock, Commander, FlowDeck, Hal, Imu, Motors, StateEstimator
from gatenav.hal.types import VehicleEvent


class WallClock(Clock):
    """Seconds since the backend started (monotonic); ``sleep`` is ``time.sleep``."""

    def __init__(self, on_tick: Callable[[], None] | None = None) -> None:
        self._t0 = time.monotonic()
        self.on_tick = on_tick

    def now(self) -> float:
        return time.monotonic() - self._t0

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)
        if self.on_tick is not None:
            self.on_tick()


class EventBridge:
    """Thread-safe event queue; :meth:`drain` posts to the HAL from the flight code's thread."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self._q: queue.SimpleQueue[VehicleEvent] = queue.SimpleQueue()
        self.hal: Hal | None = None
        self.posted: dict[str, int] = {}

    def put(self, kind: str, detail: str = "", **data) -> None:
        self.posted[kind] = self.posted.get(kind, 0) + 1
        self._q.put(VehicleEvent(self.clock.now(), kind, detail, data))

    def drain(self) -> None:
        if self.hal is None:
            return
        while True:
            try:
                ev = self._q.get_nowait()
            except queue.Empty:
                return
            self.hal.post_event(ev)


class StaleWatch:
    """Turns "nothing heard for timeout_s" into one ``link_lost`` event (and ``link_restored`` after)."""

    def __init__(self, events: EventBridge, timeout_s: float, what: str) -> None:
        self.events = events
        self.timeout_s = timeout_s
        self.what = what
        self.lost = False
        self.losses = 0

    def check(self, age_s: float) -> bool:
        """True while the link is fresh."""
        fresh = age_s <= self.timeout_s
        if not fresh and not self.lost:
            self.lost = True
            self.losses += 1
            self.events.put("link_lost", f"no {self.what} for {age_s:.2f} s", age_s=round(age_s, 3))
        elif fresh and self.lost:
            self.lost = False
            self.events.put("link_restored", f"{self.what} heard again")
        return fresh


class HardwareLink(Protocol):
    """What the assembly needs of a backend's connection to its vehicle."""

    def check(self) -> bool:
        """Looks at the link's freshness, posting link_lost / link_restored; True while it is fresh."""

    def report(self) -> dict[str, Any]:
        """The backend's figures for the flight summary (``Hal.report``)."""

    def close(self) -> None: ...


@dataclass(frozen=True)
class HardwareParts:
    """A backend's adapters of the HAL interfaces over its link."""

    commander: Commander
    estimator: StateEstimator
    imu: Imu
    flow_deck: FlowDeck
    motors: Motors
    battery: Battery | None = None


L = TypeVar("L", bound=HardwareLink)


def open_aideck_uart(url: str | None, baud: int, field: str,
                     sources: Mapping[str, Callable[[], ByteStream]] | None = None) -> ByteStream | None:
    """The AI-deck UART named by a config's ``aideck_uart_url``: None, one of the backend's own
    ``sources`` (by name, e.g. mavlink's ``tunnel``), or any pyserial URL; a bad URL is a
    ConfigError naming ``field``."""
    if not url:
        return None
    if sources and url in sources:
        return sources[url]()
    try:
        return open_stream(url, baud)
    except ValueError as err:
        raise ConfigError(f"{field}: {err}") from None


def _close_uart(uart: ByteStream | None) -> None:
    close = getattr(uart, "close", None)  # a backend's own source (a TUNNEL buffer) may have nothing to close
    if close is not None:
        close()


def assemble_hardware_hal(
    backend: str,
    *,
    uart_url: str | None,
    uart_baud: int,
    open_link: Callable[[WallClock, EventBridge, ByteStream | None], L],
    parts: Callable[[L, Callable[[], None]], HardwareParts],
    uart_sources: Mapping[str, Callable[[], ByteStream]] | None = None,
    open_aideck: Callable[[WallClock], ByteStream] | None = None,
) -> Hal:
    """The HAL over a hardware link, for the backend (and config section) named ``backend``.

    ``open_link(clock, events, uart)`` connects (raising ConnectionError when the vehicle does not
    answer); ``parts(link, on_read)`` builds the adapters, the estimator calling ``on_read`` on each
    read so that queued link events reach the HAL. The UART is opened first (a bad URL fails before
    any connection) and closed if the link cannot be had; on ``hal.close()`` the link closes first,
    then the UART. ``open_aideck(clock)``, when given, opens the AI-deck's link in place of a UART
    (crazyflie's Wi-Fi), at the same point and with the same lifetime. ``hal.link`` is the link, for tests and tools; flight code must not use it.
    """
    clock = WallClock()
    events = EventBridge(clock)
    if open_aideck is not None:
        uart = open_aideck(clock)
    else:
        uart = open_aideck_uart(uart_url, uart_baud, f"{backend}.aideck_uart_url", uart_sources)
    link: L | None = None
    try:
        link = open_link(clock, events, uart)
        p = parts(link, events.drain)
    except BaseException:
        if link is not None:
            link.close()
        _close_uart(uart)
        raise

    def on_tick() -> None:
        link.check()
        events.drain()

    clock.on_tick = on_tick
    hal = Hal(
        backend=backend,
        clock=clock,
        commander=p.commander,
        estimator=p.estimator,
        imu=p.imu,
        flow_deck=p.flow_deck,
        motors=p.motors,
        camera=None,
        aideck_uart=uart,
        battery=p.battery,
        truth=None,
    )
    events.hal = hal
    hal._closers.append(link)
    if getattr(uart, "close", None) is not None:
        hal._closers.insert(0, uart)  # closed last (closers run in reverse)
    hal.link = link  # type: ignore[attr-defined]  # for tests and tools; flight code must not use it
    return hal
