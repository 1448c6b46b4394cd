"""The flight side of the AI-deck UART: bytes in, the newest valid gate detection out.

The mission polls a :class:`GateLinkReader` once per control tick. It reads
whatever the transport holds (never blocks), feeds the sans-IO decoder
(``gate_protocol.GateLinkDecoder``: resync, checksums, CRC, range checks,
stale and duplicate sequence numbers), and keeps the newest detection with the
HAL-clock time it arrived, so the mission can tell a fresh detection from a
stale link. The same class reads the SITL's pipe, a pty, a socket or a real
UART on a Crazyflie.
"""

from __future__ import annotations

from typing import Callable

from .gate_protocol import Gap8Status, GateDetection, GateLinkDecoder
from gatenav.hal.interfaces import ByteStream

_MAX_READ = 65536
RESTART_AFTER = 5  # consecutive increasing "stale" messages that mean the peer restarted (~0.17 s at 30 Hz)


class GateLinkReader:
    def __init__(self, stream: ByteStream, now: Callable[[], float]) -> None:
        self.stream = stream
        self.now = now
        # a GAP8 that reboots starts its sequence again; without this its detections would all be
        # dropped as stale until the new sequence passed the old one (minutes)
        self.decoder = GateLinkDecoder(restart_after=RESTART_AFTER)
        self.latest: GateDetection | None = None
        self.latest_rx_s: float | None = None  # HAL-clock time the latest detection arrived
        self.status: Gap8Status | None = None
        self.status_rx_s: float | None = None
        self.bytes_read = 0
        self.detections = 0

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
                if isinstance(msg, GateDetection):
                    self.latest, self.latest_rx_s = msg, t
                    self.detections += 1
                else:
                    self.status, self.status_rx_s = msg, t
        return out

    def age_s(self) -> float:
        """Time since the latest detection arrived (inf before the first)."""
        return float("inf") if self.latest_rx_s is None else self.now() - self.latest_rx_s

    def report(self) -> dict:
        stats = self.decoder.stats
        d = stats.as_dict() if hasattr(stats, "as_dict") else dict(stats)
        return {"bytes_read": self.bytes_read, "detections": self.detections, **d}
