"""The high-level commander of the simulated Crazyflie: takeoff, land, go_to, planned onboard, and
uploaded trajectories.

Modelled on the firmware's ``crtp_commander_high_level.c`` (the commands and their CRTP
packets, port 8), ``planner.c`` (the planner's states and plans) and ``pptraj.c`` (the
polynomials). A command plans one piece: a 7th-order polynomial per axis and for yaw, with the
jerk zero at both ends (``poly7_nojerk``), from the last setpoint (or, while the planner is idle,
the estimate) to the goal, which it reaches at rest after ``duration`` seconds. At 100 Hz
(``RATE_HL_COMMANDER``) and only while the supervisor says it can fly, :meth:`HighLevelCommander.setpoint`
evaluates the plan into a position + absolute-yaw setpoint, which goes to the commander at
``PRIORITY_HIGHLEVEL``: a low-level stream (CRTP hover/velocity setpoints) takes over and stops
the planner, and cflib's ``send_notify_setpoint_stop`` hands the commander back to it.

Planner states (``planner.h``): idle (the motors off: the null setpoint), flying (follow the plan,
then hover at its end), landing (follow it, then idle: motors off), disabled (no setpoints).
Commands are refused with EBUSY while the supervisor blocks the commander (it cannot fly), a
takeoff unless the planner is idle, a landing while landing; a command for other groups
(``groupMask`` not 0 and not sharing a bit with ``hlCommander.groupmask``) is ignored.

Uploaded trajectories: cflib's ``TrajectoryMemory`` writes ``poly4d`` pieces (8 coefficients each
for x, y, z, yaw, then the duration: 33 float32, 132 bytes) into :attr:`HighLevelCommander.trajectory_memory`
(4 KiB, ``MEM_TYPE_TRAJ``, served on CRTP port 4); ``define_trajectory`` names a run of pieces in it
(one of 31 ids), and ``start_trajectory`` flies it as ``pptraj.c piecewise_eval`` does: piece by piece,
each stretched by ``time_scale`` (``polystretchtime``), then at the last piece's end point at rest;
``relative_position`` shifts it so it starts at the last setpoint, ``relative_yaw`` also rotates it about
the world's z axis by the turn from its first yaw to the current one, ``reversed`` runs it backwards
(``piecewise_eval_reversed``: no rotation, as the firmware). As the firmware, a start does not check the
planner's state (from idle it flies at once), and an undefined id is answered 0 and does nothing.

Left out: the spiral, answered with ENOEXEC; compressed trajectories (type 1, ``pptraj_compressed.c``),
whose start is answered ENOEXEC (the firmware's answer for a compressed one it cannot run). Where the
firmware would read past the trajectory memory (no pieces, or pieces beyond its end) or evaluate
non-finite coefficients, the start is refused with ENOEXEC, as is a time scale <= 0 (the firmware
divides by it). The pieces are read from the memory when the trajectory starts; the firmware reads them
while flying, so an upload during a flight changes its course there (cflib's docs warn against it).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import TYPE_CHECKING

from gatenav.hal.geometry import GRAVITY

from .commander import ABS, NULL_SETPOINT, ControlSetpoint
from .memory import TrajectoryMemory
from .parameters import Parameter

if TYPE_CHECKING:
    from gatenav.hal.types import StateEstimate

    from .config import HighLevelConfig

PP_SIZE = 8  # pptraj.h PP_DEGREE 7

# planner.h enum trajectory_state
IDLE, FLYING, LANDING, DISABLED = 0, 1, 3, 4
STATE_NAMES = {IDLE: "idle", FLYING: "flying", LANDING: "landing", DISABLED: "disabled"}

# crtp_commander_high_level.c enum TrajectoryCommand_e
(CMD_SET_GROUP_MASK, CMD_TAKEOFF, CMD_LAND, CMD_STOP, CMD_GO_TO, CMD_START_TRAJECTORY, CMD_DEFINE_TRAJECTORY,
 CMD_TAKEOFF_2, CMD_LAND_2, CMD_TAKEOFF_WITH_VELOCITY, CMD_LAND_WITH_VELOCITY, CMD_SPIRAL, CMD_GO_TO_2,
 CMD_START_TRAJECTORY_2) = range(14)
ALL_GROUPS = 0
EBUSY, ENOEXEC = 16, 8  # errno.h, as the firmware answers
NUM_TRAJECTORY_DEFINITIONS = 31  # crtp_commander_high_level.h
TRAJECTORY_LOCATION_INVALID, TRAJECTORY_LOCATION_MEM = 0, 1  # enum TrajectoryLocation_e
TRAJECTORY_TYPE_POLY4D, TRAJECTORY_TYPE_POLY4D_COMPRESSED = 0, 1  # crtpCommanderTrajectoryType_t
POLY4D_FORMAT = "<33f"  # pptraj.h struct poly4d: float p[4][PP_SIZE]; float duration
POLY4D_SIZE = struct.calcsize(POLY4D_FORMAT)  # 132 bytes

# the packed structs after the command byte (data_*), little-endian
_FORMATS = {
    CMD_SET_GROUP_MASK: "<B", CMD_TAKEOFF: "<Bff", CMD_LAND: "<Bff", CMD_STOP: "<B", CMD_GO_TO: "<BBfffff",
    CMD_TAKEOFF_2: "<Bff?f", CMD_LAND_2: "<Bff?f", CMD_TAKEOFF_WITH_VELOCITY: "<Bf?f?f",
    CMD_LAND_WITH_VELOCITY: "<Bf?f?f", CMD_GO_TO_2: "<BBBfffff",
    CMD_START_TRAJECTORY: "<BBBBf",  # groupMask, relative, reversed, trajectoryId, timescale
    CMD_START_TRAJECTORY_2: "<BBBBBf",  # groupMask, relativePosition, relativeYaw, reversed, trajectoryId, timescale
    CMD_DEFINE_TRAJECTORY: "<BBBIB",  # trajectoryId, then trajectoryDescription: location, type, offset, n_pieces
}


# ---------------------------------------------------------------------- pptraj.c
def poly7_nojerk(T: float, x0: float, dx0: float, ddx0: float, xf: float, dxf: float, ddxf: float) -> list[float]:
    """Coefficients (c0..c7) of the 7th-order polynomial on [0, T] with the given position, velocity and
    acceleration at both ends and zero jerk at both (``pptraj.c poly7_nojerk``)."""
    if T <= 0.0:
        return [xf, dxf, ddxf / 2.0] + [0.0] * (PP_SIZE - 3)
    T2 = T * T
    T3, T4 = T2 * T, T2 * T2
    T5, T6, T7 = T4 * T, T4 * T2, T4 * T3
    return [
        x0, dx0, ddx0 / 2.0, 0.0,
        -(5 * (14 * x0 - 14 * xf + 8 * T * dx0 + 6 * T * dxf + 2 * T2 * ddx0 - T2 * ddxf)) / (2 * T4),
        (84 * x0 - 84 * xf + 45 * T * dx0 + 39 * T * dxf + 10 * T2 * ddx0 - 7 * T2 * ddxf) / T5,
        -(140 * x0 - 140 * xf + 72 * T * dx0 + 68 * T * dxf + 15 * T2 * ddx0 - 13 * T2 * ddxf) / (2 * T6),
        (2 * (10 * x0 - 10 * xf + 5 * T * dx0 + 5 * T * dxf + T2 * ddx0 - T2 * ddxf)) / T7,
    ]


def polyval(p: list[float], t: float) -> float:
    """Horner's rule (``polyval``)."""
    x = 0.0
    for c in reversed(p):
        x = x * t + c
    return x


def polyder(p: list[float]) -> list[float]:
    """The derivative's coefficients, same length (``polyder``)."""
    return [i * p[i] for i in range(1, len(p))] + [0.0]


def normalize_radians(a: float) -> float:
    """``math3d.h normalize_radians``: into [-pi, pi)."""
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


def shortest_signed_angle_radians(start: float, goal: float) -> float:
    """``math3d.h shortest_signed_angle_radians``: goal - start, wrapped into [-pi, pi)."""
    d = math.fmod(goal - start + math.pi, 2.0 * math.pi) - math.pi
    return d + 2.0 * math.pi if d < -math.pi else d


@dataclass(frozen=True)
class TrajEval:
    """``struct traj_eval``: position, velocity, acceleration (world, m), yaw (rad) and its rate."""

    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    acc: tuple[float, float, float]
    yaw: float
    omega_z: float


@dataclass(frozen=True)
class Piece:
    """One ``poly4d``: x, y, z, yaw polynomials over ``duration`` seconds."""

    duration: float
    p: tuple[tuple[float, ...], ...]  # 4 x PP_SIZE

    def eval(self, t: float) -> TrajEval:
        """``poly4d_eval`` (the body-rate feed-forward only as far as the yaw rate)."""
        d1 = [polyder(list(c)) for c in self.p]
        d2 = [polyder(c) for c in d1[:3]]
        pos = tuple(polyval(list(c), t) for c in self.p[:3])
        vel = tuple(polyval(c, t) for c in d1[:3])
        acc = tuple(polyval(c, t) for c in d2)
        thrust = (acc[0], acc[1], acc[2] + GRAVITY)
        n = math.sqrt(sum(v * v for v in thrust)) or 1.0
        return TrajEval(pos, vel, acc, polyval(list(self.p[3]), t), thrust[2] / n * polyval(d1[3], t))

    @classmethod
    def unpack(cls, raw: bytes) -> Piece:
        """A ``struct poly4d`` as cflib's ``Poly4D.pack`` writes it: x, y, z, yaw coefficients, duration."""
        v = struct.unpack(POLY4D_FORMAT, raw)
        return cls(v[32], tuple(tuple(v[8 * k:8 * k + 8]) for k in range(4)))

    def stretched(self, s: float) -> Piece:
        """``poly4d_stretchtime``: ``s`` times as long (coefficient i divided by s^i)."""
        return Piece(self.duration * s, tuple(tuple(c * s ** -i for i, c in enumerate(axis)) for axis in self.p))

    def reflected(self) -> Piece:
        """``polyreflect`` on every axis: p(-t)."""
        return Piece(self.duration, tuple(tuple(-c if i % 2 else c for i, c in enumerate(axis)) for axis in self.p))

    def shifted(self, dx: float, dy: float, dz: float, dyaw: float) -> Piece:
        """``poly4d_shift``: the constant terms moved."""
        return Piece(self.duration, tuple((axis[0] + d,) + tuple(axis[1:]) for axis, d in zip(self.p, (dx, dy, dz, dyaw))))


def plan_7th_order_no_jerk(duration: float, p0, y0: float, v0, dy0: float, a0,
                           p1, y1: float, v1, dy1: float, a1) -> Piece:
    """``piecewise_plan_7th_order_no_jerk``: one piece from (p0, y0, v0, dy0, a0) to (p1, ...)."""
    axes = tuple(tuple(poly7_nojerk(duration, p0[k], v0[k], a0[k], p1[k], v1[k], a1[k])) for k in range(3))
    return Piece(duration, axes + (tuple(poly7_nojerk(duration, y0, dy0, 0.0, y1, dy1, 0.0)),))


class Trajectory:
    """A planned ``piecewise_traj`` of one piece, started at ``t_begin``."""

    def __init__(self, piece: Piece, t_begin: float) -> None:
        self.piece = piece
        self.t_begin = t_begin

    def eval(self, t: float) -> TrajEval:
        """``piecewise_eval``: the piece at ``t``; past its end, its end point at rest."""
        tt = t - self.t_begin
        if tt <= self.piece.duration:
            return self.piece.eval(tt)
        ev = self.piece.eval(self.piece.duration)
        return TrajEval(ev.pos, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), ev.yaw, 0.0)

    def is_finished(self, t: float) -> bool:
        return t - self.t_begin >= self.piece.duration


_ZERO = (0.0, 0.0, 0.0)


def traj_eval_transform(ev: TrajEval, shift, rotation: float) -> TrajEval:
    """``traj_eval_transform``: rotate position, velocity and acceleration about the world's z axis by
    ``rotation`` (wrapped), add it to the yaw, then shift the position."""
    r = normalize_radians(rotation)
    c, s = math.cos(r), math.sin(r)

    def rot(v):
        return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])

    pos = rot(ev.pos)
    return TrajEval(tuple(p + d for p, d in zip(pos, shift)), rot(ev.vel), rot(ev.acc), ev.yaw + r, ev.omega_z)


def _at_rest(ev: TrajEval) -> TrajEval:
    return TrajEval(ev.pos, _ZERO, _ZERO, ev.yaw, 0.0)


class PiecewiseTrajectory:
    """An uploaded ``piecewise_traj``: ``pieces`` flown from ``t_begin``, each ``timescale`` times as long,
    shifted by ``shift`` and rotated by ``shift_yaw`` (set by :meth:`start_relative`), or backwards."""

    def __init__(self, pieces: list[Piece], t_begin: float, timescale: float = 1.0, reversed: bool = False) -> None:
        self.pieces = list(pieces)
        self.t_begin = t_begin
        self.timescale = timescale
        self.reversed = reversed
        self.shift: tuple[float, float, float] = _ZERO
        self.shift_yaw = 0.0
        self._stretched = [p.stretched(timescale) for p in self.pieces]

    @property
    def duration(self) -> float:
        """``piecewise_duration``: the pieces' durations, scaled."""
        return sum(p.duration for p in self.pieces) * self.timescale

    def start_relative(self, start_from, start_yaw: float, relative_yaw: bool) -> None:
        """``plan_start_trajectory`` with ``relative_position``: shift the trajectory so it starts at
        ``start_from``; with ``relative_yaw``, turn it (the short way) from its first yaw to ``start_yaw``."""
        self.shift, self.shift_yaw = _ZERO, 0.0
        init = self.eval(self.t_begin)
        self.shift = tuple(a - b for a, b in zip(start_from, init.pos))
        if relative_yaw:
            self.shift_yaw = shortest_signed_angle_radians(normalize_radians(init.yaw), normalize_radians(start_yaw))

    def eval(self, t: float) -> TrajEval:
        return self._eval_reversed(t) if self.reversed else self._eval_forward(t)

    def _eval_forward(self, t: float) -> TrajEval:
        """``piecewise_eval``."""
        t -= self.t_begin
        for piece in self._stretched:
            if t <= piece.duration:
                return traj_eval_transform(piece.eval(t), self.shift, self.shift_yaw)
            t -= piece.duration
        end = self.pieces[-1]
        return _at_rest(traj_eval_transform(end.eval(end.duration), self.shift, self.shift_yaw))

    def _eval_reversed(self, t: float) -> TrajEval:
        """``piecewise_eval_reversed``: the last piece first, each reflected in time; shifted, never rotated."""
        t -= self.t_begin
        for piece in reversed(self._stretched):
            if t <= piece.duration:
                return piece.shifted(*self.shift, 0.0).reflected().eval(t - piece.duration)
            t -= piece.duration
        ev = self.pieces[0].eval(0.0)
        return _at_rest(TrajEval(tuple(p + d for p, d in zip(ev.pos, self.shift)), ev.vel, ev.acc, ev.yaw, 0.0))

    def is_finished(self, t: float) -> bool:
        """``piecewise_is_finished``."""
        return t - self.t_begin >= self.duration


# ---------------------------------------------------------------------- planner.c
class Planner:
    """``struct planner`` and its ``plan_*`` functions."""

    def __init__(self) -> None:
        self.state = IDLE
        self.trajectory: Trajectory | PiecewiseTrajectory | None = None

    def stop(self) -> None:
        self.state = IDLE

    def disable(self) -> None:
        self.state = DISABLED

    def is_finished(self, t: float) -> bool:
        return self.trajectory is None or self.trajectory.is_finished(t)

    def current_goal(self, t: float) -> TrajEval | None:
        """``plan_current_goal``: the plan at ``t`` while flying or landing (a finished landing goes idle
        and still returns its end point this once); None otherwise (``traj_eval_invalid``)."""
        if self.state == LANDING and self.is_finished(t):
            self.state = IDLE
            return self.trajectory.eval(t)
        if self.state in (FLYING, LANDING):
            return self.trajectory.eval(t)
        return None

    def _takeoff_or_landing(self, pos, yaw: float, height: float, hover_yaw: float, duration: float,
                            t: float, state: int) -> None:
        hover_yaw = normalize_radians(hover_yaw)
        yaw = normalize_radians(yaw)
        goal_yaw = yaw + shortest_signed_angle_radians(yaw, hover_yaw)
        goal = (pos[0], pos[1], height)
        self.trajectory = Trajectory(plan_7th_order_no_jerk(duration, pos, yaw, _ZERO, 0.0, _ZERO,
                                                            goal, goal_yaw, _ZERO, 0.0, _ZERO), t)
        self.state = state

    def takeoff(self, pos, yaw: float, height: float, hover_yaw: float, duration: float, t: float) -> int:
        if self.state != IDLE:
            return 1
        self._takeoff_or_landing(pos, yaw, height, hover_yaw, duration, t, FLYING)
        return 0

    def land(self, pos, yaw: float, height: float, hover_yaw: float, duration: float, t: float) -> int:
        if self.state == LANDING:
            return 1
        self._takeoff_or_landing(pos, yaw, height, hover_yaw, duration, t, LANDING)
        return 0

    def go_to_from(self, ev: TrajEval, relative: bool, linear: bool, goal, hover_yaw: float, duration: float,
                   t: float) -> int:
        if relative:
            goal = tuple(g + p for g, p in zip(goal, ev.pos))
            hover_yaw += ev.yaw
        yaw = normalize_radians(ev.yaw)
        hover_yaw = normalize_radians(hover_yaw)
        dyaw = shortest_signed_angle_radians(yaw, hover_yaw)
        goal_yaw = yaw + dyaw
        if linear:
            vel = tuple((g - p) / duration for g, p in zip(goal, ev.pos)) if duration > 0 else _ZERO
            omz = dyaw / duration if duration > 0 else 0.0
            piece = plan_7th_order_no_jerk(duration, ev.pos, yaw, vel, omz, _ZERO, goal, goal_yaw, vel, omz, _ZERO)
        else:
            piece = plan_7th_order_no_jerk(duration, ev.pos, yaw, ev.vel, ev.omega_z, ev.acc,
                                           goal, goal_yaw, _ZERO, 0.0, _ZERO)
        self.trajectory = Trajectory(piece, t)
        self.state = FLYING
        return 0

    def go_to(self, relative: bool, linear: bool, goal, hover_yaw: float, duration: float, t: float) -> int:
        return self.go_to_from(self.current_goal(t), relative, linear, goal, hover_yaw, duration, t)

    def start_trajectory(self, trajectory: PiecewiseTrajectory, relative_position: bool, relative_yaw: bool,
                         start_from, start_yaw: float) -> int:
        """``plan_start_trajectory``: fly ``trajectory`` whatever the state was."""
        self.state = FLYING
        self.trajectory = trajectory
        if relative_position:
            trajectory.start_relative(start_from, start_yaw, relative_yaw)
        return 0


# ---------------------------------------------------------------------- crtp_commander_high_level.c
class HighLevelCommander:
    """The firmware's high-level commander: CRTP commands in, position setpoints out at ``rate_hz``."""

    def __init__(self, cfg: HighLevelConfig) -> None:
        self.cfg = cfg
        self.planner = Planner()
        self.group_mask = 0  # hlCommander.groupmask
        self.blocked = False  # crtpCommanderBlock: the supervisor says it cannot fly
        self.takeoff_velocity = cfg.takeoff_velocity_mps  # hlCommander.vtoff
        self.land_velocity = cfg.land_velocity_mps  # hlCommander.vland
        self.en_high_level = 0  # commander.enHighLevel: declared by the firmware, read by nothing since 2023
        # the last setpoint (or, while idle or disabled, the estimate): where the next plan starts
        self.pos: tuple[float, float, float] = _ZERO
        self.vel: tuple[float, float, float] = _ZERO
        self.yaw = 0.0
        self.commands: dict[str, int] = {}
        # trajectories_memory and trajectory_descriptions: (location, type, offset, n_pieces) per id
        self.trajectory_memory = TrajectoryMemory()
        self.trajectory_descriptions: list[tuple[int, int, int, int]] = \
            [(TRAJECTORY_LOCATION_INVALID, 0, 0, 0)] * NUM_TRAJECTORY_DEFINITIONS

    @property
    def state(self) -> int:
        return self.planner.state

    # ------------------------------------------------------------------ the stabilizer's side
    def tell_state(self, est: StateEstimate) -> None:
        """``crtpCommanderHighLevelTellState``: plan the next command from the estimate."""
        self.pos, self.vel, self.yaw = tuple(est.position), tuple(est.velocity), est.attitude[2]

    def block(self, do_block: bool) -> None:
        """``crtpCommanderBlock``: blocking stops a running plan; commands are then refused (EBUSY)."""
        if do_block and not self.blocked and self.planner.state not in (IDLE, DISABLED):
            self.planner.stop()
        self.blocked = do_block

    def stop(self) -> None:
        """``crtpCommanderHighLevelStop``: a low-level setpoint took over; the planner forgets its plan."""
        self.planner.stop()

    def setpoint(self, now: float, est: StateEstimate) -> ControlSetpoint | None:
        """``crtpCommanderHighLevelGetSetpoint``: the plan's setpoint now; the null setpoint while idle
        (motors off); None while disabled (the commander keeps what it has)."""
        p = self.planner
        ev = p.current_goal(now)
        if p.state in (IDLE, DISABLED):
            self.tell_state(est)
            return ControlSetpoint(timestamp=NULL_SETPOINT.timestamp) if p.state == IDLE else None
        if ev is None:  # flying without a plan: the firmware disables the planner
            p.disable()
            return None
        self.pos, self.vel, self.yaw = ev.pos, ev.vel, ev.yaw
        return ControlSetpoint(mode_xy=ABS, mode_z=ABS, velocity_body=False, x=ev.pos[0], y=ev.pos[1], z=ev.pos[2],
                               vx=ev.vel[0], vy=ev.vel[1], vz=ev.vel[2], mode_yaw=ABS, yaw_deg=math.degrees(ev.yaw))

    def info_bits(self, now: float) -> int:
        """The high-level commander's bits of ``supervisor.info``: active (flying or landing, 0x100),
        trajectory finished (0x200), disabled (0x400)."""
        s = self.planner.state
        bits = 0x0100 if s & FLYING == FLYING else 0
        if self.planner.is_finished(now):
            bits |= 0x0200
        if s == DISABLED:
            bits |= 0x0400
        return bits

    # ------------------------------------------------------------------ the commands
    def _in_group(self, g: int) -> bool:
        return g == ALL_GROUPS or (g & self.group_mask) != 0

    def takeoff(self, now: float, height: float, duration: float, yaw: float | None = 0.0,
                group_mask: int = ALL_GROUPS, relative: bool = False) -> int:
        """``takeoff2`` (``yaw`` None: keep the current yaw); ``relative``: height above the current one."""
        return self._vertical(self.planner.takeoff, now, height + self.pos[2] if relative else height,
                              duration, yaw, group_mask)

    def land(self, now: float, height: float, duration: float, yaw: float | None = 0.0,
             group_mask: int = ALL_GROUPS, relative: bool = False) -> int:
        """``land2``; ``relative``: height is how far below the current one."""
        return self._vertical(self.planner.land, now, self.pos[2] - height if relative else height,
                              duration, yaw, group_mask)

    def _vertical(self, plan, now: float, height: float, duration: float, yaw: float | None, group_mask: int) -> int:
        """Takeoff and land alike (``crtp_commander_high_level.c``): busy while it cannot fly, ignored
        outside the group, then planned from the current point to ``height`` and ``yaw``."""
        if self.blocked:
            return EBUSY
        if not self._in_group(group_mask):
            return 0
        return plan(self.pos, self.yaw, height, self.yaw if yaw is None else yaw, duration, now)

    def go_to(self, now: float, x: float, y: float, z: float, yaw: float, duration: float, relative: bool = False,
              linear: bool = False, group_mask: int = ALL_GROUPS) -> int:
        """``go_to2``: from the plan's current point (or, idle, from the estimate at rest)."""
        if self.blocked:
            return EBUSY
        if not self._in_group(group_mask):
            return 0
        p = self.planner
        if p.state in (IDLE, DISABLED):
            ev = TrajEval(self.pos, self.vel, _ZERO, self.yaw, 0.0)
            return p.go_to_from(ev, relative, linear, (x, y, z), yaw, duration, now)
        return p.go_to(relative, linear, (x, y, z), yaw, duration, now)

    def define_trajectory(self, trajectory_id: int, offset: int, n_pieces: int, type: int = TRAJECTORY_TYPE_POLY4D,
                          location: int = TRAJECTORY_LOCATION_MEM) -> int:
        """``define_trajectory``: name ``n_pieces`` pieces at ``offset`` in the trajectory memory (not checked
        until it starts, as the firmware); ENOEXEC for an id past the table."""
        if not 0 <= trajectory_id < NUM_TRAJECTORY_DEFINITIONS:
            return ENOEXEC
        self.trajectory_descriptions[trajectory_id] = (location, type, offset, n_pieces)
        return 0

    def _pieces(self, offset: int, n_pieces: int) -> list[Piece] | None:
        raw = self.trajectory_memory.read(offset, n_pieces * POLY4D_SIZE) if n_pieces > 0 else None
        if raw is None:
            return None
        pieces = [Piece.unpack(raw[k:k + POLY4D_SIZE]) for k in range(0, len(raw), POLY4D_SIZE)]
        ok = all(math.isfinite(pc.duration) and all(math.isfinite(c) for a in pc.p for c in a) for pc in pieces)
        return pieces if ok else None

    def start_trajectory(self, now: float, trajectory_id: int, time_scale: float = 1.0,
                         relative_position: bool = False, relative_yaw: bool = False, reversed: bool = False,
                         group_mask: int = ALL_GROUPS) -> int:
        """``start_trajectory2``: fly a defined poly4d trajectory from now (see the module docstring)."""
        if self.blocked:
            return EBUSY
        if not self._in_group(group_mask) or not 0 <= trajectory_id < NUM_TRAJECTORY_DEFINITIONS:
            return 0
        location, kind, offset, n_pieces = self.trajectory_descriptions[trajectory_id]
        if location != TRAJECTORY_LOCATION_MEM or kind not in (TRAJECTORY_TYPE_POLY4D, TRAJECTORY_TYPE_POLY4D_COMPRESSED):
            return 0  # undefined, or a type the firmware does not know: nothing happens
        if kind == TRAJECTORY_TYPE_POLY4D_COMPRESSED:
            return ENOEXEC  # not simulated
        pieces = self._pieces(offset, n_pieces)
        if pieces is None or not (math.isfinite(time_scale) and time_scale > 0.0):
            return ENOEXEC
        traj = PiecewiseTrajectory(pieces, now, time_scale, reversed)
        return self.planner.start_trajectory(traj, relative_position, relative_yaw, self.pos, self.yaw)

    def stop_command(self, group_mask: int = ALL_GROUPS) -> int:
        """COMMAND_STOP: the planner idles (motors off)."""
        if self._in_group(group_mask):
            self.planner.stop()
        return 0

    def _with_velocity(self, now: float, takeoff: bool, group: int, height: float, relative: bool, yaw: float,
                       use_current_yaw: bool, velocity: float) -> int:
        if self.blocked:
            return EBUSY
        if not self._in_group(group):
            return 0
        z = self.pos[2]
        if relative:
            height = z + height if takeoff else z - height
        v = velocity if velocity > 0 else (self.takeoff_velocity if takeoff else self.land_velocity)
        duration = abs(height - z) / v
        fn = self.takeoff if takeoff else self.land
        return fn(now, height, duration, None if use_current_yaw else yaw, group)

    def handle_packet(self, data: bytes, now: float) -> bytes | None:
        """One CRTP port-8 packet (``handleCommand``): run it and return the firmware's answer (the first
        three bytes of the packet, then the result code); None for a packet too short for its command."""
        cmd, body = data[0], data[1:]
        fmt = _FORMATS.get(cmd)
        if fmt is not None:
            n = struct.calcsize(fmt)
            if len(body) < n:
                return None
            args = struct.unpack(fmt, body[:n])
            if not all(math.isfinite(a) for a in args if isinstance(a, float)):
                return None
        if cmd == CMD_SET_GROUP_MASK:
            self.group_mask = args[0]
            ret = 0
        elif cmd in (CMD_TAKEOFF, CMD_LAND):
            g, h, d = args
            ret = (self.takeoff if cmd == CMD_TAKEOFF else self.land)(now, h, d, 0.0, g)
        elif cmd in (CMD_TAKEOFF_2, CMD_LAND_2):
            g, h, yaw, use_current, d = args
            ret = (self.takeoff if cmd == CMD_TAKEOFF_2 else self.land)(now, h, d, None if use_current else yaw, g)
        elif cmd in (CMD_TAKEOFF_WITH_VELOCITY, CMD_LAND_WITH_VELOCITY):
            g, h, rel, yaw, use_current, v = args
            ret = self._with_velocity(now, cmd == CMD_TAKEOFF_WITH_VELOCITY, g, h, rel, yaw, use_current, v)
        elif cmd == CMD_STOP:
            ret = self.stop_command(args[0])
        elif cmd == CMD_GO_TO:
            g, rel, x, y, z, yaw, d = args
            ret = self.go_to(now, x, y, z, yaw, d, bool(rel), False, g)
        elif cmd == CMD_GO_TO_2:
            g, rel, lin, x, y, z, yaw, d = args
            ret = self.go_to(now, x, y, z, yaw, d, bool(rel), bool(lin), g)
        elif cmd == CMD_DEFINE_TRAJECTORY:
            tid, location, kind, offset, n = args
            ret = self.define_trajectory(tid, offset, n, kind, location)
        elif cmd == CMD_START_TRAJECTORY:  # V1 (protocol < 10): no relative yaw
            g, rel, rev, tid, ts = args
            ret = self.start_trajectory(now, tid, ts, bool(rel), False, bool(rev), g)
        elif cmd == CMD_START_TRAJECTORY_2:
            g, rel, rel_yaw, rev, tid, ts = args
            ret = self.start_trajectory(now, tid, ts, bool(rel), bool(rel_yaw), bool(rev), g)
        else:  # the spiral (and unknown commands) are not served
            ret = ENOEXEC
        self.commands[str(cmd)] = self.commands.get(str(cmd), 0) + 1
        return (bytes(data[:3]) + bytes(3))[:3] + bytes([ret & 0xFF])

    # ------------------------------------------------------------------ params (crtp_commander_high_level.c, commander.c)
    def parameters(self) -> list[Parameter]:
        return [
            Parameter("hlCommander", "vtoff", "float", lambda: self.takeoff_velocity,
                      lambda v: setattr(self, "takeoff_velocity", v), "default takeoff velocity, m/s"),
            Parameter("hlCommander", "vland", "float", lambda: self.land_velocity,
                      lambda v: setattr(self, "land_velocity", v), "default landing velocity, m/s"),
            Parameter("hlCommander", "groupmask", "uint8_t", lambda: self.group_mask,
                      lambda v: setattr(self, "group_mask", int(v)), "the groups this Crazyflie belongs to"),
            Parameter("commander", "enHighLevel", "uint8_t", lambda: self.en_high_level,
                      lambda v: setattr(self, "en_high_level", int(v)),
                      "kept for old scripts: the high-level commander always runs"),
        ]
