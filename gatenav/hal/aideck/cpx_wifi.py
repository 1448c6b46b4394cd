"""CPX over the AI-deck's Wi-Fi (TCP), sans-IO: the ESP32's packet framing and the image streamer's format.

The AI-deck's ESP32 serves one TCP client on port 5000 (aideck-esp-firmware ``main/wifi.c``:
``wifi_bind_socket``, ``listen(serverSock, 1)``) and routes CPX packets between it and the GAP8 /
STM32. On that socket every CPX packet is (``WifiTransportPacket_t`` in ``main/wifi.h``; cflib's
``cpx/transports.py`` ``SocketTransport`` reads and writes the same)::

    u16 payloadLength (little-endian) | route0 | route1 | data ...

* ``payloadLength`` = 2-byte route header + data, at most ``WIFI_TRANSPORT_MTU`` = 1022, so at most
  1020 data bytes a packet; the route header is the one of :mod:`gatenav.hal.aideck.cpx`
  (``CPXRoutingPacked_t``). No checksum and no start byte: TCP already delivers the bytes intact and
  in order, so a length outside 2..1022 means the peer is not speaking this protocol, and since
  nothing marks where the next packet starts, the only recovery is to drop the connection.
* A packet longer than the MTU is split by the ESP32's router with lastPacket = 0 on all but the
  last part (``router.c`` ``splitAndSend``); cflib hands each part over on its own.

The Wi-Fi image streamer (aideck-gap8-examples ``examples/other/wifi-img-streamer``: the GAP8 side
``wifi-img-streamer.c``, the host side ``opencv-viewer.py``) sends, on route GAP8 -> WIFI_HOST,
function APP, per frame: one packet holding the 11-byte header ``img_header_t`` (packed,
little-endian)::

    u8 magic = 0xBC | u16 width | u16 height | u8 depth (bytes per pixel) | u8 type (0 raw, 1 JPEG) | u32 size

then the image's ``size`` bytes in packets of ``sizeof(packet->data)`` = 1020 bytes
(``sendBufferViaCPX``), the last one shorter. The viewer reads the header, then packets until it
holds ``size`` bytes.
"""

from __future__ import annotations

import struct
from dataclasses import asdict, dataclass

from .cpx import CPX_HEADER_SIZE, CPX_VERSION, CpxPacket, CpxRoute

__all__ = [
    "IMAGE_MAGIC",
    "IMAGE_RAW",
    "IMAGE_JPEG",
    "ImageAssembler",
    "ImageHeader",
    "WIFI_MAX_DATA",
    "WIFI_MTU",
    "WifiPacketDecoder",
    "WifiStats",
    "encode_image",
    "encode_wifi_packet",
]

WIFI_MTU = 1022  # route header + data per packet: WIFI_TRANSPORT_MTU (aideck-esp-firmware main/wifi.h)
WIFI_MAX_DATA = WIFI_MTU - CPX_HEADER_SIZE  # 1020: sizeof(CPXPacket_t.data) on the GAP8, the streamer's chunk
_LEN = struct.Struct("<H")  # WifiTransportPacket_t.payloadLength
IMAGE_MAGIC = 0xBC  # img_header_t.magic (wifi-img-streamer.c), checked by opencv-viewer.py
IMAGE_RAW, IMAGE_JPEG = 0, 1  # StreamerMode_t (wifi-img-streamer.c)
_IMG_HEADER = struct.Struct("<BHHBBI")  # img_header_t, packed; opencv-viewer.py unpacks '<BHHBBI'
MAX_IMAGE_BYTES = 4 * 1024 * 1024  # our cap on one announced image (the HM01B0's 324x244 raw is 79 kB)


@dataclass(frozen=True, slots=True)
class ImageHeader:
    width: int
    height: int
    depth: int = 1
    type: int = IMAGE_RAW
    size: int = 0

    def pack(self) -> bytes:
        return _IMG_HEADER.pack(IMAGE_MAGIC, self.width, self.height, self.depth, self.type, self.size)

    @classmethod
    def unpack(cls, data: bytes) -> "ImageHeader | None":
        """The header in ``data``, or None when ``data`` is not one (wrong size or magic)."""
        if len(data) != _IMG_HEADER.size or data[0] != IMAGE_MAGIC:
            return None
        _, w, h, depth, kind, size = _IMG_HEADER.unpack(bytes(data))
        return cls(w, h, depth, kind, size)


def encode_wifi_packet(route: CpxRoute, data: bytes, last_packet: bool = True) -> bytes:
    """One CPX packet as the ESP32 puts it on the TCP socket (``data`` must fit: <= 1020 bytes)."""
    if len(data) > WIFI_MAX_DATA:
        raise ValueError(f"{len(data)} data bytes do not fit one CPX Wi-Fi packet (max {WIFI_MAX_DATA})")
    return _LEN.pack(CPX_HEADER_SIZE + len(data)) + route.header(last_packet) + bytes(data)


def encode_image(route: CpxRoute, image: bytes, width: int, height: int, depth: int = 1,
                 kind: int = IMAGE_RAW) -> bytes:
    """A whole frame as the image streamer sends it: the header packet, then 1020-byte chunks."""
    image = bytes(image)
    out = bytearray(encode_wifi_packet(route, ImageHeader(width, height, depth, kind, len(image)).pack()))
    for start in range(0, len(image), WIFI_MAX_DATA):
        out += encode_wifi_packet(route, image[start : start + WIFI_MAX_DATA])
    return bytes(out)


@dataclass(slots=True)
class WifiStats:
    """Counters of :class:`WifiPacketDecoder`; they only ever grow."""

    packets: int = 0
    bytes: int = 0
    bad_length: int = 0  # a length outside 2..1022: the stream is lost (the connection must go)
    bad_version: int = 0  # a CPX version this side does not speak; the packet is skipped

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class WifiPacketDecoder:
    """TCP bytes in any chunking -> CPX packets (one per Wi-Fi packet, parts not joined).

    Never raises. After a bad length it is ``broken`` and takes no more bytes: the caller drops the
    connection (there is no start byte to resynchronise on) and makes a new decoder for the next one.
    """

    def __init__(self) -> None:
        self.stats = WifiStats()
        self.broken = False
        self._buf = bytearray()
        self._routes: dict[tuple[int, int], CpxRoute] = {}

    @property
    def pending(self) -> int:
        return len(self._buf)

    def feed(self, data: bytes) -> list[tuple[CpxPacket, bool]]:
        """The packets completed by ``data``, each with its lastPacket flag."""
        if self.broken:
            return []
        buf = self._buf
        buf += data
        self.stats.bytes += len(data)
        out: list[tuple[CpxPacket, bool]] = []
        pos = 0
        n = len(buf)
        while n - pos >= 2:
            length = buf[pos] | buf[pos + 1] << 8
            if not CPX_HEADER_SIZE <= length <= WIFI_MTU:
                self.stats.bad_length += 1
                self.broken = True
                buf.clear()
                return out
            if n - pos - 2 < length:
                break
            r0, r1 = buf[pos + 2], buf[pos + 3]
            payload = bytes(buf[pos + 4 : pos + 2 + length])
            pos += 2 + length
            if r1 >> 6 != CPX_VERSION:
                self.stats.bad_version += 1
                continue
            key = (r0 & 0x3F, r1)
            route = self._routes.get(key)
            if route is None:
                route = self._routes[key] = CpxRoute(r0 & 0x07, (r0 >> 3) & 0x07, r1 & 0x3F, r1 >> 6)
            self.stats.packets += 1
            out.append((CpxPacket(route, payload), bool(r0 & 0x40)))
        del buf[:pos]
        return out


class ImageAssembler:
    """The image streamer's packets -> whole frames, as ``opencv-viewer.py`` reads them.

    ``feed(data)`` takes the data of one APP packet from the GAP8 and returns ``(header, image)``
    when it completes a frame, else None. A packet that is not a header while no frame is under way
    is counted in ``not_image`` and returned to nobody (the caller may pass such packets elsewhere
    first: see :meth:`is_header`). A header announcing more than ``max_bytes``, a zero size or a raw
    size that is not width x height x depth is ``bad_header``; a chunk running past the announced
    size ends the frame as ``overrun`` (dropped).
    """

    def __init__(self, max_bytes: int = MAX_IMAGE_BYTES) -> None:
        self.max_bytes = int(max_bytes)
        self._header: ImageHeader | None = None
        self._data = bytearray()
        self.frames = 0
        self.bad_header = 0
        self.overrun = 0
        self.not_image = 0

    @property
    def in_frame(self) -> bool:
        return self._header is not None

    def feed(self, data: bytes) -> tuple[ImageHeader, bytes] | None:
        if self._header is None:
            header = ImageHeader.unpack(data)
            if header is None:
                self.not_image += 1
                return None
            raw_size = header.width * header.height * header.depth
            if not 0 < header.size <= self.max_bytes or (header.type == IMAGE_RAW and header.size != raw_size):
                self.bad_header += 1
                return None
            self._header = header
            self._data = bytearray()
            return None
        self._data += data
        header = self._header
        if len(self._data) < header.size:
            return None
        self._header = None
        if len(self._data) > header.size:
            self.overrun += 1
            return None
        self.frames += 1
        return header, bytes(self._data)

    def report(self) -> dict[str, int]:
        return {"frames": self.frames, "bad_header": self.bad_header, "overrun": self.overrun,
                "not_image": self.not_image}
