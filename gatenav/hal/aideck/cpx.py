"""CPX UART framing codec (AI-deck), sans-IO: bytes in, packets out, and back.

The AI-deck's CPX ("Crazyflie Packet eXchange") UART transport frames every
CPX packet as (docs/reference.md "AI-deck UART (CPX)"; Bitcraze
``aideck-esp-firmware`` ``main/uart_transport.c``, ``uart_transport_packet_t``;
``crazyflie-firmware`` ``cpx_uart_transport``)::

    0xFF | length | route0 | route1 | data ... | xor

* ``length`` = 2-byte route header + data, so 2..100 (``UART_TRANSPORT_MTU``
  / ``CPX_UART_TRANSPORT_MTU`` = 100), hence at most 98 data bytes a frame.
* ``route0`` = destination (bits 0-2) | source << 3 (bits 3-5) |
  lastPacket << 6; bit 7 is reserved (``CPXRoutingPacked_t``): sent as 0,
  ignored on receive, as the firmware does.
* ``route1`` = function (bits 0-5) | version << 6 (``CPX_VERSION`` = 0).
* ``xor`` = XOR of every preceding byte of the frame, 0xFF and ``length``
  included (``calcCrc``).
* A CPX packet longer than 98 data bytes is sent as several frames with
  lastPacket = 0 on all but the last; :class:`CpxDecoder` reassembles them
  per route (destination, source, function, version).

**Length 0 is not a frame: it is the clear-to-send token ``FF 00``.** The
firmware's receiver reads 0xFF, then the length; a length of 0 means CTS and
nothing follows (no route header, no checksum). So ``FF 00`` must be
recognised *before* any checksum logic, and never be taken as the start of a
frame. Length 1 (a frame too short to hold its route header) and lengths
above 100 are framing errors (``bad_length``); since 0xFF > 100, a stray 0xFF
just before a real frame is always rejected at once and never swallows it.

CTS flow control: **gatenav does not use it** on the GAP8 -> STM32 detection
link, and neither emits nor waits for ``FF 00``. In CPX each sender waits for
a CTS before every packet and each receiver answers every packet with one;
that needs a return wire and a receiver that is slower than the sender. Here
the link is one-way (GAP8 TX -> STM32 RX; the IDSIA links were too), the
STM32 consumer drains a few dozen ~66-byte frames a second, orders of
magnitude below what it can parse, and a single CTS lost to line noise would
stall the sender (the firmware waits for it forever) and with it the
detections the controller flies on. Losing a frame instead costs one
detection out of 30 a second, which the flight side already has to survive.
The decoder still tolerates CTS tokens on the wire (a sniffer on a
bidirectional link, a real CPX peer) and counts them as ``cts``.

Robustness (the decoder never raises on any bytes):

* Search for 0xFF; everything before it is skipped (``bytes_skipped``).
* At a 0xFF: length 0 -> CTS; a bad length -> ``bad_length``; otherwise wait
  until the whole frame is buffered (at most 103 bytes, so the buffer is
  bounded) and check the XOR: a mismatch -> ``bad_checksum``. Either
  rejection skips only that one 0xFF and rescans from the next byte, so a
  real frame that starts inside the rejected bytes is still found.
* ``resyncs`` counts runs of skipped bytes (each loss of frame sync, however
  many bytes it took to find the next frame), ``frames_ok`` every frame
  whose XOR matched.
* CPX has no fragment index, so a lost fragment is detectable only as lost
  sync: any skipped byte drops every unfinished reassembly
  (``reassembly_dropped``), because the bytes skipped may have been a
  fragment of any route. A frame dropped with clean boundaries on both
  sides cannot be seen at this layer; the gate protocol's CRC-32 catches a
  packet spliced that way. A reassembly larger than ``max_packet_size`` is
  dropped too, and the rest of it up to its last fragment discarded, so an
  endless run of lastPacket = 0 frames cannot grow memory.
* The XOR catches every single-byte error inside a frame but not all double
  errors, nor a corrupted ``length`` whose shifted checksum happens to match
  (1 in 256): payloads that matter carry their own CRC-32
  (:mod:`gatenav.hal.aideck.gate_protocol`).

The decisions depend only on the bytes, never on how they were chunked, so
any chunking of a stream gives the same packets and the same counters.
"""

from __future__ import annotations

import functools
import operator
from dataclasses import asdict, dataclass
from enum import IntEnum

__all__ = [
    "CPX_CTS",
    "CPX_HEADER_SIZE",
    "CPX_MAX_DATA",
    "CPX_MAX_FRAME",
    "CPX_MTU",
    "CPX_START",
    "CPX_VERSION",
    "CpxDecoder",
    "CpxFunction",
    "CpxPacket",
    "CpxRoute",
    "CpxStats",
    "CpxTarget",
    "encode_frame",
    "encode_packet",
]

CPX_START = 0xFF  # start byte of every frame and of the CTS token (uart_transport.c)
CPX_MTU = 100  # route header + data per frame: UART_TRANSPORT_MTU / CPX_UART_TRANSPORT_MTU
CPX_HEADER_SIZE = 2  # CPX_ROUTING_PACKED_SIZE
CPX_MAX_DATA = CPX_MTU - CPX_HEADER_SIZE  # 98
CPX_MAX_FRAME = 1 + 1 + CPX_MTU + 1  # start + length + MTU + xor = 103
CPX_VERSION = 0  # CPX_VERSION in cpx.h (docs/reference.md, "AI-deck UART (CPX)")
CPX_CTS = bytes((CPX_START, 0x00))  # clear-to-send token: a "frame" of length 0

_LAST_PACKET = 0x40  # route0 bit 6
_ROUTE0_MASK = 0x3F  # destination + source; bit 7 is reserved and ignored
_DEFAULT_MAX_PACKET = 4096  # our cap on one reassembled packet (CPX_MAX_PAYLOAD_SIZE-sized packets fit)


class CpxTarget(IntEnum):
    """CPXTarget_t (cpx.h; docs/reference.md)."""

    STM32 = 1
    ESP32 = 2
    HOST = 3
    GAP8 = 4


class CpxFunction(IntEnum):
    """CPXFunction_t (cpx.h; docs/reference.md)."""

    SYSTEM = 1
    CONSOLE = 2
    CRTP = 3
    WIFI_CTRL = 4
    APP = 5


@dataclass(frozen=True, slots=True)
class CpxRoute:
    """Where a CPX packet goes: 3-bit targets, 6-bit function, 2-bit version."""

    destination: int
    source: int
    function: int
    version: int = CPX_VERSION

    def __post_init__(self) -> None:
        for name, limit in (("destination", 8), ("source", 8), ("function", 64), ("version", 4)):
            value = getattr(self, name)
            if not isinstance(value, int) or not 0 <= value < limit:
                raise ValueError(f"CpxRoute.{name} = {value!r} is not an integer in [0, {limit})")

    def header(self, last_packet: bool = True) -> bytes:
        """The packed 2-byte route header (CPXRoutingPacked_t)."""
        return bytes(
            (
                self.destination | self.source << 3 | (_LAST_PACKET if last_packet else 0),
                self.function | self.version << 6,
            )
        )


@dataclass(frozen=True, slots=True)
class CpxPacket:
    """One CPX packet as the application sees it, fragments already joined."""

    route: CpxRoute
    data: bytes


@dataclass(slots=True)
class CpxStats:
    """Counters of :class:`CpxDecoder`; they only ever grow."""

    frames_ok: int = 0  # frames whose XOR matched (CTS tokens not included)
    bad_checksum: int = 0  # a 0xFF with a plausible length but a wrong XOR
    bad_length: int = 0  # a 0xFF followed by length 1 or > 100
    resyncs: int = 0  # runs of skipped bytes (losses of frame sync)
    bytes_skipped: int = 0  # bytes that were neither in a good frame nor a CTS
    cts: int = 0  # FF 00 clear-to-send tokens seen (ignored)
    reassembly_dropped: int = 0  # unfinished multi-frame packets thrown away

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


def encode_frame(route: CpxRoute, data: bytes, last_packet: bool = True) -> bytes:
    """One CPX UART frame; ``data`` must fit (<= 98 bytes)."""
    if len(data) > CPX_MAX_DATA:
        raise ValueError(f"{len(data)} data bytes do not fit one CPX frame (max {CPX_MAX_DATA})")
    frame = bytearray((CPX_START, CPX_HEADER_SIZE + len(data)))
    frame += route.header(last_packet)
    frame += data
    frame.append(functools.reduce(operator.xor, frame, 0))
    return bytes(frame)


def encode_packet(route: CpxRoute, data: bytes) -> bytes:
    """A CPX packet as 1..n frames (lastPacket = 0 on all but the last).

    An empty packet is one frame of just the route header, as in CPX.
    """
    data = bytes(data)
    if len(data) <= CPX_MAX_DATA:
        return encode_frame(route, data, True)
    out = bytearray()
    for start in range(0, len(data), CPX_MAX_DATA):
        chunk = data[start : start + CPX_MAX_DATA]
        out += encode_frame(route, chunk, start + CPX_MAX_DATA >= len(data))
    return bytes(out)


_xor = functools.partial(functools.reduce, operator.xor)


class CpxDecoder:
    """Incremental CPX UART stream decoder: ``feed(bytes) -> [CpxPacket]``.

    Never raises on any input bytes. Keeps at most one unfinished frame
    (<= 103 bytes) plus the unfinished reassemblies between calls. ``stats``
    may be passed in so that a higher layer can share one counter object
    (it must have the :class:`CpxStats` fields).
    """

    def __init__(self, max_packet_size: int = _DEFAULT_MAX_PACKET, stats: CpxStats | None = None) -> None:
        self.stats = stats if stats is not None else CpxStats()
        if max_packet_size < CPX_MAX_DATA:
            raise ValueError(f"max_packet_size must be >= {CPX_MAX_DATA} (one frame's data)")
        self.max_packet_size = int(max_packet_size)
        self._buf = bytearray()
        # route key (route0 & 0x3F, route1) -> fragments so far; None = discarding an oversized packet
        self._partial: dict[tuple[int, int], bytearray | None] = {}
        self._routes: dict[tuple[int, int], CpxRoute] = {}  # interned CpxRoute objects, one per key
        self._in_sync = True  # False while inside a run of skipped bytes

    @property
    def pending(self) -> int:
        """Bytes buffered waiting for the rest of a frame."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget buffered bytes and unfinished reassemblies (counters kept)."""
        self._buf.clear()
        self._partial.clear()
        self._in_sync = True

    def _skip(self, n: int) -> None:
        st = self.stats
        st.bytes_skipped += n
        if self._in_sync:
            st.resyncs += 1
            self._in_sync = False
        if self._partial:
            # a skipped byte may have been (part of) a fragment of any route
            st.reassembly_dropped += sum(1 for v in self._partial.values() if v is not None)
            self._partial.clear()

    def feed(self, data: bytes) -> list[CpxPacket]:
        buf = self._buf
        buf += data
        n = len(buf)
        st = self.stats
        out: list[CpxPacket] = []
        pos = 0
        while pos < n:
            i = buf.find(CPX_START, pos)
            if i < 0:
                self._skip(n - pos)
                pos = n
                break
            if i > pos:
                self._skip(i - pos)
                pos = i
            if i + 1 >= n:
                break  # need the length byte
            length = buf[i + 1]
            if length == 0:
                # FF 00 clear-to-send: no header, no checksum (see module docstring)
                st.cts += 1
                self._in_sync = True
                pos = i + 2
                continue
            if length < CPX_HEADER_SIZE or length > CPX_MTU:
                st.bad_length += 1
                self._skip(1)  # only the 0xFF: a real frame may start at the next byte
                pos = i + 1
                continue
            end = i + 2 + length  # index of the XOR byte
            if end >= n:
                break  # wait for the rest of the frame (bounded: <= 103 bytes)
            if _xor(buf[i:end], 0) != buf[end]:
                st.bad_checksum += 1
                self._skip(1)
                pos = i + 1
                continue
            st.frames_ok += 1
            self._in_sync = True
            pos = end + 1
            packet = self._reassemble(buf[i + 2], buf[i + 3], bytes(buf[i + 4 : end]))
            if packet is not None:
                out.append(packet)
        del buf[:pos]
        return out

    def _route(self, key: tuple[int, int]) -> CpxRoute:
        route = self._routes.get(key)
        if route is None:
            r0, r1 = key
            route = CpxRoute(r0 & 0x07, r0 >> 3, r1 & 0x3F, r1 >> 6)
            self._routes[key] = route
        return route

    def _reassemble(self, r0: int, r1: int, data: bytes) -> CpxPacket | None:
        key = (r0 & _ROUTE0_MASK, r1)
        partial = self._partial
        if r0 & _LAST_PACKET:
            if key in partial:
                head = partial.pop(key)
                if head is None:
                    return None  # tail of an oversized packet, already counted
                if len(head) + len(data) > self.max_packet_size:
                    self.stats.reassembly_dropped += 1
                    return None
                data = bytes(head) + data
            return CpxPacket(self._route(key), data)
        if key not in partial:
            partial[key] = bytearray(data)
            head = partial[key]
        else:
            head = partial[key]
            if head is None:
                return None
            head += data
        if len(head) > self.max_packet_size:
            self.stats.reassembly_dropped += 1
            partial[key] = None  # discard up to and including its last fragment
        return None
