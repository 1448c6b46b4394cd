"""Unmodified cflib 0.1.34 scripts fly the SITL as a Crazyflie 2.1: its supervisor (CRTP port 9,
protocol 12) and its high-level commander (port 8; trajectories uploaded to its memory on port 4),
against ``python -m gatenav.sitl.serve``.

The serve process is paced to the wall clock (cflib's helpers sleep in wall time). What the tests
read comes back through cflib itself: log blocks (``stateEstimate.*``, ``motor.m1``,
``supervisor.info``, ``range.zrange``) and ``cf.supervisor``. The tests that fly one after
another share one serve process and one connection; the watchdog test locks the vehicle, so it is last.
"""

from __future__ import annotations

import math
import threading
import time

import pytest

from gatenav.config import REPO_ROOT
from gatenav.sitl.serve import ServeProcess

CONFIG = REPO_ROOT / "configs" / "crazyflie_sitl.yaml"  # two_gates; the first gate is 1 m ahead of the start
OVERRIDES = {"sitl.crtp.port": 0, "sitl.uart.port": 0, "sitl.sensors.camera.enabled": False}
CAN_FLY, IS_ARMED, IS_LOCKED = 0x0008, 0x0002, 0x0040  # supervisor.info bits (cflib's BIT_CAN_FLY, _IS_ARMED, _IS_LOCKED)
LOGGED = [("stateEstimate.x", "float"), ("stateEstimate.y", "float"), ("stateEstimate.z", "float"),
          ("motor.m1", "uint16_t"), ("supervisor.info", "uint16_t"), ("range.zrange", "uint16_t")]


class Log:
    """One cflib log block at 100 Hz: every sample with its wall time and the vehicle's (``t``, s: the
    block's own timestamp). A loaded machine can starve the SITL, which then falls behind the wall clock and
    catches up later: what a test waits for and compares is the vehicle's time."""

    def __init__(self, cf) -> None:
        from cflib.crazyflie.log import LogConfig

        self.rows: list[dict] = []
        self.lc = LogConfig("hA", 10)
        for name, ctype in LOGGED:
            self.lc.add_variable(name, ctype)
        self.lc.data_received_cb.add_callback(
            lambda ts, data, _lc: self.rows.append({**data, "wall": time.monotonic(), "t": ts / 1000.0}))
        cf.log.add_config(self.lc)
        self.lc.start()

    def last(self) -> dict:
        return self.rows[-1]

    def since(self, wall: float) -> list[dict]:
        return [r for r in self.rows if r["wall"] >= wall]

    def until_t(self, t: float, wall_s: float = 60.0) -> dict:
        """Wait until a sample of vehicle time ``t`` or later has come; that sample."""
        _wait(lambda: self.rows and self.rows[-1]["t"] >= t, wall_s, f"vehicle time {t:.2f} s")
        return self.last()

    def after(self, seconds: float) -> dict:
        """Let ``seconds`` of the vehicle's time pass from the newest sample; the sample then."""
        return self.until_t(self.last()["t"] + seconds)

    def stop(self) -> None:
        self.lc.stop()


def _crazyflie(tmp_path):
    import cflib.crtp
    from cflib.crazyflie import Crazyflie

    cflib.crtp.init_drivers()
    return Crazyflie(rw_cache=str(tmp_path / "cfcache"))


def _sync(uri: str, tmp_path):
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

    return SyncCrazyflie(uri, cf=_crazyflie(tmp_path))


def _vehicle_time_of_the_last_packet(cf, log: Log) -> tuple[float, float]:
    """Bounds on the vehicle time at which it handled the packet sent last: not before the newest sample
    here, not after the first sample that follows the answer to a parameter read sent behind it (one
    socket each way, in order; the SITL answers a tick's packets before it sends that tick's logs)."""
    lo = log.last()["t"]
    answered: list[int] = []
    cb = lambda _name, _value: answered.append(len(log.rows))  # noqa: E731 - on cflib's one receiving thread
    cf.param.add_update_callback(group="supervisor", name="infdmp", cb=cb)
    cf.param.request_param_update("supervisor.infdmp")
    _wait(lambda: answered and len(log.rows) > answered[0], 30.0, "the parameter's answer and a sample after it")
    cf.param.remove_update_callback(group="supervisor", name="infdmp", cb=cb)
    return lo, log.rows[answered[0]]["t"]


def _supervisor(cf):
    """``cf.supervisor`` once it has heard the vehicle answer a bitfield request made now: cflib waits 0.2 s
    for that answer and otherwise goes on with the last value it heard, which a loaded machine makes stale."""
    from cflib.crtp.crtpstack import CRTPPort

    heard = threading.Event()

    def on_packet(pk) -> None:
        if pk.channel == 0 and pk.data and pk.data[0] == 0x8C:  # crtp_supervisor.c: the bitfield's answer
            heard.set()

    cf.add_port_callback(CRTPPort.SUPERVISOR, on_packet)
    try:
        _wait(lambda: cf.supervisor.read_bitfield() is not None and heard.is_set(), 30.0, "the supervisor's answer")
    finally:
        cf.remove_port_callback(CRTPPort.SUPERVISOR, on_packet)
    return cf.supervisor


def _wait(cond, timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def test_setpoints_from_the_first_moment_wait_for_can_fly_then_reach_the_setpoint(tmp_path):
    """A hover setpoint streamed from the ready line on: the motors stay off until the supervisor says
    it can fly (gyro calibrated, estimate valid, armed), then it climbs to 0.5 m without overshooting."""
    with ServeProcess(CONFIG, OVERRIDES) as sitl:
        t_ready = time.monotonic()
        cf = _crazyflie(tmp_path)
        connected = threading.Event()
        cf.fully_connected.add_callback(lambda _uri: connected.set())
        cf.open_link(sitl.ready["crtp"])
        log, sent = None, 0
        try:
            # until the vehicle's 4.5 s (its clock starts at the ready line), however late a loaded machine runs it
            while log is None or not log.rows or log.last()["t"] < 4.5:
                assert time.monotonic() - t_ready < 60.0, "the vehicle's clock did not reach 4.5 s"
                cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, 0.5)
                sent += 1
                if log is None and connected.is_set():
                    log = Log(cf)  # (started after the first setpoint: its first sample follows it)
                time.sleep(0.01)
            at_top = log.rows[-50:]
            # down again at 0.4 m/s of the vehicle's time, and the motors off only once it has been on the floor
            # for 0.3 s: paced by the wall clock, a SITL that fell behind caught up on a burst of setpoints and
            # the stop came while it was still in the air (a drop from 5 cm is a 1 m/s touch-down: a crash)
            t_down, t_floor = log.last()["t"], None
            while t_floor is None or log.last()["t"] - t_floor < 0.3:
                assert time.monotonic() - t_ready < 120.0, "it did not come down"
                row = log.last()
                z_sp = max(0.0, 0.5 - 0.4 * (row["t"] - t_down))
                if t_floor is None and z_sp == 0.0 and row["stateEstimate.z"] < 0.03:
                    t_floor = row["t"]
                cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, z_sp)
                sent += 1
                time.sleep(0.01)
            landed = log.last()
            cf.commander.send_stop_setpoint()
            cf.commander.send_notify_setpoint_stop()
            time.sleep(0.2)
            log.stop()
        finally:
            cf.close_link()
        report = sitl.stop()
    before = [r for r in log.rows if not r["supervisor.info"] & CAN_FLY]
    after = [r for r in log.rows if r["supervisor.info"] & CAN_FLY]
    assert len(before) >= 30, f"{len(before)} samples before it could fly"  # the gyro calibrates for 1 s
    # on the floor, motors off (the VL53L1x reads "no target" below its minimum range: 65535)
    assert all(r["motor.m1"] == 0 and (r["range.zrange"] < 60 or r["range.zrange"] == 65535) for r in before)
    assert after and max(r["motor.m1"] for r in after) > 20000
    # the setpoints streamed (the first sample follows the first one) from 0.3 s of vehicle time before it could fly
    assert after[0]["t"] - log.rows[0]["t"] >= 0.3, (log.rows[0]["t"], after[0]["t"])
    peak = max(r["stateEstimate.z"] for r in after)
    assert peak < 0.56, f"peak {peak:.3f} m for a 0.5 m setpoint"
    assert max(r["range.zrange"] for r in after if r["range.zrange"] != 65535) < 600  # the ToF agrees
    assert all(abs(r["stateEstimate.z"] - 0.5) < 0.06 for r in at_top)
    assert landed["stateEstimate.z"] < 0.03
    assert not report["crashed"] and report["n_collisions"] == 0
    assert report["crtp"]["setpoints"]["hover"] == sent and report["crtp"]["dropped_total"] == 0


@pytest.fixture(scope="module")
def sitl():
    with ServeProcess(CONFIG, OVERRIDES) as proc:
        yield proc


@pytest.fixture(scope="module")
def flight(sitl, tmp_path_factory):
    """One connected cflib Crazyflie (SyncCrazyflie) on the shared SITL, logging, once it can fly. One
    connection for all: cflib's ``close_link`` sends a zero RPYT setpoint, which takes the commander from
    the high-level one, and the watchdog would then lock a vehicle that landed less than 2 s before."""
    with _sync(sitl.ready["crtp"], tmp_path_factory.mktemp("cf")) as scf:
        log = Log(scf.cf)
        _wait(lambda: log.rows and log.last()["supervisor.info"] & CAN_FLY, 10.0, "can fly")
        try:
            yield scf, log
        finally:
            log.stop()


def test_motion_commander_takes_off_moves_and_lands(flight):
    from cflib.positioning.motion_commander import MotionCommander

    scf, log = flight
    x0 = log.last()["stateEstimate.x"]
    with MotionCommander(scf, default_height=0.4) as mc:  # resets the estimator, climbs at 0.2 m/s
        top = log.after(0.8)  # its setpoint thread ramps the height in 0.2 s steps: let it settle
        mc.forward(0.3, velocity=0.3)
        moved = log.after(0.5)
    end = log.after(0.3)
    assert abs(top["stateEstimate.z"] - 0.4) < 0.06, top
    assert abs(moved["stateEstimate.x"] - (top["stateEstimate.x"] + 0.3)) < 0.08, (top, moved)
    assert end["stateEstimate.z"] < 0.08 and end["motor.m1"] == 0
    assert end["supervisor.info"] & CAN_FLY  # landed, still may fly: MotionCommander handed back (notify stop)
    assert math.isfinite(x0)


def test_position_hl_commander_flies_to_a_point_through_the_high_level_commander(flight):
    from cflib.positioning.position_hl_commander import PositionHlCommander

    scf, log = flight
    here = log.last()
    x, y = here["stateEstimate.x"], here["stateEstimate.y"]
    with PositionHlCommander(scf, x=x, y=y, z=0.0, default_velocity=0.4, default_height=0.5,
                             controller=PositionHlCommander.CONTROLLER_PID) as pc:
        top = log.after(0.8)  # the PID position loop lags the plan (no feed-forward, as the firmware's)
        pc.go_to(x - 0.3, y + 0.2)
        there = log.after(0.8)
        assert _supervisor(scf.cf).hl_control_active
    end = log.after(0.4)
    assert abs(top["stateEstimate.z"] - 0.5) < 0.06, top
    assert math.hypot(there["stateEstimate.x"] - (x - 0.3), there["stateEstimate.y"] - (y + 0.2)) < 0.08, there
    assert abs(there["stateEstimate.z"] - 0.5) < 0.06
    assert end["stateEstimate.z"] < 0.08 and end["motor.m1"] == 0


def test_high_level_commander_takeoff_go_to_land_reach_their_targets(flight):
    scf, log = flight
    hlc = scf.cf.high_level_commander
    here = log.last()
    x, y = here["stateEstimate.x"], here["stateEstimate.y"]
    hlc.takeoff(0.6, 2.0)
    up = log.after(2.5)
    hlc.go_to(0.2, -0.2, 0.0, 0.0, 2.0, relative=True)
    there = log.after(2.5)
    hlc.go_to(x, y, 0.4, 0.0, 1.5)  # absolute
    back = log.after(2.0)
    hlc.land(0.0, 2.0)
    down = log.after(2.5)
    hlc.stop()
    assert abs(up["stateEstimate.z"] - 0.6) < 0.05 and math.hypot(up["stateEstimate.x"] - x, up["stateEstimate.y"] - y) < 0.08
    assert math.hypot(there["stateEstimate.x"] - (x + 0.2), there["stateEstimate.y"] - (y - 0.2)) < 0.08, there
    assert abs(there["stateEstimate.z"] - 0.6) < 0.05
    assert math.hypot(back["stateEstimate.x"] - x, back["stateEstimate.y"] - y) < 0.08 and abs(back["stateEstimate.z"] - 0.4) < 0.05
    assert down["stateEstimate.z"] < 0.08 and down["motor.m1"] == 0  # landed: the planner idles, motors off
    sup = _supervisor(scf.cf)
    assert sup.can_fly and sup.is_armed and sup.is_auto_armed


# cflib's examples/autonomy/autonomous_sequence_high_level.py: its figure-eight, one row per poly4d piece:
# duration, x^0..x^7, y^0..y^7 (z and yaw are all zero there: the height stays the takeoff's)
FIGURE8 = [
    (1.05, 0.0, 0.0, 0.0, 0.0, 0.830443, -0.27614, -0.384219, 0.180493, 0.0, 0.0, 0.0, 0.0, -1.356107, 0.68843, 0.587426, -0.329106),
    (0.71, 0.396058, 0.918033, 0.128965, -0.773546, 0.339704, 0.03431, -0.026417, -0.030049, -0.445604, -0.684403, 0.888433, 1.49363, -1.361618, -0.139316, 0.158875, 0.095799),
    (0.62, 0.922409, 0.405715, -0.582968, -0.092188, -0.11467, 0.101046, 0.075834, -0.037926, -0.291165, 0.967514, 0.421451, -1.086348, 0.545211, 0.030109, -0.050046, -0.068177),
    (0.7, 0.923174, -0.431533, -0.682975, 0.177173, 0.319468, -0.043852, -0.111269, 0.023166, 0.289869, 0.724722, -0.512011, -0.209623, -0.21871, 0.108797, 0.128756, -0.055461),
    (0.56, 0.405364, -0.834716, 0.158939, 0.288175, -0.373738, -0.054995, 0.03609, 0.078627, 0.450742, -0.385534, -0.954089, 0.128288, 0.44262, 0.05563, -0.060142, -0.076163),
    (0.56, 0.001062, -0.64627, -0.01256, -0.324065, 0.125327, 0.119738, 0.034567, -0.06313, 0.001593, -1.031457, 0.015159, 0.820816, -0.152665, -0.130729, -0.045679, 0.080444),
    (0.7, -0.402804, -0.820508, -0.132914, 0.236278, 0.235164, -0.053551, -0.088687, 0.031253, -0.449354, -0.411507, 0.902946, 0.185335, -0.239125, -0.041696, 0.016857, 0.016709),
    (0.62, -0.921641, -0.464596, 0.661875, 0.286582, -0.228921, -0.051987, 0.004669, 0.038463, -0.292459, 0.777682, 0.565788, -0.432472, -0.060568, -0.082048, -0.009439, 0.041158),
    (0.71, -0.923935, 0.447832, 0.627381, -0.259808, -0.042325, -0.032258, 0.00142, 0.005294, 0.28857, 0.87335, -0.515586, -0.730207, -0.026023, 0.288755, 0.215678, -0.148061),
    (1.053185, -0.398611, 0.85051, -0.144007, -0.485368, -0.079781, 0.17633, 0.234482, -0.153567, 0.447039, -0.532729, -0.855023, 0.878509, 0.775168, -0.391051, -0.713519, 0.391628),
]


def test_an_uploaded_figure_eight_flies_through_its_waypoints(flight):
    """cflib's trajectory workflow, as its autonomous_sequence_high_level example: the trajectory memory
    from the memory TOC, an upload with ``write_data_sync`` (read back through ``Memory.read``),
    ``define_trajectory``, takeoff, ``start_trajectory`` relative to where it hovers, land."""
    from cflib.crazyflie.mem import MemoryElement, Poly4D

    scf, log = flight
    cf = scf.cf
    mems = cf.mem.get_mems(MemoryElement.TYPE_TRAJ)
    assert len(mems) == 1 and mems[0].size == 4096  # crtp_commander_high_level.c TRAJECTORY_MEMORY_SIZE
    mem = mems[0]
    zero = Poly4D.Poly([0.0] * 8)
    mem.trajectory = [Poly4D(r[0], Poly4D.Poly(list(r[1:9])), Poly4D.Poly(list(r[9:17])), zero, zero) for r in FIGURE8]
    assert mem.write_data_sync()
    packed = b"".join(bytes(piece.pack()) for piece in mem.trajectory)
    read_back: list[bytes] = []
    cf.mem.mem_read_cb.add_callback(lambda m, addr, data: read_back.append(bytes(data)) if m.id == mem.id else None)
    cf.mem.read(mem, 0, len(packed))
    _wait(lambda: read_back, 5.0, "the trajectory read back")
    assert read_back[0] == packed  # 132 bytes a piece, as the firmware's struct poly4d
    hlc = cf.high_level_commander
    hlc.define_trajectory(1, 0, len(FIGURE8))
    hlc.takeoff(0.8, 2.0)
    time.sleep(2.5)
    start = log.last()
    x0, y0 = start["stateEstimate.x"], start["stateEstimate.y"]
    duration = sum(r[0] for r in FIGURE8)
    t0 = time.monotonic()
    hlc.start_trajectory(1, 1.0, relative_position=True)
    time.sleep(duration + 0.8)
    hlc.land(0.0, 2.0)
    time.sleep(2.5)
    hlc.stop()
    during = log.since(t0)
    # each piece starts at its x^0, y^0 (shifted to where it hovered): passed within 1 s of its time
    t_piece = 0.0
    for r in FIGURE8 + [FIGURE8[0]]:  # ... and it ends where it began
        wx, wy = x0 + r[1], y0 + r[9]
        near = [math.hypot(s["stateEstimate.x"] - wx, s["stateEstimate.y"] - wy) for s in during
                if t_piece <= s["wall"] - t0 <= t_piece + 1.0]
        assert near and min(near) < 0.12, (t_piece, min(near, default=None))
        t_piece += r[0]
    flying = [s for s in during if s["wall"] - t0 <= duration]
    assert max(s["stateEstimate.x"] for s in flying) - x0 > 0.85 and x0 - min(s["stateEstimate.x"] for s in flying) > 0.85
    assert all(abs(s["stateEstimate.z"] - 0.8) < 0.12 for s in flying)
    end = log.last()
    assert end["stateEstimate.z"] < 0.08 and end["motor.m1"] == 0
    assert math.hypot(end["stateEstimate.x"] - x0, end["stateEstimate.y"] - y0) < 0.15


def test_the_watchdog_levels_out_then_stops_the_motors_and_locks(flight):
    scf, log = flight
    cf = scf.cf
    for i in range(150):  # up to 0.4 m
        cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, min(0.4, 0.05 + 0.004 * i))
        time.sleep(0.01)
    for _ in range(80):  # moving forward when the stream stops, with no notify
        cf.commander.send_hover_setpoint(0.4, 0.0, 0.0, 0.4)
        time.sleep(0.01)
    lo, hi = _vehicle_time_of_the_last_packet(cf, log)  # when the vehicle heard the last setpoint
    assert hi - lo < 0.5, (lo, hi)  # (so the window below is not empty)
    log.until_t(hi + 2.5)
    held = [r for r in log.rows if hi + 0.8 <= r["t"] <= lo + 1.4]
    assert held and all(r["motor.m1"] > 20000 and r["stateEstimate.z"] > 0.25 for r in held)  # levelled, holding
    off = [r for r in log.rows if r["t"] >= hi + 2.15]
    assert off and all(r["motor.m1"] == 0 and r["supervisor.info"] & IS_LOCKED for r in off)
    sup = _supervisor(cf)
    assert sup.is_locked and not sup.can_fly  # a reboot is needed, as on the drone
    cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, 0.4)
    assert log.after(0.3)["motor.m1"] == 0


def test_arming_through_cflibs_supervisor(tmp_path):
    """A Crazyflie that needs arming (sitl.firmware.supervisor.auto_arm false): setpoints do nothing until
    ``send_arming_request(True)``; ``is_armed`` / ``can_fly`` follow; disarming stops it again."""
    with ServeProcess(CONFIG, {**OVERRIDES, "sitl.firmware.supervisor.auto_arm": False}) as proc:
        with _sync(proc.ready["crtp"], tmp_path) as scf:
            cf, sup = scf.cf, scf.cf.supervisor
            log = Log(cf)
            _wait(lambda: sup.can_be_armed, 15.0, "pre-flight checks passed")
            assert not sup.is_armed and not sup.can_fly and not sup.is_auto_armed
            for _ in range(50):
                cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, 0.3)
                time.sleep(0.01)
            assert log.last()["motor.m1"] == 0  # not armed: the setpoint does not reach the motors
            sup.send_arming_request(True)
            _wait(lambda: sup.can_fly, 10.0, "can fly after arming")  # (wall deadlines: generous)
            assert sup.is_armed
            for _ in range(100):
                cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, 0.3)
                time.sleep(0.01)
            assert log.last()["motor.m1"] > 20000
            cf.commander.send_stop_setpoint()
            cf.commander.send_notify_setpoint_stop()
            time.sleep(0.5)
            sup.send_arming_request(False)
            _wait(lambda: not sup.is_armed, 10.0, "disarmed")
            time.sleep(0.3)
            assert not sup.can_fly and sup.can_be_armed  # waits for the next arming request
            log.stop()
        report = proc.stop()
    assert report["crtp"]["dropped_total"] == 0, report["crtp"]["dropped"]
