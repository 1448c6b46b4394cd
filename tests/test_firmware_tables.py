"""The simulated firmware's parameter and log tables: the firmware's declarations, live writes, and what
cflib and cfclient find in them over CRTP.

The unit tests hold the tables against the PID cascade they write and against the firmware's
declarations (crazyflie-firmware, the file named with each entry). The module's SITL is one
``python -m gatenav.sitl.serve`` child shared by the cflib tests, which connect with unmodified cflib
over UDP loopback.
"""

from __future__ import annotations

import socket
import struct
import time

import pytest

from gatenav.config import REPO_ROOT, load_config
from gatenav.sitl.firmware.config import FirmwareConfig
from gatenav.sitl.firmware.controller import PidCascade
from gatenav.sitl.firmware.commander import ABS, VELOCITY, ControlSetpoint
from gatenav.sitl.firmware.parameters import ParameterError, ParameterTable
from gatenav.sitl.serve import ServeProcess

CONFIG = REPO_ROOT / "configs" / "crazyflie_sitl.yaml"

# (C type, read-only) as the firmware declares them; a spot check of every group this table serves
FIRMWARE_PARAMS = {
    "pid_rate.roll_kp": ("float", False),  # attitude_pid_controller.c PARAM_FLOAT | PARAM_PERSISTENT
    "pid_rate.yaw_kff": ("float", False),
    "pid_rate.rateFiltEn": ("int8_t", False),  # PARAM_INT8 | PARAM_PERSISTENT
    "pid_attitude.pitch_ki": ("float", False),
    "posCtlPid.zKp": ("float", False),  # position_controller_pid.c
    "posCtlPid.thrustBase": ("uint16_t", False),  # PARAM_UINT16 | PARAM_PERSISTENT
    "posCtlPid.thrustMin": ("uint16_t", False),
    "velCtlPid.vxKFF": ("float", False),
    "commander.enHighLevel": ("uint8_t", False),  # commander.c PARAM_UINT8
    "stabilizer.controller": ("uint8_t", False),  # stabilizer.c
    "stabilizer.estimator": ("uint8_t", False),
    "kalman.resetEstimation": ("uint8_t", False),  # estimator_kalman.c
    "kalman.initialX": ("float", False),
    "motorPowerSet.enable": ("uint8_t", False),  # motors.c
    "motorPowerSet.m1": ("uint16_t", False),
    "deck.bcFlow2": ("uint8_t", True),  # flowdeck_v1v2.c PARAM_UINT8 | PARAM_RONLY
    "deck.bcLighthouse4": ("uint8_t", True),  # lighthouse.c
    "deck.bcZRanger": ("uint8_t", True),  # zranger.c
    "health.startPropTest": ("uint8_t", False),  # health.c
    "health.propTestPWMRatio": ("uint16_t", False),
    "flightmode.althold": ("uint8_t", False),  # crtp_commander_rpyt.c
    "supervisor.tmblChckEn": ("uint8_t", False),  # supervisor.c
    "supervisor.prefltTimeout": ("uint16_t", False),
    "firmware.revision0": ("uint32_t", True),  # version.vtpl PARAM_UINT32 | PARAM_RONLY
    "cpu.flash": ("uint16_t", True),  # system.c
    "imu_sensors.BMP3XX": ("uint8_t", True),  # sensors_bmi088_bmp3xx.c
    "ring.neffect": ("uint32_t", True),  # ledring12.c
    "powerDist.idleThrust": ("uint32_t", False),  # power_distribution_quadrotor.c
}
FIRMWARE_LOGS = {
    "stateEstimate.z": "float", "stabilizer.thrust": "float",  # stabilizer.c
    "controller.pitchRate": "float", "controller.ctr_yaw": "int16_t",  # controller_pid.c, stabilizer.c
    "posCtl.targetZ": "float", "posCtl.VZp": "float",  # position_controller_pid.c
    "pid_rate.roll_outP": "float",  # attitude_pid_controller.c
    "range.zrange": "uint16_t",  # range.c
    "motion.deltaX": "int16_t", "motion.squal": "uint8_t",  # flowdeck_v1v2.c
    "pm.vbat": "float", "pm.state": "int8_t", "pm.batteryLevel": "uint8_t",  # pm_stm32f4.c
    "motor.m1": "uint16_t",  # motors.c
    "sys.canfly": "uint8_t", "supervisor.info": "uint16_t",  # supervisor.c
    "health.motorPass": "uint8_t",  # health.c
    "kalman.varPZ": "float",  # estimator_kalman.c
}
# every deck.bc* the firmware defines (src/deck/drivers/src/*.c)
FIRMWARE_DECKS = {
    "bcACS37800", "bcActiveMarker", "bcAI", "bcCam", "bcCamLink", "bcBigQuad", "bcBuzzer", "bcColorLedBot",
    "bcColorLedTop", "bcCPPM", "bcFlapperDeck", "bcFlow", "bcFlow2", "bcGTGPS", "bcLedRing", "bcLhTester",
    "bcLighthouse4", "bcLoadcell", "bcDWM1000", "bcLoco", "bcMultiranger", "bcOA", "bcServo", "bcUSD",
    "bcZRanger", "bcZRanger2",
}
# what cfclient 2026.8's tabs read by name on connect (FlightTab, TuningTab, LEDRingTab, lighthouse and loco tabs)
CFCLIENT_PARAMS = (
    [f"pid_rate.{a}_{k}" for a in ("roll", "pitch", "yaw") for k in ("kp", "ki", "kd")]
    + [f"pid_attitude.{a}_{k}" for a in ("roll", "pitch", "yaw") for k in ("kp", "ki", "kd")]
    + [f"posCtlPid.{a}{k}" for a in "xyz" for k in ("Kp", "Ki", "Kd")] + ["posCtlPid.thrustBase"]
    + [f"velCtlPid.{a}{k}" for a in ("vx", "vy", "vz") for k in ("Kp", "Ki", "Kd")]
    + ["velCtlPid.vxKFF", "velCtlPid.vyKFF", "commander.enHighLevel", "flightmode.althold", "ring.effect",
       "ring.neffect", "ring.headlightEnable", "health.startPropTest", "health.startBatTest",
       "deck.bcColorLedTop", "deck.bcColorLedBot", "deck.bcLedRing"]
)
# the log blocks cfclient 2026.8 creates: its own (main.py Battery, FlightTab Motors, pose_logger Pose) and the
# 17 default blocks of its configs/log folder (PID_tuning*, stabilizer)
_ATT = ["controller.pitch", "controller.roll", "controller.yaw", "stateEstimate.pitch", "stateEstimate.roll",
        "stateEstimate.yaw"]
_RATE = ["controller.pitchRate", "controller.rollRate", "controller.yawRate", "gyro.x", "gyro.y", "gyro.z"]
_POS = ["posCtl.targetX", "posCtl.targetY", "posCtl.targetZ", "stateEstimate.x", "stateEstimate.y", "stateEstimate.z"]
_VEL = ["posCtl.targetVX", "posCtl.targetVY", "posCtl.targetVZ", "stateEstimate.vx", "stateEstimate.vy",
        "stateEstimate.vz"]
CFCLIENT_BLOCKS = {
    "Battery": [("pm.vbat", "float"), ("pm.state", "int8_t")],
    "Motors": [("stabilizer.thrust", "uint16_t"), ("motor.m1", None), ("motor.m2", None), ("motor.m3", None),
               ("motor.m4", None), ("sys.canfly", None), ("supervisor.info", None)],
    "Pose": [(n, "float") for n in ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "stateEstimate.roll",
                                    "stateEstimate.pitch", "stateEstimate.yaw")],
    "Attitude": [(n, "float") for n in _ATT], "Attitude_rate": [(n, "float") for n in _RATE],
    "Position": [(n, "float") for n in _POS], "Velocity": [(n, "float") for n in _VEL],
    "stabilizer": [("stabilizer.roll", "float"), ("stabilizer.pitch", "float"), ("stabilizer.yaw", "float")],
    **{f"c_{i}": [(a, "float"), (b, "float")] for i, (a, b) in enumerate(zip(_ATT[:3] + _RATE[:3] + _POS[:3] + _VEL[:3],
                                                                           _ATT[3:] + _RATE[3:] + _POS[3:] + _VEL[3:]))},
}


# ------------------------------------------------------------------------------------ unit: the cascade
def _cascade() -> tuple[PidCascade, ParameterTable]:
    c = PidCascade(FirmwareConfig(), 36000.0)
    return c, ParameterTable(c.parameters())


def test_a_write_changes_the_running_pid_object():
    c, table = _cascade()
    assert table.get("pid_rate.roll_kp") == 250.0  # platform_defaults_cf2.h PID_ROLL_RATE_KP
    assert table.set("pid_rate.roll_kp", 123.0) == 123.0
    assert c.pid_roll_rate.kp == 123.0
    table.set("pid_attitude.yaw_kd", 0.5)
    table.set("posCtlPid.zKp", 0.0)
    table.set("velCtlPid.vzKi", 3.0)
    table.set("velCtlPid.vxKFF", 0.25)
    assert (c.pid_yaw.kd, c.pid_z.kp, c.pid_vz.ki, c.pid_vx.kff) == (0.5, 0.0, 3.0, 0.25)
    table.set("posCtlPid.thrustBase", 41000)
    assert c.thrust_base == 41000.0
    table.set("posCtlPid.pLimit", 10.0)  # position_controller_pid.c: outputLimit = pLimit * rpLimitOverhead
    assert c.pid_vx.output_limit == pytest.approx(11.0)
    table.set("posCtlPid.zVelMax", 0.2)  # ... fmaxf(zVelMax, 0.5) * velMaxOverhead
    assert c.pid_z.output_limit == pytest.approx(0.55)


def test_a_gain_write_changes_the_loop_output():
    sp = ControlSetpoint(mode_xy=VELOCITY, mode_z=ABS, z=0.5, timestamp=0.0)
    outs = []
    for kp in (250.0, 50.0):
        c, table = _cascade()
        table.set("pid_rate.roll_kp", kp)
        c.position_step(sp, (0.0, 0.0, 0.5), (0.0, 0.0, 0.0), 0.0)
        c.attitude_step(sp, (0.0, 0.0, 0.0), (0.2, 0.0, 0.0))  # rolling at 0.2 rad/s
        outs.append(c.output[0])
    assert outs[0] < 0 and outs[1] < 0  # the rate loop brakes the roll
    assert outs[0] / outs[1] == pytest.approx(5.0, rel=0.05)  # P dominates the first step


def test_the_feed_forward_is_off_by_default_and_acts_when_written():
    c, table = _cascade()
    sp = ControlSetpoint(mode_xy=VELOCITY, mode_z=ABS, vx=0.5, z=0.5, timestamp=0.0)
    c.position_step(sp, (0.0, 0.0, 0.5), (0.0, 0.0, 0.0), 0.0)
    base = c.pitch_des
    assert c.pid_vx.out_ff == 0.0
    c2, table2 = _cascade()
    table2.set("velCtlPid.vxKFF", 2.0)
    c2.position_step(sp, (0.0, 0.0, 0.5), (0.0, 0.0, 0.0), 0.0)
    assert c2.pid_vx.out_ff == pytest.approx(1.0)  # pid.c: outFF = kff * desired
    assert c2.pitch_des == pytest.approx(base + 1.0)


def test_unsimulated_values_are_refused_and_allowed_ones_held():
    from fake_vehicle import FakeVehicle

    table, cascade = FakeVehicle().parameters, _cascade()[1]
    for t, name, bad in ((table, "stabilizer.controller", 2), (table, "stabilizer.estimator", 1),
                         (cascade, "pid_rate.rateFiltEn", 1), (table, "flightmode.althold", 1),
                         (table, "health.startPropTest", 1)):
        with pytest.raises(ParameterError, match=name):
            t.set(name, bad)
        assert t.get(name) != bad
    assert table.set("stabilizer.controller", 0) == 1  # ControllerTypeAutoSelect picks PID, the only one here
    assert table.set("stabilizer.controller", 1) == 1
    with pytest.raises(ParameterError, match="read-only"):
        table.set("deck.bcFlow2", 0)
    with pytest.raises(ParameterError, match="outside uint16_t"):
        table.set("motorPowerSet.m1", 70000)


def test_the_simulation_declares_the_firmware_names_types_and_flags():
    from gatenav.sitl.simulator import Simulation

    sim = Simulation(load_config(CONFIG, {"sitl.sensors.camera.enabled": False}))
    try:
        params, logs = sim.parameters, sim.log_table
        for name, (ctype, ro) in FIRMWARE_PARAMS.items():
            assert (params[name].ctype, params[name].read_only) == (ctype, ro), name
        for name, ctype in FIRMWARE_LOGS.items():
            assert logs[name].ctype == ctype, name
        assert {p.name for p in params if p.group == "deck" and p.name.startswith("bc")} == FIRMWARE_DECKS
        assert [n for n in CFCLIENT_PARAMS if n not in params] == []
        on = {p.name for p in params if p.group == "deck" and p.get() == 1}
        assert on == {"bcFlow2", "bcZRanger2", "bcAI"}  # the SITL's decks
        for group in ("supervisor", "health", "flightmode"):
            assert any(p.group == group for p in params), group
        # a write reaches the simulation's own cascade
        params.set("pid_rate.roll_kp", 200.0)
        assert sim.cascade.pid_roll_rate.kp == 200.0
        for v in logs:  # every getter answers on the ground, before the first tick
            assert isinstance(float(v.get()), float), v.full_name
    finally:
        sim.close()


def test_the_toc_crc_follows_the_table():
    """A table that gains an entry answers TOC info with a new count and CRC, so cflib refetches."""
    from fake_vehicle import FakeVehicle

    from gatenav.sitl.firmware.parameters import Parameter
    from gatenav.sitl.links.config import SitlCrtpConfig
    from gatenav.sitl.links.crtp_server import CrtpServer

    veh = FakeVehicle()
    srv = CrtpServer(veh, SitlCrtpConfig(enabled=True, port=0))
    cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cli.settimeout(0.005)

    def ask(payload: bytes) -> bytes:
        cli.sendto(bytes([0x2C]) + payload, (srv.host, srv.port))
        for _ in range(400):
            srv.poll()
            try:
                return cli.recv(64)
            except socket.timeout:
                pass
        raise AssertionError("no answer")

    try:
        n0, crc0 = struct.unpack("<HI", ask(bytes([3]))[2:8])
        veh.parameters.add(Parameter("test", "extra", "uint8_t", lambda: 7.0))
        n1, crc1 = struct.unpack("<HI", ask(bytes([3]))[2:8])
        assert (n1, crc1 != crc0) == (n0 + 1, True)
        element = ask(bytes([2]) + struct.pack("<H", n0))
        assert element[5:] == b"test\0extra\0" and element[4] == 0x48  # uint8 (0x08), read-only (0x40)
    finally:
        cli.close()
        srv.close()


# ------------------------------------------------------------------------------------ cflib against serve
@pytest.fixture(scope="module")
def sitl():
    with ServeProcess(CONFIG, {"sitl.crtp.port": 0, "sitl.uart.port": 0, "sitl.sensors.camera.enabled": False}) as s:
        yield s


@pytest.fixture()
def cf(sitl, tmp_path):
    import cflib.crtp
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

    cflib.crtp.init_drivers()
    with SyncCrazyflie(sitl.ready["crtp"], cf=Crazyflie(rw_cache=str(tmp_path / "cache"))) as scf:
        scf.wait_for_params()
        yield scf.cf


def test_cflib_sees_the_firmware_toc(cf):
    toc = cf.param.toc
    for name, (ctype, ro) in FIRMWARE_PARAMS.items():
        el = toc.get_element_by_complete_name(name)
        assert el is not None, name
        assert (el.ctype, el.access == el.RO_ACCESS) == (ctype, ro), name
    assert {n for n in toc.toc["deck"] if n.startswith("bc")} == FIRMWARE_DECKS
    assert [n for n in CFCLIENT_PARAMS if toc.get_element_by_complete_name(n) is None] == []
    for group in ("supervisor", "health", "flightmode", "pid_rate", "pid_attitude", "posCtlPid", "velCtlPid"):
        assert group in toc.toc, group
    assert cf.param.values["deck"]["bcZRanger"] == "0" and cf.param.values["deck"]["bcZRanger2"] == "1"
    for name, ctype in FIRMWARE_LOGS.items():
        el = cf.log.toc.get_element_by_complete_name(name)
        assert el is not None and el.ctype == ctype, name


def test_read_only_params_refuse_writes_and_refused_values_are_echoed(cf):
    with pytest.raises(AttributeError):  # cflib itself refuses, from the TOC's flag
        cf.param.set_value("deck.bcFlow2", "0")
    el = cf.param.toc.get_element_by_complete_name("deck.bcFlow2")
    done = []
    cf.param.add_update_callback(group="deck", name="bcFlow2", cb=lambda n, v: done.append(v))
    # a raw write on the write channel and a set-by-name, as a client that ignores the flag would send
    from cflib.crtp.crtpstack import CRTPPacket, CRTPPort

    pk = CRTPPacket()
    pk.set_header(CRTPPort.PARAM, 2)
    pk.data = struct.pack("<HB", el.ident, 0)
    cf.send_packet(pk)
    cf.param.set_value_raw("deck.bcFlow2", 0x08, 0)
    time.sleep(0.3)
    cf.param.request_param_update("deck.bcFlow2")
    deadline = time.monotonic() + 3
    while not done and time.monotonic() < deadline:
        time.sleep(0.02)
    assert done and done[-1] == "1"
    # a writable parameter with a value the SITL does not simulate: the answer carries the value kept
    got = []
    cf.param.add_update_callback(group="stabilizer", name="controller", cb=lambda n, v: got.append(v))
    cf.param.set_value("stabilizer.controller", "2")  # Mellinger
    deadline = time.monotonic() + 3
    while not got and time.monotonic() < deadline:
        time.sleep(0.02)
    assert got == ["1"]


def test_default_values_and_set_by_name_on_the_misc_channel(cf):
    got = []
    cf.param.set_value("pid_rate.yaw_kp", "100")
    cf.param.get_default_value("pid_rate.yaw_kp", lambda n, v: got.append(v))
    deadline = time.monotonic() + 3
    while not got and time.monotonic() < deadline:
        time.sleep(0.02)
    assert got == [pytest.approx(120.0)]  # platform_defaults_cf2.h PID_YAW_RATE_KP
    cf.param.set_value_raw("pid_rate.yaw_kp", 0x06, 120.0)  # back to the default, by name
    time.sleep(0.3)
    back = []
    cf.param.add_update_callback(group="pid_rate", name="yaw_kp", cb=lambda n, v: back.append(v))
    cf.param.request_param_update("pid_rate.yaw_kp")
    deadline = time.monotonic() + 3
    while not back and time.monotonic() < deadline:
        time.sleep(0.02)
    assert back and float(back[-1]) == pytest.approx(120.0)


def test_cfclient_log_blocks_are_accepted_and_stream(cf):
    from cflib.crazyflie.log import LogConfig

    names = list(CFCLIENT_BLOCKS)
    for k in range(0, len(names), 8):  # the firmware has 16 blocks (log.c): a batch at a time
        counts: dict[str, int] = {}
        configs = []
        for name in names[k:k + 8]:
            lc = LogConfig(name, 20)
            for var, fetch in CFCLIENT_BLOCKS[name]:
                lc.add_variable(var, fetch) if fetch else lc.add_variable(var)
            cf.log.add_config(lc)  # KeyError if a variable is not in the TOC
            assert lc.valid, name
            lc.data_received_cb.add_callback(lambda _t, _d, c: counts.__setitem__(c.name, counts.get(c.name, 0) + 1))
            lc.start()
            configs.append(lc)
        time.sleep(0.5)
        for lc in configs:
            lc.stop()
            lc.delete()
        assert set(names[k:k + 8]) <= set(counts), (names[k:k + 8], counts)  # every one streamed


def test_a_height_gain_written_through_cflib_changes_the_flight(cf):
    """posCtlPid.zKp = zKi = 0: the height loop asks for no climb, and a 0.3 m step up is not followed;
    with the firmware's gains written back, it is."""
    from cflib.crazyflie.log import LogConfig

    zs: list[float] = []
    lc = LogConfig("height", 20)
    lc.add_variable("stateEstimate.z", "float")
    lc.add_variable("posCtl.targetZ", "float")
    lc.data_received_cb.add_callback(lambda _t, d, _c: zs.append(d["stateEstimate.z"]))
    cf.log.add_config(lc)
    lc.start()

    def hover(z: float, seconds: float) -> float:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, z)
            time.sleep(0.02)
        return sum(zs[-10:]) / len(zs[-10:])

    try:
        time.sleep(1.0)  # the simulated firmware calibrates its gyro at rest first
        for i in range(100):  # lift to 0.4 m
            cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, min(0.4, 0.05 + 0.005 * i))
            time.sleep(0.02)
        z0 = hover(0.4, 1.0)
        cf.param.set_value("posCtlPid.zKp", "0")
        cf.param.set_value("posCtlPid.zKi", "0")
        z_flat = hover(0.7, 2.0)
        cf.param.set_value("posCtlPid.zKp", "2")  # platform_defaults_cf2.h PID_POS_Z_KP / _KI
        cf.param.set_value("posCtlPid.zKi", "0.5")
        z_back = hover(0.7, 2.0)
        for i in range(60):
            cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, max(0.0, 0.7 - 0.012 * i))
            time.sleep(0.02)
        cf.commander.send_stop_setpoint()
    finally:
        lc.stop()
    assert 0.3 < z0 < 0.5, z0
    assert abs(z_flat - z0) < 0.1, (z0, z_flat)  # no height error feedback: it holds its vertical speed ~0
    assert z_back == pytest.approx(0.7, abs=0.08), z_back
