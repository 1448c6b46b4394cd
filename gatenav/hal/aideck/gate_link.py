"""The flight side of the AI-deck UART: bytes in, the newest valid gate detection and its age out.

The mission polls a :class:`GateLinkReader` once per control tick. It reads
whatever the transport holds (never blocks), feeds the sans-IO decoder
(``gate_protocol.GateLinkDecoder``: resync, checksums, CRC, range checks,
stale and duplicate sequence numbers), and keeps the newest detection with
the HAL-clock time it arrived and how old its frame already was then, so the
mission can tell a fresh detection from a late one or a stale link. The same
class reads the SITL's pipe, a pty, a socket or a real UART on a Crazyflie.

Ages are counted from the frame's capture, not from the bytes' arrival: a
detection that spent a second in a buffer somewhere is a second old. The
capture time is on the GAP8's clock (microseconds since it booted), which the
flight side does not share, so :class:`ClockOffset` estimates the offset from
the messages themselves. Every message carries a time on the GAP8's clock at
which it left: a status heartbeat its ``time_s``, a version-2 detection its
``capture_time_s + age_at_send_s``, a version-1 detection only its capture
time. ``arrival - that time`` is the clock offset plus the message's transport
latency; its minimum over a sliding window (``window_s``) is the offset plus
the fastest transport seen. The one assumption: **the fastest message of the
window reached the flight side ``transport_floor_s`` after it left** (default
0: its time on the wire is taken as nothing, 0.7 ms for a status message at
576000 baud). Then

    age at arrival = (arrival - capture) - min_window(arrival - sent) + transport_floor_s

which is the GAP8's own capture-to-send time plus any delay beyond the
fastest transport. From a version-1 GAP8 with its heartbeat on, the status
messages set the minimum and the ages are as good; with no heartbeat either,
the fastest detection sets it and the ages leave out the GAP8's fixed
pipeline latency (capture, inference), but a detection delayed on the way is
still exactly that much older than the others.

Limits, by construction: a link whose latency rises and stays up is seen as
late for ``window_s``, then as fresh (a constant latency and a clock offset
look the same); the window is short enough that two crystals' drift (100 ppm
between them is a generous bound for MCU crystals) moves the offset by under
10 ms in it. A GAP8 that reboots restarts its clock and its sequence numbers:
when the decoder hands out a sequence number older than the last one (its
``restart_after`` took the run as a restart), or a sender time falls back by
more than the window (a clock restarted, or a 32-bit counter wrapped), the
window starts afresh (``clock_resets``); without that every detection of the
new boot would look as old as the old boot's uptime.
"""

from __future__ import annotations

from collections import deque
from typing import Callable

from .gate_protocol import Gap8Status, GateDetection, GateLinkDecoder
from gatenav.hal.interfaces import ByteStream

_MAX_READ = 65536
_U32, _HALF = 0xFFFFFFFF, 0x80000000
RESTART_AFTER = 5  # consecutive increasing "stale" messages that mean the peer restarted (~0.17 s at 30 Hz)
# see the module docstring: 60 s x 100 ppm = 6 ms of drift inside one window; a link that starts
# buffering is seen as late for a minute, time enough for the mission to hold, search and land
OFFSET_WINDOW_S = 60.0


class ClockOffset:
    """Sliding-window minimum of ``arrival - sent`` (HAL clock minus the GAP8's clock plus the
    transport latency), in O(1) amortised per sample (a monotonic deque)."""

    def __init__(self, window_s: float = OFFSET_WINDOW_S) -> None:
        if not window_s > 0:
            raise ValueError(f"window_s = {window_s!r} must be positive")
        self.window_s = float(window_s)
        self._q: deque[tuple[float, float]] = deque()  # (arrival, sample), samples increasing
        self.samples = 0

    def reset(self) -> None:
        self._q.clear()

    def add(self, t_rx: float, t_sent: float) -> float:
        """Take one message (arrival on the HAL clock, sent on the GAP8's); returns the minimum."""
        sample = t_rx - t_sent
        q = self._q
        while q and q[-1][1] >= sample:
            q.pop()
        q.append((t_rx, sample))
        while q[0][0] < t_rx - self.window_s:
            q.popleft()
        self.samples += 1
        return q[0][1]

    @property
    def minimum(self) -> float | None:
        return self._q[0][1] if self._q else None


def sent_time(msg: GateDetection | Gap8Status) -> float:
    """When ``msg`` left the GAP8, on its clock (for a version-1 detection: its capture time)."""
    if isinstance(msg, Gap8Status):
        return msg.time_s
    return msg.capture_time_s + (msg.age_at_send_s or 0.0)


class GateLinkReader:
    def __init__(self, stream: ByteStream, now: Callable[[], float], *, transport_floor_s: float = 0.0,
                 window_s: float = OFFSET_WINDOW_S) -> None:
        if not 0.0 <= transport_floor_s < 1.0:
            raise ValueError(f"transport_floor_s = {transport_floor_s!r} must be in [0, 1) s")
        self.stream = stream
        self.now = now
        # a GAP8 that reboots starts its sequence again; without this its detections would all be
        # dropped as stale until the new sequence passed the old one (minutes)
        self.decoder = GateLinkDecoder(restart_after=RESTART_AFTER)
        self.transport_floor_s = float(transport_floor_s)
        self.offset = ClockOffset(window_s)
        self.latest: GateDetection | None = None
        self.latest_rx_s: float | None = None  # HAL-clock time the latest detection arrived
        self.latest_age_at_rx_s: float | None = None  # how old its frame was then (module docstring)
        self.status: Gap8Status | None = None
        self.status_rx_s: float | None = None
        self.bytes_read = 0
        self.detections = 0
        self.clock_resets = 0
        self.max_age_at_rx_s = 0.0
        self._last: dict[type, tuple[int, float]] = {}  # kind -> (seq, sent time) of the last message

    def poll(self) -> list[GateDetection | Gap8Status]:
        """Read and decode what has arrived; returns the new messages, oldest first."""
        out: list[GateDetection | Gap8Status] = []
        while True:
            data = self.stream.read(_MAX_READ)
            if not data:
                break
            self.bytes_read += len(data)
            out.extend(self.decoder.feed(data))
        if out:
            t = self.now()
            for msg in out:
                self._take(msg, t)
        return out

    def _take(self, msg: GateDetection | Gap8Status, t: float) -> None:
        kind = type(msg)
        sent = sent_time(msg)
        prev = self._last.get(kind)
        if prev is not None:
            restarted = ((msg.seq - prev[0]) & _U32) >= _HALF  # the decoder took an older sequence: a reboot
            if restarted or sent < prev[1] - self.offset.window_s:  # the clock restarted (or wrapped)
                self.offset.reset()
                self._last.clear()
                self.clock_resets += 1
        self._last[kind] = (msg.seq, sent)
        floor = self.offset.add(t, sent)
        if isinstance(msg, Gap8Status):
            self.status, self.status_rx_s = msg, t
            return
        age = max(0.0, (t - msg.capture_time_s) - floor + self.transport_floor_s)
        self.latest, self.latest_rx_s, self.latest_age_at_rx_s = msg, t, age
        self.max_age_at_rx_s = max(self.max_age_at_rx_s, age)
        self.detections += 1

    def age_s(self) -> float:
        """How old the latest detection's frame is now, from its capture (inf before the first)."""
        if self.latest_rx_s is None:
            return float("inf")
        return self.now() - self.latest_rx_s + self.latest_age_at_rx_s

    def clock_offset_s(self) -> float | None:
        """HAL clock minus the GAP8's, as estimated (None before the first message)."""
        m = self.offset.minimum
        return None if m is None else m - self.transport_floor_s

    def report(self) -> dict:
        stats = self.decoder.stats
        d = stats.as_dict() if hasattr(stats, "as_dict") else dict(stats)
        off = self.clock_offset_s()
        return {"bytes_read": self.bytes_read, "detections": self.detections, **d,
                "clock_offset_s": None if off is None else round(off, 6), "clock_resets": self.clock_resets,
                "max_age_at_rx_s": round(self.max_age_at_rx_s, 6)}
