"""In-memory byte pipes: a deterministic, lockstep stand-in for a UART wire.

``pipe_pair()`` gives two ends; bytes written to one are read from the
other, in order, with nothing lost. Used by the SITL to join the simulated
GAP8 and the flight side when no pty or socket is asked for.
"""

from __future__ import annotations

from gatenav.hal.interfaces import ByteStream


class _PipeEnd(ByteStream):
    def __init__(self, rx: bytearray, tx: bytearray) -> None:
        self._rx = rx
        self._tx = tx

    def write(self, data: bytes) -> int:
        self._tx.extend(data)
        return len(data)

    def read(self, max_bytes: int = 4096) -> bytes:
        out = bytes(self._rx[:max_bytes])
        del self._rx[:max_bytes]
        return out

    @property
    def in_waiting(self) -> int:
        return len(self._rx)


def pipe_pair() -> tuple[ByteStream, ByteStream]:
    a_to_b, b_to_a = bytearray(), bytearray()
    return _PipeEnd(rx=b_to_a, tx=a_to_b), _PipeEnd(rx=a_to_b, tx=b_to_a)
