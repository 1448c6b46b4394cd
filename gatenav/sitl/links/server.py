"""What every link server is to the simulation: the contract the "links" device polls.

A link server (the CRTP server, the MAVLink endpoint, the AI-deck's Wi-Fi) answers one wire
protocol for the vehicle it sees through ``SimulatedVehicle``. The simulation calls
:meth:`poll` every physics tick (it must never raise: corrupt input is counted and dropped),
waits on :meth:`sockets` while it paces to the wall clock, sets :attr:`silenced` while a
``sitl.faults`` ``link_stop`` names :attr:`name`, puts :meth:`report` under ``name`` in the
session's report, and calls :meth:`close` once at the end.
"""

from __future__ import annotations

import socket
from typing import Any

from .vehicle import SimulatedVehicle


class LinkServer:
    """Base of the link servers: the name, the fault flag, the quiet-from-a-time-on config, the socket."""

    name = "link"  # the key in sitl.faults' link_stop and in the session's report

    def __init__(self, vehicle: SimulatedVehicle, silence_after_s: float | None) -> None:
        self.vehicle = vehicle
        self.silence_after_s = silence_after_s
        # set by the simulation while a link_stop fault names this link: it neither answers nor listens
        self.silenced = False
        # simulated time of the first datagram or connection from a client (a fault's ``after: connect``)
        self.first_heard_t: float | None = None
        self._closed = False
        self.sock: socket.socket | None = None

    def _heard(self) -> None:
        """A client's datagram or connection arrived (silenced or not): the clock of ``after: connect``."""
        if self.first_heard_t is None:
            self.first_heard_t = self.vehicle.t

    def _silenced(self) -> bool:
        """Deaf and mute now: a fault is on, or ``silence_after_s`` has passed."""
        if self.silenced:
            return True
        s = self.silence_after_s
        return s is not None and self.vehicle.t >= s

    def sockets(self) -> list[socket.socket]:
        """What the simulation may wait on for input while it paces to the wall clock."""
        return [] if self._closed or self.sock is None else [self.sock]

    def poll(self) -> None:  # pragma: no cover - every server has its own
        raise NotImplementedError

    def report(self) -> dict[str, Any]:  # pragma: no cover - every server has its own
        raise NotImplementedError

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self.sock is not None:
                self.sock.close()
