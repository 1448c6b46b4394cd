"""Gate-detection link protocol over CPX: round trip, hostile input, sequences (property-based)."""

import random
import re
import struct
import zlib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gatenav.hal.aideck.cpx import CPX_CTS, CpxFunction, CpxRoute, CpxTarget, encode_packet
from gatenav.hal.aideck.gate_protocol import (
    AGE_NOT_MEASURED_US,
    CORNER_ORDER,
    DETECTION_PAYLOAD_SIZE,
    DETECTION_PAYLOAD_SIZE_V1,
    GATE_ROUTE,
    PROTOCOL_VERSION,
    STATUS_PAYLOAD_SIZE,
    SUPPORTED_VERSIONS,
    Gap8Flags,
    Gap8Status,
    GateDetection,
    GateLinkDecoder,
    GateProtocolError,
    decode_payload,
    encode_message,
    encode_payload,
)

FAST = settings(max_examples=150, deadline=None, database=None)
U32 = 2**32
DOC = Path(__file__).resolve().parents[1] / "docs" / "uart.md"

times = st.integers(0, 2**50).map(lambda us: us / 1e6)  # exact through uint64 microseconds
# exact through uint32 microseconds, the "not measured" marker excluded; or not measured at all
ages = st.one_of(st.none(), st.integers(0, AGE_NOT_MEASURED_US - 1).map(lambda us: us / 1e6))


@st.composite
def detections(draw, seq=None, age=ages):
    w = draw(st.integers(1, 1024))
    h = draw(st.integers(1, 1024))
    corners = tuple(
        (draw(st.floats(-w, 2 * w, width=32)), draw(st.floats(-h, 2 * h, width=32))) for _ in CORNER_ORDER
    )
    return GateDetection(
        seq=draw(st.integers(0, U32 - 1)) if seq is None else seq,
        capture_time_s=draw(times),
        corners_px=corners,
        visible=tuple(draw(st.booleans()) for _ in range(4)),
        confidence=draw(st.floats(0.0, 1.0, width=32)),
        model_id=draw(st.integers(0, 0xFFFF)),
        image_size=(w, h),
        age_at_send_s=draw(age),
    )


@st.composite
def statuses(draw, seq=None):
    return Gap8Status(
        seq=draw(st.integers(0, U32 - 1)) if seq is None else seq,
        time_s=draw(times),
        model_id=draw(st.integers(0, 0xFFFF)),
        fps=draw(st.floats(0.0, 1000.0, width=32)),
        inference_ms=draw(st.floats(0.0, 60000.0, width=32)),
        frames_dropped=draw(st.integers(0, U32 - 1)),
        flags=draw(st.integers(0, 0xFFFF)),
    )


messages = st.one_of(detections(), statuses())
# what a version-1 GAP8 can send: detections without age_at_send_s
messages_v1 = st.one_of(detections(age=st.none()), statuses())


@st.composite
def versioned(draw):
    """(message, protocol version): either version, as a mixed old/new stream would carry them."""
    version = draw(st.sampled_from(SUPPORTED_VERSIONS))
    return draw(messages if version == 2 else messages_v1), version


def det(seq, **kw):
    fields = dict(
        seq=seq,
        capture_time_s=seq * 33_333 / 1e6,  # whole microseconds: survives the wire exactly
        corners_px=((40.0, 40.0), (40.0, 120.0), (120.0, 120.0), (120.0, 40.0)),
        visible=(True, True, True, True),
        confidence=0.875,  # float32-exact, so decoded == sent
        model_id=7,
    )
    fields.update(kw)
    return GateDetection(**fields)


def status(seq, **kw):
    fields = dict(seq=seq, time_s=1.0, model_id=7, fps=30.0, inference_ms=25.0, frames_dropped=0, flags=0)
    fields.update(kw)
    return Gap8Status(**fields)


def numbered(msgs):
    """Give the messages increasing, independent per-type sequence numbers."""
    out, counters = [], {GateDetection: 0, Gap8Status: 0}
    for m in msgs:
        kind = type(m)
        out.append(m.__class__(**{**_fields(m), "seq": counters[kind]}))
        counters[kind] += 1
    return out


def _fields(m):
    return {name: getattr(m, name) for name in m.__slots__}


def raw_detection(*values, version=1, kind=1, fmt="<BBIQHHH8fBf", extra=b""):
    body = struct.pack(fmt, version, kind, *values) + extra
    return encode_packet(GATE_ROUTE, body + struct.pack("<I", zlib.crc32(body)))


GOOD_DET = (1, 1000, 7, 160, 160, 40.0, 40.0, 40.0, 120.0, 120.0, 120.0, 120.0, 40.0, 0x0F, 0.9)


# ---------------------------------------------------------------- round trip


@settings(max_examples=300, deadline=None, database=None)
@given(messages)
def test_round_trip(msg):
    wire = encode_message(msg)
    dec = GateLinkDecoder()
    assert dec.feed(wire) == [msg]
    assert decode_payload(encode_payload(msg)) == msg
    assert dec.stats.messages_ok == 1 and dec.stats.frames_ok == 1 and dec.stats.messages_v1 == 0


@settings(max_examples=200, deadline=None, database=None)
@given(messages_v1)
def test_version_1_round_trip(msg):
    """An older GAP8 binary: version-1 messages decode (a detection with age_at_send_s None) and count."""
    wire = encode_message(msg, version=1)
    assert wire[4] == 1
    dec = GateLinkDecoder()
    assert dec.feed(wire) == [msg]
    assert decode_payload(encode_payload(msg, version=1)) == msg
    assert dec.stats.messages_ok == dec.stats.messages_v1 == 1


@FAST
@given(detections())
def test_detection_is_one_cpx_frame(d):
    wire = encode_message(d)
    assert PROTOCOL_VERSION == 2 and wire[4] == 2
    assert len(wire) == DETECTION_PAYLOAD_SIZE + 5 == 70
    assert wire[0] == 0xFF and wire[1] == DETECTION_PAYLOAD_SIZE + 2
    assert wire[2] == 0x01 | 4 << 3 | 0x40 and wire[3] == 0x05  # STM32 <- GAP8, lastPacket, APP
    assert len(encode_message(status(0))) == STATUS_PAYLOAD_SIZE + 5
    if d.age_at_send_s is None:
        assert len(encode_message(d, version=1)) == DETECTION_PAYLOAD_SIZE_V1 + 5 == 66


def test_version_2_is_version_1_plus_the_age_at_send():
    """The layouts agree up to byte 57; version 2 inserts age_at_send_us before the CRC."""
    v1 = encode_payload(det(9), version=1)
    v2 = encode_payload(det(9, age_at_send_s=0.052))
    assert v1[1:57] == v2[1:57] and (v1[0], v2[0]) == (1, 2)
    assert struct.unpack_from("<I", v2, 57)[0] == 52_000
    assert struct.unpack_from("<I", encode_payload(det(9)), 57)[0] == AGE_NOT_MEASURED_US
    assert decode_payload(encode_payload(det(9))).age_at_send_s is None


def test_decoded_types():
    d = GateLinkDecoder().feed(encode_message(det(3, visible=(1, 0, True, False))))[0]
    assert d.visible == (True, False, True, False)
    assert all(type(x) is float for c in d.corners_px for x in c)
    assert type(d.seq) is int and d.image_size == (160, 160)
    s = GateLinkDecoder().feed(encode_message(status(0, flags=Gap8Flags.CAMERA_OK | Gap8Flags.SIMULATED)))[0]
    assert Gap8Flags(s.flags) == Gap8Flags.CAMERA_OK | Gap8Flags.SIMULATED


def test_capture_time_has_microsecond_resolution():
    d = GateLinkDecoder().feed(encode_message(det(1, capture_time_s=1 / 30, age_at_send_s=1 / 7)))[0]
    assert abs(d.capture_time_s - 1 / 30) <= 0.5e-6
    assert abs(d.age_at_send_s - 1 / 7) <= 0.5e-6


# ---------------------------------------------------------------- corruption


@settings(max_examples=400, deadline=None, database=None)
@given(versioned(), st.data())
def test_any_single_byte_corruption_is_rejected(item, data):
    msg, version = item
    frame = encode_message(msg, version)
    pos = data.draw(st.integers(0, len(frame) - 1))
    value = data.draw(st.integers(0, 255).filter(lambda v: v != frame[pos]))
    bad = bytearray(frame)
    bad[pos] = value
    dec = GateLinkDecoder()
    assert dec.feed(bytes(bad)) == []
    assert dec.feed(bytes(103)) == []  # completes whatever the corruption left pending
    assert dec.stats.messages_ok == 0
    assert dec.feed(frame) == [msg]  # and recovers


clean_garbage = st.binary(max_size=40).map(lambda b: b.replace(b"\xff", b"\x00"))


@FAST
@given(st.lists(st.tuples(clean_garbage, versioned(), st.booleans()), max_size=10), clean_garbage)
def test_garbage_between_frames_yields_exactly_the_messages(items, tail):
    """A mixed old/new stream (an old and a new GAP8 binary, one after the other or both on a sniffed
    link) with garbage and CTS tokens between the frames."""
    msgs = numbered([m for _, (m, _), _ in items])
    versions = [v for _, (_, v), _ in items]
    stream = b"".join(g + (CPX_CTS if cts else b"") + encode_message(m, v)
                      for (g, _, cts), m, v in zip(items, msgs, versions))
    dec = GateLinkDecoder()
    assert dec.feed(stream + tail) == msgs
    s = dec.stats
    assert s.messages_ok == s.frames_ok == len(msgs)
    assert s.messages_v1 == versions.count(1)
    assert s.cts == sum(cts for _, _, cts in items)
    assert s.bytes_skipped == sum(len(g) for g, _, _ in items) + len(tail)


@settings(max_examples=200, deadline=None, database=None)
@given(st.binary(min_size=1, max_size=2000))
def test_arbitrary_garbage_yields_no_message(garbage):
    dec = GateLinkDecoder()
    assert dec.feed(garbage) == []
    assert dec.feed(bytes(103)) == []
    assert dec.stats.messages_ok == 0


@FAST
@given(
    st.lists(st.tuples(st.binary(max_size=30), versioned()), max_size=8),
    st.lists(st.integers(1, 70), max_size=30),
)
def test_any_chunking_gives_the_same_result(items, chunks):
    # arbitrary garbage here (0xFF included): whatever it does, chunking must not change it
    msgs = numbered([m for _, (m, _) in items])
    stream = b"".join(g + encode_message(m, v) for (g, (_, v)), m in zip(items, msgs))

    def run(sizes):
        dec, out, pos = GateLinkDecoder(), [], 0
        for n in sizes:
            out += dec.feed(stream[pos : pos + n])
            pos += n
        out += dec.feed(stream[pos:])
        return out, dec.stats.as_dict()

    whole = run([])
    assert run(chunks) == whole
    assert run([1] * len(stream)) == whole


# ---------------------------------------------------------------- payload validation


def test_raw_helper_builds_a_valid_detection():
    dec = GateLinkDecoder()
    assert len(dec.feed(raw_detection(*GOOD_DET))) == 1
    (d,) = dec.feed(raw_detection(2, *GOOD_DET[1:], 33_000, version=2, fmt="<BBIQHHH8fBfI"))
    assert d.age_at_send_s == 0.033 and dec.stats.messages_v1 == 1


def _with(index, value):
    v = list(GOOD_DET)
    v[index] = value
    return v


NAN, INF = float("nan"), float("inf")
BAD_DETECTIONS = {
    **{f"corner{k}_{x}": _with(5 + k, x) for k in range(8) for x in (NAN, INF, -INF)},
    "u_too_far_right": _with(5, 320.5),
    "u_too_far_left": _with(7, -160.5),
    "v_too_low": _with(12, 320.5),
    "invisible_corner_out_of_range": _with(11, 1e6),
    "confidence_nan": _with(14, NAN),
    "confidence_inf": _with(14, INF),
    "confidence_above_1": _with(14, 1.5),
    "confidence_negative": _with(14, -0.01),
    "width_zero": _with(3, 0),
    "height_zero": _with(4, 0),
    "width_too_big": _with(3, 1025),
    "reserved_visible_bits": _with(13, 0x1F),
}


@pytest.mark.parametrize("version", SUPPORTED_VERSIONS)
@pytest.mark.parametrize("name", sorted(BAD_DETECTIONS))
def test_bad_detection_values_are_dropped(name, version):
    values = list(BAD_DETECTIONS[name])
    if name == "invisible_corner_out_of_range":
        values[13] = 0b0111  # TR (corner 3) not visible: still must be in range
    extra = {} if version == 1 else {"fmt": "<BBIQHHH8fBfI"}
    dec = GateLinkDecoder()
    assert dec.feed(raw_detection(*values, *([20_000] if version == 2 else []), version=version, **extra)) == []
    assert dec.stats.bad_payload == 1 and dec.stats.bad_crc == 0 and dec.stats.frames_ok == 1
    assert dec.feed(encode_message(det(5))) == [det(5)]


def test_invisible_corner_outside_the_image_is_accepted():
    values = _with(11, -150.0)  # TR u, within [-W, 2W]
    values[13] = 0b0111
    (d,) = GateLinkDecoder().feed(raw_detection(*values))
    assert d.visible == (True, True, True, False) and d.corners_px[3] == (-150.0, 40.0)


@pytest.mark.parametrize(
    "field,value",
    [("fps", float("nan")), ("fps", float("inf")), ("fps", -1.0), ("fps", 1001.0),
     ("inference_ms", float("nan")), ("inference_ms", -0.5), ("inference_ms", 1e9)],
)
def test_bad_status_values_are_dropped(field, value):
    values = {"seq": 1, "t": 10, "model": 7, "fps": 30.0, "inference_ms": 20.0, "dropped": 0, "flags": 0}
    values[field] = value
    body = struct.pack("<BBIQHffIH", 1, 2, *values.values())
    dec = GateLinkDecoder()
    assert dec.feed(encode_packet(GATE_ROUTE, body + struct.pack("<I", zlib.crc32(body)))) == []
    assert dec.stats.bad_payload == 1


def test_wrong_sizes_are_bad_payload():
    dec = GateLinkDecoder()
    assert dec.feed(raw_detection(*GOOD_DET, extra=b"\x00")) == []
    body = b"\x01\x01"
    assert dec.feed(encode_packet(GATE_ROUTE, body + struct.pack("<I", zlib.crc32(body)))) == []
    assert dec.feed(encode_packet(GATE_ROUTE, b"\x01\x01\x00")) == []  # too short to hold a CRC
    # each version has its own size: a version-1 body labelled 2, and a version-2 body labelled 1
    assert dec.feed(raw_detection(*GOOD_DET, version=2)) == []
    assert dec.feed(raw_detection(*GOOD_DET, 0, version=1, fmt="<BBIQHHH8fBfI")) == []
    assert dec.stats.bad_payload == 5
    with pytest.raises(GateProtocolError) as err:
        decode_payload(b"\x01")
    assert err.value.counter == "bad_payload"


def test_unknown_version_and_type_are_counted():
    dec = GateLinkDecoder()
    assert dec.feed(raw_detection(*GOOD_DET, version=3)) == []
    assert dec.feed(raw_detection(*GOOD_DET, version=0)) == []
    assert dec.feed(raw_detection(*GOOD_DET, kind=9)) == []
    assert dec.stats.unknown_version == 2 and dec.stats.unknown_type == 1
    assert dec.stats.bad_crc == 0 and dec.stats.messages_ok == 0


def test_bad_crc_is_counted():
    payload = bytearray(encode_payload(det(1)))
    payload[10] ^= 0x40
    dec = GateLinkDecoder()
    assert dec.feed(encode_packet(GATE_ROUTE, bytes(payload))) == []  # the CPX XOR is fine, the CRC is not
    assert dec.stats.bad_crc == 1 and dec.stats.frames_ok == 1


def test_double_error_that_fools_the_xor_is_caught_by_the_crc():
    frame = bytearray(encode_message(det(1)))
    frame[20] ^= 0x10
    frame[30] ^= 0x10  # XOR of the frame unchanged
    dec = GateLinkDecoder()
    assert dec.feed(bytes(frame)) == []
    assert dec.stats.frames_ok == 1 and dec.stats.bad_crc == 1


def test_wrong_route_is_counted():
    payload = encode_payload(det(1))
    dec = GateLinkDecoder()
    for route in (
        CpxRoute(CpxTarget.HOST, CpxTarget.GAP8, CpxFunction.APP),
        CpxRoute(CpxTarget.STM32, CpxTarget.ESP32, CpxFunction.APP),
        CpxRoute(CpxTarget.STM32, CpxTarget.GAP8, CpxFunction.CONSOLE),
        CpxRoute(CpxTarget.STM32, CpxTarget.GAP8, CpxFunction.APP, version=1),
    ):
        assert dec.feed(encode_packet(route, payload)) == []
    assert dec.stats.wrong_route == 4
    assert dec.feed(encode_packet(GATE_ROUTE, payload)) == [det(1)]


# ---------------------------------------------------------------- sequence numbers


def seqs_out(decoder, msgs):
    return [m.seq for m in decoder.feed(b"".join(encode_message(m) for m in msgs))]


def test_duplicates_and_reordered_are_dropped():
    dec = GateLinkDecoder()
    assert seqs_out(dec, [det(s) for s in (5, 5, 4, 6, 6, 7, 3, 8)]) == [5, 6, 7, 8]
    assert dec.stats.duplicates == 2 and dec.stats.reordered == 2 and dec.stats.messages_ok == 4


def test_duplicated_frame_on_the_wire():
    frame = encode_message(det(10))
    dec = GateLinkDecoder()
    assert dec.feed(frame + frame) == [det(10)]
    assert dec.stats.duplicates == 1


def test_wrap_around_is_accepted():
    dec = GateLinkDecoder()
    assert seqs_out(dec, [det(s % U32) for s in range(U32 - 3, U32 + 3)]) == [U32 - 3, U32 - 2, U32 - 1, 0, 1, 2]
    assert seqs_out(dec, [det(U32 - 1)]) == []  # older than 2 across the wrap
    assert dec.stats.reordered == 1


@FAST
@given(st.integers(0, U32 - 1), st.lists(st.integers(1, 2**31 - 1), max_size=20))
def test_any_forward_step_is_accepted(start, steps):
    seqs = [start]
    for s in steps:
        seqs.append((seqs[-1] + s) % U32)
    dec = GateLinkDecoder()
    assert seqs_out(dec, [det(s) for s in seqs]) == seqs
    # half the circle back is stale (RFC 1982 leaves exactly 2**31 undefined; we call it stale)
    assert seqs_out(dec, [det((seqs[-1] + 2**31) % U32)]) == []


def test_sequences_are_independent_per_type():
    dec = GateLinkDecoder()
    out = dec.feed(encode_message(det(100)) + encode_message(status(0)) + encode_message(det(101)))
    assert [type(m) for m in out] == [GateDetection, Gap8Status, GateDetection]
    assert seqs_out(dec, [status(0), status(1)]) == [1]
    assert dec.stats.duplicates == 1


def test_reset_sequence_for_a_restarted_peer():
    dec = GateLinkDecoder()
    assert seqs_out(dec, [det(1000), status(50)]) == [1000, 50]
    assert seqs_out(dec, [det(0), status(0)]) == []
    dec.reset_sequence()
    assert seqs_out(dec, [det(0), status(0), det(1)]) == [0, 0, 1]


def test_restart_after_accepts_a_run_of_increasing_stale_messages():
    dec = GateLinkDecoder(restart_after=3)
    assert seqs_out(dec, [det(s) for s in (1000, 0, 1, 2, 3)]) == [1000, 2, 3]
    assert dec.stats.peer_restarts == 1 and dec.stats.reordered == 2
    # a single late message does not trigger it
    assert seqs_out(dec, [det(1), det(4)]) == [4]
    with pytest.raises(ValueError):
        GateLinkDecoder(restart_after=1)


# ---------------------------------------------------------------- encoder validation


@pytest.mark.parametrize(
    "msg,field",
    [
        (det(-1), "seq"),
        (det(U32), "seq"),
        (det(True), "seq"),
        (det(1, capture_time_s=-0.1), "capture_time_s"),
        (det(1, capture_time_s=float("nan")), "capture_time_s"),
        (det(1, capture_time_s=float("inf")), "capture_time_s"),
        (det(1, model_id=70000), "model_id"),
        (det(1, image_size=(0, 160)), "image_size"),
        (det(1, image_size=(160, 1025)), "image_size"),
        (det(1, image_size=(160,)), "image_size"),
        (det(1, corners_px=((1.0, 1.0),) * 3), "corners_px"),
        (det(1, corners_px=((1.0, 1.0), (1.0, 1.0), (float("nan"), 1.0), (1.0, 1.0))), "corners_px[2][0]"),
        (det(1, corners_px=((1.0, 1.0), (1.0, 1.0), (1.0, 1.0), (1.0, 321.0))), "corners_px[3][1]"),
        (det(1, corners_px=((1.0, 1.0, 1.0),) * 4), "corners_px[0]"),
        (det(1, visible=(True, True, True)), "visible"),
        (det(1, visible=(True, True, True, 0.5)), "visible[3]"),
        (det(1, confidence=1.01), "confidence"),
        (det(1, confidence=float("nan")), "confidence"),
        (det(1, age_at_send_s=-0.001), "age_at_send_s"),
        (det(1, age_at_send_s=float("nan")), "age_at_send_s"),
        (det(1, age_at_send_s=4295.0), "age_at_send_s"),  # past uint32 microseconds
        (det(1, age_at_send_s="late"), "age_at_send_s"),
        (status(1, fps=-1.0), "fps"),
        (status(1, inference_ms=float("inf")), "inference_ms"),
        (status(1, frames_dropped=U32), "frames_dropped"),
        (status(1, flags=0x10000), "flags"),
        (status(1, time_s="soon"), "time_s"),
    ],
)
def test_encoder_rejects_invalid_messages_naming_the_field(msg, field):
    with pytest.raises(ValueError, match=re.escape(field)):
        encode_message(msg)


def test_encoder_rejects_other_types():
    with pytest.raises(TypeError):
        encode_message(object())


def test_encoder_versions():
    with pytest.raises(ValueError, match="age_at_send_s needs protocol version 2"):
        encode_message(det(1, age_at_send_s=0.05), version=1)  # version 1 has nowhere to put it
    for bad in (0, 3, "2"):
        with pytest.raises(ValueError, match="protocol version"):
            encode_message(det(1), version=bad)


def test_encoder_accepts_numpy_values():
    import numpy as np

    corners = np.array([[40.0, 40.0], [40.0, 120.0], [120.0, 120.0], [120.0, 40.0]], dtype=np.float32)
    d = det(np.uint32(3), corners_px=corners, visible=np.array([True, False, True, True]), confidence=np.float32(0.5))
    (out,) = GateLinkDecoder().feed(encode_message(d))
    assert out.seq == 3 and out.corners_px[1] == (40.0, 120.0) and out.visible == (True, False, True, True)


# ---------------------------------------------------------------- fuzz (CI-sized; benchmarks/ has the big one)


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _mutate(rng, frame: bytes) -> bytes:
    b = bytearray(frame)
    op = rng.randrange(6)
    i = rng.randrange(len(b))
    if op == 0:
        b[i] ^= 1 << rng.randrange(8)  # bit flip
    elif op == 1:
        del b[i]  # dropped byte
    elif op == 2:
        b.insert(i, rng.randrange(256))  # inserted byte
    elif op == 3:
        b[i:i] = b[i : i + rng.randrange(1, 8)]  # duplicated bytes
    elif op == 4:
        del b[rng.randrange(1, len(b)) :]  # truncated frame
    else:
        b[i] = rng.randrange(256)  # overwritten byte
    return bytes(b)


def test_fuzz_random_and_mutated_bytes():
    rng = random.Random(1234)
    dec = GateLinkDecoder()
    assert dec.feed(rng.randbytes(50_000)) == []
    sent, stream, seq = set(), bytearray(), 0
    while len(stream) < 50_000:
        seq += 1
        version = rng.choice(SUPPORTED_VERSIONS)  # an old and a new GAP8 binary on one stream
        if rng.random() < 0.9:
            corners = tuple((f32(rng.uniform(-100, 300)), f32(rng.uniform(-100, 300))) for _ in range(4))
            age = rng.randrange(200_000) / 1e6 if version == 2 and rng.random() < 0.8 else None
            msg = det(seq, confidence=f32(rng.random()), corners_px=corners, age_at_send_s=age)
        else:
            msg = status(seq, fps=f32(rng.uniform(0, 60)), frames_dropped=rng.randrange(U32))
        frame = encode_message(msg, version)
        sent.add(msg)
        r = rng.random()
        if r < 0.3:
            frame = _mutate(rng, frame)
        elif r < 0.35:
            frame = frame + frame  # duplicated frame
        elif r < 0.4:
            frame = rng.randbytes(rng.randrange(1, 30)) + frame
        stream += frame
    got = []
    pos = 0
    while pos < len(stream):
        n = rng.randrange(1, 200)
        got += dec.feed(bytes(stream[pos : pos + n]))
        pos += n
    assert got, "nothing survived"
    assert all(m in sent for m in got)
    assert len(got) == len(set(got))
    s = dec.stats
    assert s.messages_ok == len(got) and s.duplicates > 0 and s.bad_checksum > 0
    assert 0 < s.messages_v1 < s.messages_ok  # both versions came through
    assert any(isinstance(m, GateDetection) and m.age_at_send_s is not None for m in got)


# ---------------------------------------------------------------- docs


def hexdump(data: bytes) -> str:
    return "\n".join(f"{i:04x}  {data[i:i + 16].hex(' ')}" for i in range(0, len(data), 16))


DOC_EXAMPLE = GateDetection(
    seq=1234,
    capture_time_s=12.345678,
    corners_px=((52.5, 38.25), (50.0, 121.75), (111.5, 123.0), (163.5, 36.5)),
    visible=(True, True, True, False),
    confidence=0.875,
    model_id=1,
    image_size=(160, 160),
    age_at_send_s=0.052,
)


def test_doc_hexdump_is_the_encoder_output():
    text = DOC.read_text()
    block = re.search(r"<!-- example-detection-hexdump -->\s*```text\n(.*?)```", text, re.S)
    assert block, "docs/uart.md lost its example hexdump"
    assert block.group(1).strip() == hexdump(encode_message(DOC_EXAMPLE))
    assert GateLinkDecoder().feed(encode_message(DOC_EXAMPLE)) == [DOC_EXAMPLE]


def test_the_fast_detection_encoder_packs_the_careful_ones_bytes():
    """``_encode_detection_fast`` (plain Python numbers) against the field-by-field encoder with it switched
    off, on random messages with values at and past every range's edge: the same bytes where it packs, None
    (the careful way then converts or names the field) wherever the careful way would convert or refuse."""
    import math

    import numpy as np

    import gatenav.hal.aideck.gate_protocol as gp

    def careful(d):
        fast = gp._encode_detection_fast
        gp._encode_detection_fast = lambda d, v: None
        try:
            return gp._encode_detection(d, 2)
        except ValueError as err:
            return err
        finally:
            gp._encode_detection_fast = fast

    rng = random.Random(3)

    def num(lo, hi):  # mostly inside; now and then on an edge, just past it, NaN, inf or -0.0
        if rng.random() < 0.95:
            return rng.uniform(lo, hi)
        return rng.choice([float(lo), float(hi), lo - 1e-9, hi + 1e-9, math.nan, math.inf, -0.0])

    packed = fell_back = 0
    for i in range(4000):
        w, h = rng.choice([(160, 160), (324, 244), (1024, 1)] * 5 + [(0, 160), (1025, 160)])
        corners = tuple((num(-w, 2 * w), num(-h, 2 * h)) for _ in range(4))
        if i % 50 == 0:
            corners = tuple(list(c) for c in corners)  # lists: the careful way takes them
        visible = tuple(rng.random() < 0.7 for _ in range(4))
        if i % 40 == 1:
            visible = tuple(np.bool_(v) for v in visible)
        d = GateDetection(
            seq=rng.choice([0, 7, 0xFFFFFFFF, 12345] * 5 + [0x100000000, -1]), capture_time_s=num(0.0, 3e5),
            corners_px=corners, visible=visible, confidence=num(0.0, 1.0),
            model_id=rng.choice([0, 3, 0xFFFF] * 5 + [0x10000, np.uint16(4)]), image_size=(w, h),
            age_at_send_s=rng.choice([None, num(0.0, 4294.967294), 0.02] * 3 + [np.float64(0.01), 4294.9672945]))
        want = careful(d)
        got = gp._encode_detection_fast(d, 2)
        plain = i % 50 != 0 and i % 40 != 1 and type(d.model_id) is int and type(d.age_at_send_s) is not np.float64
        if got is None:
            # only what the careful way refuses, or would have to convert
            assert not plain or isinstance(want, ValueError), d
            fell_back += 1
            continue
        packed += 1
        assert got == want, d
    assert packed > 200 and fell_back > 1000  # both ways, often
    assert gp._encode_detection_fast(d, 1) is None  # version 1: the careful way
