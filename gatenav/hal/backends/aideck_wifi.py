"""The AI-deck over its Wi-Fi, for ``crazyflie.aideck: wifi``: cflib's CPX client in, gate-protocol bytes out.

The deck's ESP32 serves CPX over TCP (``gatenav.hal.aideck.cpx_wifi``; the SITL's
``sitl.aideck_wifi``). cflib's client (``cflib.cpx.CPX`` over ``cflib.cpx.transports.SocketTransport``)
reads it on its own thread and queues the packets by function. Both modes hand the flight side a
:class:`~gatenav.hal.interfaces.ByteStream` of the same CPX UART frames the GAP8 puts on its UART, so
the mission reads them with the same ``GateLinkReader`` (sequence checks, clock offset, ages) and the
same failsafes: when the Wi-Fi goes, the bytes stop, the detections go stale (hold) and after
``mission.gates.link_lost_s`` without a byte the mission lands, exactly as with a UART gone quiet.

* ``detections``: the GAP8 runs the network and sends each detection and status message to the host
  (route GAP8 -> WIFI_HOST, function APP). Each such packet is re-framed unchanged (payload and CRC-32
  as the GAP8 made them) as a UART frame on the gate route.
* ``stream``: the GAP8 streams its camera in the wifi-img-streamer's format; a worker thread here
  joins the frames and runs the same ``GateDetector`` the GAP8 would
  (``gatenav.perception.registry.build_detector``) on the newest one, encoding its result as the GAP8
  would (capture time = the frame header's arrival on this side's clock, ``age_at_send_s`` = the time
  to the result). A frame that arrives while the detector is busy is skipped, as the GAP8 drops one.

Two changes to cflib's socket transport, as a subclass (cflib itself is not touched): ``connect`` has
a timeout (cflib's blocks for as long as the OS tries, minutes towards an absent deck), and a peer
that goes away parks the reader thread instead of spinning on ``recv() == b""`` forever (cflib 0.1.34
``_readData`` loops on an empty read). cflib prints its progress; that goes to this module's logger.
"""

from __future__ import annotations

import contextlib
import io
import logging
import queue
import socket
import threading
import time
from typing import Callable

import numpy as np

from gatenav.hal.aideck.cpx import CPX_MAX_DATA, encode_frame
from gatenav.hal.aideck.cpx_wifi import IMAGE_RAW, ImageAssembler
from gatenav.hal.aideck.gate_protocol import GATE_ROUTE, GateDetection, encode_message
from gatenav.hal.camera_model import CameraIntrinsics
from gatenav.hal.interfaces import ByteStream
from gatenav.hal.types import Frame

log = logging.getLogger(__name__)
_POLL_S = 0.1  # the stream worker's wait for a packet, so that close() is noticed


class _Log(io.TextIOBase):
    def write(self, text: str) -> int:
        if text.strip():
            log.debug("cflib: %s", text.strip())
        return len(text)


def _transport_class():
    from cflib.cpx.transports import SocketTransport

    class WifiTransport(SocketTransport):
        """cflib's socket transport with a connect timeout and a reader that parks when the peer goes."""

        def __init__(self, host: str, port: int, timeout_s: float) -> None:
            self._timeout_s = timeout_s
            self.peer_closed = threading.Event()
            self._closing = threading.Event()
            self._tail = bytearray()
            super().__init__(host, port)

        def connect(self) -> None:
            self._socket = socket.create_connection((self._host, self._port), timeout=self._timeout_s)
            self._socket.settimeout(None)
            self._socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

        def _readData(self, size: int) -> bytearray:  # noqa: N802 - cflib's name
            data = bytearray()
            while len(data) < size:
                if self._closing.is_set():
                    # one empty SYSTEM packet, ESP32 -> HOST, lets cflib's router loop end without an exception
                    if not self._tail:
                        self._tail += bytes((2, 0, 3 | 2 << 3 | 0x40, 1))
                    take = self._tail[: size - len(data)]
                    del self._tail[: len(take)]
                    data += take
                    continue
                sock = self._socket
                try:
                    chunk = sock.recv(size - len(data)) if sock is not None else b""
                except OSError:
                    chunk = b""
                if not chunk:
                    if not self._closing.is_set():  # not our own disconnect: the deck went away
                        self.peer_closed.set()
                    self._closing.wait()  # parked until disconnect(), then the empty packet above
                    continue
                data += chunk
            return data

        def disconnect(self) -> None:
            self._closing.set()
            sock, self._socket = self._socket, None
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.shutdown(socket.SHUT_RDWR)  # wakes the reader's recv
                sock.close()

    return WifiTransport


def open_cpx(address: tuple[str, int], timeout_s: float, field: str):
    """cflib's CPX client connected to the deck at ``address``, its APP queue created (packets on a
    function with no queue are dropped by cflib's router); ConnectionError naming ``field``."""
    from cflib.cpx import CPX, CPXFunction

    host, port = address
    try:
        with contextlib.redirect_stdout(_Log()):
            transport = _transport_class()(host, port, timeout_s)
    except OSError as err:
        raise ConnectionError(f"crazyflie: cannot connect to the AI-deck at {host}:{port} ({field}): "
                              f"{err.strerror or err}") from None
    with contextlib.redirect_stdout(_Log()):
        cpx = CPX(transport)
        with contextlib.suppress(queue.Empty):
            cpx.receivePacket(CPXFunction.APP, timeout=0)
    return cpx, transport


class _WifiBase(ByteStream):
    """The gate-protocol byte stream both modes give the flight side."""

    def __init__(self, cpx, transport, address: tuple[str, int]) -> None:
        from cflib.cpx import CPXFunction, CPXTarget

        self._cpx = cpx
        self._transport = transport
        self._app = CPXFunction.APP
        self._gap8, self._host = CPXTarget.GAP8, CPXTarget.HOST
        self.address = address
        self._buf = bytearray()
        self._lock = threading.Lock()
        self.packets = 0
        self.other_route = 0  # APP packets not from the GAP8 to the host
        self.bytes_out = 0
        self._closed = False

    def _take_all(self, block_s: float = 0.0) -> list:
        out = []
        try:
            out.append(self._cpx.receivePacket(self._app, timeout=block_s))
            while True:
                out.append(self._cpx.receivePacket(self._app, timeout=0))
        except queue.Empty:
            pass
        return out

    def _gap8_data(self, packet) -> bytes | None:
        self.packets += 1
        if packet.source != self._gap8 or packet.destination != self._host:
            self.other_route += 1
            return None
        return bytes(packet.data)

    def write(self, data: bytes) -> int:
        return 0  # nothing goes back to the GAP8 on this link

    def read(self, max_bytes: int = 4096) -> bytes:
        self._pump()
        with self._lock:
            out = bytes(self._buf[:max_bytes])
            del self._buf[:max_bytes]
        self.bytes_out += len(out)
        return out

    @property
    def in_waiting(self) -> int:
        self._pump()
        with self._lock:
            return len(self._buf)

    def _pump(self) -> None:
        pass

    @property
    def peer_closed(self) -> bool:
        return self._transport.peer_closed.is_set()

    def stats(self) -> dict:
        return {"address": f"{self.address[0]}:{self.address[1]}", "packets": self.packets,
                "other_route": self.other_route, "bytes_to_flight_side": self.bytes_out,
                "peer_closed": self.peer_closed}

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        with contextlib.redirect_stdout(_Log()):
            self._cpx.close()


class WifiDetections(_WifiBase):
    """``aideck_wifi_mode: detections``: the GAP8's own detection packets, re-framed for the UART decoder."""

    def __init__(self, cpx, transport, address) -> None:
        super().__init__(cpx, transport, address)
        self.not_gate = 0  # a packet the gate protocol never sends as one (a part of a longer one)

    def _pump(self) -> None:
        for packet in self._take_all():
            data = self._gap8_data(packet)
            if data is None:
                continue
            if len(data) > CPX_MAX_DATA or not packet.lastPacket:
                self.not_gate += 1
                continue
            frame = encode_frame(GATE_ROUTE, data)
            with self._lock:
                self._buf += frame

    def stats(self) -> dict:
        return {"mode": "detections", **super().stats(), "not_gate": self.not_gate}


class WifiStream(_WifiBase):
    """``aideck_wifi_mode: stream``: the deck's camera frames, and the detector run here on each."""

    def __init__(self, cpx, transport, address, detector, now: Callable[[], float],
                 intrinsics: CameraIntrinsics) -> None:
        super().__init__(cpx, transport, address)
        self.detector = detector
        self.now = now
        self.intrinsics = intrinsics
        self.frames = ImageAssembler()
        self.inferences = 0
        self.frames_skipped = 0  # complete frames replaced by a newer one before the detector got to them
        self.wrong_size = 0  # frames not of the detector's input size
        self.detector_errors = 0
        self._infer_s = 0.0
        self._seq = 0
        self._header_t: float | None = None
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._run, name="gatenav-aideck-stream", daemon=True)
        self._worker.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            newest = None
            for packet in self._take_all(_POLL_S):
                data = self._gap8_data(packet)
                if data is None:
                    continue
                if not self.frames.in_frame:
                    self._header_t = self.now()  # the frame's capture, as near as this side can tell
                done = self.frames.feed(data)
                if done is not None:
                    if newest is not None:
                        self.frames_skipped += 1
                    newest = (self._header_t, *done)
            if newest is not None:
                self._detect(*newest)

    def _detect(self, t_capture: float, header, image: bytes) -> None:
        size = tuple(self.detector.image_size)
        if header.type != IMAGE_RAW or header.depth != 1 or (header.width, header.height) != size:
            self.wrong_size += 1
            return
        img = np.frombuffer(image, dtype=np.uint8).reshape(header.height, header.width)
        frame = Frame(img, t_capture, self.intrinsics, seq=self._seq)
        w0 = time.perf_counter()
        try:
            est = self.detector.detect(frame)
        except Exception:  # noqa: BLE001 - a detector failing on one frame must not end the stream
            self.detector_errors += 1
            log.debug("detector failed", exc_info=True)
            return
        self._infer_s += time.perf_counter() - w0
        self.inferences += 1
        msg = GateDetection(
            seq=self._seq & 0xFFFFFFFF,
            capture_time_s=t_capture,
            corners_px=tuple((float(u), float(v)) for u, v in est.corners_px),  # type: ignore[arg-type]
            visible=tuple(bool(b) for b in est.visible),  # type: ignore[arg-type]
            confidence=float(est.confidence),
            model_id=int(self.detector.model_id),
            image_size=size,  # type: ignore[arg-type]
            age_at_send_s=max(0.0, self.now() - t_capture),
        )
        self._seq += 1
        data = encode_message(msg)
        with self._lock:
            self._buf += data

    def stats(self) -> dict:
        return {"mode": "stream", **super().stats(), "detector": self.detector.name, **self.frames.report(),
                "inferences": self.inferences, "frames_skipped": self.frames_skipped,
                "wrong_size": self.wrong_size, "detector_errors": self.detector_errors,
                "host_inference_ms_per_frame": round(1e3 * self._infer_s / self.inferences, 3) if self.inferences else None}

    def close(self) -> None:
        self._stop.set()
        super().close()
        self._worker.join(2.0)
