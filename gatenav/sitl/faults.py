"""Fault injection: the timed faults of ``sitl.faults.inject``, switched on and off on the simulated clock.

One device on the simulation's schedule (``faults``, the first entry of the ``imu`` stage, so a fault
that starts at T acts on every device of the tick at T; only registered when a fault is configured).
Each tick it works out which faults are active (``at_s <= t < at_s + for_s``; no ``for_s``: to the
end; with ``after: takeoff``, t counts from the first tick the vehicle is ``TAKEOFF_RISE_M`` above its
start, and the fault waits for ever on a vehicle that never takes off; with ``after: connect``, from the
first datagram or connection a link server heard from a client), posts a ``fault`` event when one
starts or ends, and holds the state the devices read:

=============  =====================================================  ==============================
kind           what it does                                           where it acts
=============  =====================================================  ==============================
uart_drop      the AI-deck UART delivers nothing                      :class:`FaultyUart`
uart_delay     bytes are delivered ``delay_s`` late, in order         :class:`FaultyUart`
gap8_kill      the GAP8 hangs: no detections, no status; with         the gap8 device is not run
               ``for_s`` it carries on where it stopped
flow_blind     squal 0 and no motion, as over a textureless floor     the flow device (textured off)
tof_cap        ranges beyond ``max_range_m`` come back out of range   the ToF device
link_stop      a link server (CRTP, MAVLink, AI-deck Wi-Fi: ``link``)  ``silenced`` of the servers
               neither answers nor listens (``silence_after_s``
               is the same fault from a time on, for ever)
=============  =====================================================  ==============================

The UART faults sit between the simulated GAP8 and the UART the flight side reads (the GAP8's own
``on_bytes`` subscribers, the MAVLink endpoint's tunnel, still see every byte it sends). Nothing here
draws a random number, so a config and a seed still give the same flight bit for bit, and with no
faults configured nothing of this module runs.
"""

from __future__ import annotations

import math
from collections import deque
from typing import TYPE_CHECKING, Any, Callable

from gatenav.hal.interfaces import ByteStream
from gatenav.hal.types import VehicleEvent

if TYPE_CHECKING:
    from .config import FaultsConfig, FaultSpec

UART_KINDS = ("uart_drop", "uart_delay")
# a rise no resting vehicle makes (the rest height is fixed; the landing gear does not bounce 10 cm) and every
# take-off does early (the missions climb to 0.5-1.5 m)
TAKEOFF_RISE_M = 0.1


class FaultInjector:
    """Which of the configured faults are active now, and the state the simulated devices read."""

    def __init__(self, cfg: FaultsConfig, now: Callable[[], float], post: Callable[[VehicleEvent], None],
                 link_servers: Callable[[], list], rise: Callable[[], float] = lambda: 0.0) -> None:
        self.faults: tuple[FaultSpec, ...] = tuple(cfg.inject)
        self._now = now
        self._rise = rise  # height above where the vehicle started, for ``after: takeoff``
        self.takeoff_t: float | None = None  # when it first rose TAKEOFF_RISE_M (only watched if a fault asks)
        self._watch_takeoff = any(f.after == "takeoff" for f in self.faults)
        self._watch_connect = any(f.after == "connect" for f in self.faults)
        self._post = post
        self._link_servers = link_servers
        self._active = [False] * len(self.faults)
        self.uart: FaultyUart | None = None  # set by the simulation when a UART fault is configured
        # what the devices read (updated by tick)
        self.flow_blind = False
        self.tof_cap_m: float | None = None
        self.gap8_dead = False
        self.uart_drop = False
        self.uart_delay_s = 0.0
        self.links_stopped: set[str] = set()
        self.log: list[dict[str, Any]] = []  # each start and end, for the report

    def __bool__(self) -> bool:
        return bool(self.faults)

    @property
    def has_uart_faults(self) -> bool:
        return any(f.kind in UART_KINDS for f in self.faults)

    def tick(self) -> None:
        t = self._now()
        if self._watch_takeoff and self.takeoff_t is None and self._rise() >= TAKEOFF_RISE_M:
            self.takeoff_t = t
            self._post(VehicleEvent(t, "fault", f"takeoff seen: faults after takeoff count from {t:.2f} s",
                                    {"takeoff_t": t}))
        changed = False
        servers = self._link_servers() if self._watch_connect else ()
        for i, f in enumerate(self.faults):
            t0 = 0.0 if f.after == "start" else self.takeoff_t if f.after == "takeoff" else self._connect_t(f, servers)
            if t0 is None:
                on = False
            else:
                at = t0 + f.at_s
                on = at <= t + 1e-9 and (f.for_s is None or t + 1e-9 < at + f.for_s)
            if on != self._active[i]:
                self._active[i] = on
                changed = True
                what = "starts" if on else "ends"
                detail = f"{f.kind} {what}" + (f" (for {f.for_s:g} s)" if on and f.for_s is not None else "")
                self.log.append({"t": round(t, 4), "kind": f.kind, "event": what})
                self._post(VehicleEvent(t, "fault", detail, {"kind": f.kind, "active": on}))
        if changed:
            self._apply()
        if self.uart is not None:
            self.uart.flush()

    @staticmethod
    def _connect_t(f: FaultSpec, servers) -> float | None:
        """When a client was first heard: on the fault's own link for link_stop (naming one), else on any."""
        named = f.link if f.kind == "link_stop" and f.link != "all" else None
        heard = [s.first_heard_t for s in servers if s.first_heard_t is not None and named in (None, s.name)]
        return min(heard, default=None)

    def _apply(self) -> None:
        active = [f for f, on in zip(self.faults, self._active) if on]
        kinds = {f.kind for f in active}
        self.flow_blind = "flow_blind" in kinds
        caps = [f.max_range_m for f in active if f.kind == "tof_cap"]
        self.tof_cap_m = min(caps) if caps else None
        self.gap8_dead = "gap8_kill" in kinds
        self.uart_drop = "uart_drop" in kinds
        delays = [f.delay_s for f in active if f.kind == "uart_delay"]
        self.uart_delay_s = max(delays) if delays else 0.0
        stopped: set[str] = set()
        for f in active:
            if f.kind == "link_stop":
                stopped |= {"crtp", "mavlink", "aideck_wifi"} if f.link == "all" else {f.link}
        self.links_stopped = stopped
        for srv in self._link_servers():
            srv.silenced = srv.name in stopped

    def report(self) -> dict[str, Any]:
        rep: dict[str, Any] = {"configured": [f.model_dump(exclude_defaults=True) for f in self.faults],
                               "log": list(self.log)}
        if self._watch_takeoff:
            rep["takeoff_t"] = None if self.takeoff_t is None else round(self.takeoff_t, 4)
        if self.uart is not None:
            rep["uart"] = self.uart.report()
        return rep


class FaultyUart(ByteStream):
    """The GAP8's end of the UART with the UART faults in between: while ``uart_drop`` is active the
    bytes are lost, while ``uart_delay`` is active they are held ``delay_s`` (and whatever follows
    them waits its turn, so the order on the wire is kept). :meth:`flush` writes what is due."""

    def __init__(self, inner: ByteStream, faults: FaultInjector, now: Callable[[], float]) -> None:
        self.inner = inner
        self.faults = faults
        self._now = now
        self._held: deque[tuple[float, bytes]] = deque()  # (time due, bytes)
        self.bytes_dropped = 0
        self.bytes_delayed = 0
        self.bytes_not_taken = 0  # delayed bytes the transport did not take when they came due

    def write(self, data: bytes) -> int:
        f = self.faults
        if f.uart_drop:
            self.bytes_dropped += len(data)
            return len(data)  # the GAP8's UART sent them; the wire lost them
        if f.uart_delay_s > 0.0:
            self._held.append((self._now() + f.uart_delay_s, bytes(data)))
            self.bytes_delayed += len(data)
            return len(data)
        if self._held:  # the delay is over, but what it held goes first
            self._held.append((self._now(), bytes(data)))
            return len(data)
        return self.inner.write(data)

    def flush(self) -> None:
        held = self._held
        t = self._now() + 1e-9
        while held and held[0][0] <= t:
            data = held.popleft()[1]
            self.bytes_not_taken += len(data) - self.inner.write(data)

    def read(self, max_bytes: int = 4096) -> bytes:
        return self.inner.read(max_bytes)

    @property
    def in_waiting(self) -> int:
        return self.inner.in_waiting

    def report(self) -> dict[str, int]:
        return {"bytes_dropped": self.bytes_dropped, "bytes_delayed": self.bytes_delayed,
                "bytes_held": sum(len(d) for _t, d in self._held), "bytes_not_taken": self.bytes_not_taken}

    def close(self) -> None:  # the transport is closed by its owner (the session's UartLink)
        pass


def capped_range(range_m: float | None, cap_m: float | None) -> float | None:
    """The range the ToF model sees under ``tof_cap``: beyond the cap, out of range (inf)."""
    if cap_m is None or range_m is None or range_m <= cap_m:
        return range_m
    return math.inf
