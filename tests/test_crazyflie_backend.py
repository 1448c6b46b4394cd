"""backend: crazyflie against the SITL's CRTP server, through the real cflib over UDP loopback.

The SITL runs in a child process (``python -m gatenav.sitl.serve``) paced to the wall clock; its own
judge counts the gates, since a hardware backend has no truth source.
"""

from __future__ import annotations

import os
import random
import socket
import struct
import time

import pytest

from gatenav.config import REPO_ROOT, load_config
from gatenav.mission.runner import run_mission
from gatenav.sitl.serve import ServeProcess

CONFIG = REPO_ROOT / "configs" / "crazyflie_sitl.yaml"
FREE_PORTS = {"sitl.crtp.port": 0, "sitl.uart.port": 0}  # tests run beside others: let the OS pick


def _cf(uri: str, tmp_path):
    import cflib.crtp
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

    cflib.crtp.init_drivers()
    return SyncCrazyflie(uri, cf=Crazyflie(rw_cache=str(tmp_path / "cfcache")))


def _backend_config(ready: dict, **extra):
    return load_config(CONFIG, {"crazyflie.uri": ready["crtp"], "crazyflie.aideck_uart_url": ready["uart"], **extra})


def test_cflib_connects_logs_height_hover_lifts_and_lands(tmp_path):
    from cflib.crazyflie.log import LogConfig

    with ServeProcess(CONFIG, {**FREE_PORTS, "sitl.sensors.camera.enabled": False}) as sitl:
        with _cf(sitl.ready["crtp"], tmp_path) as scf:
            cf = scf.cf
            scf.wait_for_params()
            assert cf.param.get_value("deck.bcFlow2") == "1"
            cf.param.set_value("kalman.resetEstimation", "1")
            time.sleep(0.1)
            cf.param.set_value("kalman.resetEstimation", "0")
            zs: list[float] = []
            lc = LogConfig("height", 10)
            lc.add_variable("stateEstimate.z", "float")
            lc.add_variable("range.zrange", "uint16_t")
            lc.data_received_cb.add_callback(lambda _ts, data, _lc: zs.append(data["stateEstimate.z"]))
            cf.log.add_config(lc)
            lc.start()
            time.sleep(1.3)  # the simulated firmware calibrates its gyro at rest first
            assert zs and zs[-1] < 0.05
            for i in range(250):  # climb to 0.5 m and hover
                cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, min(0.5, 0.05 + 0.004 * i))
                time.sleep(0.01)
            top = max(zs[-50:])
            # down again, counted in samples (the vehicle's 100 Hz, not the wall's), and the motors off only after
            # 0.3 s on the floor: a SITL that fell behind a wall-paced descent was still in the air at the stop
            n_top, t_end = len(zs), time.monotonic() + 60.0
            while len(zs) - n_top < 130 or max(zs[-30:]) > 0.03:
                assert time.monotonic() < t_end, "it did not come down"
                cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, max(0.0, 0.5 - 0.004 * (len(zs) - n_top)))
                time.sleep(0.01)
            cf.commander.send_stop_setpoint()
            time.sleep(0.2)
            lc.stop()
        report = sitl.stop()
    assert 0.4 < top < 0.65, top
    assert zs[-1] < 0.1
    assert len(zs) > 300  # ~100 Hz for ~5 s
    crtp = report["crtp"]
    assert crtp["setpoints"]["hover"] >= 400 and crtp["setpoints"]["stop"] >= 1
    assert crtp["params_written"] >= 2 and crtp["dropped_total"] == 0
    assert not report["crashed"]


def test_fuzzed_crtp_datagrams_leave_the_server_running(tmp_path):
    rng = random.Random(7)
    with ServeProcess(CONFIG, {**FREE_PORTS, "sitl.sensors.camera.enabled": False}) as sitl:
        host, port = sitl.ready["crtp"][len("udp://"):].split(":")
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        crafted = [
            b"", bytes(64), b"\x7c", b"\x7c\x0a" + b"\x00" * 8,  # empty, too long, truncated hover setpoints
            b"\x7c\x0a" + struct.pack("<ffff", float("nan"), 0, 0, 1),  # a NaN setpoint
            b"\x5d\x02\xff\xff", b"\x2c\x02\xff\x7f", b"\x59\x06\x01\x07\xff\xff",  # TOC index / var id out of range
            b"\x59\x03\x63\x01", b"\x29\xff\xff", b"\x2a\x00\x00\x01", b"\x8c\x00", b"\x3c" + bytes(14),
        ]
        for d in crafted:
            s.sendto(d, (host, int(port)))
        s.settimeout(0.5)

        def read_so_far() -> None:
            """A null packet behind what was sent, and its answer: the vehicle has read everything before it (a
            starved vehicle's socket buffer would otherwise drop what a fixed pause leaves queued)."""
            end = time.monotonic() + 30.0
            s.sendto(b"\xff", (host, int(port)))
            while time.monotonic() < end:
                try:
                    if s.recv(64) == b"\xff":
                        return
                except socket.timeout:
                    s.sendto(b"\xff", (host, int(port)))
            raise AssertionError("the vehicle did not answer a null packet")

        for k in range(3000):
            if k % 100 == 0:
                time.sleep(0.005)  # a blast faster than that only fills the kernel's UDP buffer
            if k % 500 == 499:
                read_so_far()
            n = rng.randrange(0, 40)
            d = bytes([rng.choice((0x2C, 0x2D, 0x2E, 0x2F, 0x5C, 0x5D, 0x4C, 0x7C, 0x7D, 0xDD, 0xFD, 0x3C, 0x9C))])
            s.sendto(d + bytes(rng.randrange(256) for _ in range(n)), (host, int(port)))
        s.close()
        time.sleep(0.5)
        assert sitl.alive()
        with _cf(sitl.ready["crtp"], tmp_path) as scf:  # still answers the whole connect sequence
            scf.wait_for_params()
            assert scf.cf.param.get_value("firmware.sitl") == "1"
        report = sitl.stop()
    crtp = report["crtp"]
    assert crtp["rx"] >= 2500  # UDP: the kernel may drop a few of a blast
    assert crtp["dropped_total"] >= len(crafted) - 2, crtp["dropped"]
    assert {"empty", "too_long", "setpoint_size", "setpoint_value"} <= set(crtp["dropped"]), crtp["dropped"]
    assert not any(k.startswith("error_") for k in crtp["dropped"]), crtp["dropped"]


def test_gate_mission_over_crazyflie_passes_gates():
    with ServeProcess(CONFIG, FREE_PORTS) as sitl:
        cfg = _backend_config(sitl.ready, **{"mission.gates.duration_s": 14.0})
        s = run_mission(cfg, out=None)
        report = sitl.stop()
    assert s["backend"] == "crazyflie"
    assert s["outcome"] == "landed" and s["land_reason"] == "mission time", s["phases"]
    assert {"navigate", "traverse"} <= set(s["phases"])
    assert report["gates_passed"] >= 1, report["judge"]
    assert report["n_collisions"] == 0 and not report["crashed"]
    br = s["backend_report"]
    assert br["link_losses"] == 0 and br["setpoints_sent"] > 1000
    assert report["crtp"]["dropped_total"] == 0


def test_silent_link_posts_link_lost_and_invalidates_the_estimate():
    from gatenav.hal.backends.registry import build_hal

    # 3 s after cflib's first packet, not the SITL's start: on a busy machine the connect alone can take that
    silence = [{"at_s": 3.0, "kind": "link_stop", "link": "crtp", "after": "connect"}]
    with ServeProcess(CONFIG, {**FREE_PORTS, "sitl.sensors.camera.enabled": False,
                               "sitl.faults.inject": silence}) as sitl:
        cfg = _backend_config(sitl.ready, **{"mission.kind": "scripted", "crazyflie.aideck_uart_url": None})
        with build_hal(cfg) as hal:
            t0 = hal.clock.now()
            valid_seen = False
            events = []
            while hal.clock.now() - t0 < 6.0:
                est = hal.estimator.read()
                valid_seen |= est.valid
                events += hal.poll_events()
                if any(e.kind == "link_lost" for e in events):
                    break
                hal.clock.sleep(0.02)
            assert valid_seen
            assert any(e.kind == "link_lost" for e in events), events
            assert not hal.estimator.read().valid
        sitl.stop()


def test_crazyflie_backend_fails_cleanly_when_nobody_answers():
    from gatenav.hal.backends.registry import build_hal

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))  # a port that swallows everything and never answers
    port = s.getsockname()[1]
    cfg = load_config(CONFIG, {"crazyflie.uri": f"udp://127.0.0.1:{port}", "crazyflie.aideck_uart_url": None,
                               "crazyflie.connect_timeout_s": 1.0})
    try:
        with pytest.raises(ConnectionError, match="cannot connect"):
            build_hal(cfg)
    finally:
        s.close()


def test_no_backend_specific_branches_above_the_hal():
    for pkg in ("mission", "control"):
        for f in (REPO_ROOT / "gatenav" / pkg).rglob("*.py"):
            text = f.read_text()
            words = ["cflib", "pymavlink", '"crazyflie"', "'crazyflie'", '"mavlink"', "'mavlink'", "backend =="]
            if "runner" not in f.parts:  # the runner picks the backend, by name, through the registry
                words.append("gatenav.hal.backends")
            for word in words:
                assert word not in text, f"{f}: {word}"
    assert os.path.exists(REPO_ROOT / "configs" / "mavlink_sitl.yaml")


def test_crtp_server_serves_a_vehicle_it_sees_only_through_the_narrow_view():
    """The server against a fake that is the SimulatedVehicle interface and nothing else (no simulation):
    the TOCs, the start pose, an estimator reset, a motor test, a setpoint and a log block all work."""
    from fake_vehicle import FakeVehicle

    from gatenav.sitl.links.config import SitlCrtpConfig
    from gatenav.sitl.links.crtp_server import CrtpServer

    veh = FakeVehicle()
    srv = CrtpServer(veh, SitlCrtpConfig(enabled=True, port=0))
    cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cli.settimeout(0.005)

    def send(port: int, ch: int, payload: bytes) -> None:
        cli.sendto(bytes([(port << 4) | 0x0C | ch]) + payload, (srv.host, srv.port))

    def ask(port: int, ch: int, payload: bytes) -> bytes:
        send(port, ch, payload)
        for _ in range(400):
            srv.poll()
            try:
                return cli.recv(64)
            except socket.timeout:
                pass
        raise AssertionError(f"no answer on port {port} channel {ch}")

    def toc(port: int) -> dict[str, int]:
        n = struct.unpack("<H", ask(port, 0, bytes([3]))[2:4])[0]  # TOC info V2
        ids = {}
        for i in range(n):
            group, name = ask(port, 0, bytes([2, i & 0xFF, i >> 8]))[5:].split(b"\0")[:2]
            ids[f"{group.decode()}.{name.decode()}"] = i
        return ids

    try:
        params, logs = toc(2), toc(5)
        start = [struct.unpack("<f", ask(2, 1, struct.pack("<H", params[f"kalman.initial{k}"]))[4:8])[0]
                 for k in ("X", "Y", "Z", "Yaw")]
        assert start == pytest.approx(list(veh.start_pose))
        assert struct.unpack("<H", ask(2, 1, struct.pack("<H", params["posCtlPid.thrustBase"]))[4:6])[0] == 36000
        ask(2, 2, struct.pack("<HB", params["kalman.resetEstimation"], 1))
        assert veh.estimator.resets == [((1.0, 2.0, pytest.approx(0.015)), 0.5)]
        ask(2, 2, struct.pack("<HH", params["motorPowerSet.m1"], 1234))
        ask(2, 2, struct.pack("<HB", params["motorPowerSet.enable"], 1))
        assert veh.overrides == [None, (1234, 0, 0, 0)]
        send(7, 0, bytes([10]) + struct.pack("<ffff", 0.1, 0.0, 5.0, 0.6))  # hover
        for _ in range(400):
            srv.poll()
            if veh.submitted:
                break
            time.sleep(0.001)
        (sp,) = veh.submitted
        assert (sp.vx, sp.yaw_rate_dps, sp.z) == pytest.approx((0.1, 5.0, 0.6))
        names = ["stateEstimate.z", "kalman.varPZ", "pm.vbat", "sitl.time", "gyro.z"]
        spec = b"".join(bytes([7, logs[n] & 0xFF, logs[n] >> 8]) for n in names)
        spec += bytes([2, logs["motor.m4"] & 0xFF, logs["motor.m4"] >> 8])
        assert ask(5, 1, bytes([6, 1]) + spec) == bytes([0x5D, 6, 1, 0])  # create V2: accepted
        assert ask(5, 1, bytes([3, 1, 1])) == bytes([0x5D, 3, 1, 0])  # start, every 10 ms
        packets = []
        for dt in (0.0, 0.25):  # due at once, then again once the vehicle's clock has moved on
            veh.advance(dt)
            packets.append(ask(5, 2, b""))  # the next datagram is the block's data (an empty packet is dropped)
        for data, t_expected in zip(packets, (0.0, 0.25)):
            assert data[0] == 0x5E and data[1] == 1
            z, var_z, vbat, t, gz, m4 = struct.unpack("<fffffH", data[5:])
            assert (z, var_z, vbat, t, m4) == pytest.approx((0.75, 0.003, 3.9, t_expected, 4000))
            assert gz == pytest.approx(5.7296, abs=1e-3)  # 0.1 rad/s in deg/s
        dropped = srv.report()["dropped"]
        assert not any(k.startswith(("error_", "log_error_")) for k in dropped), dropped
    finally:
        cli.close()
        srv.close()
