"""The simulated Crazyflie's CRTP server: what unmodified cflib talks to over ``udp://``.

cflib (>= 0.1.32) sends one raw CRTP packet per UDP datagram -- header byte
``port << 4 | channel`` (bits 2-3 are link bits, set to 1), up to 30 data
bytes, no checksum, no retries. This server answers the way the firmware
does, enough for ``SyncCrazyflie('udp://127.0.0.1:19850')`` to connect:

1. link source ``F:1`` -> ``Bitcraze Crazyflie``; echo ``F:0`` -> the same bytes;
   the null packet ``0xFF`` (cflib's scan probe) -> ``0xFF``;
2. platform version ``D:1 [00]`` -> ``[00, protocol_version]``;
3. log and param TOCs (V2 commands: info ``[03]`` -> ``[03, u16 n, u32 crc]``,
   item ``[02, u16 i]`` -> ``[02, u16 i, type, group\\0, name\\0]``); the CRC
   changes with the TOC, so cflib's cache never serves a stale table;
4. memories ``4:0 [01]`` -> ``[01, 0]`` (none);
5. param read ``[u16 id]`` -> ``[u16 id, 0, value]``, write -> echo of the value;
6. log blocks: create/append (V1 and V2), start/stop/delete/reset; data on
   ``5:2`` as ``[block, 24-bit ms, values]`` at the block's period in
   simulated time;
7. generic commander ``7:0``: stop (type 0), velocity world (8, legacy 1),
   hover (10, legacy 5; legacy types carry a negated yaw rate), submitted to
   the simulated firmware's commander, whose watchdog then runs as on the
   real drone (level after 0.5 s, motors off after 2 s).

Anything else is counted and dropped; a malformed datagram never raises out
of :meth:`CrtpServer.poll`. The socket binds to 127.0.0.1 unless the config
says otherwise. Log variables carry the firmware's names and units
(``stateEstimate.pitch`` with the firmware's legacy sign, ``acc.*`` in g,
``gyro.*`` in deg/s, ``range.zrange`` in mm).
"""

from __future__ import annotations

import math
import socket
import struct
import zlib
from dataclasses import dataclass, field
from typing import Any, Callable

from .config import SitlCrtpConfig
from .udp import bind_udp, datagrams
from .vehicle import SimulatedVehicle
from gatenav.hal.types import HoverSetpoint, StopSetpoint, VelocityWorldSetpoint
from gatenav.hal.geometry import GRAVITY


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
class _Param:
    group: str
    name: str
    code: int
    value: float
    read_only: bool = False
    on_write: Callable[[float], None] | None = None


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
    log_packets: int = 0


class CrtpServer:
    """CRTP over UDP for one simulated vehicle (seen through its :class:`SimulatedVehicle` view);
    polled every tick by the simulation."""

    name = "crtp"

    def __init__(self, vehicle: SimulatedVehicle, cfg: SitlCrtpConfig) -> None:
        self.vehicle = vehicle
        self.cfg = cfg
        self.sock = bind_udp(cfg.host, cfg.port, "sitl.crtp")
        self.host, self.port = self.sock.getsockname()[:2]
        self.peer: tuple[str, int] | None = None
        self.c = _Counters()
        self.blocks: dict[int, _Block] = {}
        self._log_vars = self._build_log_toc()
        self._log_names = [f"{g}.{n}" for g, n, _c in self._log_vars]
        self._params = self._build_params()
        self._log_crc = self._crc([(g, n, c) for g, n, c in self._log_vars])
        self._param_crc = self._crc([(p.group, p.name, p.code, p.read_only) for p in self._params])
        self._closed = False
        # set by the simulation while a link_stop fault names this link: it neither answers nor listens
        self.silenced = False

    @property
    def uri(self) -> str:
        return f"udp://{self.host}:{self.port}"

    # ------------------------------------------------------------------ tables of contents
    def _crc(self, items) -> int:
        return zlib.crc32(repr((self.cfg.protocol_version, items)).encode()) & 0xFFFFFFFF

    @staticmethod
    def _build_log_toc() -> list[tuple[str, str, int]]:
        f, u8, u16, i8, i16 = LOG_CODE["float"], LOG_CODE["uint8_t"], LOG_CODE["uint16_t"], LOG_CODE["int8_t"], LOG_CODE["int16_t"]
        toc = [("stateEstimate", n, f) for n in ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw")]
        toc += [("stabilizer", n, f) for n in ("roll", "pitch", "yaw", "thrust")]
        toc += [("gyro", n, f) for n in "xyz"] + [("acc", n, f) for n in "xyz"]
        toc += [("range", "zrange", u16), ("motion", "deltaX", i16), ("motion", "deltaY", i16), ("motion", "squal", u8)]
        toc += [("pm", "vbat", f), ("pm", "batteryLevel", u8), ("pm", "state", i8)]
        toc += [("motor", f"m{i}", u16) for i in range(1, 5)]
        toc += [("kalman", n, f) for n in ("varPX", "varPY", "varPZ")]
        toc += [("ctrltarget", n, f) for n in ("vx", "vy", "vz", "z", "yaw")]
        toc += [("sitl", "time", f)]  # simulated time, s (not in the firmware; for latency checks)
        return toc

    def _build_params(self) -> list[_Param]:
        v = self.vehicle
        x0, y0, z0, yaw0 = v.start_pose
        P = _Param
        params = [
            P("kalman", "resetEstimation", PARAM_CODE["uint8_t"], 0, on_write=self._reset_estimator),
            P("kalman", "initialX", PARAM_CODE["float"], x0),
            P("kalman", "initialY", PARAM_CODE["float"], y0),
            P("kalman", "initialZ", PARAM_CODE["float"], z0),
            P("kalman", "initialYaw", PARAM_CODE["float"], yaw0),
            P("stabilizer", "estimator", PARAM_CODE["uint8_t"], 2),  # kalman
            P("stabilizer", "controller", PARAM_CODE["uint8_t"], 1),  # PID
            P("commander", "enHighLevel", PARAM_CODE["uint8_t"], 0),
            P("motorPowerSet", "enable", PARAM_CODE["uint8_t"], 0, on_write=lambda v: self._motor_override()),
        ]
        params += [P("motorPowerSet", f"m{i}", PARAM_CODE["uint16_t"], 0, on_write=lambda v: self._motor_override())
                   for i in range(1, 5)]
        params += [
            P("deck", "bcFlow2", PARAM_CODE["uint8_t"], 1, read_only=True),
            P("deck", "bcAI", PARAM_CODE["uint8_t"], 1, read_only=True),
            P("posCtlPid", "thrustBase", PARAM_CODE["uint16_t"], float(v.thrust_base or 0.0), read_only=True),
            P("firmware", "sitl", PARAM_CODE["uint8_t"], 1, read_only=True),  # this is gatenav's simulator
        ]
        self._param_by_name = {f"{p.group}.{p.name}": p for p in params}
        return params

    def param(self, name: str) -> float:
        return self._param_by_name[name].value

    def _reset_estimator(self, value: float) -> None:
        if not value:
            return
        if self.vehicle.thrust > 0.0:  # the firmware resets in flight too; we refuse (and count)
            self._drop("reset_in_flight")
            return
        g = self.param
        self.vehicle.estimator.reset(position=(g("kalman.initialX"), g("kalman.initialY"), g("kalman.initialZ")),
                                 yaw=g("kalman.initialYaw"))

    def _motor_override(self) -> None:
        g = self.param
        if g("motorPowerSet.enable"):
            self.vehicle.set_motor_override(tuple(int(g(f"motorPowerSet.m{i}")) for i in range(1, 5)))
        else:
            self.vehicle.set_motor_override(None)

    # ------------------------------------------------------------------ I/O
    def sockets(self) -> list[socket.socket]:
        return [] if self._closed else [self.sock]

    def _silenced(self) -> bool:
        if self.silenced:  # a link_stop fault (sitl.faults) is on
            return True
        s = self.cfg.silence_after_s
        return s is not None and self.vehicle.t >= s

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
            if pl[0] == 0:  # protocol version
                return self._send(P_PLATFORM, 1, bytes([0, self.cfg.protocol_version]))
            if pl[0] == 1:  # firmware version string
                return self._send(P_PLATFORM, 1, b"\x01gatenav-sitl")
            if pl[0] == 2:  # device type name
                return self._send(P_PLATFORM, 1, b"\x02CF21")
        if ch == 0:  # continuous wave, arming request, user notification: accepted, nothing to do
            return
        self._drop("platform")

    def _toc(self, port: int, pl: bytes, count: int, crc: int, element: Callable[[int], bytes]) -> None:
        cmd = pl[0]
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
        g, n, code = self._log_vars[i]
        return bytes([code]) + g.encode() + b"\0" + n.encode() + b"\0"

    def _param_element(self, i: int) -> bytes:
        p = self._params[i]
        return bytes([p.code | (PARAM_RO if p.read_only else 0)]) + p.group.encode() + b"\0" + p.name.encode() + b"\0"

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
        values = self._sample()
        ms = int(round(t * 1000.0)) & 0xFFFFFF
        for bid, b in due:
            body = b"".join(_pack(LOG_FMT[code], values[i]) for code, i in b.items)
            self._send(P_LOG, 2, bytes([bid, ms & 0xFF, (ms >> 8) & 0xFF, ms >> 16]) + body)
            self.c.log_packets += 1
            b.next_due += b.period_s
            if b.next_due < t:  # fell behind (a long pause): resynchronise, do not burst
                b.next_due = t + b.period_s

    def _sample(self) -> list[float]:
        """Every log variable's value now, in TOC order."""
        sim = self.vehicle
        e = sim.estimate()
        r2d = math.degrees
        roll, pitch, yaw = (r2d(a) for a in e.attitude)
        imu = sim.last_imu
        gyro = tuple(r2d(w) for w in imu.gyro) if imu is not None else (0.0, 0.0, 0.0)
        acc = tuple(a / GRAVITY for a in imu.acc) if imu is not None else (0.0, 0.0, 1.0)
        rng = sim.last_range
        zr = rng.range_m * 1000.0 if rng is not None and rng.valid and math.isfinite(rng.range_m) else 65535.0
        fl = sim.last_flow
        dx, dy, squal = (fl.dpixel_x, fl.dpixel_y, fl.squal) if fl is not None and fl.valid else (0.0, 0.0, 0)
        bs = sim.battery()
        if bs is not None:
            vbat, level, state = bs.voltage, 100.0 * bs.remaining, 3.0 if bs.low else 0.0
        else:
            vbat, level, state = 4.1, 100.0, 0.0
        var = (100.0, 100.0, 100.0)
        if e.valid:
            var = sim.estimator.position_variance()
        sp = sim.setpoint()
        # the firmware's legacy stateEstimate.pitch / stabilizer.pitch are nose-up positive
        out = [*e.position, *e.velocity, roll, -pitch, yaw, roll, -pitch, yaw, float(sim.thrust),
               *gyro, *acc, zr, dx, dy, float(squal), vbat, level, state, *(float(v) for v in sim.pwm), *var,
               sp.vx, sp.vy, sp.vz, sp.z, sp.yaw_rate_dps, sim.t]
        return out

    # param ----------------------------------------------------------------
    def _param(self, ch: int, pl: bytes) -> None:
        if not pl:
            return self._drop("param_empty")
        if ch == 0:
            return self._toc(P_PARAM, pl, len(self._params), self._param_crc, self._param_element)
        if ch == 3:
            return self._drop("param_misc")  # set-by-name, persistence: not served
        if len(pl) < 2:
            return self._drop("param_short")
        i = pl[0] | pl[1] << 8
        if i >= len(self._params):
            return self._drop("param_id")
        p = self._params[i]
        fmt = PARAM_FMT[p.code]
        if ch == 1:  # read
            return self._send(P_PARAM, 1, pl[:2] + b"\0" + _pack(fmt, p.value))
        if ch == 2:  # write: the firmware answers with the (new) value
            raw = pl[2:]
            if len(raw) != struct.calcsize(fmt):
                return self._drop("param_size")
            if not p.read_only:
                v = struct.unpack(fmt, raw)[0]
                if not math.isfinite(v):
                    return self._drop("param_value")
                p.value = v
                self.c.params_written += 1
                if p.on_write is not None:
                    p.on_write(v)
            return self._send(P_PARAM, 2, pl[:2] + _pack(fmt, p.value))

    def _mem(self, ch: int, pl: bytes) -> None:
        if ch == 0 and pl:
            if pl[0] == 1:  # number of memories
                return self._send(P_MEM, 0, bytes([1, 0]))
            if pl[0] == 0:  # version
                return self._send(P_MEM, 0, bytes([0, 1]))
        self._drop("mem")

    # commander ------------------------------------------------------------
    def _setpoint(self, kind: str, sp) -> None:
        self.c.setpoints[kind] = self.c.setpoints.get(kind, 0) + 1
        self.vehicle.submit(sp)

    def _generic(self, ch: int, pl: bytes) -> None:
        if not pl:
            return self._drop("setpoint_empty")
        if ch == 1:  # meta commands (notify setpoint stop): nothing to hand over to
            self.c.setpoints["notify_stop"] = self.c.setpoints.get("notify_stop", 0) + 1
            return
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
        }

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.sock.close()
