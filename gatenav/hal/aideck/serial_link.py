"""Byte transports for the AI-deck UART: pyserial URLs, a pty pair, a TCP fan-out server.

Everything here is a :class:`~gatenav.hal.interfaces.ByteStream` (``write``,
a ``read`` that never blocks, ``in_waiting``), so the flight side reads
detections the same way from the SITL's in-memory pipe, a pty, a socket or
a real ``/dev/ttyUSB0`` on a Crazyflie's UART1.

* :func:`open_stream` opens any pyserial URL: a device path (with a baud
  rate), ``socket://host:port`` (raw TCP client), ``loop://`` (echo),
  ``rfc2217://`` and the rest of ``serial_for_url``. Nothing that arrives is
  thrown away: pyserial flushes the input on open (``Serial.open`` calls
  ``reset_input_buffer``, a ``tcflush`` on a tty and a drain of the socket
  for ``socket://``), which loses the first frames a peer sends right after
  connecting; here the port is opened with that flush turned off.
  ``socket://`` is a plain TCP client of ours (:class:`SocketStream`) rather
  than pyserial's handler, whose ``read`` raises on the peer's FIN and so
  discards the bytes it had already taken in the same call.
* Every stream says when its peer is gone (``closed_reason``: FIN, RST, a
  device unplugged; None while it is there), so a tool can report it; the
  flight side only ever sees silence.
* :class:`PtyPair` is a pseudo-terminal in raw mode: the master end is a
  ByteStream here, the slave is a real tty path that ``serial.Serial`` (or
  any external tool) opens as if it were a USB-serial adapter.
* :class:`TcpFanout` listens on a TCP port and sends what is written to every
  connected client, so the flight side and a sniffer (``gatenav uart sniff
  socket://...``) can both sit on the SITL's link.
* :func:`line_budget` says how much of the line a message stream uses.
"""

from __future__ import annotations

import errno
import fcntl
import os
import socket
import struct
import termios
import tty
from dataclasses import dataclass
from urllib.parse import urlsplit

import serial

from gatenav.hal.interfaces import ByteStream

# CPX UART between the ESP32 and the STM32 (aideck firmware, uart_transport.c); IDSIA's direct
# GAP8 -> STM32 UART1 links ran at 115200 (docs/reference.md, "AI-deck UART (CPX)")
CPX_UART_BAUD = 576000
IDSIA_GAP8_BAUD = 115200
BITS_PER_BYTE_8N1 = 10  # start + 8 data + stop
CONNECT_TIMEOUT_S = 5.0  # socket:// connect, as pyserial's socket handler (POLL_TIMEOUT)


class SerialStream(ByteStream):
    """A pyserial port as a ByteStream (reads never block)."""

    def __init__(self, port: serial.SerialBase) -> None:
        self.port = port
        self.errors = 0  # reads or writes that failed (peer gone); the link then reads as silent
        self.last_error: str | None = None
        self.closed_reason: str | None = None  # set when a read fails: the device or its peer is gone

    def write(self, data: bytes) -> int:
        try:
            n = self.port.write(data)
        except (serial.SerialException, OSError) as err:
            self._fail(err)
            return 0
        return len(data) if n is None else int(n)

    def read(self, max_bytes: int = 4096) -> bytes:
        # in_waiting is the byte count on a tty (and loop://): reading no more than that keeps pyserial's
        # read to one os.read, so an error on a second one (the device unplugged) cannot discard what
        # the first returned; where a handler gives only 0/1 this reads a byte a call, still losing none
        try:
            n = self.port.in_waiting
            if not n:
                return b""
            return self.port.read(min(max_bytes, n))
        except (serial.SerialException, OSError) as err:
            self._fail(err)
            self.closed_reason = f"read failed: {err}"
            return b""

    def _fail(self, err: Exception) -> None:
        self.errors += 1
        self.last_error = str(err)

    @property
    def in_waiting(self) -> int:
        try:
            return int(self.port.in_waiting)
        except (serial.SerialException, OSError) as err:
            self._fail(err)
            return 0

    def close(self) -> None:
        self.port.close()


class SocketStream(ByteStream):
    """A TCP client (``socket://host:port``) as a ByteStream: reads never block, nothing read is lost,
    and the peer's FIN or RST shows in ``closed_reason`` (reads are then empty, never an error)."""

    def __init__(self, host: str, port: int, connect_timeout_s: float = CONNECT_TIMEOUT_S) -> None:
        self.address = (host, port)
        self._sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        self._sock.setblocking(False)
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.closed_reason: str | None = None
        self.errors = 0

    def _gone(self, why: str) -> None:
        if self.closed_reason is None:
            self.closed_reason = why
        self.errors += 1

    def read(self, max_bytes: int = 4096) -> bytes:
        if self.closed_reason is not None:
            return b""
        try:
            data = self._sock.recv(max_bytes)
        except (BlockingIOError, InterruptedError):
            return b""
        except ConnectionResetError:
            self._gone("connection reset by the peer (RST)")
            return b""
        except OSError as err:
            self._gone(f"read failed: {err.strerror or err}")
            return b""
        if not data:
            self._gone("connection closed by the peer (FIN)")
        return data

    def write(self, data: bytes) -> int:
        if self.closed_reason is not None:
            return 0
        try:
            return self._sock.send(data)
        except (BlockingIOError, InterruptedError):
            return 0  # the peer is not reading: like a UART, what does not fit is lost
        except OSError as err:
            self._gone(f"write failed: {err.strerror or err}")
            return 0

    @property
    def in_waiting(self) -> int:
        try:
            return struct.unpack("i", fcntl.ioctl(self._sock.fileno(), termios.FIONREAD, b"\0\0\0\0"))[0]
        except OSError:
            return 0

    def close(self) -> None:
        try:
            self._sock.close()
        except OSError:
            pass


def _socket_address(url: str) -> tuple[str, int]:
    parts = urlsplit(url)
    if parts.query or parts.path not in ("", "/") or not parts.hostname:
        raise ValueError(f"cannot open UART {url!r}: expected socket://host:port (no options)")
    try:
        port = parts.port
    except ValueError:
        port = None
    if port is None or not 0 < port < 65536:
        raise ValueError(f"cannot open UART {url!r}: expected socket://host:port with a port in 1..65535")
    return parts.hostname, port


def open_stream(url: str, baud: int = CPX_UART_BAUD, timeout_s: float = 0.0) -> SerialStream | SocketStream:
    """Open a pyserial URL or device path; ValueError with the URL if it cannot be opened.

    The input is not flushed on open (the module docstring says why)."""
    if url.startswith("socket://"):
        host, port = _socket_address(url)
        try:
            return SocketStream(host, port)
        except OSError as err:
            raise ValueError(f"cannot open UART {url!r}: {err.strerror or err}") from None
    try:
        port = serial.serial_for_url(url, baudrate=int(baud), timeout=timeout_s, write_timeout=1.0, do_not_open=True)
        # Serial.open() ends with (_)reset_input_buffer(), which discards what the peer already sent
        noop = lambda: None  # noqa: E731
        port._reset_input_buffer = noop  # posix Serial.open calls this one
        port.reset_input_buffer = noop  # the URL handlers (loop://, rfc2217://, ...) this one
        try:
            port.open()
        finally:
            del port._reset_input_buffer, port.reset_input_buffer
    except (serial.SerialException, ValueError, OSError) as err:
        raise ValueError(f"cannot open UART {url!r}: {err}") from None
    return SerialStream(port)


class _FdStream(ByteStream):
    """A non-blocking file descriptor (a pty master) as a ByteStream."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        os.set_blocking(fd, False)
        self._closed = False

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        sent = 0
        while sent < len(view):
            try:
                sent += os.write(self.fd, view[sent:])
            except BlockingIOError:
                # The tty buffer is full: nobody is reading the other end. A UART does not wait
                # for a reader either; what does not fit is lost (and the reader's decoder resyncs).
                break
        return sent

    def read(self, max_bytes: int = 4096) -> bytes:
        try:
            return os.read(self.fd, max_bytes)
        except BlockingIOError:
            return b""
        except OSError as err:
            if err.errno == errno.EIO:  # the slave side is closed: no data, not an error
                return b""
            raise

    @property
    def in_waiting(self) -> int:
        import fcntl
        import struct
        import termios

        try:
            buf = fcntl.ioctl(self.fd, termios.FIONREAD, b"\0\0\0\0")
        except OSError:
            return 0
        return struct.unpack("i", buf)[0]

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            os.close(self.fd)


class PtyPair:
    """A raw-mode pseudo-terminal: ``master`` is a ByteStream, ``slave_path`` a tty to open."""

    def __init__(self) -> None:
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)  # no echo, no line discipline: bytes pass untouched (0xFF, 0x00 and \n too)
        self._slave_fd = slave  # held open so the master never reads EIO before a client opens it
        self.slave_path = os.ttyname(slave)
        self.master = _FdStream(master)

    def open_slave(self, baud: int = CPX_UART_BAUD) -> SerialStream:
        """The slave end through a real ``serial.Serial``."""
        return SerialStream(serial.Serial(self.slave_path, baudrate=int(baud), timeout=0))

    def close(self) -> None:
        self.master.close()
        try:
            os.close(self._slave_fd)
        except OSError:
            pass

    def __enter__(self) -> "PtyPair":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class TcpFanout(ByteStream):
    """A TCP server end of a link: bytes written go to every connected client.

    Clients are accepted without blocking whenever the stream is used; a client
    that disconnects or stalls is dropped (counted), never waited for. What
    clients send (e.g. CPX clear-to-send) is readable here.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self._srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._srv.bind((host, int(port)))
        except OSError as err:
            self._srv.close()
            raise ValueError(f"cannot listen on {host}:{port}: {err}") from None
        self._srv.listen(4)
        self._srv.setblocking(False)
        self.host, self.port = self._srv.getsockname()[:2]
        self._clients: list[socket.socket] = []
        self._rx = bytearray()
        self.clients_accepted = 0
        self.clients_dropped = 0

    @property
    def url(self) -> str:
        return f"socket://{self.host}:{self.port}"

    @property
    def clients(self) -> int:
        self._accept()
        return len(self._clients)

    def _accept(self) -> None:
        while True:
            try:
                c, _ = self._srv.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            c.setblocking(False)
            c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._clients.append(c)
            self.clients_accepted += 1

    @property
    def closed_reason(self) -> str | None:
        """Set once every client that connected has gone (a peer may connect again)."""
        if self._clients or not self.clients_dropped:
            return None
        return "the peer disconnected" if self.clients_accepted == 1 else "every peer disconnected"

    def _drop(self, c: socket.socket) -> None:
        self._clients.remove(c)
        self.clients_dropped += 1
        try:
            c.close()
        except OSError:
            pass

    def write(self, data: bytes) -> int:
        self._accept()
        for c in list(self._clients):
            try:
                c.sendall(data)
            except (BlockingIOError, InterruptedError):
                self._drop(c)  # a client that cannot keep up with ~2 kB/s is not reading
            except OSError:
                self._drop(c)
        return len(data)

    def read(self, max_bytes: int = 4096) -> bytes:
        self._accept()
        for c in list(self._clients):
            try:
                chunk = c.recv(4096)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                self._drop(c)
                continue
            if not chunk:
                self._drop(c)
            else:
                self._rx.extend(chunk)
        out = bytes(self._rx[:max_bytes])
        del self._rx[:max_bytes]
        return out

    @property
    def in_waiting(self) -> int:
        return len(self._rx)

    def close(self) -> None:
        for c in list(self._clients):
            try:
                c.close()
            except OSError:
                pass
        self._clients.clear()
        self._srv.close()


@dataclass(frozen=True)
class LineBudget:
    baud: int
    bytes_per_message: int
    rate_hz: float
    bytes_per_s: float
    capacity_bytes_per_s: float
    utilisation: float  # share of the line, 0..1
    time_on_wire_ms: float  # one message

    @property
    def fits(self) -> bool:
        """With room to spare: under half the line, so a status message and a retransmitted or
        resynchronising frame never queue behind each other for a whole camera period."""
        return self.utilisation < 0.5

    def describe(self) -> str:
        return (
            f"{self.bytes_per_message} B x {self.rate_hz:g} Hz = {self.bytes_per_s:.0f} B/s on a "
            f"{self.baud} baud line ({self.capacity_bytes_per_s:.0f} B/s at 8N1): "
            f"{100 * self.utilisation:.1f} % of the line, {self.time_on_wire_ms:.2f} ms per message"
        )


def line_budget(baud: int, bytes_per_message: int, rate_hz: float, bits_per_byte: int = BITS_PER_BYTE_8N1) -> LineBudget:
    if baud <= 0 or bytes_per_message <= 0 or rate_hz <= 0:
        raise ValueError("line_budget: baud, bytes_per_message and rate_hz must be positive")
    cap = baud / bits_per_byte
    need = bytes_per_message * rate_hz
    return LineBudget(
        baud=int(baud),
        bytes_per_message=int(bytes_per_message),
        rate_hz=float(rate_hz),
        bytes_per_s=need,
        capacity_bytes_per_s=cap,
        utilisation=need / cap,
        time_on_wire_ms=1e3 * bytes_per_message / cap,
    )
