"""The judge and the contact check skip the ticks where nothing can happen, and answer as every tick would.

Independent truth: the same trajectories judged with the skip turned off (``BALL_MIN_M`` /
``CONTACT_BALL_MIN_M`` infinite: every tick measured), and PyBullet asked anyway on every tick the
contact check skipped.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from sitl_helpers import hold, sitl_hal, takeoff

from gatenav.sitl import judge as judge_mod
from gatenav.sitl import simulator as simulator_mod
from gatenav.sitl.judge import GateJudge
from gatenav.sitl.world import gate_geometry, load_world


def _walk(gates, seed: int, n: int = 30000, dt: float = 0.002):
    """A random flight at 500 Hz: legs from one side of a random gate's plane to the other, each aimed at
    a random offset from its opening's centre (inside the opening, or beside or over it), at 0.5-3 m/s
    with a random walk on the velocity."""
    rng = np.random.default_rng(seed)
    pos = np.array([0.0, 0.0, 1.0])
    vel = np.zeros(3)
    out, side, target = [], 1.0, None
    for _ in range(n):
        if target is None or np.linalg.norm(target - pos) < 0.2:
            g = gates[rng.integers(len(gates))]
            side = -side
            off = rng.uniform(-0.7, 0.7, 2)
            target = g.centre + side * rng.uniform(0.5, 1.5) * g.normal + off[0] * g.right + np.array([0, 0, off[1]])
        to = target - pos
        vel += dt * 4.0 * (rng.uniform(0.5, 3.0) * to / max(np.linalg.norm(to), 1e-9) - vel) + rng.normal(0.0, 0.02, 3)
        pos = pos + vel * dt
        out.append(tuple(float(c) for c in pos))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_judge_with_its_ball_finds_every_passage_and_miss_of_the_tick_by_tick_judge(seed, monkeypatch):
    gates = [gate_geometry(g) for g in load_world("two_gates").gates]
    path = _walk(gates, seed)
    fast = GateJudge(gates)
    got = [fast.update(i * 0.002, q) for i, q in enumerate(path)]
    monkeypatch.setattr(judge_mod, "BALL_MIN_M", math.inf)
    slow = GateJudge(gates)
    want = [slow.update(i * 0.002, q) for i, q in enumerate(path)]
    assert slow.ticks_skipped == 0
    assert got == want and fast.passages == slow.passages and fast.misses == slow.misses
    assert len(slow.passages) >= 3 and slow.misses >= 1  # the walk crosses the planes both ways
    assert fast.ticks_skipped > 0.5 * len(path)  # and the ball did most of the work


def test_inside_the_contact_ball_pybullet_reports_no_contact_and_the_events_are_every_ticks(monkeypatch):
    """Take off, graze along, fly into a wall: on every tick the ball answered, PyBullet (asked anyway)
    has no contact point; with the ball off, the same events at the same times."""

    def fly(ball: bool):
        if not ball:
            monkeypatch.setattr(simulator_mod, "CONTACT_BALL_MIN_M", math.inf)
        asked_anyway = []
        with sitl_hal() as hal:  # empty_room: walls 3 m from the centre
            sim = hal.sim
            judge_contacts = sim._judge_contacts

            def checked():
                before = sim.contact_ticks_skipped
                judge_contacts()
                if sim.contact_ticks_skipped != before:
                    asked_anyway.append(len(p.getContactPoints(bodyA=sim.body, physicsClientId=sim.client)))

            # the schedule holds the bound method: put the checked one in its place
            swap = lambda plan: [tuple(checked if f == judge_contacts else f for f in fns) for fns in plan]  # noqa: E731
            sim.schedule._cycle, sim.schedule._prefix = swap(sim.schedule._cycle), swap(sim.schedule._prefix)
            takeoff(hal, 1.0, settle_s=0.5)
            hold(hal, 1.0, z=0.15)  # low over the floor
            hold(hal, 1.0, z=1.0)
            for _ in range(20):
                hold(hal, 0.5, vx=1.0)
                if sim.crashed:
                    break
            events = [(e.timestamp, e.kind, e.detail, e.data) for e in hal.poll_events()]
            return events, sim.contact_ticks_skipped, sim.tick, asked_anyway

    events, skipped, ticks, asked = fly(True)
    assert any(k == "crash" and "wall" in d for _, k, d, _ in events)
    assert skipped > 0.5 * ticks and len(asked) == skipped and not any(asked)
    monkeypatch.undo()
    events_off, skipped_off, ticks_off, _ = fly(False)
    assert skipped_off == 0 and ticks_off == ticks
    assert events == events_off


def test_the_camera_and_gap8_skipped_between_their_events_send_every_tick_s_bytes(monkeypatch):
    """The simulator calls the camera and the GAP8 only at their next event (``next_event``); called on
    every tick instead, as before, they put the same bytes on the UART at the same ticks."""

    def fly():
        with sitl_hal("two_gates", camera=True, **{"sitl.sensors.camera.render": False}) as hal:
            sim = hal.sim
            wire = []
            sim.gap8.on_bytes(lambda data: wire.append((sim.tick, bytes(data))))
            takeoff(hal, 1.0, settle_s=0.5)
            hold(hal, 3.0, vx=0.4)
            return wire, sim.camera.frames

    wire, frames = fly()

    def camera_every_tick(self):
        pos, quat, vel, omega, _ = self._state
        self.camera.on_tick(self.t, pos, quat, vel, omega, self.world_motion.current if self.world_motion else None)

    def gap8_every_tick(self):
        if not self.faults.gap8_dead:
            self.gap8.on_tick(self.t, self.camera.latest())

    monkeypatch.setattr(simulator_mod.Simulation, "_camera_tick", camera_every_tick)
    monkeypatch.setattr(simulator_mod.Simulation, "_gap8_tick", gap8_every_tick)
    wire_every, frames_every = fly()
    assert frames == frames_every and frames > 100
    assert len(wire) > 150 and wire == wire_every
