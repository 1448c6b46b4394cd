"""Hardware backends: the HAL over a real vehicle's link (cflib, pymavlink).

They run on the wall clock: ``hal.clock.sleep`` is ``time.sleep``, so the
flight code's loop paces itself as it does in the SITL, only in real time.
They have no truth source (``hal.truth`` is None): on hardware a mocap or
the SITL's own judge (``python -m gatenav.sitl.serve``) says where the
vehicle really was.

Link callbacks arrive on the client libraries' threads; they never touch the
:class:`~gatenav.hal.interfaces.Hal` directly. Events are queued here and
handed to the HAL on the flight code's thread, each time it reads the
estimate or sleeps on the clock.
"""

from __future__ import annotations

import queue
import time
from typing import Callable

from gatenav.hal.interfaces import Clock, Hal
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
