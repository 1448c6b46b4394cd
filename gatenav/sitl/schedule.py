"""The SITL's tick schedule: which simulated device runs on which physics tick, and in what order.

One tick is one physics step at ``sitl.physics.rate_hz`` (500 Hz, the firmware's attitude-loop
rate). Every simulated device registers one entry: its name, its stage (its place in the tick,
in the firmware's order) and its rate -- a whole number of ticks per period (``rate_hz`` must
divide the physics rate; checked here), or a period in seconds for a rate that does not (the
ToF's 40 Hz), due when the tick's start time reaches it. Within a stage, devices run in the
order they registered. With the default config a tick runs:

==========  =================  ============================================  ====================
stage       device             what                                          when (500 Hz ticks)
==========  =================  ============================================  ====================
world       world              moving gates carried (a world with motion)    every 10 ms (time)
imu         imu                BMI088 sample; the attitude filter eats it    every tick
predict     estimator.predict  Kalman prediction (estimator_kalman.c)        every 5, from 5
sensors     tof                VL53L1x range (zranger2.c) -> EKF update      every 25 ms (time)
sensors     flow               PMW3901 flow (flowdeck_v1v2.c) -> EKF update  every 5, from 5
commander   commander          the setpoint, after the watchdog              every tick
control     position           position and velocity loops                   every 5
control     attitude           attitude and rate loops, mixer -> PWM         every tick
payload     camera             Himax capture and delivery (its own 30 Hz)    every tick
payload     gap8               AI-deck: inference, bytes on the UART         every tick
physics     physics            motors, battery, wrench, PyBullet step        every tick
contacts    contacts           a wall, gate or hard landing is a crash       every tick
links       links              CRTP server, MAVLink endpoint polled          every tick
judge       gates              gate passages (the ground-truth judge)        every tick
==========  =================  ============================================  ====================

"from 5": nothing to integrate at tick 0 (no interval yet), so the first prediction and flow
sample are one period in. A new device (a sensor) is one :meth:`Schedule.add` call; ``step()``
does not change. The per-tick work is precomputed: one tuple of bound methods per phase of the
rates' common period, so dispatch costs a list index and the calls themselves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

# the stages of one tick, in the firmware's order (the world's moving parts first, then sensors ->
# estimator -> commander -> control -> payload -> actuators and physics -> what judges the new state)
STAGES = ("world", "imu", "predict", "sensors", "commander", "control", "payload", "physics", "contacts", "links", "judge")


def tick_period(rate_hz: float, physics_hz: float, what: str) -> int:
    """Ticks per period of a device at ``rate_hz``; it must divide the physics rate."""
    n = physics_hz / rate_hz
    if abs(n - round(n)) > 1e-9 or round(n) < 1:
        raise ValueError(f"sitl: {what} rate {rate_hz} Hz must divide the physics rate {physics_hz} Hz")
    return int(round(n))


@dataclass(frozen=True)
class Entry:
    """One device on the schedule: runs ``run()`` on its ticks (or once its time is due)."""

    name: str
    stage: str
    run: Callable[[], None]
    every: int = 1  # ticks per period (ignored when period_s is set)
    start_tick: int = 0  # first tick it may run on
    period_s: float | None = None  # time-based: due when the tick's start time reaches the next period

    def describe(self) -> str:
        if self.period_s is not None:
            return f"every {self.period_s:g} s (time)"
        when = "every tick" if self.every == 1 else f"every {self.every} ticks"
        first = -(-self.start_tick // self.every) * self.every  # the first tick it runs on
        return when + (f", from tick {first}" if first else "")


class _TimeGate:
    """A time-based entry: due when the tick's start time reaches ``next_due``; the next period is
    added to it (not to the tick's time), so the rate does not drift with the tick's grid."""

    __slots__ = ("schedule", "run", "period", "next_due")

    def __init__(self, schedule: "Schedule", run: Callable[[], None], period: float) -> None:
        self.schedule = schedule
        self.run = run
        self.period = period
        self.next_due = 0.0

    def poll(self) -> None:
        if self.schedule.now + 1e-12 >= self.next_due:
            self.next_due += self.period
            self.run()


class Schedule:
    """The devices of one simulation, run tick by tick in stage order at their rates."""

    def __init__(self, physics_hz: float) -> None:
        self.physics_hz = physics_hz
        self.now = 0.0  # the current tick's start time, for the time-based entries
        self._entries: list[Entry] = []
        self._gates: dict[str, _TimeGate] = {}
        self._cycle: list[tuple[Callable[[], None], ...]] = [()]
        self._prefix: list[tuple[Callable[[], None], ...]] = []
        self._n_prefix = 0
        self._hyper = 1

    def add(self, name: str, stage: str, run: Callable[[], None], *, rate_hz: float | None = None,
            every: int | None = None, start_tick: int = 0, period_s: float | None = None) -> Entry:
        """Register a device: at ``rate_hz`` (must divide the physics rate), every ``every`` ticks,
        every ``period_s`` seconds of simulated time, or (none given) every tick."""
        if stage not in STAGES:
            raise ValueError(f"sitl schedule: unknown stage {stage!r} for {name!r} (stages: {', '.join(STAGES)})")
        if any(e.name == name for e in self._entries):
            raise ValueError(f"sitl schedule: {name!r} is registered twice")
        if sum(x is not None for x in (rate_hz, every, period_s)) > 1:
            raise ValueError(f"sitl schedule: {name!r}: give one of rate_hz, every, period_s")
        if rate_hz is not None:
            every = tick_period(rate_hz, self.physics_hz, name)
        if period_s is not None and not period_s > 0:
            raise ValueError(f"sitl schedule: {name!r}: period_s must be > 0, got {period_s}")
        every = 1 if every is None else int(every)
        if every < 1 or start_tick < 0:
            raise ValueError(f"sitl schedule: {name!r}: every >= 1 and start_tick >= 0, got {every}, {start_tick}")
        entry = Entry(name, stage, run, every, int(start_tick), period_s)
        self._entries.append(entry)
        if period_s is not None:
            self._gates[name] = _TimeGate(self, run, period_s)
        self._compile()
        return entry

    def entries(self) -> list[Entry]:
        """Every entry, in tick order."""
        rank = {s: k for k, s in enumerate(STAGES)}
        return sorted(self._entries, key=lambda e: rank[e.stage])  # stable: registration order within a stage

    def period(self, name: str) -> int:
        """Ticks per period of a tick-based entry."""
        return next(e.every for e in self._entries if e.name == name)

    def table(self) -> str:
        """The tick order as a text table (stage, device, when)."""
        rows = [(e.stage, e.name, e.describe()) for e in self.entries()]
        w0 = max([5] + [len(r[0]) for r in rows])
        w1 = max([6] + [len(r[1]) for r in rows])
        lines = [f"{'stage':<{w0}}  {'device':<{w1}}  when", f"{'-' * w0}  {'-' * w1}  ----"]
        lines += [f"{a:<{w0}}  {b:<{w1}}  {c}" for a, b, c in rows]
        return "\n".join(lines)

    def _compile(self) -> None:
        """One tuple of callables per phase of the common period, plus the first ticks before every
        entry's ``start_tick`` has passed: a tick's work is then one index away."""
        entries = self.entries()
        ticked = [e for e in entries if e.period_s is None]
        hyper = 1
        for e in ticked:
            hyper = math.lcm(hyper, e.every)
        first = max([0] + [e.start_tick for e in ticked])
        n_prefix = -(-first // hyper) * hyper  # a whole number of periods, so tick % hyper still indexes the cycle

        def plan(tick: int, steady: bool) -> tuple[Callable[[], None], ...]:
            out = []
            for e in entries:
                if e.period_s is not None:
                    out.append(self._gates[e.name].poll)
                elif tick % e.every == 0 and (steady or tick >= e.start_tick):
                    out.append(e.run)
            return tuple(out)

        self._hyper = hyper
        self._cycle = [plan(k, True) for k in range(hyper)]
        self._prefix = [plan(k, False) for k in range(n_prefix)]
        self._n_prefix = n_prefix

    def run(self, tick: int, t: float) -> None:
        """Run the devices due on ``tick``, which starts at simulated time ``t``."""
        self.now = t
        fns = self._cycle[tick % self._hyper] if tick >= self._n_prefix else self._prefix[tick]
        for fn in fns:
            fn()
