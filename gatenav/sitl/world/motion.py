"""Moving gates: where a gate with ``motion`` stands at each moment (no PyBullet).

The paper moved its gates by hand during a 5-minute flight (13 passes, no crash). A moving gate
here is carried as a person carries one (the paper's gates were moved "including vertically"): its
centre in x, y and height, and its yaw (it stays upright), from pose to pose, stopping at each, within speed and yaw-rate limits, and held still while the drone
is close to it (``hold_within_m``: nobody yanks a gate away from a drone flying through it).

* A gate's motion is a **track**: keyframes (track time, x, y, yaw, z) joined by smoothstep segments
  (s = 3u^2 - 2u^3: zero speed at both ends, peak 1.5x the segment's mean). A ``path`` gives the
  keyframes (its waypoints, from the start pose at t = 0); a ``random_walk`` draws them, once, from
  its seed (or the flight's): hold ``hold_s``, move to a uniform pose within the bounds, hold...
  up to ``TRACK_HORIZON_S``, so the track is a pure function of track time.
* **Track time** runs with the simulation's clock, except while the drone's true position is within
  ``hold_within_m`` of the gate's centre: then the gate stands still, wherever it is.

:class:`WorldMotion` advances every moving gate (``update(t, drone_pos)``, the simulator's
"world" device, before anything looks at the world in that tick) and answers where they are
now (``current``) and at a recent time (``poses_at(t)``, ``gates_at(t)``: the oracle and the
camera's ground truth look up the capture time of a frame delivered ~20 ms later). The simulator
moves the physics bodies, the camera's renderers move theirs from the same poses, so physics,
pixels, judge and oracle agree on where every gate is.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections import deque
from dataclasses import dataclass

import numpy as np

from .layout import GateInfo, lowest_point, place_gate
from .schema import GateSpec, PathMotion, RandomWalkMotion, WorldSpec

SMOOTHSTEP_PEAK = 1.5  # max of d/du (3u^2 - 2u^3): a segment's peak speed over its mean
TRACK_HORIZON_S = 3600.0  # a random walk is drawn this far (a battery is ~7 min; the runner's limit 600 s)
MIN_MOVE_S = 0.5  # the shortest move of a random walk (a person does not jerk a gate)
HISTORY_S = 2.0  # how far back poses_at can look (a frame's latency is 20 ms; the GAP8's ~100 ms)
TRACE_EVERY_S = 0.5  # the report's sampled path of each moving gate

Pose = tuple[float, float, float, float]  # x, y, yaw [rad], z (the opening's centre height)


@dataclass(frozen=True)
class GateTrack:
    """One gate's keyframes: ``times`` (K,) increasing from 0, ``poses`` (K, 4) x, y, yaw [rad], z;
    ``period``: a loop's length (the pose repeats), None: the last pose holds."""

    name: str
    times: np.ndarray
    poses: np.ndarray
    period: float | None
    hold_within_m: float

    def pose(self, tau: float) -> Pose:
        times, poses = self.times, self.poses
        if self.period is not None:
            tau = tau % self.period
        k = bisect_right(times, tau) - 1
        if k < 0:
            return tuple(map(float, poses[0]))  # type: ignore[return-value]
        if k >= len(times) - 1:
            return tuple(map(float, poses[-1]))  # type: ignore[return-value]
        u = (tau - times[k]) / (times[k + 1] - times[k])
        s = u * u * (3.0 - 2.0 * u)
        a, b = poses[k], poses[k + 1]
        return (float(a[0] + s * (b[0] - a[0])), float(a[1] + s * (b[1] - a[1])), float(a[2] + s * (b[2] - a[2])),
                float(a[3] + s * (b[3] - a[3])))


def segment_limits(p0: Pose, p1: Pose, duration: float) -> tuple[float, float]:
    """Peak speed [m/s] and peak yaw rate [deg/s] of one smoothstep segment."""
    d = math.sqrt((p1[0] - p0[0]) ** 2 + (p1[1] - p0[1]) ** 2 + (p1[3] - p0[3]) ** 2)
    return SMOOTHSTEP_PEAK * d / duration, SMOOTHSTEP_PEAK * abs(math.degrees(p1[2] - p0[2])) / duration


def path_track(g: GateSpec, m: PathMotion) -> GateTrack:
    times = [0.0] + [w.t_s for w in m.waypoints]
    poses = [(g.position_m[0], g.position_m[1], math.radians(g.yaw_deg), g.centre_height_m)]
    poses += [(w.position_m[0], w.position_m[1], math.radians(w.yaw_deg),
               g.centre_height_m if w.height_m is None else w.height_m) for w in m.waypoints]
    return GateTrack(g.name, np.array(times), np.array(poses), times[-1] if m.loop else None, m.hold_within_m)


def random_walk_track(g: GateSpec, m: RandomWalkMotion, rng: np.random.Generator,
                      horizon_s: float = TRACK_HORIZON_S) -> GateTrack:
    x0, y0, yaw0 = g.position_m[0], g.position_m[1], math.radians(g.yaw_deg)
    nx, ny = math.cos(yaw0), math.sin(yaw0)
    rx, ry = ny, -nx  # right = normal x z
    z0 = g.centre_height_m
    z_low = max(-m.up_m, -lowest_point(g))  # a gate on legs stands on them: it goes up, never down
    start = (x0, y0, yaw0, z0)
    times, poses = [0.0], [start]
    t = 0.0
    if m.start_s > 0:
        t = m.start_s
        times.append(t)
        poses.append(start)
    while t < horizon_s:
        t += float(rng.uniform(*m.hold_s))
        times.append(t)
        poses.append(poses[-1])
        a = float(rng.uniform(-m.along_m, m.along_m))
        c = float(rng.uniform(-m.across_m, m.across_m))
        dyaw = math.radians(float(rng.uniform(-m.yaw_deg, m.yaw_deg)))
        dz = float(rng.uniform(z_low, m.up_m)) if m.up_m > 0 else 0.0  # no draw: a planar walk's stream as before
        target = (x0 + a * nx + c * rx, y0 + a * ny + c * ry, yaw0 + dyaw, z0 + dz)
        last = poses[-1]
        dist = math.sqrt((target[0] - last[0]) ** 2 + (target[1] - last[1]) ** 2 + (target[3] - last[3]) ** 2)
        dur = max(SMOOTHSTEP_PEAK * dist / m.max_speed_mps,
                  SMOOTHSTEP_PEAK * math.degrees(abs(target[2] - last[2])) / m.max_yaw_rate_dps, MIN_MOVE_S)
        t += dur
        times.append(t)
        poses.append(target)
    return GateTrack(g.name, np.array(times), np.array(poses), None, m.hold_within_m)


def gate_tracks(spec: WorldSpec, flight_seed: int = 0) -> dict[str, GateTrack]:
    """The track of every moving gate; a random walk without a seed draws from ``flight_seed``
    (and the gate's index: two gates of one world walk differently)."""
    out = {}
    for i, g in enumerate(spec.gates):
        m = g.motion
        if m is None:
            continue
        if isinstance(m, PathMotion):
            out[g.name] = path_track(g, m)
        else:
            seed = m.seed if m.seed is not None else flight_seed
            rng = np.random.default_rng(np.random.SeedSequence([int(seed), i, 0x6A7E]))
            out[g.name] = random_walk_track(g, m, rng)
    return out


def _sample(t: float, pose: Pose) -> list[float]:
    x, y, yaw, z = pose
    return [round(t, 3), round(x, 4), round(y, 4), round(math.degrees(yaw), 3), round(z, 4)]


class WorldMotion:
    """The moving gates of one flight: advanced by ``update``, asked by the judge, oracle and camera.

    ``gates`` are the world's gates at t = 0 (``BuiltWorld.gates``: their body ids are kept).
    """

    def __init__(self, spec: WorldSpec, gates: list[GateInfo], flight_seed: int = 0) -> None:
        self.tracks = gate_tracks(spec, flight_seed)
        self.nominal = {g.name: g for g in gates}
        self.t = 0.0
        self.tau = {name: 0.0 for name in self.tracks}
        self.current: dict[str, Pose] = {name: tr.pose(0.0) for name, tr in self.tracks.items()}
        self.held_s = {name: 0.0 for name in self.tracks}  # track time not run: the drone was close
        maxlen = 4096
        self._hist_t: deque[float] = deque(maxlen=maxlen)
        self._hist: deque[dict[str, Pose]] = deque(maxlen=maxlen)
        self._hist_t.append(0.0)
        self._hist.append(dict(self.current))
        self._infos: dict[tuple[str, Pose], GateInfo] = {}
        self.trace: dict[str, list[list[float]]] = {name: [] for name in self.tracks}
        self._next_trace = 0.0
        self._trace()

    def __bool__(self) -> bool:
        return bool(self.tracks)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.tracks)

    def update(self, t: float, drone_pos) -> dict[str, Pose]:
        """Advance to simulated time ``t`` with the drone at ``drone_pos`` (true, (3,)); returns the
        gates whose pose changed (name -> (x, y, yaw, z))."""
        dt = t - self.t
        self.t = t
        px, py, pz = float(drone_pos[0]), float(drone_pos[1]), float(drone_pos[2])
        changed = {}
        for name, tr in self.tracks.items():
            x, y, _, cz = self.current[name]
            if tr.hold_within_m > 0 and math.sqrt((px - x) ** 2 + (py - y) ** 2 + (pz - cz) ** 2) < tr.hold_within_m:
                self.held_s[name] += dt
                continue
            self.tau[name] += dt
            pose = tr.pose(self.tau[name])
            if pose != self.current[name]:
                self.current[name] = pose
                changed[name] = pose
        if changed:
            self._hist_t.append(t)
            self._hist.append(dict(self.current))
            while self._hist_t and len(self._hist_t) > 2 and self._hist_t[1] < t - HISTORY_S:
                self._hist_t.popleft()
                self._hist.popleft()
        if t + 1e-9 >= self._next_trace:
            self._trace()
        return changed

    def _trace(self) -> None:
        for name, pose in self.current.items():
            self.trace[name].append(_sample(self.t, pose))
        self._next_trace += TRACE_EVERY_S

    def poses_at(self, t: float) -> dict[str, Pose]:
        """The moving gates' poses at simulated time ``t`` (the last change at or before it; the
        oldest kept, ``HISTORY_S`` back, for anything older)."""
        k = len(self._hist_t) - 1
        while k > 0 and self._hist_t[k] > t + 1e-9:
            k -= 1
        return self._hist[k]

    def gates_at(self, t: float | None = None) -> list[GateInfo]:
        """Every gate (moving or not) as it stands at ``t`` (None: now), in the world's order."""
        poses = self.current if t is None else self.poses_at(t)
        out = []
        for name, g in self.nominal.items():
            pose = poses.get(name)
            if pose is None:
                out.append(g)
                continue
            key = (name, pose)
            info = self._infos.get(key)
            if info is None:
                if len(self._infos) > 256:
                    self._infos.clear()
                info = self._infos[key] = place_gate(g, *pose)
            out.append(info)
        return out

    def report(self) -> dict:
        """The sampled path of every moving gate ([t, x, y, yaw_deg, z] every TRACE_EVERY_S, and at
        the end)."""
        return {name: self.trace[name] + [_sample(self.t, self.current[name])] for name in self.tracks}

    def held_report(self) -> dict:
        return {name: round(v, 3) for name, v in self.held_s.items()}
