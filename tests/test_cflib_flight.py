"""Unmodified cflib 0.1.34 scripts fly the SITL as a Crazyflie 2.1: its supervisor (CRTP port 9,
protocol 12) and its high-level commander (port 8), against ``python -m gatenav.sitl.serve``.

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
CAN_FLY, IS_ARMED = 0x0008, 0x0002  # supervisor.info bits (cflib's BIT_CAN_FLY, BIT_IS_ARMED)
LOGGED = [("stateEstimate.x", "float"), ("stateEstimate.y", "float"), ("stateEstimate.z", "float"),
          ("motor.m1", "uint16_t"), ("supervisor.info", "uint16_t"), ("range.zrange", "uint16_t")]


class Log:
    """One cflib log block at 100 Hz: every sample with its wall time."""

    def __init__(self, cf) -> None:
        from cflib.crazyflie.log import LogConfig

        self.rows: list[dict] = []
        self.lc = LogConfig("hA", 10)
        for name, ctype in LOGGED:
            self.lc.add_variable(name, ctype)
        self.lc.data_received_cb.add_callback(lambda _ts, data, _lc: self.rows.append({**data, "wall": time.monotonic()}))
        cf.log.add_config(self.lc)
        self.lc.start()

    def last(self) -> dict:
        return self.rows[-1]

    def since(self, wall: float) -> list[dict]:
        return [r for r in self.rows if r["wall"] >= wall]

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
        log, first_sp = None, None
        try:
            while time.monotonic() - t_ready < 4.5:
                cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, 0.5)
                if first_sp is None:
                    first_sp = time.monotonic() - t_ready
                if log is None and connected.is_set():
                    log = Log(cf)
                time.sleep(0.01)
            assert log is not None and log.rows
            at_top = log.rows[-50:]
            for i in range(150):  # down again, then the motors off
                cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, max(0.0, 0.5 - 0.004 * i))
                time.sleep(0.01)
            cf.commander.send_stop_setpoint()
            cf.commander.send_notify_setpoint_stop()
            time.sleep(0.2)
            log.stop()
        finally:
            cf.close_link()
        report = sitl.stop()
    assert first_sp < 0.3  # the first setpoint left within 0.3 s of the ready line
    before = [r for r in log.rows if not r["supervisor.info"] & CAN_FLY]
    after = [r for r in log.rows if r["supervisor.info"] & CAN_FLY]
    assert len(before) >= 30, f"{len(before)} samples before it could fly"  # the gyro calibrates for 1 s
    # on the floor, motors off (the VL53L1x reads "no target" below its minimum range: 65535)
    assert all(r["motor.m1"] == 0 and (r["range.zrange"] < 60 or r["range.zrange"] == 65535) for r in before)
    assert after and max(r["motor.m1"] for r in after) > 20000
    peak = max(r["stateEstimate.z"] for r in after)
    assert peak < 0.56, f"peak {peak:.3f} m for a 0.5 m setpoint"
    assert max(r["range.zrange"] for r in after if r["range.zrange"] != 65535) < 600  # the ToF agrees
    assert all(abs(r["stateEstimate.z"] - 0.5) < 0.06 for r in at_top)
    assert not report["crashed"] and report["n_collisions"] == 0
    assert report["crtp"]["setpoints"]["hover"] >= 400 and report["crtp"]["dropped_total"] == 0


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
        time.sleep(0.8)  # its setpoint thread ramps the height in 0.2 s steps: let it settle
        top = log.last()
        mc.forward(0.3, velocity=0.3)
        time.sleep(0.5)
        moved = log.last()
    time.sleep(0.3)
    end = log.last()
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
        time.sleep(0.8)  # the PID position loop lags the plan (no feed-forward, as the firmware's)
        top = log.last()
        pc.go_to(x - 0.3, y + 0.2)
        time.sleep(0.8)
        there = log.last()
        assert scf.cf.supervisor.hl_control_active
    time.sleep(0.4)
    end = log.last()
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
    time.sleep(2.5)
    up = log.last()
    hlc.go_to(0.2, -0.2, 0.0, 0.0, 2.0, relative=True)
    time.sleep(2.5)
    there = log.last()
    hlc.go_to(x, y, 0.4, 0.0, 1.5)  # absolute
    time.sleep(2.0)
    back = log.last()
    hlc.land(0.0, 2.0)
    time.sleep(2.5)
    down = log.last()
    hlc.stop()
    assert abs(up["stateEstimate.z"] - 0.6) < 0.05 and math.hypot(up["stateEstimate.x"] - x, up["stateEstimate.y"] - y) < 0.08
    assert math.hypot(there["stateEstimate.x"] - (x + 0.2), there["stateEstimate.y"] - (y - 0.2)) < 0.08, there
    assert abs(there["stateEstimate.z"] - 0.6) < 0.05
    assert math.hypot(back["stateEstimate.x"] - x, back["stateEstimate.y"] - y) < 0.08 and abs(back["stateEstimate.z"] - 0.4) < 0.05
    assert down["stateEstimate.z"] < 0.08 and down["motor.m1"] == 0  # landed: the planner idles, motors off
    assert scf.cf.supervisor.can_fly and scf.cf.supervisor.is_armed and scf.cf.supervisor.is_auto_armed


def test_the_watchdog_levels_out_then_stops_the_motors_and_locks(flight):
    scf, log = flight
    cf = scf.cf
    for i in range(150):  # up to 0.4 m
        cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, min(0.4, 0.05 + 0.004 * i))
        time.sleep(0.01)
    for _ in range(80):  # moving forward when the stream stops, with no notify
        cf.commander.send_hover_setpoint(0.4, 0.0, 0.0, 0.4)
        time.sleep(0.01)
    t_last = time.monotonic()
    time.sleep(1.4)
    held = log.since(t_last + 0.8)
    assert held and all(r["motor.m1"] > 20000 and r["stateEstimate.z"] > 0.25 for r in held)  # levelled, holding
    time.sleep(1.0)
    assert all(r["motor.m1"] == 0 for r in log.since(t_last + 2.15))
    assert cf.supervisor.is_locked and not cf.supervisor.can_fly  # a reboot is needed, as on the drone
    cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, 0.4)
    time.sleep(0.3)
    assert log.last()["motor.m1"] == 0


def test_arming_through_cflibs_supervisor(tmp_path):
    """A Crazyflie that needs arming (sitl.firmware.supervisor.auto_arm false): setpoints do nothing until
    ``send_arming_request(True)``; ``is_armed`` / ``can_fly`` follow; disarming stops it again."""
    with ServeProcess(CONFIG, {**OVERRIDES, "sitl.firmware.supervisor.auto_arm": False}) as proc:
        with _sync(proc.ready["crtp"], tmp_path) as scf:
            cf, sup = scf.cf, scf.cf.supervisor
            log = Log(cf)
            _wait(lambda: sup.can_be_armed, 5.0, "pre-flight checks passed")
            assert not sup.is_armed and not sup.can_fly and not sup.is_auto_armed
            for _ in range(50):
                cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, 0.3)
                time.sleep(0.01)
            assert log.last()["motor.m1"] == 0  # not armed: the setpoint does not reach the motors
            sup.send_arming_request(True)
            _wait(lambda: sup.can_fly, 1.0, "can fly after arming")
            assert sup.is_armed
            for _ in range(100):
                cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, 0.3)
                time.sleep(0.01)
            assert log.last()["motor.m1"] > 20000
            cf.commander.send_stop_setpoint()
            cf.commander.send_notify_setpoint_stop()
            time.sleep(0.5)
            sup.send_arming_request(False)
            _wait(lambda: not sup.is_armed, 1.0, "disarmed")
            time.sleep(0.3)
            assert not sup.can_fly and sup.can_be_armed  # waits for the next arming request
            log.stop()
        report = proc.stop()
    assert report["crtp"]["dropped_total"] == 0, report["crtp"]["dropped"]
