"""The simulated Crazyflie's memory subsystem: the table of memories a client reads over CRTP port 4.

Modelled on the firmware's ``mem.c`` (``memoryRegisterHandler``: each module registers a handler --
type, size, read, write -- and its index in the table is the memory's id) and ``crtp_mem.c`` (the
CRTP side, served by ``gatenav.sitl.links.crtp_server``). The only memory here is the high-level
commander's trajectory memory (``MEM_TYPE_TRAJ``, ``crtp_commander_high_level.c``): the 4 KiB that
cflib's ``TrajectoryMemory`` uploads ``poly4d`` pieces into and ``define_trajectory`` points at.
Another memory joins the table by implementing :class:`MemoryHandler` and being registered.
"""

from __future__ import annotations

from typing import Iterator, Protocol

# mem.h enum MemoryType_e (the codes cflib's MemoryElement.TYPE_* read)
MEM_TYPE_EEPROM, MEM_TYPE_OW, MEM_TYPE_LED12, MEM_TYPE_LOCO, MEM_TYPE_TRAJ = 0x00, 0x01, 0x10, 0x11, 0x12
MEM_TYPE_LOCO2, MEM_TYPE_LH, MEM_TYPE_TESTER = 0x13, 0x14, 0x15
TRAJECTORY_MEMORY_SIZE = 4096  # crtp_commander_high_level.c: "4k allows us to store 31 poly4d pieces"
MEMORY_SERIAL_LENGTH = 8  # crtp_mem.c: the info answer carries at least 8 serial bytes ("the old library")
# crtp_mem.c: the settings channel's commands; a read answer is 6 header bytes and the data, in the
# 30 of a CRTP packet (cflib's _ReadRequest.MAX_DATA_LENGTH is 24 too); a refused read or write says EIO
MEM_CMD_GET_NBR, MEM_CMD_GET_INFO, MEM_MAX_READ, EIO = 1, 2, 24, 5


class MemoryHandler(Protocol):
    """``MemoryHandlerDef_t``: what a module registers with the memory subsystem."""

    @property
    def type(self) -> int:
        """One of the ``MEM_TYPE_*`` codes."""

    @property
    def size(self) -> int:
        """Bytes (``getSize``)."""

    def read(self, addr: int, length: int) -> bytes | None:
        """``length`` bytes from ``addr``; None where the handler refuses (the firmware answers EIO)."""

    def write(self, addr: int, data: bytes) -> bool:
        """Store ``data`` at ``addr``; False where the handler refuses (EIO)."""


class TrajectoryMemory:
    """``trajectories_memory``: raw bytes, written and read as ``crtpCommanderHighLevelWriteTrajectory``
    / ``ReadTrajectory`` do (refused when ``addr + length`` passes the end)."""

    type = MEM_TYPE_TRAJ

    def __init__(self, size: int = TRAJECTORY_MEMORY_SIZE) -> None:
        self.data = bytearray(size)
        self.bytes_written = 0

    @property
    def size(self) -> int:
        return len(self.data)

    def read(self, addr: int, length: int) -> bytes | None:
        if addr < 0 or length < 0 or addr + length > len(self.data):
            return None
        return bytes(self.data[addr:addr + length])

    def write(self, addr: int, data: bytes) -> bool:
        if addr < 0 or addr + len(data) > len(self.data):
            return False
        self.data[addr:addr + len(data)] = data
        self.bytes_written += len(data)
        return True


class MemoryTable:
    """The registered memories in registration order; a memory's id is its index (``mem.c``)."""

    def __init__(self, handlers: list[MemoryHandler] | None = None) -> None:
        self._handlers: list[MemoryHandler] = []
        for h in handlers or []:
            self.register(h)

    def register(self, handler: MemoryHandler) -> int:
        """``memoryRegisterHandler``: add ``handler``; returns its id."""
        self._handlers.append(handler)
        return len(self._handlers) - 1

    def __len__(self) -> int:
        return len(self._handlers)

    def __iter__(self) -> Iterator[MemoryHandler]:
        return iter(self._handlers)

    def get(self, mem_id: int) -> MemoryHandler | None:
        """The memory ``mem_id``; None for an id past the table (the firmware ASSERTs on one)."""
        return self._handlers[mem_id] if 0 <= mem_id < len(self._handlers) else None
