"""The lockstep simulation: physics, sensors, estimator and firmware, tick by tick.

One tick is one physics step at ``sitl.physics.rate_hz`` (500 Hz, the
firmware's attitude-loop rate). In each tick, in the firmware's order:

1. read the rigid-body state from PyBullet;
2. sample the IMU; the estimator's attitude filter consumes it;
3. every 10 ms: the estimator predicts, the flow deck and ToF report when due,
   and the position/velocity loops run;
4. the attitude and rate loops and the mixer produce four PWMs from the
   commander's setpoint (after its watchdog);
5. the motor model, drag and ground effect give a wrench; PyBullet steps;
6. contacts are judged: a wall, gate or hard landing is a crash.

Nothing here reads wall-clock time (except when ``realtime`` pacing is
asked for), so a config and a seed give the same flight bit for bit.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Callable

import numpy as np
import pybullet as p

from gatenav.hal.config_base import ConfigError
from gatenav.hal.geometry import GRAVITY, rpy_from_rowmajor, to_body
from gatenav.hal.interfaces import ByteStream
from gatenav.hal.types import FlowSample, Frame, ImuSample, RangeSample, StateEstimate, TruthState, VehicleEvent

from .estimator import OnboardEstimator
from .firmware.commander import Commander
from .firmware.controller import PidCascade
from .sensors.flow import FlowModel
from .sensors.imu import ImuModel
from .sensors.tof import ToFModel
from .vehicle import Vehicle
from .world import build_world, load_world, start_blocked_by

if TYPE_CHECKING:
    from gatenav.config import GatenavConfig

# independent random streams, so adding a consumer never shifts another one's noise
_STREAMS = ("imu", "tof", "flow", "camera", "gap8")


def _tick_period(rate_hz: float, physics_hz: float, what: str) -> int:
    n = physics_hz / rate_hz
    if abs(n - round(n)) > 1e-9 or round(n) < 1:
        raise ValueError(f"sitl: {what} rate {rate_hz} Hz must divide the physics rate {physics_hz} Hz")
    return int(round(n))


class Simulation:
    def __init__(
        self,
        config: GatenavConfig,
        on_event: Callable[[VehicleEvent], None] | None = None,
        gap8_uart: ByteStream | None = None,
    ) -> None:
        sc = config.sitl
        self.config = config
        self.sc = sc
        self.on_event = on_event or (lambda e: None)
        self.dt = 1.0 / sc.physics.rate_hz
        self.client = p.connect(p.GUI if sc.gui else p.DIRECT)
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -GRAVITY, physicsClientId=c)
        p.setTimeStep(self.dt, physicsClientId=c)
        p.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=c)
        self.world_spec = load_world(sc.world)
        blocked = start_blocked_by(self.world_spec, *sc.start.position_m)
        if blocked:
            p.disconnect(physicsClientId=c)
            raise ConfigError(f"config error: sitl.start.position_m {list(sc.start.position_m)} is {blocked} "
                              f"in world {sc.world!r}")
        self.world = build_world(c, self.world_spec)
        self.vehicle = Vehicle(sc.vehicle, c, self.dt)
        self.body = self.vehicle.body
        x0, y0 = sc.start.position_m
        yaw0 = math.radians(sc.start.yaw_deg)
        p.resetBasePositionAndOrientation(
            self.body, [x0, y0, self.vehicle.rest_height()], p.getQuaternionFromEuler([0, 0, yaw0]), physicsClientId=c
        )

        seeds = np.random.SeedSequence(config.seed).spawn(len(_STREAMS))
        rngs = {name: np.random.default_rng(s) for name, s in zip(_STREAMS, seeds)}
        ss = sc.sensors
        self.imu = ImuModel(ss.imu, rngs["imu"])
        self.tof = ToFModel(ss.tof, rngs["tof"])
        self.flow = FlowModel(ss.flow, rngs["flow"])
        self.estimator = OnboardEstimator(sc.estimator, ss.flow, ss.imu.rate_hz)
        self.estimator.reset(position=(x0, y0, self.vehicle.rest_height()), yaw=yaw0)

        fw = sc.firmware
        hz = sc.physics.rate_hz
        self.imu_every = _tick_period(ss.imu.rate_hz, hz, "imu")
        self.att_every = _tick_period(fw.attitude_rate_hz, hz, "attitude loop")
        self.pos_every = _tick_period(fw.position_rate_hz, hz, "position loop")
        self.est_every = _tick_period(sc.estimator.rate_hz, hz, "estimator")
        self.flow_every = _tick_period(ss.flow.rate_hz, hz, "flow")
        self.tof_period = 1.0 / ss.tof.rate_hz  # 40 Hz does not divide 500 Hz: scheduled by time
        self.next_tof = 0.0

        thrust_base = fw.thrust_base if fw.thrust_base is not None else self.vehicle.params.hover_pwm
        self.commander = Commander(fw.watchdog_level_s, fw.watchdog_shutdown_s)
        self.cascade = PidCascade(fw, thrust_base)
        self.motor_override: tuple[int, int, int, int] | None = None

        self.camera = None
        if ss.camera.enabled:
            from .camera_pipeline import CameraPipeline

            self.camera = CameraPipeline(ss.camera, rngs["camera"], self.world_spec)
        self.gap8 = None
        self.truth_oracle = None  # set with the GAP8: the noise-free oracle that scores it
        if self.camera is not None and sc.gap8.enabled and gap8_uart is not None:
            self.gap8 = self._build_gap8(sc, gap8_uart, rngs["gap8"])

        from .battery import BatteryModel
        from .judge import GateJudge

        self.battery = BatteryModel(sc.battery, self.vehicle.params.hover_rpm) if sc.battery.enabled else None

        self.judge = GateJudge(self.world.gates)
        self.tick = 0
        self.t = 0.0
        self.pwm: tuple[int, int, int, int] = (0, 0, 0, 0)
        self.last_imu: ImuSample | None = None
        self.last_range: RangeSample | None = None
        self.last_flow: FlowSample | None = None
        self.crashed = False
        self.collisions: list[VehicleEvent] = []
        self._watchdog_state = "idle"
        self._v_prev = (0.0, 0.0, 0.0)
        self._wall_start: float | None = None
        self._floor_ids = {b for b, k in self.world.body_kinds.items() if k == "floor"}
        self._in_contact: set[int] = set()
        self._state = None
        # issue 7 hook: link servers (CRTP server, MAVLink endpoint) polled every tick; in realtime
        # mode their sockets are waited on instead of sleeping. Each has poll() and sockets().
        self.link_servers: list = []
        self._read_state()

    def _build_gap8(self, sc, uart: ByteStream, rng: np.random.Generator):
        from .gap8 import SimulatedGap8
        from .oracle import OracleDetector

        g8 = sc.gap8
        # the oracle's noise-free projection is also the ground truth that the GIF draws and that scores
        # a network in flight; its own random stream is separate, so adding it changes no other draw
        self.truth_oracle = OracleDetector(g8.oracle, sc.sensors.camera, self.world.gates,
                                           np.random.default_rng(0))
        if g8.detector == "oracle":
            return SimulatedGap8(g8, OracleDetector(g8.oracle, sc.sensors.camera, self.world.gates, rng),
                                 uart, sc.uart.baud)
        # a trained network on the rendered frame (ConfigError if its weights are missing)
        from gatenav.perception.runtime import load_detector

        detector = load_detector(g8.detector, g8.weights, g8.precision, g8.runtime, threads=1)
        return SimulatedGap8(g8, detector, uart, sc.uart.baud, truth=self.true_corners)

    def true_corners(self, frame: Frame):
        """Noise-free (4, 2) uv and (4,) in-image mask of the gate in ``frame`` (None when unknown): ground
        truth for the onboard GIF and the in-flight score, never for control."""
        from .camera import camera_pose

        pose = frame.capture_pose
        if pose is None or self.truth_oracle is None:
            return None
        gate, uv, inside = self.truth_oracle.truth(*camera_pose(self.sc.sensors.camera, pose.position, pose.quaternion))
        return None if gate is None else (uv, inside)

    # ------------------------------------------------------------------ state
    def _read_state(self):
        c = self.client
        pos, quat = p.getBasePositionAndOrientation(self.body, physicsClientId=c)
        vel, omega = p.getBaseVelocity(self.body, physicsClientId=c)
        R = p.getMatrixFromQuaternion(quat)
        self._state = (pos, quat, vel, omega, R)
        return self._state

    def truth(self) -> TruthState:
        pos, quat, vel, omega, R = self._state
        return TruthState(self.t, tuple(pos), tuple(vel), rpy_from_rowmajor(R), to_body(R, omega))

    def estimate(self) -> StateEstimate:
        return self.estimator.estimate()

    # ------------------------------------------------------------------ loop
    def run_until(self, t_end: float) -> None:
        # ticks are counted, not accumulated, so long runs do not drift
        n_end = int(math.floor(t_end / self.dt + 1e-9))
        while self.tick < n_end:
            self.step()
            if self.sc.realtime:
                self._pace()

    def step(self) -> None:
        tick = self.tick
        t = self.t
        pos, quat, vel, omega, R = self._state
        v_body = to_body(R, vel)
        w_body = to_body(R, omega)
        est = self.estimator
        if tick % self.imu_every == 0:
            # specific force: the acceleration over the last step, plus gravity, in the body frame
            vp = self._v_prev
            inv_dt = 1.0 / self.dt
            ax = (vel[0] - vp[0]) * inv_dt
            ay = (vel[1] - vp[1]) * inv_dt
            az = (vel[2] - vp[2]) * inv_dt + GRAVITY
            acc_body = to_body(R, (ax, ay, az))
            self.last_imu = s = self.imu.sample(t, w_body, acc_body)
            est.on_imu(s)
        self._v_prev = vel

        if tick % self.est_every == 0 and tick > 0:
            est.set_flying(self.cascade.thrust > 0.0)
            est.predict(t)
        flow_due = tick % self.flow_every == 0 and tick > 0
        tof_due = t + 1e-12 >= self.next_tof
        if flow_due or tof_due:
            rng, textured = self._range_down(pos, R)
            if tof_due:
                self.next_tof += self.tof_period
                self.last_range = s = self.tof.sample(t, rng)
                est.on_range(s)
            if flow_due:
                self.last_flow = s = self.flow.sample(t, self.flow_every * self.dt, v_body, w_body, rng, textured)
                est.on_flow(s)

        sp = self.commander.current(t)
        if self.commander.state != self._watchdog_state:
            self._watchdog_transition(self.commander.state)
        if tick % self.pos_every == 0:
            e = est.estimate()
            self.cascade.position_step(sp, e.position, e.velocity, e.attitude[2])
        if tick % self.att_every == 0:
            pwm = self.cascade.attitude_step(sp, est.attitude_rpy(), est.rates())
            self.pwm = self.motor_override if self.motor_override is not None else pwm

        if self.camera is not None:
            self.camera.on_tick(t, pos, quat, vel, omega)
            if self.gap8 is not None:
                self.gap8.on_tick(t, self.camera.latest())

        self.vehicle.step_motors(self.pwm)
        if self.battery is not None:
            self.battery.step(t, self.dt, self.vehicle.rpm)
        self.vehicle.apply(pos, R, v_body)
        p.stepSimulation(physicsClientId=self.client)
        self.tick = tick + 1
        self.t = self.tick * self.dt
        self._read_state()
        self._judge_contacts()
        for srv in self.link_servers:  # issue 7 hook
            srv.poll()
        if self.world.gates:
            passage = self.judge.update(self.t, self._state[0])
            if passage is not None:
                self.on_event(
                    VehicleEvent(self.t, "gate_passed", f"{passage.gate} {passage.direction}",
                                 {"gate": passage.gate, "direction": passage.direction})
                )

    def _range_down(self, pos, R) -> tuple[float | None, bool]:
        """Ray-cast along body -z from just outside the body; range is from the centre of mass."""
        off = self.vehicle.half_height + 1e-3
        zx, zy, zz = R[2], R[5], R[8]
        max_r = self.sc.sensors.tof.max_range_m * 1.5
        start = (pos[0] - zx * off, pos[1] - zy * off, pos[2] - zz * off)
        end = (pos[0] - zx * max_r, pos[1] - zy * max_r, pos[2] - zz * max_r)
        hit = p.rayTest(start, end, physicsClientId=self.client)[0]
        if hit[0] < 0:
            return None, False
        rng = off + hit[2] * (max_r - off)
        kind = self.world.body_kinds.get(hit[0])
        textured = self.world.floor_textured if kind == "floor" else True
        return rng, textured

    def _judge_contacts(self) -> None:
        contacts = p.getContactPoints(bodyA=self.body, physicsClientId=self.client)
        now = set()
        for cp in contacts:
            other = cp[2]
            now.add(other)
            if other in self._in_contact:
                continue
            kind = self.world.body_kinds.get(other, "object")
            name = self.world.body_names.get(other, str(other))
            vel = self._state[2]
            speed = math.sqrt(vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2)
            hard = speed > self.sc.crash_speed_mps or self._state[4][8] < 0.5
            crash = kind != "floor" or hard
            ev = VehicleEvent(
                self.t, "crash" if crash else "touchdown", f"{kind} {name}",
                {"kind": kind, "name": name, "speed_mps": round(speed, 3)},
            )
            if crash:
                self.crashed = True
                self.collisions.append(ev)
            self.on_event(ev)
        self._in_contact = now

    def _watchdog_transition(self, state: str) -> None:
        if state in ("levelled", "shutdown"):
            self.on_event(VehicleEvent(self.t, f"watchdog_{state}", "no setpoint from the commander"))
        self._watchdog_state = state

    def _pace(self) -> None:
        if self._wall_start is None:
            self._wall_start = time.perf_counter() - self.t
        ahead = self.t - (time.perf_counter() - self._wall_start)
        if ahead > 0.005:
            if self.link_servers:  # issue 7 hook: answer link packets while waiting for the wall clock
                self._wait_links(self._wall_start + self.t)
            else:
                time.sleep(ahead)

    def _wait_links(self, wall_deadline: float) -> None:
        import select

        socks = [s for srv in self.link_servers for s in srv.sockets()]
        while True:
            left = wall_deadline - time.perf_counter()
            if left <= 0:
                return
            ready = select.select(socks, [], [], left)[0] if socks else time.sleep(left)
            if ready:
                for srv in self.link_servers:
                    srv.poll()

    # ------------------------------------------------------------------ misc
    def latest_frame(self) -> Frame | None:
        return self.camera.latest() if self.camera is not None else None

    def close(self) -> None:
        if self.camera is not None:
            self.camera.close()
            self.camera = None
        if self.client is not None:
            try:
                p.disconnect(physicsClientId=self.client)
            except p.error:
                pass
            self.client = None
