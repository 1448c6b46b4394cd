"""Fuzz and throughput of the gate-detection UART decoder (gatenav.hal.aideck.gate_protocol).

    python benchmarks/bench_uart_decoder.py [--bytes N] [--seed S]

1. N random bytes (default one million) through GateLinkDecoder: no
   exception, no message (none was encoded).
2. N bytes of mutated valid streams: real detections and status messages,
   ~30 % of frames damaged (bit flips, dropped, inserted, duplicated or
   overwritten bytes, truncated frames), plus duplicated and swapped frames
   and garbage bursts between them. Every message the decoder hands out
   must be one that was actually encoded, and none twice.
3. Decode throughput on a clean stream (frames/s, fed in 4 KiB reads as a
   UART driver would), and encode throughput (messages/s).

Deterministic for a given seed; runs in a few seconds.
"""

from __future__ import annotations

import argparse
import random
import struct
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gatenav.hal.aideck.gate_protocol import Gap8Status, GateDetection, GateLinkDecoder, encode_message  # noqa: E402

U32 = 2**32


def f32(x: float) -> float:
    """Round to float32, so that a decoded message compares equal to the sent one."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


def random_message(rng: random.Random, seq: int) -> GateDetection | Gap8Status:
    if rng.random() < 0.9:
        return GateDetection(
            seq=seq % U32,
            capture_time_s=rng.randrange(10**10) / 1e6,
            corners_px=tuple((f32(rng.uniform(-160, 320)), f32(rng.uniform(-160, 320))) for _ in range(4)),
            visible=tuple(rng.random() < 0.8 for _ in range(4)),
            confidence=f32(rng.random()),
            model_id=rng.randrange(1 << 16),
        )
    return Gap8Status(
        seq=seq % U32,
        time_s=rng.randrange(10**10) / 1e6,
        model_id=rng.randrange(1 << 16),
        fps=f32(rng.uniform(0, 60)),
        inference_ms=f32(rng.uniform(0, 100)),
        frames_dropped=rng.randrange(U32),
        flags=rng.randrange(1 << 16),
    )


def mutate(rng: random.Random, frame: bytes) -> tuple[bytes, str]:
    b = bytearray(frame)
    i = rng.randrange(len(b))
    op = rng.choice(("bitflip", "bitflip2", "drop", "insert", "duplicate", "truncate", "overwrite"))
    if op == "bitflip":
        b[i] ^= 1 << rng.randrange(8)
    elif op == "bitflip2":  # two flips: what the XOR alone can miss
        b[i] ^= 1 << rng.randrange(8)
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
    elif op == "drop":
        del b[i]
    elif op == "insert":
        b.insert(i, rng.randrange(256))
    elif op == "duplicate":
        b[i:i] = b[i : i + rng.randrange(1, 8)]
    elif op == "truncate":
        del b[rng.randrange(1, len(b)) :]
    else:
        b[i] = rng.randrange(256)
    return bytes(b), op


def feed_chunked(dec: GateLinkDecoder, rng: random.Random, data: bytes) -> list:
    out, pos = [], 0
    while pos < len(data):
        n = rng.randrange(1, 4096)
        out += dec.feed(data[pos : pos + n])
        pos += n
    return out


def fuzz_random(n_bytes: int, seed: int) -> dict:
    rng = random.Random(seed)
    dec = GateLinkDecoder()
    out = feed_chunked(dec, rng, rng.randbytes(n_bytes))
    assert out == [], f"random bytes produced {len(out)} messages: {out[:3]}"
    return dec.stats.as_dict()


def fuzz_mutated(n_bytes: int, seed: int) -> tuple[dict, dict]:
    rng = random.Random(seed + 1)
    sent: set = set()
    stream = bytearray()
    ops: dict[str, int] = {}
    seq = 0
    pending_swap = None
    while len(stream) < n_bytes:
        seq += 1
        msg = random_message(rng, seq)
        sent.add(msg)
        frame = encode_message(msg)
        r = rng.random()
        if r < 0.30:
            frame, op = mutate(rng, frame)
        elif r < 0.33:
            frame, op = frame + frame, "frame_duplicated"
        elif r < 0.36:
            frame, op = rng.randbytes(rng.randrange(1, 60)) + frame, "garbage_burst"
        elif r < 0.38 and pending_swap is None:
            pending_swap, op, frame = frame, "frame_swapped", b""
        else:
            op = "clean"
            if pending_swap is not None:  # send this one before the held-back earlier one
                frame, pending_swap = frame + pending_swap, None
        ops[op] = ops.get(op, 0) + 1
        stream += frame
    dec = GateLinkDecoder()
    got = feed_chunked(dec, rng, bytes(stream))
    wrong = [m for m in got if m not in sent]
    assert not wrong, f"{len(wrong)} accepted messages were never encoded: {wrong[:3]}"
    assert len(got) == len(set(got)), "a message was handed out twice"
    stats = dec.stats.as_dict()
    stats["messages_encoded"] = len(sent)
    stats["bytes"] = len(stream)
    return stats, ops


def throughput(n_msgs: int, seed: int) -> tuple[float, float, int]:
    rng = random.Random(seed + 2)
    msgs = [random_message(rng, i) for i in range(n_msgs)]
    t0 = time.perf_counter()
    wire = b"".join([encode_message(m) for m in msgs])
    t_enc = time.perf_counter() - t0
    dec = GateLinkDecoder()
    t0 = time.perf_counter()
    n_out = 0
    for pos in range(0, len(wire), 4096):
        n_out += len(dec.feed(wire[pos : pos + 4096]))
    t_dec = time.perf_counter() - t0
    assert n_out == n_msgs and dec.stats.frames_ok == n_msgs
    return n_msgs / t_dec, n_msgs / t_enc, len(wire)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bytes", type=int, default=1_000_000, help="bytes per fuzz part (default 1e6)")
    ap.add_argument("--seed", type=int, default=20261212)
    ap.add_argument("--messages", type=int, default=50_000, help="messages for the throughput run")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()

    t0 = time.perf_counter()
    s = fuzz_random(args.bytes, args.seed)
    print(f"random bytes: {args.bytes:,} in {time.perf_counter() - t0:.2f} s, 0 messages (none encoded)")
    print("  " + ", ".join(f"{k}={v}" for k, v in s.items() if v))

    t0 = time.perf_counter()
    s, ops = fuzz_mutated(args.bytes, args.seed)
    print(
        f"mutated stream: {s['bytes']:,} bytes, {s['messages_encoded']:,} messages encoded, "
        f"{s['messages_ok']:,} accepted, 0 differ from an encoded one, in {time.perf_counter() - t0:.2f} s"
    )
    print("  frames: " + ", ".join(f"{k}={v}" for k, v in sorted(ops.items())))
    print("  " + ", ".join(f"{k}={v}" for k, v in s.items() if v and k not in ("bytes", "messages_encoded")))

    dec_fps, enc_fps, n_bytes = throughput(args.messages, args.seed)
    print(f"decode: {dec_fps:,.0f} frames/s on a clean stream ({dec_fps * n_bytes / args.messages / 1e6:.2f} MB/s)")
    print(f"encode: {enc_fps:,.0f} messages/s")
    print(f"total {time.perf_counter() - t_start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
