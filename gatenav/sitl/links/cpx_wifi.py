"""The simulated AI-deck's Wi-Fi: CPX over TCP, served as the deck's ESP32 serves it (``sitl.aideck_wifi``).

What a host on the deck's Wi-Fi sees (aideck-esp-firmware ``main/wifi.c``, ``main/router.c``;
the framing is :mod:`gatenav.hal.aideck.cpx_wifi`):

* **One client at a time**, as the ESP32: it listens with a backlog of one and accepts the next
  client only once the one it serves has gone (``wifi_task``: accept, wait for the disconnect,
  accept again). A second client's connect succeeds in the kernel's backlog and then hears nothing
  until the first leaves. Packets for the host while nobody is connected are dropped
  (``wifi_send_packet`` sends only with a client), counted in ``unheard``.
* **The GAP8's detections to the host**: the simulated GAP8's application sends each detection and
  status heartbeat to the host as well as to the STM32. The packet is the one it puts on its UART
  (``gatenav.hal.aideck.gate_protocol``: the same payload, the same CRC-32), routed GAP8 -> WIFI_HOST,
  function APP -- the route the AI-deck examples give an application's own data for the host
  (``wifi-img-streamer.c``: ``cpxInitRoute(CPX_T_GAP8, CPX_T_WIFI_HOST, CPX_F_APP, ...)``); CONSOLE,
  CRTP, WIFI_CTRL and SYSTEM belong to the firmwares. The bytes leave when the GAP8's UART would
  have them out (its ``on_bytes``), so the Wi-Fi detections are as late as the UART's, plus the
  loopback. No CTS on this side: TCP carries its own flow control.
* **The camera stream** (``stream_images``): each new camera frame while a client is connected, in
  the image streamer's format (header packet + 1020-byte chunks, raw greyscale at the camera's
  output size), so ``opencv-viewer.py`` would show it (with ``send_detections`` off: the viewer
  reads only images). A frame is queued whole in one tick, so a reader never finds a detection
  inside a frame.
* **What the host sends**: parsed and counted by destination, otherwise ignored (the simulated GAP8
  and STM32 take no commands over CPX). A length outside 2..1022 is a peer not speaking CPX: counted
  as ``bad_length`` and the connection dropped (nothing marks where the next packet would start).
  A client going away, or any socket error, is counted and never raised out of :meth:`poll`.
* **Back-pressure**: a client that does not read gets at most ``max_queued_bytes`` queued; after that
  new packets are dropped whole (``queue_full``). The real ESP32 stalls its router instead.
"""

from __future__ import annotations

import errno
import socket
from typing import Any

from .config import SitlAideckWifiConfig
from .server import LinkServer
from .vehicle import SimulatedVehicle
from gatenav.hal.aideck.cpx import CpxDecoder, CpxRoute, CpxTarget, CpxFunction
from gatenav.hal.aideck.cpx_wifi import WifiPacketDecoder, encode_image, encode_wifi_packet
from gatenav.hal.aideck.gate_protocol import GATE_ROUTE, MessageType

# the GAP8 application's data for the host (see the module docstring)
HOST_ROUTE = CpxRoute(destination=int(CpxTarget.HOST), source=int(CpxTarget.GAP8), function=int(CpxFunction.APP))
_RECV_PER_POLL = 1 << 16  # bytes read from the client per poll: a flooding client cannot stall the tick
_TARGETS = {int(t): t.name.lower() for t in CpxTarget}


def bind_tcp(host: str, port: int, section: str) -> socket.socket:
    """A non-blocking listening TCP socket with the ESP32's backlog of one; ValueError names ``section``."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, int(port)))
        sock.listen(1)  # listen(serverSock, 1) in main/wifi.c
    except OSError as err:
        sock.close()
        raise ValueError(f"{section}: cannot listen on TCP {host}:{port}: {err}") from None
    sock.setblocking(False)
    return sock


class CpxWifiServer(LinkServer):
    """CPX over TCP for one simulated AI-deck (seen through its :class:`SimulatedVehicle` view); polled
    every tick by the simulation like the other link servers."""

    name = "aideck_wifi"

    def __init__(self, vehicle: SimulatedVehicle, cfg: SitlAideckWifiConfig) -> None:
        super().__init__(vehicle, cfg.silence_after_s)
        self.cfg = cfg
        self.sock = bind_tcp(cfg.host, cfg.port, "sitl.aideck_wifi")
        self.host, self.port = self.sock.getsockname()[:2]
        self.client: socket.socket | None = None
        self._rx: WifiPacketDecoder | None = None
        self._tx = bytearray()
        self._uart = CpxDecoder()  # the GAP8's UART bytes back into packets, to route them to the host
        self._last_frame_seq: int | None = None
        self._zombies: list[socket.socket] = []  # lost clients, shut down, closed at the next sockets()
        self.clients_accepted = 0
        self.clients_lost = 0
        self.disconnects: dict[str, int] = {}  # why each client went: closed, reset, bad_stream, ...
        self.rx_bytes = 0
        self.rx_packets = 0
        self.rx_by_destination: dict[str, int] = {}
        self.tx_bytes = 0
        self.detections_sent = 0
        self.status_sent = 0
        self.frames_sent = 0
        self.dropped: dict[str, int] = {}  # garbage, errors, back-pressure
        self.unheard: dict[str, int] = {}  # packets for the host while nobody was connected, or silenced
        vehicle.on_gap8_bytes(self._on_gap8_bytes)

    @property
    def url(self) -> str:
        return f"tcp://{self.host}:{self.port}"

    def sockets(self) -> list[socket.socket]:
        """What the simulation may wait on: the listening socket while nobody is served (a second
        client waiting in the backlog would otherwise wake every wait), else the client's."""
        self._bury()
        if self._closed:
            return []
        return [self.sock] if self.client is None else [self.client]

    def _bury(self) -> None:
        # a lost client's socket is closed here, not when it is lost: the simulation may still hold it in
        # the list it selects on until it asks for sockets() again, and a closed socket there would raise
        for s in self._zombies:
            s.close()
        self._zombies.clear()

    def _drop(self, reason: str, n: int = 1) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + n

    # ------------------------------------------------------------------ the deck's side
    def _on_gap8_bytes(self, data: bytes) -> None:
        """The GAP8 put ``data`` on its UART: each complete gate packet goes to the host too."""
        if self._closed or not self.cfg.send_detections:
            return
        for packet in self._uart.feed(data):
            if packet.route != GATE_ROUTE:
                continue
            wire = encode_wifi_packet(HOST_ROUTE, packet.data)
            status = len(packet.data) > 1 and packet.data[1] == MessageType.STATUS
            if self._queue(wire, "status" if status else "detection"):
                if status:
                    self.status_sent += 1
                else:
                    self.detections_sent += 1

    def _queue(self, wire: bytes, what: str) -> bool:
        if self.client is None or self._silenced():
            self.unheard[what] = self.unheard.get(what, 0) + 1
            return False
        if len(self._tx) + len(wire) > self.cfg.max_queued_bytes:
            self._drop(f"queue_full_{what}")
            return False
        self._tx += wire
        return True

    def _stream_frame(self) -> None:
        frame = self.vehicle.last_frame
        if frame is None or frame.seq == self._last_frame_seq:
            return
        self._last_frame_seq = frame.seq
        img = frame.image
        h, w = img.shape[:2]
        if self._queue(encode_image(HOST_ROUTE, img.tobytes(), w, h), "frame"):
            self.frames_sent += 1

    # ------------------------------------------------------------------ polling
    def poll(self) -> None:
        """Accept, read what the client sent, queue the frame due, send what is queued. Never raises."""
        if self._closed:
            return
        try:
            if self.client is None and not self._silenced():
                self._accept()
            if self.client is not None:
                self._read()
            if self.client is not None and self.cfg.stream_images:
                self._stream_frame()
            if self.client is not None and self._tx:
                self._flush()
        except Exception as err:  # a peer must never take the vehicle down
            self._drop(f"error_{type(err).__name__}")
            self._lose_client("error")

    def _accept(self) -> None:
        try:
            conn, _addr = self.sock.accept()
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop("accept_error")
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # a detection must not wait for Nagle
        self.client = conn
        self._heard()
        self._rx = WifiPacketDecoder()
        self._tx.clear()
        self._uart.reset()  # a packet half-received before nobody was listening is not sent half
        self.clients_accepted += 1

    def _read(self) -> None:
        got = 0
        while got < _RECV_PER_POLL:
            try:
                data = self.client.recv(_RECV_PER_POLL - got)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._lose_client("recv_error")
                return
            if not data:
                self._lose_client("closed")
                return
            got += len(data)
            self.rx_bytes += len(data)
            if self._silenced():
                self._drop("silenced_rx", len(data))
                continue
            rx = self._rx
            before = rx.stats.bad_version
            for packet, _last in rx.feed(data):
                self.rx_packets += 1
                dest = _TARGETS.get(packet.route.destination, f"target_{packet.route.destination}")
                self.rx_by_destination[dest] = self.rx_by_destination.get(dest, 0) + 1
            if rx.stats.bad_version != before:
                self._drop("bad_version", rx.stats.bad_version - before)
            if rx.broken:
                self._drop("bad_length")
                self._lose_client("bad_stream")
                return

    def _flush(self) -> None:
        try:
            n = self.client.send(self._tx)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as err:
            self._lose_client("reset" if err.errno in (errno.EPIPE, errno.ECONNRESET) else "send_error")
            return
        self.tx_bytes += n
        del self._tx[:n]

    def _lose_client(self, why: str) -> None:
        if self.client is None:
            return
        try:
            self.client.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._zombies.append(self.client)
        self.client = None
        self._rx = None
        if self._tx:
            self._drop("unsent_bytes", len(self._tx))
            self._tx.clear()
        self.clients_lost += 1
        self.disconnects[why] = self.disconnects.get(why, 0) + 1

    # ------------------------------------------------------------------ lifetime
    def report(self) -> dict[str, Any]:
        return {
            "url": self.url,
            "clients_accepted": self.clients_accepted,
            "clients_lost": self.clients_lost,
            "disconnects": dict(self.disconnects),
            "connected": self.client is not None,
            "rx_bytes": self.rx_bytes,
            "rx_packets": self.rx_packets,
            "rx_by_destination": dict(self.rx_by_destination),
            "tx_bytes": self.tx_bytes,
            "detections_sent": self.detections_sent,
            "status_sent": self.status_sent,
            "frames_sent": self.frames_sent,
            "dropped": dict(self.dropped),
            "dropped_total": sum(self.dropped.values()),
            "unheard": dict(self.unheard),
        }

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._bury()
        if self.client is not None:
            try:
                self.client.close()
            except OSError:
                pass
            self.client = None
        self.sock.close()
