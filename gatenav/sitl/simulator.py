"""The lockstep simulation: physics, sensors, estimator and firmware, tick by tick.

One tick is one physics step at ``sitl.physics.rate_hz`` (500 Hz, the
firmware's attitude-loop rate). Each simulated device is one entry on the
simulation's :class:`~gatenav.sitl.schedule.Schedule`, which ``step()`` runs;
with the default config, in the firmware's order:

==========  =================  ==========================  ======================
stage       device             does                        when (500 Hz ticks)
==========  =================  ==========================  ======================
world       world              moving gates carried        every 10 ms (by time)
imu         faults             faults start and end        every tick
imu         imu                IMU sample -> attitude      every tick
predict     estimator.predict  EKF prediction              every 5, from tick 5
sensors     tof                ToF range -> EKF            every 25 ms (by time)
sensors     flow               optical flow -> EKF         every 5, from tick 5
commander   high_level         HL planner -> setpoint      every 5 (if it can fly)
commander   commander          setpoint, watchdog          every tick
commander   supervisor         state machine, arming       every 20
commander   supervisor.apply   override (motors off, ...)  every tick
control     position           position/velocity loops     every 5
control     attitude           attitude/rate loops, mixer  every tick
payload     camera             capture and delivery        every tick (30 Hz own)
payload     gap8               inference, UART bytes       every tick
physics     physics            motors, battery, PyBullet   every tick
contacts    contacts           crash / touchdown           every tick
links       links              link servers polled         every tick
judge       gates              gate passages               every tick
==========  =================  ==========================  ======================

Contacts and gates are asked only where they could happen: in a world whose bodies do not move, once
no contact is reported the drone's centre may wander within a ball of half its clearance (the distance
to the nearest body's bounding box, less the drone's bounding sphere and ``CONTACT_MARGIN_M``) without
PyBullet being asked (no pair of boxes can overlap in it, so no contact point exists); the judge does
the same with the gates' planes (``judge.py``). Both give every tick's answers, bit for bit.

(world only in a world with moving gates (``world/motion.py``); faults only with
``sitl.faults.inject`` set (``faults.py``); camera and gap8 only
with the camera and the GAP8; links once a link server is added; gates only in a
world with gates.) The ToF and the flow deck share
one ray cast per tick. The simulation's events (crash, touchdown,
gate_passed, watchdog_*) go, in the order they happen, to its one
:class:`EventQueue` (``sim.events``), which the HAL adapter drains.

Nothing here reads wall-clock time (except when ``realtime`` pacing is
asked for), so a config and a seed give the same flight bit for bit.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np
import pybullet as p

from gatenav.hal.config_base import ConfigError
from gatenav.hal.geometry import GRAVITY, rpy_from_rowmajor
from gatenav.hal.interfaces import ByteStream
from gatenav.hal.types import FlowSample, Frame, ImuSample, RangeSample, StateEstimate, TruthState, VehicleEvent

from .config import ORACLE_DETECTOR
from .sensors.config import aideck_worker_on
from .estimator import OnboardEstimator
from .faults import FaultInjector, FaultyUart, capped_range
from .firmware.commander import PRIORITY_HIGHLEVEL, Commander
from .firmware.controller import PidCascade
from .firmware.high_level import HighLevelCommander
from .firmware.memory import MemoryTable
from .firmware.supervisor import Supervisor
from .sensors.flow import FlowModel
from .sensors.imu import ImuModel
from .sensors.tof import ToFModel
from . import kernels
from .schedule import Schedule
from .vehicle import Vehicle
from .vehicle_kernel import body_frame as _body_frame
from .world import build_world, load_world, start_blocked_by

if TYPE_CHECKING:
    from gatenav.config import GatenavConfig

# independent random streams, so adding a consumer never shifts another one's noise
_STREAMS = ("imu", "tof", "flow", "camera", "gap8")


# realtime: the most the simulation may lag the wall clock and still catch up; beyond it the clock slips
_MAX_REALTIME_LAG_S = 0.1
# moving gates are carried 100 times a second: a person's 0.3-0.5 m/s is 3-5 mm a step (our choice:
# every 2 ms tick would cost ~6 body moves per gate per tick for no visible difference)
WORLD_MOTION_PERIOD_S = 0.01
# clearance kept between the drone's bounding sphere and any body's box before contacts are skipped (m): far
# over Bullet's contact breaking threshold (0.02 m) and the ~1 cm a tick the drone moves at 5 m/s
CONTACT_MARGIN_M = 0.1
CONTACT_BALL_MIN_M = 0.02  # a smaller ball would last a tick or two: ask PyBullet every tick
# after a ball too small to draw (low over the floor, beside a wall), the clearance is measured again only this
# many ticks later: in between PyBullet is asked every tick, as without a ball, and no tick pays both
CONTACT_BALL_RETRY_TICKS = 10


class EventQueue:
    """The simulation's events, in the order they happened, until someone drains them."""

    def __init__(self) -> None:
        self._items: list[VehicleEvent] = []

    def post(self, event: VehicleEvent) -> None:
        self._items.append(event)

    def drain(self) -> list[VehicleEvent]:
        """Every event since the last drain, oldest first."""
        out, self._items = self._items, []
        return out

    def __len__(self) -> int:
        return len(self._items)


class Simulation:
    """Physics, sensors, estimator and firmware of one vehicle, run tick by tick by :attr:`schedule`
    (the tick order is the table in this module's docstring); events go to :attr:`events`."""

    def __init__(self, config: GatenavConfig, gap8_uart: ByteStream | None = None) -> None:
        sc = config.sitl
        self.config = config
        self.sc = sc
        self.events = EventQueue()
        self.dt = 1.0 / sc.physics.rate_hz
        if sc.sensors.camera.enabled:  # before anything is built: a bad name leaves nothing open
            from .camera.registry import renderer_class

            try:
                renderer_class(sc.sensors.camera.renderer)
            except ConfigError as err:
                raise ConfigError(f"config error: sitl.sensors.camera.{err}") from None
        self.client = p.connect(p.GUI if sc.gui else p.DIRECT)
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -GRAVITY, physicsClientId=c)
        p.setTimeStep(self.dt, physicsClientId=c)
        p.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=c)
        try:
            self.world_spec = load_world(sc.world)
        except ConfigError as err:  # one line naming the field, as `gatenav config check` says it
            p.disconnect(physicsClientId=c)
            raise ConfigError(f"config error: sitl.world: {str(err).removeprefix('world error: ')}") from None
        blocked = start_blocked_by(self.world_spec, *sc.start.position_m)
        if blocked:
            p.disconnect(physicsClientId=c)
            raise ConfigError(f"config error: sitl.start.position_m {list(sc.start.position_m)} is {blocked} "
                              f"in world {sc.world!r}")
        # visual shapes only for the GUI: the camera's renderers build their own scenes (tiny in a client of
        # its own), physics, contacts and rays see collision shapes
        self.world = build_world(c, self.world_spec, visuals=sc.gui)
        from .world.motion import WorldMotion

        # the moving gates (none: a static world, and nothing of this runs)
        self.world_motion = WorldMotion(self.world_spec, self.world.gates, config.seed)
        seeds = np.random.SeedSequence(config.seed).spawn(len(_STREAMS))
        rngs = {name: np.random.default_rng(s) for name, s in zip(_STREAMS, seeds)}

        # the camera first: an AI-deck worker then starts (a process importing and building its renderer
        # and network, ~2-3 s) while this one builds the rest; the GAP8, built after the firmware, waits for it
        self.camera = None
        ss = sc.sensors
        gap8_on = sc.gap8.enabled and gap8_uart is not None
        if ss.camera.enabled:
            from .camera import CameraPipeline

            g8 = sc.gap8  # with the AI-deck worker, a network runs there on every frame (the oracle stays here)
            network = ((g8.detector, g8.weights, g8.precision, g8.runtime, g8.int8_exact)
                       if aideck_worker_on(ss.camera) and gap8_on and g8.detector != ORACLE_DETECTOR else None)
            self.camera = CameraPipeline(ss.camera, rngs["camera"], self.world_spec, renderer=ss.camera.renderer,
                                         network=network)
        try:
            self._build_rest(config, gap8_uart, rngs, gap8_on)
        except BaseException:
            self.close()  # the camera's workers too: nothing left running behind the error
            raise

    def _build_rest(self, config: GatenavConfig, gap8_uart, rngs: dict, gap8_on: bool) -> None:
        """Everything after the world and the camera: vehicle, faults, sensors, estimator, firmware, GAP8,
        battery, judge, tables, schedule."""
        sc = self.sc
        c = self.client
        self.vehicle = Vehicle(sc.vehicle, c, self.dt)
        self.body = self.vehicle.body
        x0, y0 = sc.start.position_m
        yaw0 = math.radians(sc.start.yaw_deg)
        p.resetBasePositionAndOrientation(
            self.body, [x0, y0, self.vehicle.rest_height()], p.getQuaternionFromEuler([0, 0, yaw0]), physicsClientId=c
        )

        # the faults of sitl.faults (none by default); the devices read its state every tick
        z_start = self.vehicle.rest_height()
        self.faults = FaultInjector(sc.faults, lambda: self.t, self.events.post, lambda: self.link_servers,
                                    rise=lambda: self._state[0][2] - z_start)
        if self.faults.has_uart_faults and gap8_uart is not None:
            gap8_uart = self.faults.uart = FaultyUart(gap8_uart, self.faults, lambda: self.t)

        ss = sc.sensors
        self.imu = ImuModel(ss.imu, rngs["imu"])
        self.tof = ToFModel(ss.tof, rngs["tof"])
        self.flow = FlowModel(ss.flow, rngs["flow"])
        self.estimator = OnboardEstimator(sc.estimator, ss.flow, ss.imu.rate_hz)
        self.estimator.reset(position=(x0, y0, self.vehicle.rest_height()), yaw=yaw0)

        fw = sc.firmware
        thrust_base = fw.thrust_base if fw.thrust_base is not None else self.vehicle.params.hover_pwm
        self.commander = Commander(fw.watchdog_level_s, fw.watchdog_shutdown_s)
        # supervisor.c and crtp_commander_high_level.c: may it fly; takeoff/land/go_to planned onboard
        self.high_level = HighLevelCommander(fw.high_level)
        self.memories = MemoryTable([self.high_level.trajectory_memory])  # mem.c: what CRTP port 4 serves
        self.supervisor = Supervisor(fw.supervisor, self.high_level, fw.watchdog_level_s, fw.watchdog_shutdown_s)
        self.commander.on_takeover = self.high_level.stop  # a low-level setpoint stops the planner
        self.cascade = PidCascade(fw, thrust_base)
        # the tick's compiled calls without numba's per-call dispatch (kernels.direct), on this simulation's
        # own buffers; the vehicle binds its own
        for part in (self.imu, self.estimator, self.cascade):
            part.use_direct_calls(kernels.direct)
        self.motor_override: tuple[int, int, int, int] | None = None
        from .firmware.parameters import ParameterTable

        # the firmware's parameters (group.name), served by the CRTP server and the MAVLink endpoint
        self.parameters = ParameterTable()

        self.gap8 = None
        self.truth_oracle = None  # set with the GAP8: the noise-free oracle that scores it
        if self.camera is not None and gap8_on:
            self.gap8 = self._build_gap8(sc, gap8_uart, rngs["gap8"])

        from .battery import BatteryModel
        from .judge import GateJudge

        self.battery = BatteryModel(sc.battery, self.vehicle.params.hover_rpm) if sc.battery.enabled else None

        self.judge = GateJudge(self.world.gates, self.world_motion)
        self.tick = 0
        self.t = 0.0
        self.pwm: tuple[int, int, int, int] = (0, 0, 0, 0)
        # the latest IMU sample, gyro and accelerometer, and its time (None: none yet); last_imu makes its object
        self._imu_out = np.zeros(6)
        self._imu_t: float | None = None
        self._last_imu: ImuSample | None = None
        self._inv_dt = 1.0 / self.dt
        self.last_range: RangeSample | None = None
        self.last_flow: FlowSample | None = None
        self.crashed = False
        self.collisions: list[VehicleEvent] = []
        self._watchdog_state = "idle"
        self._sp = None  # the commander's setpoint this tick (after its watchdog), for the loops
        self._v_prev = (0.0, 0.0, 0.0)  # the velocity at the previous tick's start: the IMU's specific force
        self._ray_tick = -1  # the tick the downward ray was cast on (ToF and flow share one cast)
        self._ray_hit: tuple[float | None, bool] = (None, False)
        self._wall_start: float | None = None
        self.realtime_slip_s = 0.0  # wall time the realtime pacing let go by unsimulated (stalls over the cap)
        self._floor_ids = {b for b, k in self.world.body_kinds.items() if k == "floor"}
        self._in_contact: set[int] = set()
        self._contact_ball: tuple[float, float, float, float] | None = None  # (x, y, z, r^2), see the docstring
        self.contact_ticks_skipped = 0  # ticks the ball answered "no contact" without asking PyBullet
        self._contact_ball_retry = 0  # the first tick a ball may be drawn again after one too small
        self._static_boxes = None if self.world_motion else self._body_boxes()
        self._state = None
        self._v_body = self._w_body = (0.0, 0.0, 0.0)
        self._body_frame = kernels.direct(_body_frame, (0.0,) * 9, (0.0,) * 3, (0.0,) * 3)  # PyBullet's tuples
        # link servers (CRTP server, MAVLink endpoint; add_link_server), polled every tick by the "links"
        # device; in realtime mode their sockets are waited on instead of sleeping
        self.link_servers: list = []
        # the firmware's parameter and log tables (cflib, cfclient, the MAVLink endpoint): each owner's
        # declarations, then the entries over the vehicle view and the firmware's defaults
        from .firmware.firmware_tables import collect
        from .vehicle_view import VehicleView
        from .firmware.log_table import LogTable

        owners = [self.cascade, self.commander, getattr(self, "supervisor", None), getattr(self, "high_level", None)]
        self.log_table = LogTable()
        collect(VehicleView(self), [o for o in owners if o is not None], self.parameters, self.log_table)
        self._read_state()
        try:
            self.schedule = self._build_schedule()  # ValueError: a rate that does not divide the physics rate
        except BaseException:
            self.close()
            raise

    def _build_schedule(self) -> Schedule:
        """Every device of this vehicle on one schedule, in the firmware's order (module docstring)."""
        sc, ss, fw = self.sc, self.sc.sensors, self.sc.firmware
        s = Schedule(sc.physics.rate_hz)
        if self.world_motion:  # first: every device of the tick sees the gates where they are now
            s.add("world", "world", self._world_tick, period_s=WORLD_MOTION_PERIOD_S)
        if self.faults:  # first: a fault that starts at T acts on every device of the tick at T
            s.add("faults", "imu", self.faults.tick)
        s.add("imu", "imu", self._imu_tick, rate_hz=ss.imu.rate_hz)
        # from tick 1: the first prediction and flow sample need one period behind them
        s.add("estimator.predict", "predict", self._predict_tick, rate_hz=sc.estimator.rate_hz, start_tick=1)
        s.add("tof", "sensors", self._tof_tick, period_s=1.0 / ss.tof.rate_hz)  # 40 Hz does not divide 500 Hz
        s.add("flow", "sensors", self._flow_tick, rate_hz=ss.flow.rate_hz, start_tick=1)
        self._flow_dt = s.period("flow") * self.dt  # the interval one flow sample integrates
        # stabilizer.c's order: the HL planner's setpoint, the commander's, the supervisor's update on it,
        # then its override before the controller
        s.add("high_level", "commander", self._high_level_tick, rate_hz=fw.high_level.rate_hz)
        s.add("commander", "commander", self._commander_tick)
        s.add("supervisor", "commander", self._supervisor_tick, rate_hz=fw.supervisor.rate_hz)
        s.add("supervisor.apply", "commander", self._supervisor_apply)
        s.add("position", "control", self._position_tick, rate_hz=fw.position_rate_hz)
        s.add("attitude", "control", self._attitude_tick, rate_hz=fw.attitude_rate_hz)
        if self.camera is not None:
            s.add("camera", "payload", self._camera_tick)
            if self.gap8 is not None:
                s.add("gap8", "payload", self._gap8_tick)
        s.add("physics", "physics", self._physics_tick)  # motors, battery, rigid body
        s.add("contacts", "contacts", self._judge_contacts)
        if self.world.gates:
            s.add("gates", "judge", self._gates_tick)
        return s

    def add_link_server(self, server) -> None:
        """Poll ``server`` (``poll()``, ``sockets()``, ``close()``; ``silenced`` is set while a
        ``link_stop`` fault names it) every tick, after the contacts."""
        server.silenced = server.name in self.faults.links_stopped
        self.link_servers.append(server)
        if len(self.link_servers) == 1:
            self.schedule.add("links", "links", self._links_tick)

    def _build_gap8(self, sc, uart: ByteStream, rng: np.random.Generator):
        from .gap8 import SimulatedGap8
        from .oracle import OracleDetector

        g8 = sc.gap8
        # the oracle's noise-free projection is also the ground truth that the GIF draws and that scores
        # a network in flight; its own random stream is separate, so adding it changes no other draw
        self.truth_oracle = OracleDetector(g8.oracle, sc.sensors.camera, self.world.gates,
                                           np.random.default_rng(0), self.world_motion)
        if g8.detector == ORACLE_DETECTOR:
            return SimulatedGap8(g8, OracleDetector(g8.oracle, sc.sensors.camera, self.world.gates, rng,
                                                    self.world_motion),
                                 uart, sc.uart.baud)
        # a trained network on the rendered frame (ConfigError if its weights are missing), run by the
        # AI-deck worker on each frame as it is drawn, or here by the GAP8 on the frames it takes
        if self.camera.runs_network:
            detector = self.camera.network_detector()
        else:
            from gatenav.perception.registry import build_detector

            detector = build_detector(g8.detector, g8.weights, g8.precision, g8.runtime, threads=1,
                                      exact_int8=g8.int8_exact)
        return SimulatedGap8(g8, detector, uart, sc.uart.baud, truth=self.true_corners)

    def true_corners(self, frame: Frame):
        """Noise-free (4, 2) uv and (4,) in-image mask of the gate in ``frame`` (None when unknown): ground
        truth for the onboard GIF and the in-flight score, never for control."""
        from .camera import camera_pose

        pose = frame.capture_pose
        if pose is None or self.truth_oracle is None:
            return None
        gate, uv, inside = self.truth_oracle.truth(*camera_pose(self.sc.sensors.camera, pose.position, pose.quaternion),
                                                   frame.timestamp)
        return None if gate is None else (uv, inside)

    # ------------------------------------------------------------------ state
    def _read_state(self):
        c = self.client
        # the client id as the positional argument it is in PyBullet's argument lists: parsing the keyword
        # cost ~0.5 us a call (five such calls a tick; tests/test_kernel_calls.py holds the lists)
        pos, quat = p.getBasePositionAndOrientation(self.body, c)
        vel, omega = p.getBaseVelocity(self.body, c)
        R = p.getMatrixFromQuaternion(quat)
        self._state = (pos, quat, vel, omega, R)
        self._v_body, self._w_body = self._body_frame(R, vel, omega)
        return self._state

    def truth(self) -> TruthState:
        pos, quat, vel, omega, R = self._state
        return TruthState(self.t, tuple(pos), tuple(vel), rpy_from_rowmajor(R), self._w_body)

    def estimate(self) -> StateEstimate:
        return self.estimator.estimate()

    # ------------------------------------------------------------------ loop
    def run_until(self, t_end: float) -> None:
        # ticks are counted, not accumulated, so long runs do not drift
        n_end = int(math.floor(t_end / self.dt + 1e-9))
        run_tick = self.schedule.run  # step() without its call: this loop is the 500 Hz hot path
        realtime = self.sc.realtime
        while self.tick < n_end:
            run_tick(self.tick, self.t)
            if realtime:
                self._pace()

    def step(self) -> None:
        """One physics tick: every device that is due, in the schedule's order."""
        self.schedule.run(self.tick, self.t)

    # ------------------------------------------------------------------ devices (one schedule entry each)
    @property
    def last_imu(self) -> ImuSample | None:
        """The latest IMU sample (None before the first), made from the sample's array when asked."""
        if self._last_imu is None and self._imu_t is not None:
            v = self._imu_out.tolist()
            self._last_imu = ImuSample(self._imu_t, (v[0], v[1], v[2]), (v[3], v[4], v[5]))
        return self._last_imu

    def _imu_tick(self) -> None:
        # specific force: the acceleration over the last step, plus gravity, in the body frame
        state = self._state
        out = self._imu_out
        t = self._imu_t = self.t
        self._last_imu = None
        self.imu.sample_motion(t, self._w_body, state[2], self._v_prev, self._inv_dt, state[4], out)
        self.estimator.on_imu_array(t, out)

    def _predict_tick(self) -> None:
        est = self.estimator
        est.set_flying(self.cascade.thrust > 0.0)
        est.predict(self.t)

    def _ray(self) -> tuple[float | None, bool]:
        """The downward ray of this tick, cast once for whichever of ToF and flow is due."""
        if self._ray_tick != self.tick:
            self._ray_tick = self.tick
            self._ray_hit = self._range_down(self._state[0], self._state[4])
        return self._ray_hit

    def _tof_tick(self) -> None:
        self.last_range = s = self.tof.sample(self.t, capped_range(self._ray()[0], self.faults.tof_cap_m))
        self.estimator.on_range(s)

    def _flow_tick(self) -> None:
        rng, textured = self._ray()
        textured = textured and not self.faults.flow_blind
        self.last_flow = s = self.flow.sample(self.t, self._flow_dt, self._v_body, self._w_body, rng, textured)
        self.estimator.on_flow(s)

    def _commander_tick(self) -> None:
        self._sp = self.commander.current(self.t)
        if self.commander.state != self._watchdog_state:
            self._watchdog_transition(self.commander.state)

    def _high_level_tick(self) -> None:
        can_fly = self.supervisor.can_fly
        hl = self.high_level
        hl.block(not can_fly)
        if can_fly:
            sp = hl.setpoint(self.t, self.estimator.estimate())
            if sp is not None:
                self.commander.submit_control(sp, self.t, PRIORITY_HIGHLEVEL)

    def _supervisor_tick(self) -> None:
        imu = self.last_imu
        est = self.estimator
        self.supervisor.update(
            self.t, None if imu is None else (imu.acc[0] / GRAVITY, imu.acc[1] / GRAVITY, imu.acc[2] / GRAVITY),
            self.commander.setpoint_age(self.t), self.pwm, est.calibrated, est.estimate().valid)

    def _supervisor_apply(self) -> None:
        self._sp = self.supervisor.override(self._sp)

    def notify_setpoint_stop(self) -> None:
        """cflib's ``send_notify_setpoint_stop`` (``commanderRelaxPriority``): the high-level commander
        plans from the estimate now and may set the setpoint again."""
        self.high_level.tell_state(self.estimator.estimate())
        self.commander.relax_priority()

    def _position_tick(self) -> None:
        e = self.estimator.estimate()
        self.cascade.position_step(self._sp, e.position, e.velocity, e.attitude[2])

    def _attitude_tick(self) -> None:
        est = self.estimator
        pwm = self.cascade.attitude_step_arrays(self._sp, est.rpy_view, est.rates_view)
        self.pwm = self.motor_override if self.motor_override is not None else pwm

    def _camera_tick(self) -> None:
        if self.t + 1e-12 < self.camera.next_event:  # on_tick's own tests, without its call: no capture, no delivery
            return
        pos, quat, vel, omega, _ = self._state
        self.camera.on_tick(self.t, pos, quat, vel, omega, self.world_motion.current if self.world_motion else None)

    def _world_tick(self) -> None:
        """The moving gates carried to where they are now: the physics bodies here, the camera's
        renderers at each capture (``on_tick``'s gate poses)."""
        for name, pose in self.world_motion.update(self.t, self._state[0]).items():
            self.world.place_gate(name, *pose)

    def _gap8_tick(self) -> None:
        if self.faults.gap8_dead:
            return
        g8, frame = self.gap8, self.camera.latest()
        # on_tick's own tests, without its call: no new frame, nothing to release, send or put on the wire
        if (frame is None or frame.seq == g8.last_frame_seq) and self.t + 1e-12 < g8.next_event:
            return
        g8.on_tick(self.t, frame)

    def _physics_tick(self) -> None:
        """Motor lag (PWM -> rpm), the battery's draw, the wrench on the body, one PyBullet step, the
        clock, the new state."""
        state = self._state
        self._v_prev = state[2]
        battery = self.battery
        if battery is None:
            self.vehicle.actuate(self.pwm, state[0], state[4], self._v_body)
        else:
            self.vehicle.actuate(self.pwm, state[0], state[4], self._v_body, battery.draw)
            battery.t = self.t
        p.stepSimulation(self.client)  # positional: see _read_state
        self.tick += 1
        self.t = self.tick * self.dt
        self._read_state()

    def _links_tick(self) -> None:
        for srv in self.link_servers:
            srv.poll()

    def _gates_tick(self) -> None:
        passage = self.judge.update(self.t, self._state[0])
        if passage is not None:
            self.events.post(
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

    def _body_boxes(self):
        """((N, 3) mins, (N, 3) maxs) of every body's box but the drone's, the drone's bounding radius and
        the body count they were taken at; None if any of them can move (a mass): then the contacts are
        asked every tick. PyBullet reports contact points only for bodies whose boxes (widened by the
        breaking threshold) overlap after a step's collision pass, which runs on the poses before the
        step: both the ball's centre and every position tested inside it."""
        c = self.client
        ids = [p.getBodyUniqueId(k, physicsClientId=c) for k in range(p.getNumBodies(physicsClientId=c))]
        others = [b for b in ids if b != self.body]
        if any(p.getDynamicsInfo(b, -1, physicsClientId=c)[0] != 0.0 for b in others):
            return None
        lo, hi = p.getAABB(self.body, physicsClientId=c)
        radius = 0.5 * math.dist(lo, hi)  # the box's half-diagonal: a sphere holding it however it turns
        boxes = [p.getAABB(b, physicsClientId=c) for b in others]
        return (np.array([b[0] for b in boxes], dtype=float).reshape(-1, 3),
                np.array([b[1] for b in boxes], dtype=float).reshape(-1, 3), radius, len(ids))

    def _clearance(self, pos) -> float:
        """How far the drone's centre is from touching any body's box: its distance to the nearest box,
        less the drone's bounding radius and CONTACT_MARGIN_M (m; <= 0: contacts may happen)."""
        lo, hi, radius, n = self._static_boxes
        if p.getNumBodies(physicsClientId=self.client) != n:  # a body added since: ask every tick from now on
            self._static_boxes = None
            return 0.0
        if not len(lo):
            return math.inf
        q = np.asarray(pos, dtype=float)
        gap = np.maximum(np.maximum(lo - q, q - hi), 0.0)
        return float(np.sqrt((gap * gap).sum(axis=1)).min()) - radius - CONTACT_MARGIN_M

    def _judge_contacts(self) -> None:
        ball = self._contact_ball
        if ball is not None:
            pos = self._state[0]
            dx, dy, dz = pos[0] - ball[0], pos[1] - ball[1], pos[2] - ball[2]
            if dx * dx + dy * dy + dz * dz < ball[3]:
                self.contact_ticks_skipped += 1
                return  # nothing in reach (and nothing was in contact: a ball is drawn only then)
            self._contact_ball = None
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
            self.events.post(ev)
        self._in_contact = now
        if not contacts and self._static_boxes is not None and self.tick >= self._contact_ball_retry:
            pos = self._state[0]
            r = 0.5 * self._clearance(pos)
            if r > CONTACT_BALL_MIN_M:
                self._contact_ball = (pos[0], pos[1], pos[2], r * r)
            else:
                self._contact_ball_retry = self.tick + CONTACT_BALL_RETRY_TICKS

    def _watchdog_transition(self, state: str) -> None:
        if state in ("levelled", "shutdown"):
            self.events.post(VehicleEvent(self.t, f"watchdog_{state}", "no setpoint from the commander"))
        self._watchdog_state = state

    def _pace(self) -> None:
        if self._wall_start is None:
            self._wall_start = time.perf_counter() - self.t
        ahead = self.t - (time.perf_counter() - self._wall_start)
        if ahead < -_MAX_REALTIME_LAG_S:
            # a stall (a starved CPU): slip the clock instead of racing to catch up, which would squeeze the
            # stall's wall time into no vehicle time at all and reach the firmware as a silent link
            # (watchdog level-out at 0.5 s, lock at 2 s; PX4's offboard loss at 1 s)
            self._wall_start += -ahead - _MAX_REALTIME_LAG_S
            self.realtime_slip_s += -ahead - _MAX_REALTIME_LAG_S
            return
        if ahead > 0.005:
            if self.link_servers:  # answer link packets while waiting for the wall clock
                self._wait_links(self._wall_start + self.t)
            else:
                time.sleep(ahead)

    def _wait_links(self, wall_deadline: float) -> None:
        import select

        while True:
            left = wall_deadline - time.perf_counter()
            if left <= 0:
                return
            # collected on every wait: a server may have closed a client's socket in its last poll
            socks = [s for srv in self.link_servers for s in srv.sockets()]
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
