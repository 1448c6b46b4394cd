"""Link tools behind ``gatenav uart``: sniff, record and replay an AI-deck UART.

Endpoints are pyserial URLs or device paths (``/dev/ttyUSB0``,
``socket://host:port``, ``loop://``) plus two of ours:

* ``pty``: make a pseudo-terminal and print its path, for the peer to open;
* ``tcp-listen://host:port``: listen and serve every client that connects
  (the peer uses ``socket://host:port``).

A capture file is JSON lines: a header ``{"format": "gatenav-uart-capture",
"version": 1, "url": ..., "baud": ..., "started_unix": ...}`` then one line
per chunk as it was read, ``{"t": seconds since the start, "data": hex}``.
Replay writes the chunks with their original spacing (``--speed`` scales
it), so a recorded flight can be fed to the flight side, or to
``gatenav uart sniff``, as if it were live.

Sniff notices a dead peer (a TCP peer's FIN or RST, a serial device that
went away, every client of ``tcp-listen://`` gone): it prints what arrived
before, stops and says why (``link_lost`` in its result), or with
``reconnect`` says so and connects again, until its duration or count is
reached. SIGTERM stops it as Ctrl-C does (:func:`stop_on_sigterm`), with
the counters.
"""

from __future__ import annotations

import contextlib
import json
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, TextIO

from .gate_protocol import CORNER_ORDER, Gap8Status, GateDetection, GateLinkDecoder
from gatenav.hal.interfaces import ByteStream
from .serial_link import PtyPair, TcpFanout, open_stream

CAPTURE_FORMAT = "gatenav-uart-capture"
CAPTURE_VERSION = 1
_POLL_S = 0.002
RECONNECT_EVERY_S = 0.5  # between attempts to reach a peer that went away (sniff --reconnect)


@dataclass
class Endpoint:
    stream: ByteStream
    description: str
    closers: list

    def close(self) -> None:
        for c in self.closers:
            try:
                c.close()
            except OSError:
                pass


def open_endpoint(url: str, baud: int, announce: Callable[[str], None] | None = None) -> Endpoint:
    """Open ``url`` (see the module docstring); ValueError with the URL on failure."""
    if url == "pty":
        pty = PtyPair()
        if announce:
            announce(f"pty ready: {pty.slave_path}")
        return Endpoint(pty.master, f"pty {pty.slave_path}", [pty])
    if url.startswith("tcp-listen://"):
        hostport = url[len("tcp-listen://"):]
        host, _, port = hostport.rpartition(":")
        try:
            server = TcpFanout(host or "127.0.0.1", int(port))
        except (ValueError, OverflowError) as err:  # OverflowError: a port beyond 65535
            raise ValueError(f"bad endpoint {url!r}: {err}") from None
        if announce:
            announce(f"listening: connect with {server.url}")
        return Endpoint(server, f"listening on {server.url}", [server])
    s = open_stream(url, baud)
    return Endpoint(s, url, [s])


def link_gone(stream: ByteStream) -> str | None:
    """Why the stream's peer is gone (FIN, RST, device unplugged, every client left), or None."""
    return getattr(stream, "closed_reason", None)


@contextlib.contextmanager
def stop_on_sigterm():
    """SIGTERM raises KeyboardInterrupt in the main thread while inside, so a tool stopped by a
    service manager or ``timeout`` ends as on Ctrl-C (its counters printed, its file flushed)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _term(_signum, _frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, _term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def format_message(msg: GateDetection | Gap8Status, t_rx: float) -> str:
    if isinstance(msg, GateDetection):
        corners = " ".join(
            f"{name}({u:6.1f},{v:6.1f}){'*' if vis else ' '}"
            for name, (u, v), vis in zip(CORNER_ORDER, msg.corners_px, msg.visible)
        )
        sent = "   v1  " if msg.age_at_send_s is None else f"+{1e3 * msg.age_at_send_s:5.1f}ms"
        return (
            f"[{t_rx:9.3f}] det #{msg.seq:<6d} capture {msg.capture_time_s:9.3f} s {sent}  conf {msg.confidence:.2f}  "
            f"model {msg.model_id}  {corners}"
        )
    return (
        f"[{t_rx:9.3f}] status #{msg.seq:<4d} t {msg.time_s:9.3f} s  model {msg.model_id}  {msg.fps:5.1f} fps  "
        f"inference {msg.inference_ms:5.1f} ms  dropped {msg.frames_dropped}  flags 0x{msg.flags:04x}"
    )


def _stats(decoder: GateLinkDecoder) -> dict:
    s = decoder.stats
    return s.as_dict() if hasattr(s, "as_dict") else dict(s)


def _deadline(duration_s: float | None) -> float:
    return float("inf") if duration_s is None else time.monotonic() + float(duration_s)


def sniff(
    url: str,
    baud: int,
    out: TextIO,
    raw: bool = False,
    duration_s: float | None = None,
    count: int | None = None,
    announce: Callable[[str], None] | None = None,
    reconnect: bool = False,
) -> dict:
    """Decode a live link and print every message (and with ``raw`` every chunk in hex).

    Returns the counters, ``disconnects``, and ``link_lost``: why the peer went away if that ended
    the sniff (None if the duration, the count or Ctrl-C / SIGTERM did). With ``reconnect`` a lost
    peer is announced and reached again (every ``RECONNECT_EVERY_S``), the decoder starting afresh."""
    ep = open_endpoint(url, baud, announce)
    decoder = GateLinkDecoder()
    t0 = time.monotonic()
    end = _deadline(duration_s)
    n = 0
    nbytes = 0
    disconnects = 0
    lost = None
    try:
        while time.monotonic() < end and (count is None or n < count):
            data = ep.stream.read(65536)
            if not data:
                gone = link_gone(ep.stream)
                if gone is None:
                    time.sleep(_POLL_S)
                    continue
                disconnects += 1
                if not reconnect:
                    lost = gone
                    break
                if announce:
                    announce(f"{url}: {gone}; reconnecting")
                ep = _reconnect(ep, url, baud, end)
                if ep is None:
                    break  # the duration ran out while waiting
                decoder.reset()  # a new connection (perhaps a rebooted peer): no half frame, new sequences
                if announce:
                    announce(f"{url}: reconnected")
                continue
            t = time.monotonic() - t0
            nbytes += len(data)
            if raw:
                print(f"[{t:9.3f}] {len(data):4d} B  {data.hex(' ')}", file=out)
            for msg in decoder.feed(data):
                print(format_message(msg, t), file=out)
                n += 1
                if count is not None and n >= count:
                    break
            out.flush()
    except KeyboardInterrupt:
        pass
    finally:
        if ep is not None:
            ep.close()
    return {"messages": n, "bytes": nbytes, "disconnects": disconnects, **_stats(decoder), "link_lost": lost}


def _reconnect(ep: Endpoint, url: str, baud: int, end: float) -> Endpoint | None:
    """The endpoint again, once its peer is back; None if ``end`` passes first."""
    if isinstance(ep.stream, TcpFanout):  # we are the server: wait for a client to connect again
        while time.monotonic() < end:
            if ep.stream.clients:
                return ep
            time.sleep(_POLL_S)
        ep.close()
        return None
    ep.close()
    while time.monotonic() < end:
        try:
            return open_endpoint(url, baud)
        except ValueError:
            time.sleep(min(RECONNECT_EVERY_S, max(0.0, end - time.monotonic())))
    return None


def record(
    url: str,
    path: str | Path,
    baud: int,
    duration_s: float | None = None,
    max_bytes: int | None = None,
    announce: Callable[[str], None] | None = None,
) -> dict:
    """Capture a link to ``path`` (JSON lines, see the module docstring); decodes as it goes for the counts."""
    ep = open_endpoint(url, baud, announce)
    decoder = GateLinkDecoder()
    end = _deadline(duration_s)
    nbytes = chunks = msgs = 0
    path = Path(path)
    try:
        with path.open("w") as f:
            f.write(json.dumps({"format": CAPTURE_FORMAT, "version": CAPTURE_VERSION, "url": url, "baud": baud,
                                "started_unix": time.time()}) + "\n")
            t0 = time.monotonic()
            while time.monotonic() < end and (max_bytes is None or nbytes < max_bytes):
                data = ep.stream.read(65536)
                if not data:
                    time.sleep(_POLL_S)
                    continue
                f.write(json.dumps({"t": round(time.monotonic() - t0, 6), "data": data.hex()}) + "\n")
                f.flush()  # a capture cut short by Ctrl-C keeps every chunk read so far
                nbytes += len(data)
                chunks += 1
                msgs += len(decoder.feed(data))
    except KeyboardInterrupt:
        pass
    finally:
        ep.close()
    return {"chunks": chunks, "bytes": nbytes, "messages": msgs, **_stats(decoder)}


def load_capture(path: str | Path) -> tuple[dict, list[tuple[float, bytes]]]:
    """(header, [(t, bytes), ...]); ValueError naming the line on a malformed file."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as err:
        raise ValueError(f"cannot read capture {path}: {err.strerror}") from None
    if not lines:
        raise ValueError(f"{path}: empty capture")
    try:
        header = json.loads(lines[0])
    except json.JSONDecodeError:
        header = None
    if not isinstance(header, dict) or header.get("format") != CAPTURE_FORMAT:
        raise ValueError(f"{path}:1: not a {CAPTURE_FORMAT} file")
    if header.get("version") != CAPTURE_VERSION:
        raise ValueError(f"{path}:1: capture version {header.get('version')!r}, this gatenav reads {CAPTURE_VERSION}")
    chunks = []
    last_t = 0.0
    for i, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            t = float(rec["t"])
            data = bytes.fromhex(rec["data"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            raise ValueError(f"{path}:{i}: malformed chunk (want {{\"t\": seconds, \"data\": hex}})") from None
        if not t >= last_t:
            raise ValueError(f"{path}:{i}: time goes backwards ({t} after {last_t})")
        last_t = t
        chunks.append((t, data))
    return header, chunks


def replay(
    path: str | Path,
    url: str,
    baud: int,
    speed: float = 1.0,
    announce: Callable[[str], None] | None = None,
    wait_for_peer_s: float = 0.0,
) -> dict:
    """Write a capture's chunks to ``url`` with their original timing divided by ``speed``."""
    if not speed > 0:
        raise ValueError("replay speed must be positive")
    _header, chunks = load_capture(path)
    ep = open_endpoint(url, baud, announce)
    nbytes = 0
    try:
        if wait_for_peer_s > 0 and isinstance(ep.stream, TcpFanout):
            end = time.monotonic() + wait_for_peer_s
            while ep.stream.clients == 0 and time.monotonic() < end:
                time.sleep(0.01)
        t0 = time.monotonic()
        for t, data in chunks:
            delay = t / speed - (time.monotonic() - t0)
            if delay > 0:
                time.sleep(delay)
            nbytes += ep.stream.write(data)
        time.sleep(0.05)  # let the last bytes leave before the endpoint closes
    except KeyboardInterrupt:
        pass
    finally:
        ep.close()
    return {"chunks": len(chunks), "bytes": nbytes, "duration_s": chunks[-1][0] / speed if chunks else 0.0}
