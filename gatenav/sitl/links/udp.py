"""The link servers' UDP socket: bound, non-blocking, and a bind failure as one line naming the section."""

from __future__ import annotations

import socket


def bind_udp(host: str, port: int, section: str) -> socket.socket:
    """A non-blocking UDP socket bound to (host, port); port 0 lets the OS choose. ValueError names
    ``section`` (e.g. ``sitl.crtp``) when the address is taken or invalid."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((host, int(port)))
    except OSError as err:
        sock.close()
        raise ValueError(f"{section}: cannot bind UDP {host}:{port}: {err}") from None
    sock.setblocking(False)
    return sock


def datagrams(sock: socket.socket, bufsize: int, on_error, limit: int = 256):
    """Yield (data, addr) for what is waiting on a non-blocking socket, at most ``limit`` per call (so one
    flooding peer cannot stall the tick); a receive error calls ``on_error()`` and goes on."""
    for _ in range(limit):
        try:
            yield sock.recvfrom(bufsize)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            on_error()
