"""Gate-detection link protocol: GAP8 -> STM32 application payloads over CPX.

Sans-IO: :func:`encode_message` turns a message into complete CPX UART
frame bytes; :class:`GateLinkDecoder` turns bytes, in any chunking, into
validated messages. No serial port, socket or clock in here; the transports
live elsewhere. Byte layout, hexdump and line budget: ``docs/uart.md``.

Every message is one CPX packet on route GAP8 (source 4) -> STM32
(destination 1), function APP (5), CPX version 0 (docs/reference.md "AI-deck UART
(CPX)"), framed by :mod:`gatenav.hal.aideck.cpx` (no CTS flow control, see there).
Both messages fit one CPX frame (<= 98 data bytes), so a detection never
depends on reassembly.

Payload envelope, all versions (frozen, so that an old decoder can tell a
newer peer from a corrupted frame)::

    u8 protocol_version | u8 msg_type | body ... | u32 crc32

``crc32`` = ``zlib.crc32`` of every payload byte before it, little-endian.
The CPX XOR alone misses some double errors (docs/reference.md); CRC-32 catches
all burst errors up to 32 bits and leaves ~2**-32 of the rest. The CRC is
checked first: a corrupted version byte counts as ``bad_crc``, a good CRC
with a version or type this decoder does not know as ``unknown_version`` /
``unknown_type``. Versions start at 1 so that an all-zero payload is never
valid. A decoder accepts exactly the body size of a (version, type) it
knows; a format change bumps the version. The encoder sends version 2
(:data:`PROTOCOL_VERSION`); the decoder reads 1 and 2 (:data:`SUPPORTED_VERSIONS`),
in any mix.

All fields little-endian (the byte order of the GAP8, the STM32 and x86).

Detection (``msg_type`` 1), version 2, 65 bytes, ``struct`` ``<BBIQHHH8fBfI`` + ``<I``::

    off size field
      0   1  protocol_version   = 2
      1   1  msg_type           = 1 (DETECTION)
      2   4  seq                uint32, wraps modulo 2**32
      6   8  capture_time_us    uint64 microseconds, the GAP8's clock (since it booted)
     14   2  model_id           uint16
     16   2  image_width        uint16, 1..1024
     18   2  image_height       uint16, 1..1024
     20  32  corners            8 x float32: u_TL v_TL u_BL v_BL u_BR v_BR u_TR v_TR
     52   1  visible            bit i = corner i of CORNER_ORDER visible; bits 4-7 zero
     53   4  confidence         float32, 0..1
     57   4  age_at_send_us     uint32, capture -> first byte on the UART, GAP8's clock;
                                0xFFFFFFFF = not measured
     61   4  crc32              over bytes 0..60

Version 1 (61 bytes, ``<BBIQHHH8fBf`` + ``<I``) is the same without
``age_at_send_us`` (crc32 at 57): an older GAP8 binary; it decodes with
``age_at_send_s`` None. Version 1 already carried the capture time; what
version 2 adds is the GAP8's own measure of how old the frame was when the
message left, which gives the flight side one sample of the clock offset
per detection on the GAP8's send time (``gate_link``), not only on the 1 Hz
status. The status message is the same in both versions.

Corners are float32 rather than fixed point (e.g. int16 in 1/16 px): the
network regresses float32 anyway, so nothing is quantised; there is no
range/resolution trade-off to get wrong (int16 at 1/16 px ends at 2047.9 px,
just short of 2 x 1024); and the whole detection still fits one frame with
room to spare (70 bytes on the wire; at 30 Hz 18 % of 115200 baud).

Status / heartbeat (``msg_type`` 2, ~1 Hz), 34 bytes, versions 1 and 2, ``<BBIQHffIH`` + ``<I``::

      0   1  protocol_version   = 2 (or 1, the same layout)
      1   1  msg_type           = 2 (STATUS)
      2   4  seq                uint32, its own sequence
      6   8  time_us            uint64 microseconds, the GAP8's clock, when it was sent
     14   2  model_id           uint16
     16   4  fps                float32, inference rate, 0..1000
     20   4  inference_ms       float32, 0..60000
     24   4  frames_dropped     uint32, camera frames not inferred, cumulative
     28   2  flags              uint16, :class:`Gap8Flags`
     30   4  crc32              over bytes 0..29

Validation before a message is handed out: every float finite; corners in
[-W, 2W] x [-H, 2H] of the image size (a regressed corner may lie a little
outside the image; a corner flagged not visible may carry any finite value
in that range); confidence in [0, 1]; image size in 1..1024; the ranges of
the status fields above. Then sequence numbers, per message type
(detections and status are independent): equal to the last accepted one ->
``duplicates``; older by serial-number arithmetic modulo 2**32 (RFC 1982;
a difference of exactly 2**31, which RFC 1982 leaves undefined, counts as
older) -> ``reordered``. Both are dropped. A peer that restarts its
numbering needs :meth:`GateLinkDecoder.reset_sequence`, or
``restart_after=N`` to accept N consecutive increasing "stale" messages as a
restart; without either, a rebooted GAP8 is ignored until its sequence
passes the old one.
"""

from __future__ import annotations

import math
import operator
import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum, IntFlag

from gatenav.hal.camera_model import CORNER_ORDER
from .cpx import CpxDecoder, CpxFunction, CpxPacket, CpxRoute, CpxStats, CpxTarget, encode_packet

__all__ = [
    "CORNER_ORDER",
    "AGE_NOT_MEASURED_US",
    "DETECTION_PAYLOAD_SIZE",
    "DETECTION_PAYLOAD_SIZE_V1",
    "GATE_ROUTE",
    "MAX_IMAGE_SIZE",
    "PROTOCOL_VERSION",
    "STATUS_PAYLOAD_SIZE",
    "SUPPORTED_VERSIONS",
    "Gap8Flags",
    "Gap8Status",
    "GateDetection",
    "GateLinkDecoder",
    "GateLinkStats",
    "GateProtocolError",
    "MessageType",
    "decode_payload",
    "encode_message",
    "encode_payload",
]

# As seen from the gate's front = image top-left, bottom-left, bottom-right,
# top-right; the order of gatenav/sitl/world/layout.py GateInfo.inner_corners_world.

PROTOCOL_VERSION = 2  # what the encoder sends; versions start at 1, so an all-zero payload is never valid
SUPPORTED_VERSIONS = (1, 2)  # what the decoder reads (1: GAP8 binaries from before age_at_send_us)
GATE_ROUTE = CpxRoute(destination=int(CpxTarget.STM32), source=int(CpxTarget.GAP8), function=int(CpxFunction.APP))

MAX_IMAGE_SIZE = 1024  # px, either side of the network input
MAX_FPS = 1000.0  # a GAP8 CNN runs at tens of Hz (the paper's at 30); beyond this it is garbage
MAX_INFERENCE_MS = 60000.0  # one minute: anything slower is garbage, not a measurement
_U16 = 0xFFFF
_U32 = 0xFFFFFFFF
_U64 = 0xFFFFFFFFFFFFFFFF
_MAX_TIME_S = 2.0**64 / 1e6  # uint64 microseconds
_HALF = 0x80000000  # 2**31, RFC 1982 serial-number arithmetic for 32-bit numbers


class MessageType(IntEnum):
    DETECTION = 1
    STATUS = 2


class Gap8Flags(IntFlag):
    """Bits of :attr:`Gap8Status.flags`; bits 5-15 are reserved.

    Senders set reserved bits to 0; receivers pass them through untouched,
    so a new bit does not need a protocol version bump.
    """

    CAMERA_OK = 0x0001  # the camera delivers frames
    MODEL_OK = 0x0002  # a model is loaded (model_id is meaningful)
    DETECTING = 0x0004  # the inference loop runs and sends detections
    SIMULATED = 0x0008  # the sender is gatenav's simulated GAP8 (e.g. the oracle), not hardware
    TX_OVERFLOW = 0x0010  # detections were dropped before the UART since the last status


_DETECTION_V1 = struct.Struct("<BBIQHHH8fBf")
_DETECTION = struct.Struct("<BBIQHHH8fBfI")  # version 2: + age_at_send_us
_STATUS = struct.Struct("<BBIQHffIH")  # versions 1 and 2
_CRC = struct.Struct("<I")
DETECTION_PAYLOAD_SIZE = _DETECTION.size + _CRC.size  # 65
DETECTION_PAYLOAD_SIZE_V1 = _DETECTION_V1.size + _CRC.size  # 61
AGE_NOT_MEASURED_US = 0xFFFFFFFF  # age_at_send_us of a sender that does not measure it
STATUS_PAYLOAD_SIZE = _STATUS.size + _CRC.size  # 34
_MIN_PAYLOAD = 2 + _CRC.size
_MAX_PACKET = 512  # nothing on this route is longer; bounds the CPX reassembly buffer


@dataclass(frozen=True, slots=True)
class GateDetection:
    seq: int  # uint32, wraps modulo 2**32
    capture_time_s: float  # capture time of the frame, the GAP8's clock (1 us resolution on the wire)
    # (u, v) network-input pixels, CORNER_ORDER; u right, v down, integer = pixel centre
    corners_px: tuple[tuple[float, float], tuple[float, float], tuple[float, float], tuple[float, float]]
    visible: tuple[bool, bool, bool, bool]
    confidence: float  # gate present, 0..1
    model_id: int  # uint16 id of the model that produced it
    image_size: tuple[int, int] = (160, 160)  # (width, height) of the network input
    # capture -> the message's first byte on the UART, measured by the GAP8 (version 2); None from a
    # version-1 sender or one that does not measure it
    age_at_send_s: float | None = None


@dataclass(frozen=True, slots=True)
class Gap8Status:
    """Heartbeat, ~1 Hz."""

    seq: int
    time_s: float  # when it was sent, the GAP8's clock
    model_id: int
    fps: float  # inference rate
    inference_ms: float
    frames_dropped: int  # uint32
    flags: int  # uint16, Gap8Flags


@dataclass(slots=True)
class GateLinkStats(CpxStats):
    """CPX framing counters (inherited) plus the payload layer's."""

    bad_crc: int = 0  # CRC-32 mismatch
    bad_payload: int = 0  # wrong size, NaN/inf, out of range, reserved bits set
    unknown_version: int = 0  # good CRC, protocol version not known here
    unknown_type: int = 0  # good CRC and version, message type not known here
    wrong_route: int = 0  # CPX packets not GAP8 -> STM32 APP version 0
    duplicates: int = 0  # seq equal to the last accepted one of its type
    reordered: int = 0  # seq older than the last accepted one (stale)
    peer_restarts: int = 0  # stale runs accepted as a restart (restart_after)
    messages_ok: int = 0  # handed out
    messages_v1: int = 0  # of those, protocol version 1 (an older GAP8 binary)


class GateProtocolError(ValueError):
    """A payload that does not decode; ``counter`` names the stats field it counts in."""

    def __init__(self, counter: str, detail: str) -> None:
        super().__init__(f"{counter}: {detail}")
        self.counter = counter


# ---------------------------------------------------------------- encoding


def _uint(name: str, value, maximum: int) -> int:
    if isinstance(value, bool):
        raise ValueError(f"{name} = {value!r} must be an integer, not a bool")
    try:
        v = operator.index(value)
    except TypeError:
        raise ValueError(f"{name} = {value!r} is not an integer") from None
    if not 0 <= v <= maximum:
        raise ValueError(f"{name} = {v} is outside [0, {maximum}]")
    return v


def _float(name: str, value, lo: float, hi: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} = {v!r} is not finite")
    # lo and hi are exactly representable in float32, so a value inside stays inside after rounding
    if not lo <= v <= hi:
        raise ValueError(f"{name} = {v!r} is outside [{lo:g}, {hi:g}]")
    return v


def _time_us(name: str, value) -> int:
    us = round(_float(name, value, 0.0, _MAX_TIME_S) * 1e6)
    if us > _U64:
        raise ValueError(f"{name} = {value!r} does not fit uint64 microseconds")
    return us


def _pair(name: str, value) -> tuple:
    try:
        items = tuple(value)
    except TypeError:
        raise ValueError(f"{name} = {value!r} is not a sequence") from None
    return items


def encode_payload(msg: GateDetection | Gap8Status, version: int = PROTOCOL_VERSION) -> bytes:
    """The application payload (envelope + body + CRC-32) of ``msg``.

    ``version`` 1 writes what an older GAP8 binary sends (a detection then may not carry
    ``age_at_send_s``). Raises ValueError naming the offending field if ``msg`` is invalid.
    """
    if version not in SUPPORTED_VERSIONS:
        raise ValueError(f"protocol version {version!r} is not one of {SUPPORTED_VERSIONS}")
    if isinstance(msg, GateDetection):
        body = _encode_detection(msg, version)
    elif isinstance(msg, Gap8Status):
        body = _encode_status(msg, version)
    else:
        raise TypeError(f"cannot encode {type(msg).__name__}: expected GateDetection or Gap8Status")
    return body + _CRC.pack(zlib.crc32(body))


def encode_message(msg: GateDetection | Gap8Status, version: int = PROTOCOL_VERSION) -> bytes:
    """Complete CPX UART frame(s) of ``msg``, ready for the wire (``version`` as :func:`encode_payload`).

    Raises ValueError naming the offending field if ``msg`` is invalid.
    """
    return encode_packet(GATE_ROUTE, encode_payload(msg, version))


def _age_us(d: GateDetection, version: int) -> int | None:
    if d.age_at_send_s is None:
        return None if version == 1 else AGE_NOT_MEASURED_US
    if version == 1:
        raise ValueError("GateDetection.age_at_send_s needs protocol version 2 (version 1 has no such field)")
    # the largest age below the "not measured" marker: 71.6 minutes
    us = round(_float("GateDetection.age_at_send_s", d.age_at_send_s, 0.0, (AGE_NOT_MEASURED_US - 1) / 1e6) * 1e6)
    return min(us, AGE_NOT_MEASURED_US - 1)


_DETECTION_KIND = int(MessageType.DETECTION)
_MAX_AGE_S = (AGE_NOT_MEASURED_US - 1) / 1e6  # the largest age below the "not measured" marker: 71.6 minutes


def _encode_detection_fast(d: GateDetection, version: int) -> bytes | None:
    """The version-2 body of a detection made of plain Python numbers, as :func:`_encode_detection` packs it
    (the same roundings, the same bytes), or None for anything else: a value out of range, NaN, a numpy
    scalar, a list, ... go the careful way, which converts what it may and names the field it rejects.
    The simulated GAP8 sends ~35 a second; the careful way's per-field checks are most of its ~14 us a message."""
    if version != 2:
        return None
    seq, t, model_id, size, corners, visible, conf, age = (
        d.seq, d.capture_time_s, d.model_id, d.image_size, d.corners_px, d.visible, d.confidence, d.age_at_send_s)
    if not (type(seq) is int and type(model_id) is int and type(t) is float and type(conf) is float
            and type(size) is tuple and len(size) == 2 and type(corners) is tuple and len(corners) == 4
            and type(visible) is tuple and len(visible) == 4):
        return None
    w, h = size
    # chained comparisons are False for NaN and +-inf is out of range: the finiteness checks too
    if not (type(w) is int and type(h) is int and 0 < w <= MAX_IMAGE_SIZE and 0 < h <= MAX_IMAGE_SIZE
            and 0 <= seq <= _U32 and 0 <= model_id <= _U16 and 0.0 <= t <= _MAX_TIME_S and 0.0 <= conf <= 1.0):
        return None
    flat = []
    for corner in corners:
        if type(corner) is not tuple or len(corner) != 2:
            return None
        u, v = corner
        if not (type(u) is float and type(v) is float and -w <= u <= 2 * w and -h <= v <= 2 * h):
            return None
        flat += corner
    mask = 0
    for k, flag in enumerate(visible):
        if type(flag) is not bool:
            return None
        if flag:
            mask |= 1 << k
    if age is None:
        age_us = AGE_NOT_MEASURED_US
    elif type(age) is float and 0.0 <= age <= _MAX_AGE_S:
        age_us = min(round(age * 1e6), AGE_NOT_MEASURED_US - 1)
    else:
        return None
    t_us = round(t * 1e6)
    if t_us > _U64:
        return None
    return _DETECTION.pack(2, _DETECTION_KIND, seq, t_us, model_id, w, h, *flat, mask, conf, age_us)


def _encode_detection(d: GateDetection, version: int) -> bytes:
    fast = _encode_detection_fast(d, version)
    if fast is not None:
        return fast
    seq = _uint("GateDetection.seq", d.seq, _U32)
    t_us = _time_us("GateDetection.capture_time_s", d.capture_time_s)
    model_id = _uint("GateDetection.model_id", d.model_id, _U16)
    size = _pair("GateDetection.image_size", d.image_size)
    if len(size) != 2:
        raise ValueError(f"GateDetection.image_size = {d.image_size!r} is not (width, height)")
    w = _uint("GateDetection.image_size[0]", size[0], MAX_IMAGE_SIZE)
    h = _uint("GateDetection.image_size[1]", size[1], MAX_IMAGE_SIZE)
    if w == 0 or h == 0:
        raise ValueError(f"GateDetection.image_size = {d.image_size!r} must be non-zero")
    corners = _pair("GateDetection.corners_px", d.corners_px)
    if len(corners) != 4:
        raise ValueError(f"GateDetection.corners_px has {len(corners)} corners, expected 4 ({CORNER_ORDER})")
    flat: list[float] = []
    for k, corner in enumerate(corners):
        uv = _pair(f"GateDetection.corners_px[{k}]", corner)
        if len(uv) != 2:
            raise ValueError(f"GateDetection.corners_px[{k}] = {corner!r} is not (u, v)")
        flat.append(_float(f"GateDetection.corners_px[{k}][0] (u, {CORNER_ORDER[k]})", uv[0], -w, 2 * w))
        flat.append(_float(f"GateDetection.corners_px[{k}][1] (v, {CORNER_ORDER[k]})", uv[1], -h, 2 * h))
    visible = _pair("GateDetection.visible", d.visible)
    if len(visible) != 4:
        raise ValueError(f"GateDetection.visible has {len(visible)} flags, expected 4")
    mask = 0
    for k, flag in enumerate(visible):
        if flag not in (True, False):  # bool, numpy bool, 0/1
            raise ValueError(f"GateDetection.visible[{k}] = {flag!r} is not a bool")
        if flag:
            mask |= 1 << k
    confidence = _float("GateDetection.confidence", d.confidence, 0.0, 1.0)
    age_us = _age_us(d, version)
    if version == 1:
        return _DETECTION_V1.pack(1, MessageType.DETECTION, seq, t_us, model_id, w, h, *flat, mask, confidence)
    return _DETECTION.pack(
        version, MessageType.DETECTION, seq, t_us, model_id, w, h, *flat, mask, confidence, age_us
    )


def _encode_status(s: Gap8Status, version: int) -> bytes:
    return _STATUS.pack(
        version,
        MessageType.STATUS,
        _uint("Gap8Status.seq", s.seq, _U32),
        _time_us("Gap8Status.time_s", s.time_s),
        _uint("Gap8Status.model_id", s.model_id, _U16),
        _float("Gap8Status.fps", s.fps, 0.0, MAX_FPS),
        _float("Gap8Status.inference_ms", s.inference_ms, 0.0, MAX_INFERENCE_MS),
        _uint("Gap8Status.frames_dropped", s.frames_dropped, _U32),
        _uint("Gap8Status.flags", s.flags, _U16),
    )


# ---------------------------------------------------------------- decoding


def _parse(data: bytes) -> GateDetection | Gap8Status | str:
    """A validated message, or the name of the counter that rejects it."""
    n = len(data)
    if n < _MIN_PAYLOAD:
        return "bad_payload"
    if zlib.crc32(data[:-4]) != _CRC.unpack_from(data, n - 4)[0]:
        return "bad_crc"
    version = data[0]
    if version not in SUPPORTED_VERSIONS:
        return "unknown_version"
    kind = data[1]
    if kind == MessageType.DETECTION:
        if version == 1:
            if n != DETECTION_PAYLOAD_SIZE_V1:
                return "bad_payload"
            _, _, seq, t_us, model_id, w, h, u0, v0, u1, v1, u2, v2, u3, v3, mask, conf = _DETECTION_V1.unpack_from(data)
            age_us = AGE_NOT_MEASURED_US
        else:
            if n != DETECTION_PAYLOAD_SIZE:
                return "bad_payload"
            (_, _, seq, t_us, model_id, w, h, u0, v0, u1, v1, u2, v2, u3, v3, mask, conf,
             age_us) = _DETECTION.unpack_from(data)
        if not (0 < w <= MAX_IMAGE_SIZE and 0 < h <= MAX_IMAGE_SIZE):
            return "bad_payload"
        # chained comparisons are False for NaN, and +-inf is out of range: this is the finiteness check too
        lo_u, hi_u, lo_v, hi_v = -w, 2 * w, -h, 2 * h
        if not (
            lo_u <= u0 <= hi_u
            and lo_u <= u1 <= hi_u
            and lo_u <= u2 <= hi_u
            and lo_u <= u3 <= hi_u
            and lo_v <= v0 <= hi_v
            and lo_v <= v1 <= hi_v
            and lo_v <= v2 <= hi_v
            and lo_v <= v3 <= hi_v
            and 0.0 <= conf <= 1.0
        ) or mask & 0xF0:
            return "bad_payload"
        return GateDetection(
            seq,
            t_us / 1e6,
            ((u0, v0), (u1, v1), (u2, v2), (u3, v3)),
            (bool(mask & 1), bool(mask & 2), bool(mask & 4), bool(mask & 8)),
            conf,
            model_id,
            (w, h),
            None if age_us == AGE_NOT_MEASURED_US else age_us / 1e6,
        )
    if kind == MessageType.STATUS:
        if n != STATUS_PAYLOAD_SIZE:
            return "bad_payload"
        _, _, seq, t_us, model_id, fps, inf_ms, dropped, flags = _STATUS.unpack_from(data)
        if not (0.0 <= fps <= MAX_FPS and 0.0 <= inf_ms <= MAX_INFERENCE_MS):
            return "bad_payload"
        return Gap8Status(seq, t_us / 1e6, model_id, fps, inf_ms, dropped, flags)
    return "unknown_type"


def decode_payload(data: bytes) -> GateDetection | Gap8Status:
    """Decode and validate one application payload (no sequence check).

    Raises :class:`GateProtocolError` (a ValueError) whose ``counter`` says
    why; :class:`GateLinkDecoder` is the never-raising stream interface.
    """
    result = _parse(bytes(data))
    if isinstance(result, str):
        raise GateProtocolError(result, f"payload of {len(data)} bytes rejected")
    return result


class GateLinkDecoder:
    """Bytes in any chunking -> validated, in-sequence messages out.

    ``feed`` never raises on any bytes. ``stats`` is a live
    :class:`GateLinkStats` (``stats.as_dict()`` for a snapshot).
    ``restart_after=N`` (N >= 2) accepts N consecutive stale messages of one
    type, each newer than the one before, as a peer restart; the default
    (None) drops every stale message until :meth:`reset_sequence`.
    """

    def __init__(self, *, restart_after: int | None = None) -> None:
        if restart_after is not None and restart_after < 2:
            raise ValueError("restart_after must be None or >= 2 (1 would accept every stale message)")
        self.restart_after = restart_after
        self.stats = GateLinkStats()
        self._cpx = CpxDecoder(max_packet_size=_MAX_PACKET, stats=self.stats)
        self._last: dict[type, int | None] = {GateDetection: None, Gap8Status: None}
        self._stale: dict[type, tuple[int | None, int]] = {GateDetection: (None, 0), Gap8Status: (None, 0)}

    def reset_sequence(self) -> None:
        """Forget the last accepted sequence numbers (the peer restarted)."""
        for kind in self._last:
            self._last[kind] = None
            self._stale[kind] = (None, 0)

    def reset(self) -> None:
        """A new connection: drop any partly received frame and forget the sequence numbers; the
        counters carry on."""
        self._cpx.reset()
        self.reset_sequence()

    def feed(self, data: bytes) -> list[GateDetection | Gap8Status]:
        out = []
        for packet in self._cpx.feed(data):
            msg = self._accept(packet)
            if msg is not None:
                out.append(msg)
        return out

    def _accept(self, packet: CpxPacket) -> GateDetection | Gap8Status | None:
        st = self.stats
        if packet.route != GATE_ROUTE:
            st.wrong_route += 1
            return None
        msg = _parse(packet.data)
        if isinstance(msg, str):
            setattr(st, msg, getattr(st, msg) + 1)
            return None
        kind = type(msg)
        old = packet.data[0] == 1
        last = self._last[kind]
        if last is not None:
            d = (msg.seq - last) & _U32
            if d == 0:
                st.duplicates += 1
                return None
            if d >= _HALF and not self._restarted(kind, msg.seq):
                st.reordered += 1
                return None
        self._last[kind] = msg.seq
        self._stale[kind] = (None, 0)
        st.messages_ok += 1
        st.messages_v1 += old
        return msg

    def _restarted(self, kind: type, seq: int) -> bool:
        if self.restart_after is None:
            return False
        prev, run = self._stale[kind]
        run = run + 1 if prev is not None and 0 < ((seq - prev) & _U32) < _HALF else 1
        if run >= self.restart_after:
            self.stats.peer_restarts += 1
            return True
        self._stale[kind] = (seq, run)
        return False
