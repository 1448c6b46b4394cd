"""CPX UART framing codec: format, robustness, reassembly (property-based)."""

import functools
import operator

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gatenav.hal.aideck.cpx import (
    CPX_CTS,
    CPX_MAX_DATA,
    CpxDecoder,
    CpxFunction,
    CpxPacket,
    CpxRoute,
    CpxTarget,
    encode_frame,
    encode_packet,
)

FAST = settings(max_examples=150, deadline=None, database=None)

routes = st.builds(
    CpxRoute,
    destination=st.integers(0, 7),
    source=st.integers(0, 7),
    function=st.integers(0, 63),
    version=st.integers(0, 3),
)
small_data = st.binary(max_size=CPX_MAX_DATA)
any_data = st.binary(max_size=400)
# garbage that cannot start a frame by itself: no 0xFF anywhere
clean_garbage = st.binary(max_size=40).map(lambda b: b.replace(b"\xff", b"\x00"))

APP = CpxRoute(destination=CpxTarget.STM32, source=CpxTarget.GAP8, function=CpxFunction.APP)


def xor(data: bytes) -> int:
    return functools.reduce(operator.xor, data, 0)


def decode_all(stream: bytes, chunks=None):
    dec = CpxDecoder()
    out = []
    if chunks is None:
        out += dec.feed(stream)
    else:
        pos = 0
        for size in chunks:
            out += dec.feed(stream[pos : pos + size])
            pos += size
        out += dec.feed(stream[pos:])
    return out, dec


def test_frame_layout_matches_reference():
    frame = encode_frame(APP, b"\x01\x02\x03")
    # FF, length = 2 + 3, route0 = dest 1 | source 4 << 3 | last << 6, route1 = APP | version 0 << 6
    assert frame[:4] == bytes([0xFF, 5, 0x01 | 4 << 3 | 1 << 6, 0x05])
    assert frame[4:7] == b"\x01\x02\x03"
    assert frame[7] == xor(frame[:7])
    assert len(frame) == 8
    assert encode_frame(APP, b"", last_packet=False)[2] == 0x01 | 4 << 3


def test_cts_is_length_zero():
    assert CPX_CTS == b"\xff\x00"


@FAST
@given(routes, any_data)
def test_round_trip_and_fragmentation(route, data):
    wire = encode_packet(route, data)
    n_frames = max(1, -(-len(data) // CPX_MAX_DATA))
    # walk the frames: each <= MTU, lastPacket only on the last
    pos, frames = 0, []
    while pos < len(wire):
        length = wire[pos + 1]
        assert wire[pos] == 0xFF and 2 <= length <= 100
        frames.append(wire[pos : pos + length + 3])
        pos += length + 3
    assert len(frames) == n_frames
    assert [bool(f[2] & 0x40) for f in frames] == [False] * (n_frames - 1) + [True]
    out, dec = decode_all(wire)
    assert out == [CpxPacket(route, data)]
    assert dec.stats.frames_ok == n_frames
    assert dec.stats.bytes_skipped == 0 and dec.stats.resyncs == 0 and dec.pending == 0


@settings(max_examples=300, deadline=None, database=None)
@given(routes, small_data, st.data())
def test_single_byte_corruption_is_rejected(route, data, draw):
    frame = encode_frame(route, data)
    # the length byte (index 1) is left out: a corrupted length moves the XOR to another
    # byte, which matches by chance 1 in 256 - that is what the payload CRC-32 is for
    # (test_gate_protocol covers every position)
    pos = draw.draw(st.sampled_from([0] + list(range(2, len(frame)))))
    value = draw.draw(st.integers(0, 255).filter(lambda v: v != frame[pos]))
    bad = bytearray(frame)
    bad[pos] = value
    out, dec = decode_all(bytes(bad) + bytes(103))  # zero padding completes any pending frame
    assert out == []
    assert dec.stats.frames_ok == 0
    # and the decoder recovers for the next good frame
    assert dec.feed(frame) == [CpxPacket(route, data)]


@FAST
@given(routes, small_data, st.integers(0, 255))
def test_corrupted_length_never_yields_the_original(route, data, value):
    frame = bytearray(encode_frame(route, data))
    if value == frame[1]:
        return
    frame[1] = value
    out, _ = decode_all(bytes(frame) + bytes(103))
    assert CpxPacket(route, data) not in out


@FAST
@given(st.lists(st.tuples(clean_garbage, routes, any_data), max_size=8), clean_garbage)
def test_garbage_between_packets_yields_exactly_the_packets(items, tail):
    stream = b"".join(g + encode_packet(r, d) for g, r, d in items) + tail
    out, dec = decode_all(stream)
    assert out == [CpxPacket(r, d) for _, r, d in items]
    assert dec.stats.bytes_skipped == sum(len(g) for g, _, _ in items) + len(tail)
    assert dec.stats.bad_checksum == dec.stats.bad_length == 0
    assert dec.stats.reassembly_dropped == 0


@FAST
@given(st.binary(max_size=600), routes, small_data)
def test_arbitrary_garbage_never_raises_and_flushes(garbage, route, data):
    dec = CpxDecoder()
    dec.feed(garbage)
    dec.feed(bytes(103))  # any frame started in the garbage is now complete or rejected
    assert dec.pending == 0
    assert dec.stats.bytes_skipped <= len(garbage) + 103
    assert dec.feed(encode_packet(route, data)) == [CpxPacket(route, data)]


@FAST
@given(
    st.lists(st.tuples(clean_garbage, routes, any_data, st.booleans()), max_size=6),
    st.binary(max_size=30),
    st.lists(st.integers(0, 50), max_size=40),
)
def test_any_chunking_gives_the_same_result(items, tail, chunks):
    stream = b"".join(g + (CPX_CTS if cts else b"") + encode_packet(r, d) for g, r, d, cts in items) + tail
    whole, dec_whole = decode_all(stream)
    chunked, dec_chunked = decode_all(stream, chunks)
    bytewise, dec_bytewise = decode_all(stream, [1] * len(stream))
    assert whole == chunked == bytewise
    assert dec_whole.stats.as_dict() == dec_chunked.stats.as_dict() == dec_bytewise.stats.as_dict()
    assert dec_whole.pending == dec_chunked.pending == dec_bytewise.pending


def test_cts_tokens_are_ignored_and_counted():
    a = encode_packet(APP, b"hello")
    stream = CPX_CTS + a + CPX_CTS + CPX_CTS + a + CPX_CTS
    out, dec = decode_all(stream)
    assert out == [CpxPacket(APP, b"hello")] * 2
    assert dec.stats.cts == 4
    assert dec.stats.frames_ok == 2
    assert dec.stats.bytes_skipped == 0 and dec.stats.resyncs == 0
    # split inside the token
    out, dec = decode_all(stream, [1, 1, 3, 7])
    assert len(out) == 2 and dec.stats.cts == 4


def test_bad_lengths_skip_one_byte_and_find_the_next_frame():
    a = encode_packet(APP, b"x" * 10)
    for prefix in (b"\xff\x01", b"\xff\x65", b"\xff\xff", b"\xff"):
        out, dec = decode_all(prefix + a)
        assert out == [CpxPacket(APP, b"x" * 10)], prefix
        # FF FF FF..: the second 0xFF also sees a 0xFF length before the real start
        assert dec.stats.bad_length == prefix.count(b"\xff"), prefix
        assert dec.stats.resyncs == 1
        assert dec.stats.bytes_skipped == len(prefix)


def test_real_frame_inside_a_rejected_frame_is_found():
    real = encode_packet(APP, b"\x10\x20\x30")
    # a fake start claiming 20 bytes swallows the real frame; its XOR is wrong
    fake = b"\xff\x14\x00\x01"
    stream = fake + real + bytes(20)
    assert xor(stream[:22]) != stream[22]
    out, dec = decode_all(stream)
    assert out == [CpxPacket(APP, b"\x10\x20\x30")]
    assert dec.stats.bad_checksum == 1
    assert dec.stats.resyncs == 2  # before the real frame, and the padding after it
    assert dec.stats.bytes_skipped == len(fake) + 20


def test_truncated_frame_then_good_frame():
    good = encode_packet(APP, b"abcdef")
    truncated = encode_packet(APP, bytes(range(60)))[:30]
    dec = CpxDecoder()
    # the truncated frame still claims 62 bytes: the decoder waits for them ...
    assert dec.feed(truncated + good + good) == []
    assert dec.pending == len(truncated) + 2 * len(good)
    # ... its XOR position lands inside later good frames: rejected, rescanned, every good frame found
    out = dec.feed(good * 6)
    assert dec.stats.bad_checksum == 1
    assert out == [CpxPacket(APP, b"abcdef")] * 8


def test_other_routes_and_versions_pass_through():
    r = CpxRoute(destination=CpxTarget.HOST, source=CpxTarget.GAP8, function=CpxFunction.CONSOLE, version=2)
    out, _ = decode_all(encode_packet(r, b"log"))
    assert out == [CpxPacket(r, b"log")]
    assert out[0].route.version == 2


def test_reserved_route_bit_is_ignored():
    frame = bytearray(encode_frame(APP, b"z"))
    frame[2] |= 0x80
    frame[-1] = xor(frame[:-1])
    out, _ = decode_all(bytes(frame))
    assert out == [CpxPacket(APP, b"z")]


def test_multi_frame_packets_interleaved_per_route():
    other = CpxRoute(destination=CpxTarget.HOST, source=CpxTarget.GAP8, function=CpxFunction.CONSOLE)
    a, b = bytes(range(250)), bytes(200)
    fa = split(encode_packet(APP, a))
    fb = split(encode_packet(other, b))
    assert len(fa) == 3 and len(fb) == 3
    stream = fa[0] + fb[0] + fa[1] + CPX_CTS + fb[1] + fb[2] + fa[2]
    out, dec = decode_all(stream)
    assert out == [CpxPacket(other, b), CpxPacket(APP, a)]
    assert dec.stats.frames_ok == 6 and dec.stats.reassembly_dropped == 0


def test_garbage_between_fragments_drops_the_reassembly():
    a = bytes(range(200))
    fa = split(encode_packet(APP, a))
    small = encode_packet(APP, b"ok")
    stream = fa[0] + b"\x00\x01" + fa[1] + fa[2] + small
    out, dec = decode_all(stream)
    # the first fragment is dropped at the garbage; fragments 2 and 3 still join (CPX has no
    # fragment index) into a packet that is the tail only - the payload CRC rejects such a packet
    assert dec.stats.reassembly_dropped == 1
    assert CpxPacket(APP, a) not in out
    assert out[-1] == CpxPacket(APP, b"ok")
    assert out[0] == CpxPacket(APP, a[CPX_MAX_DATA:])


def test_bad_frame_between_fragments_drops_the_reassembly():
    a = bytes(range(200))
    fa = split(encode_packet(APP, a))
    bad = bytearray(fa[1])
    bad[5] ^= 0x01
    out, dec = decode_all(fa[0] + bytes(bad) + bytes(103) + encode_packet(APP, a))
    assert out == [CpxPacket(APP, a)]
    assert dec.stats.reassembly_dropped == 1
    assert dec.stats.bad_checksum >= 1


def test_oversized_reassembly_is_dropped_whole():
    dec = CpxDecoder(max_packet_size=150)
    big = encode_packet(APP, bytes(400))
    out = dec.feed(big + encode_packet(APP, b"after"))
    assert out == [CpxPacket(APP, b"after")]
    assert dec.stats.reassembly_dropped == 1
    # exceeded by the last fragment alone
    dec = CpxDecoder(max_packet_size=150)
    assert dec.feed(encode_packet(APP, bytes(160))) == []
    assert dec.stats.reassembly_dropped == 1
    with pytest.raises(ValueError):
        CpxDecoder(max_packet_size=10)


def test_encode_errors():
    with pytest.raises(ValueError):
        encode_frame(APP, bytes(CPX_MAX_DATA + 1))
    with pytest.raises(ValueError, match="destination"):
        CpxRoute(destination=8, source=1, function=5)
    with pytest.raises(ValueError, match="function"):
        CpxRoute(destination=1, source=1, function=64)


def test_empty_packet():
    wire = encode_packet(APP, b"")
    assert wire[1] == 2 and len(wire) == 5
    assert decode_all(wire)[0] == [CpxPacket(APP, b"")]


def split(wire: bytes) -> list[bytes]:
    frames, pos = [], 0
    while pos < len(wire):
        n = wire[pos + 1] + 3
        frames.append(wire[pos : pos + n])
        pos += n
    return frames
