"""The simulated Crazyflie's CRTP server: what unmodified cflib talks to over ``udp://``.

cflib (>= 0.1.32) sends one raw CRTP packet per UDP datagram -- header byte
``port << 4 | channel`` (bits 2-3 are link bits, set to 1), up to 30 data
bytes, no checksum, no retries. This server answers the way the firmware
does, enough for ``SyncCrazyflie('udp://127.0.0.1:19850')`` to connect:

1. link source ``F:1`` -> ``Bitcraze Crazyflie``; echo ``F:0`` -> the same bytes;
   the null packet ``0xFF`` (cflib's scan probe) -> ``0xFF``;
2. platform version ``D:1 [00]`` -> ``[00, int32 protocol_version]`` (12: cflib's supervisor
   needs it); platform commands ``D:0``: arming request ``[01, arm]`` -> ``[01, success,
   is armed]``, crash recovery ``[02]`` -> ``[02, success, recovered]`` (the deprecated
   route of cflib < 12), continuous wave echoed, user notification -> empty packet;
3. log and param TOCs (V2 commands: info ``[03]`` -> ``[03, u16 n, u32 crc]``,
   item ``[02, u16 i]`` -> ``[02, u16 i, type, group\\0, name\\0]``); the CRC
   changes with the TOC, so cflib's cache never serves a stale table;
4. memories (``crtp_mem.c``, the vehicle's ``memories`` table: the trajectory memory):
   ``4:0 [01]`` -> ``[01, n]``; info ``4:0 [02, id]`` -> ``[02, id, type, u32 size, 8 serial
   bytes]``; read ``4:1 [id, u32 addr, len]`` -> ``[id, addr, 0, data]`` (``[.., EIO]`` where
   the memory refuses); write ``4:2 [id, u32 addr, data]`` -> ``[id, addr, status]``;
5. param read ``[u16 id]`` -> ``[u16 id, 0, value]``, write -> echo of the value
   now held (a read-only parameter is not answered, as ``paramWriteProcess``);
   misc channel 3: set by name, default value (V1 and V2), extended type and
   persistence queries (no parameter is persistent here);
6. log blocks: create/append (V1 and V2), start/stop/delete/reset; data on
   ``5:2`` as ``[block, 24-bit ms, values]`` at the block's period in
   simulated time;
7. generic commander ``7:0``: stop (type 0), velocity world (8, legacy 1),
   hover (10, legacy 5; legacy types carry a negated yaw rate), submitted to
   the simulated firmware's commander, whose watchdog then runs as on the
   real drone (level after 0.5 s, motors off after 2 s); meta ``7:1 [00, u32]``
   (notify setpoint stop) hands the commander back to the high-level commander;
8. high-level commander ``8:0`` (``crtp_commander_high_level.c``): set group mask,
   takeoff/land (V1, V2, with velocity), stop, go_to (V1, V2), define / start trajectory
   (V1, V2; poly4d pieces from the trajectory memory), answered ``[cmd, b1, b2, result]``;
   the spiral -> ENOEXEC;
9. supervisor ``9:0`` (``crtp_supervisor.c``): one state bit ``[01..0B]`` ->
   ``[0x80|cmd, bit]``, the bitfield ``[0C]`` -> ``[0x8C, u16 supervisor.info]``;
   ``9:1`` commands: arm ``[01, arm]`` -> ``[0x81, success, is armed]``, recover
   ``[02]`` -> ``[0x82, success, recovered]``, emergency stop ``[03]`` and its
   watchdog ``[04]`` (no answer). Setpoints reach the motors only once the
   supervisor says the vehicle can fly.

Anything else is counted and dropped; a malformed datagram never raises out
of :meth:`CrtpServer.poll`. The socket binds to 127.0.0.1 unless the config
says otherwise. The TOCs are the vehicle's tables (``vehicle.parameters``,
``vehicle.log_table``; ``gatenav.sitl.firmware.firmware_tables``): the
firmware's names, C types, read-only flags and units (``stateEstimate.pitch``
with the firmware's legacy sign, ``acc.*`` in g, ``gyro.*`` in deg/s,
``range.zrange`` in mm).
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, field
from typing import Any, Callable

from .config import SitlCrtpConfig
from .server import LinkServer
from .udp import bind_udp, datagrams
from .vehicle import SimulatedVehicle
from gatenav.hal.types import HoverSetpoint, StopSetpoint, VelocityWorldSetpoint
from gatenav.sitl.firmware.memory import EIO, MEM_CMD_GET_INFO, MEM_CMD_GET_NBR, MEM_MAX_READ, MEMORY_SERIAL_LENGTH
from gatenav.sitl.firmware.parameters import ParameterError


# CRTP ports (crtp.h)
P_CONSOLE, P_PARAM, P_COMMANDER, P_MEM, P_LOG, P_LOCALIZATION, P_GENERIC = 0, 2, 3, 4, 5, 6, 7
P_HL_COMMANDER, P_SUPERVISOR, P_PLATFORM, P_LINK = 8, 9, 13, 15

# log.c commands
LOG_CREATE, LOG_APPEND, LOG_DELETE, LOG_START, LOG_STOP, LOG_RESET, LOG_CREATE_V2, LOG_APPEND_V2 = range(8)
TOC_ITEM_V1, TOC_INFO_V1, TOC_ITEM_V2, TOC_INFO_V2 = 0, 1, 2, 3
ENOENT, E2BIG, ENOMEM, ENOEXEC, EEXIST = 2, 7, 12, 8, 17
LOG_MAX_LEN = 26  # bytes of values in one log packet (30 - block id - 3 timestamp bytes)
LOG_MAX_BLOCKS = 16

# log types, as cflib's LogTocElement.types: code -> struct format
LOG_FMT = {1: "<B", 2: "<H", 3: "<L", 4: "<b", 5: "<h", 6: "<i", 7: "<f", 8: "<e"}
LOG_CODE = {"uint8_t": 1, "uint16_t": 2, "uint32_t": 3, "int8_t": 4, "int16_t": 5, "int32_t": 6, "float": 7}
# param types, as cflib's ParamTocElement.types
PARAM_FMT = {0x08: "<B", 0x09: "<H", 0x0A: "<L", 0x00: "<b", 0x01: "<h", 0x02: "<i", 0x06: "<f"}
PARAM_CODE = {"uint8_t": 0x08, "uint16_t": 0x09, "uint32_t": 0x0A, "int8_t": 0x00, "int16_t": 0x01,
              "int32_t": 0x02, "float": 0x06}
PARAM_RO = 0x40
# param.h: misc channel commands, and the errors param_logic.c answers with
MISC_SETBYNAME, MISC_GET_EXTENDED_TYPE, MISC_PERSISTENT_STORE, MISC_PERSISTENT_GET_STATE = 0, 2, 3, 4
MISC_PERSISTENT_CLEAR, MISC_GET_DEFAULT_VALUE, MISC_GET_EXTENDED_TYPE_V2, MISC_GET_DEFAULT_VALUE_V2 = 5, 6, 7, 8
EINVAL, EACCES = 22, 13

_INT_RANGE = {"<B": (0, 255), "<H": (0, 65535), "<L": (0, 2**32 - 1), "<b": (-128, 127), "<h": (-32768, 32767),
              "<i": (-(2**31), 2**31 - 1)}

# generic commander setpoint types (crtp_commander_generic.c)
SP_STOP, SP_VELOCITY_WORLD_LEGACY, SP_HOVER_LEGACY, SP_VELOCITY_WORLD, SP_HOVER = 0, 1, 5, 8, 10


def _pack(fmt: str, value: float) -> bytes:
    if fmt in ("<f", "<e"):
        v = float(value)
        return struct.pack(fmt, v if math.isfinite(v) else 0.0)
    lo, hi = _INT_RANGE[fmt]
    v = float(value)
    return struct.pack(fmt, int(min(hi, max(lo, round(v)))) if math.isfinite(v) else 0)


@dataclass
class _Block:
    items: list[tuple[int, int]]  # (fetch-as type code, log variable index)
    period_s: float = 0.1
    started: bool = False
    next_due: float = 0.0

    def size(self) -> int:
        return sum(struct.calcsize(LOG_FMT[c]) for c, _ in self.items)


@dataclass
class _Counters:
    rx: int = 0
    tx: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    setpoints: dict[str, int] = field(default_factory=dict)
    params_written: int = 0
    params_refused: int = 0  # a value the SITL cannot honour (stabilizer.controller=2, a reset in flight)
    log_packets: int = 0


class CrtpServer(LinkServer):
    """CRTP over UDP for one simulated vehicle (seen through its :class:`SimulatedVehicle` view);
    polled every tick by the simulation."""

    name = "crtp"

    def __init__(self, vehicle: SimulatedVehicle, cfg: SitlCrtpConfig) -> None:
        super().__init__(vehicle, cfg.silence_after_s)
        self.cfg = cfg
        self.sock = bind_udp(cfg.host, cfg.port, "sitl.crtp")
        self.host, self.port = self.sock.getsockname()[:2]
        self.peer: tuple[str, int] | None = None
        self.c = _Counters()
        self.blocks: dict[int, _Block] = {}
        self._build_tocs()
        # param_logic.c answers MISC_GET_DEFAULT_VALUE with the compiled-in value: here, the value at start
        self._defaults = {i: float(p.get()) for i, p in enumerate(self._params) if not p.read_only}

    @property
    def uri(self) -> str:
        return f"udp://{self.host}:{self.port}"

    # ------------------------------------------------------------------ tables of contents
    def _crc(self, items) -> int:
        return zlib.crc32(repr((self.cfg.protocol_version, items)).encode()) & 0xFFFFFFFF

    def _build_tocs(self) -> None:
        """Snapshot the vehicle's tables in TOC order; the CRCs cover every name, type and flag, so a
        changed table never matches cflib's cached one. Tables only grow, so ids stay valid."""
        self._params = list(self.vehicle.parameters)
        self._log_vars = list(self.vehicle.log_table)
        self._param_crc = self._crc([(p.group, p.name, p.ctype, p.read_only) for p in self._params])
        self._log_crc = self._crc([(lv.group, lv.name, lv.ctype) for lv in self._log_vars])

    def _refresh_tocs(self) -> None:
        if len(self._params) != len(self.vehicle.parameters) or len(self._log_vars) != len(self.vehicle.log_table):
            self._build_tocs()

    def param(self, name: str) -> float:
        """A parameter's value now (``group.name``)."""
        return self.vehicle.parameters.get(name)

    # ------------------------------------------------------------------ I/O

    def _drop(self, reason: str) -> None:
        self.c.dropped[reason] = self.c.dropped.get(reason, 0) + 1

    def _send(self, port: int, channel: int, payload: bytes) -> None:
        if self.peer is None:
            return
        try:
            self.sock.sendto(bytes([(port << 4) | 0x0C | channel]) + payload, self.peer)
            self.c.tx += 1
        except OSError:
            self._drop("send_failed")

    def poll(self) -> None:
        """Handle what has arrived, then send the log blocks that are due. Never raises."""
        if self._closed:
            return
        for data, addr in datagrams(self.sock, 2048, lambda: self._drop("recv_error")):
            self.c.rx += 1
            self._heard()
            if self._silenced():
                self._drop("silenced")
                continue
            try:
                self._handle(data, addr)
            except Exception as err:  # a malformed packet must never take the vehicle down
                self._drop(f"error_{type(err).__name__}")
        if not self._silenced():
            try:
                self._emit_logs()
            except Exception as err:  # pragma: no cover - defensive
                self._drop(f"log_error_{type(err).__name__}")

    # ------------------------------------------------------------------ packets
    def _handle(self, data: bytes, addr) -> None:
        if not data:
            return self._drop("empty")
        if len(data) > 31:
            return self._drop("too_long")
        h = data[0]
        port, ch, pl = h >> 4, h & 0x03, data[1:]
        self.peer = addr
        if h == 0xFF:  # null packet: cflib's scan probe and the radio's poll
            return self._send(P_LINK, 3, b"")
        handler = {
            P_LINK: self._link, P_PLATFORM: self._platform, P_LOG: self._log, P_PARAM: self._param,
            P_MEM: self._mem, P_GENERIC: self._generic, P_COMMANDER: self._legacy_commander,
            P_HL_COMMANDER: self._high_level, P_SUPERVISOR: self._supervisor,
        }.get(port)
        if handler is None:
            return self._drop(f"port_{port}")
        handler(ch, pl)

    def _link(self, ch: int, pl: bytes) -> None:
        if ch == 0:  # echo (cflib's link statistics pings)
            self._send(P_LINK, 0, pl)
        elif ch == 1:  # source: who are you
            self._send(P_LINK, 1, b"Bitcraze Crazyflie")
        else:
            self._drop("link_channel")

    def _platform(self, ch: int, pl: bytes) -> None:
        if ch == 1 and pl:
            if pl[0] == 0:  # protocol version: platformservice.c writes an int32 after the command byte
                return self._send(P_PLATFORM, 1, bytes([0]) + struct.pack("<i", self.cfg.protocol_version))
            if pl[0] == 1:  # firmware version string
                return self._send(P_PLATFORM, 1, b"\x01gatenav-sitl")
            if pl[0] == 2:  # device type name
                return self._send(P_PLATFORM, 1, b"\x02CF21")
        if ch == 0 and pl:  # platformCommandProcess: the packet goes back, its data rewritten
            sup = self.vehicle.supervisor
            if pl[0] == 0:  # continuous wave: a radio test, nothing to do in the SITL
                return self._send(P_PLATFORM, 0, pl)
            if pl[0] == 1:  # arming request (deprecated for port 9; cflib < protocol 12 sends it here)
                ok = sup.request_arming(bool(pl[1])) if len(pl) >= 2 else False
                return self._send(P_PLATFORM, 0, bytes([1, int(ok), int(sup.is_armed)]))
            if pl[0] == 2:  # crash recovery (deprecated likewise)
                ok = sup.request_crash_recovery(True)
                return self._send(P_PLATFORM, 0, bytes([2, int(ok), int(not sup.is_crashed)]))
            if pl[0] == 3:  # user notification (LED sequence): answered with an empty packet
                return self._send(P_PLATFORM, 0, b"")
        self._drop("platform")

    def _high_level(self, ch: int, pl: bytes) -> None:
        """Port 8 (crtp_commander_high_level.c): one command per packet, answered with its result code."""
        if ch != 0 or not pl:
            return self._drop("hl_channel" if pl else "hl_empty")
        answer = self.vehicle.high_level.handle_packet(pl, self.vehicle.t)
        if answer is None:
            return self._drop("hl_size")
        self.c.setpoints[f"hl_{pl[0]}"] = self.c.setpoints.get(f"hl_{pl[0]}", 0) + 1
        self._send(P_HL_COMMANDER, 0, answer)

    def _supervisor(self, ch: int, pl: bytes) -> None:
        """Port 9 (crtp_supervisor.c): state queries on channel 0, commands on channel 1."""
        if not pl:
            return self._drop("supervisor_empty")
        sup = self.vehicle.supervisor
        if ch == 0:
            answer = sup.info_request(pl[0])
            return self._send(P_SUPERVISOR, 0, answer) if answer is not None else self._drop("supervisor_info")
        if ch != 1:
            return self._drop("supervisor_channel")
        cmd = pl[0]
        if cmd == 0x01:  # CMD_ARM_SYSTEM: [0x81, success, is armed]
            ok = sup.request_arming(bool(pl[1])) if len(pl) >= 2 else False
            return self._send(P_SUPERVISOR, 1, bytes([0x81, int(ok), int(sup.is_armed)]))
        if cmd == 0x02:  # CMD_RECOVER_SYSTEM: [0x82, success, recovered]
            ok = sup.request_crash_recovery(True)
            return self._send(P_SUPERVISOR, 1, bytes([0x82, int(ok), int(not sup.is_crashed)]))
        if cmd == 0x03:  # CMD_EMERGENCY_STOP: no answer
            return sup.emergency_stop()
        if cmd == 0x04:  # CMD_EMERGENCY_STOP_WATCHDOG: no answer
            return sup.emergency_stop_watchdog(self.vehicle.t)
        self._drop("supervisor_command")

    def _toc(self, port: int, pl: bytes, count: int, crc: int, element: Callable[[int], bytes]) -> None:
        cmd = pl[0]
        if cmd in (TOC_INFO_V1, TOC_INFO_V2):  # a client starts a fetch: serve the table as it is now
            self._refresh_tocs()
            count, crc = (len(self._params), self._param_crc) if port == P_PARAM else (len(self._log_vars), self._log_crc)
        if cmd == TOC_INFO_V2:
            return self._send(port, 0, struct.pack("<BHI", TOC_INFO_V2, count, crc))
        if cmd == TOC_INFO_V1:
            return self._send(port, 0, struct.pack("<BBIBB", TOC_INFO_V1, min(count, 255), crc, 16, 128))
        if cmd == TOC_ITEM_V2 and len(pl) >= 3:
            i = pl[1] | pl[2] << 8
            if i < count:
                return self._send(port, 0, bytes([TOC_ITEM_V2, pl[1], pl[2]]) + element(i))
            return self._drop("toc_index")
        if cmd == TOC_ITEM_V1 and len(pl) >= 2:
            if pl[1] < count:
                return self._send(port, 0, bytes([TOC_ITEM_V1, pl[1]]) + element(pl[1]))
            return self._drop("toc_index")
        self._drop("toc_command")

    def _log_element(self, i: int) -> bytes:
        lv = self._log_vars[i]
        return bytes([LOG_CODE[lv.ctype]]) + lv.group.encode() + b"\0" + lv.name.encode() + b"\0"

    def _param_element(self, i: int) -> bytes:
        p = self._params[i]
        code = PARAM_CODE[p.ctype] | (PARAM_RO if p.read_only else 0)
        return bytes([code]) + p.group.encode() + b"\0" + p.name.encode() + b"\0"

    # log ------------------------------------------------------------------
    def _log(self, ch: int, pl: bytes) -> None:
        if not pl:
            return self._drop("log_empty")
        if ch == 0:
            return self._toc(P_LOG, pl, len(self._log_vars), self._log_crc, self._log_element)
        if ch != 1:
            return self._drop("log_channel")
        cmd = pl[0]
        if cmd == LOG_RESET:
            self.blocks.clear()
            return self._send(P_LOG, 1, bytes([LOG_RESET, 0, 0]))
        if len(pl) < 2:
            return self._drop("log_short")
        bid = pl[1]
        if cmd in (LOG_CREATE, LOG_CREATE_V2, LOG_APPEND, LOG_APPEND_V2):
            status = self._log_add(cmd, bid, pl[2:])
            return self._send(P_LOG, 1, bytes([cmd, bid, status]))
        block = self.blocks.get(bid)
        if cmd == LOG_START:
            if block is None or len(pl) < 3:
                return self._send(P_LOG, 1, bytes([cmd, bid, ENOENT]))
            block.period_s = max(1, pl[2]) * 0.010  # units of 10 ms
            block.started = True
            block.next_due = self.vehicle.t
            return self._send(P_LOG, 1, bytes([cmd, bid, 0]))
        if cmd == LOG_STOP:
            if block is not None:
                block.started = False
            return self._send(P_LOG, 1, bytes([cmd, bid, 0 if block is not None else ENOENT]))
        if cmd == LOG_DELETE:
            existed = self.blocks.pop(bid, None) is not None
            return self._send(P_LOG, 1, bytes([cmd, bid, 0 if existed else ENOENT]))
        self._send(P_LOG, 1, bytes([cmd, bid, ENOEXEC]))

    def _log_add(self, cmd: int, bid: int, spec: bytes) -> int:
        v2 = cmd in (LOG_CREATE_V2, LOG_APPEND_V2)
        creating = cmd in (LOG_CREATE, LOG_CREATE_V2)
        if creating and bid in self.blocks:
            return EEXIST
        if not creating and bid not in self.blocks:
            return ENOENT
        if creating and len(self.blocks) >= LOG_MAX_BLOCKS:
            return ENOMEM
        step = 3 if v2 else 2
        if len(spec) % step:
            return E2BIG if len(spec) > 24 else ENOEXEC
        items = []
        for k in range(0, len(spec), step):
            type_byte = spec[k]
            ident = (spec[k + 1] | spec[k + 2] << 8) if v2 else spec[k + 1]
            fetch = type_byte & 0x0F
            if fetch not in LOG_FMT or ident >= len(self._log_vars):
                return ENOENT  # raw memory logging and unknown ids are not served
            items.append((fetch, ident))
        block = self.blocks.get(bid) or _Block([])
        trial = _Block(block.items + items)
        if trial.size() > LOG_MAX_LEN:
            return E2BIG
        block.items = trial.items
        self.blocks[bid] = block
        return 0

    def _emit_logs(self) -> None:
        t = self.vehicle.t
        due = [(bid, b) for bid, b in self.blocks.items() if b.started and b.items and t + 1e-9 >= b.next_due]
        if not due or self.peer is None:
            return
        values = self._sample({i for _bid, b in due for _c, i in b.items})
        ms = int(round(t * 1000.0)) & 0xFFFFFF
        for bid, b in due:
            body = b"".join(_pack(LOG_FMT[code], values[i]) for code, i in b.items)
            self._send(P_LOG, 2, bytes([bid, ms & 0xFF, (ms >> 8) & 0xFF, ms >> 16]) + body)
            self.c.log_packets += 1
            b.next_due += b.period_s
            if b.next_due < t:  # fell behind (a long pause): resynchronise, do not burst
                b.next_due = t + b.period_s

    def _sample(self, ids: set[int]) -> dict[int, float]:
        """The values of the log variables ``ids`` now (each read once per emission, shared by the blocks)."""
        return {i: float(self._log_vars[i].get()) for i in ids}

    # param ----------------------------------------------------------------
    def _param(self, ch: int, pl: bytes) -> None:
        if not pl:
            return self._drop("param_empty")
        if ch == 0:
            return self._toc(P_PARAM, pl, len(self._params), self._param_crc, self._param_element)
        if ch == 3:
            return self._param_misc(pl)
        if len(pl) < 2:
            return self._drop("param_short")
        i = pl[0] | pl[1] << 8
        if i >= len(self._params):
            return self._drop("param_id")
        p = self._params[i]
        fmt = PARAM_FMT[PARAM_CODE[p.ctype]]
        if ch == 1:  # read
            return self._send(P_PARAM, 1, pl[:2] + b"\0" + _pack(fmt, p.get()))
        if ch == 2:  # write: the firmware answers with the (new) value
            raw = pl[2:]
            if len(raw) != struct.calcsize(fmt):
                return self._drop("param_size")
            if p.read_only:  # param_logic.c paramWriteProcess: no answer
                return self._drop("param_read_only")
            self._param_write(p, struct.unpack(fmt, raw)[0])
            return self._send(P_PARAM, 2, pl[:2] + _pack(fmt, p.get()))
        self._drop("param_channel")

    def _param_write(self, p, value: float) -> int:
        """Write through the vehicle's table; 0, or the errno the firmware would answer a set-by-name with."""
        try:
            self.vehicle.parameters.set(p.full_name, value)
        except ParameterError:
            self.c.params_refused += 1  # the value held stays, and the answer says so
            return EINVAL
        self.c.params_written += 1
        return 0

    def _param_misc(self, pl: bytes) -> None:
        """Channel 3 (param_logic.c ``paramHandleMisc``)."""
        cmd = pl[0]
        if cmd == MISC_SETBYNAME:
            parts = pl[1:].split(b"\0", 2)
            if len(parts) < 3 or not parts[2]:
                return self._drop("param_misc_short")
            group, name, rest = parts[0].decode(errors="replace"), parts[1].decode(errors="replace"), parts[2]
            head = pl[: 1 + len(parts[0]) + 1 + len(parts[1]) + 1]
            full = f"{group}.{name}"
            if full not in self.vehicle.parameters:
                return self._send(P_PARAM, 3, head + bytes([ENOENT]))
            p = self.vehicle.parameters[full]
            code = PARAM_CODE[p.ctype]
            fmt = PARAM_FMT[code]
            if rest[0] != code or len(rest) - 1 != struct.calcsize(fmt):
                return self._send(P_PARAM, 3, head + bytes([EINVAL]))
            if p.read_only:
                return self._send(P_PARAM, 3, head + bytes([EACCES]))
            return self._send(P_PARAM, 3, head + bytes([self._param_write(p, struct.unpack(fmt, rest[1:])[0])]))
        if len(pl) < 3:
            return self._drop("param_misc_short")
        i = pl[1] | pl[2] << 8
        head = pl[:3]
        if cmd in (MISC_GET_DEFAULT_VALUE, MISC_GET_DEFAULT_VALUE_V2):
            if i not in self._defaults:  # read-only parameters have no default value
                return self._send(P_PARAM, 3, head + bytes([ENOENT]))
            value = _pack(PARAM_FMT[PARAM_CODE[self._params[i].ctype]], self._defaults[i])
            return self._send(P_PARAM, 3, head + (b"\0" + value if cmd == MISC_GET_DEFAULT_VALUE_V2 else value))
        if cmd in (MISC_GET_EXTENDED_TYPE, MISC_GET_EXTENDED_TYPE_V2, MISC_PERSISTENT_STORE,
                   MISC_PERSISTENT_GET_STATE, MISC_PERSISTENT_CLEAR):
            # no parameter has an extended type (none is persistent here): PARAM_NOT_FOUND / ENOENT
            return self._send(P_PARAM, 3, head + bytes([ENOENT]))
        self._drop("param_misc")

    def _mem(self, ch: int, pl: bytes) -> None:
        """Port 4 (crtp_mem.c): the memory table on channel 0, reads on 1, writes on 2."""
        mems = self.vehicle.memories
        if ch == 0 and pl:
            if pl[0] == MEM_CMD_GET_NBR:
                return self._send(P_MEM, 0, bytes([MEM_CMD_GET_NBR, len(mems)]))
            if pl[0] == MEM_CMD_GET_INFO and len(pl) >= 2:
                mem = mems.get(pl[1])
                if mem is None:  # the firmware ASSERTs on an id past its table
                    return self._drop("mem_id")
                return self._send(P_MEM, 0, bytes([MEM_CMD_GET_INFO, pl[1], mem.type])
                                  + struct.pack("<I", mem.size) + bytes(MEMORY_SERIAL_LENGTH))
            return self._drop("mem_command")  # memSettingsProcess answers nothing else
        if ch in (1, 2) and len(pl) >= (6 if ch == 1 else 5):
            mem = mems.get(pl[0])
            if mem is None:
                return self._drop("mem_id")
            addr = struct.unpack("<I", pl[1:5])[0]
            if ch == 1:  # memReadProcess: [id, addr, status, data]
                n = pl[5]
                if n > MEM_MAX_READ:  # the answer would not fit a CRTP packet
                    return self._drop("mem_read_len")
                data = mem.read(addr, n)
                return self._send(P_MEM, 1, pl[:5] + (bytes([0]) + data if data is not None else bytes([EIO])))
            ok = mem.write(addr, bytes(pl[5:]))  # memWriteProcess: [id, addr, status]
            return self._send(P_MEM, 2, pl[:5] + bytes([0 if ok else EIO]))
        self._drop("mem")

    # commander ------------------------------------------------------------
    def _setpoint(self, kind: str, sp) -> None:
        self.c.setpoints[kind] = self.c.setpoints.get(kind, 0) + 1
        self.vehicle.submit(sp)

    def _generic(self, ch: int, pl: bytes) -> None:
        if not pl:
            return self._drop("setpoint_empty")
        if ch == 1:  # meta commands: notify setpoint stop hands the commander back to the high-level one
            if pl[0] != 0:
                return self._drop("meta_command")
            self.c.setpoints["notify_stop"] = self.c.setpoints.get("notify_stop", 0) + 1
            return self.vehicle.notify_setpoint_stop()
        if ch != 0:
            return self._drop("generic_channel")
        kind = pl[0]
        t = self.vehicle.t
        if kind == SP_STOP:
            return self._setpoint("stop", StopSetpoint(t))
        if kind in (SP_HOVER, SP_HOVER_LEGACY, SP_VELOCITY_WORLD, SP_VELOCITY_WORLD_LEGACY):
            if len(pl) != 17:
                return self._drop("setpoint_size")
            a, b, c, d = struct.unpack("<ffff", pl[1:17])
            if not all(math.isfinite(v) for v in (a, b, c, d)):
                return self._drop("setpoint_value")
            if kind == SP_HOVER:
                return self._setpoint("hover", HoverSetpoint(a, b, c, d, t))
            if kind == SP_HOVER_LEGACY:
                return self._setpoint("hover", HoverSetpoint(a, b, -c, d, t))
            if kind == SP_VELOCITY_WORLD:
                return self._setpoint("velocity_world", VelocityWorldSetpoint(a, b, c, d, t))
            return self._setpoint("velocity_world", VelocityWorldSetpoint(a, b, c, -d, t))
        self._drop(f"setpoint_type_{kind}")

    def _legacy_commander(self, ch: int, pl: bytes) -> None:
        # roll/pitch/yawrate/thrust: only the all-zero "unlock" packet is meaningful here (motors off)
        if ch == 0 and len(pl) == 14 and struct.unpack("<fffH", pl)[3] == 0:
            return self._setpoint("stop", StopSetpoint(self.vehicle.t))
        self._drop("rpyt_setpoint")

    # ------------------------------------------------------------------ lifetime
    def report(self) -> dict[str, Any]:
        return {
            "uri": self.uri,
            "rx": self.c.rx,
            "tx": self.c.tx,
            "dropped": dict(self.c.dropped),
            "dropped_total": sum(self.c.dropped.values()),
            "setpoints": dict(self.c.setpoints),
            "params_written": self.c.params_written,
            "log_packets": self.c.log_packets,
            "log_blocks": len(self.blocks),
            "log_variables": len(self._log_vars),
            "params": len(self._params),
            "params_refused": self.c.params_refused,
        }

