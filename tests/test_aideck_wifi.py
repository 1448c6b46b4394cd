"""The AI-deck over Wi-Fi: the SITL's CPX-over-TCP server (``sitl.aideck_wifi``) and ``crazyflie.aideck: wifi``.

The peers are real: cflib's own CPX client (``cflib.cpx.CPX`` over its ``SocketTransport``, unmodified),
a raw socket reading the camera stream exactly as the AI-deck examples' ``opencv-viewer.py`` does, and
the crazyflie backend against ``python -m gatenav.sitl.serve``.
"""

from __future__ import annotations

import queue
import socket
import struct
import threading
import time

import numpy as np
import pytest

from gatenav.config import REPO_ROOT, load_config
from gatenav.hal.aideck.cpx import CpxRoute, CpxTarget, CpxFunction
from gatenav.hal.aideck.cpx_wifi import WifiPacketDecoder, encode_wifi_packet
from gatenav.hal.aideck.gate_link import GateLinkReader
from gatenav.hal.aideck.gate_protocol import Gap8Status, GateDetection, GateLinkDecoder, decode_payload, encode_message
from gatenav.hal.config_base import ConfigError

WIFI_CONFIG = REPO_ROOT / "configs" / "crazyflie_wifi_sitl.yaml"
SITL_CONFIG = REPO_ROOT / "configs" / "sitl.yaml"
ORACLE = {"sitl.gap8.detector": "oracle", "sitl.sensors.camera.render": False}


def _session(**overrides):
    from gatenav.sitl.session import SitlSession

    ov = {"sitl.aideck_wifi.enabled": True, "sitl.aideck_wifi.port": 0, "sitl.sensors.camera.render_workers": 0,
          **overrides}
    session = SitlSession(load_config(SITL_CONFIG, ov))
    server = next(s for s in session.sim.link_servers if s.name == "aideck_wifi")
    return session, server


class _Runner:
    """Steps the simulation on a thread (not paced) so that a blocking client can talk to it meanwhile;
    ``on_tick`` sees the simulation after every physics tick."""

    def __init__(self, sim, until_s: float, on_tick=None) -> None:
        self.sim, self.until_s, self.on_tick = sim, until_s, on_tick
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        try:
            while self.sim.t < self.until_s:
                self.sim.run_until(self.sim.t + self.sim.dt)
                if self.on_tick is not None:
                    self.on_tick(self.sim)
                if self.sim.tick % 50 == 0:
                    time.sleep(0.001)  # give the client's thread a turn
        except BaseException as err:  # noqa: BLE001 - re-raised by join()
            self.error = err

    def __enter__(self) -> "_Runner":
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.thread.join(120)
        assert not self.thread.is_alive()
        if self.error is not None:
            raise self.error


def _cflib_cpx(port: int):
    from cflib.cpx import CPX, CPXFunction
    from cflib.cpx.transports import SocketTransport

    cpx = CPX(SocketTransport("127.0.0.1", port))
    with pytest.raises(queue.Empty):  # creates cflib's queue for APP: packets for a function without one are dropped
        cpx.receivePacket(CPXFunction.APP, timeout=0)
    return cpx


def _drain(cpx, wait_s: float = 1.0) -> list:
    from cflib.cpx import CPXFunction

    out = []
    while True:
        try:
            out.append(cpx.receivePacket(CPXFunction.APP, timeout=wait_s))
        except queue.Empty:
            return out


def test_cflibs_cpx_client_receives_the_gap8s_detections_routed_to_the_host():
    from cflib.cpx import CPXFunction, CPXTarget

    session, server = _session(**ORACLE)
    try:
        cpx = _cflib_cpx(server.port)
        uart = GateLinkDecoder()
        on_uart: list = []
        with _Runner(session.sim, 3.0, lambda _sim: on_uart.extend(uart.feed(session.uart.flight_side.read(65536)))):
            pass
        packets = _drain(cpx)
        cpx.close()
        report = server.report()
    finally:
        session.close()
    assert len(on_uart) > 60  # 30 Hz detections and a 1 Hz status over 3 s
    assert all(p.source == CPXTarget.GAP8 and p.destination == CPXTarget.HOST and p.function == CPXFunction.APP
               and p.lastPacket for p in packets)
    over_wifi = [decode_payload(bytes(p.data)) for p in packets]  # each one a whole, CRC-checked message
    # the same messages as on the UART, from the client's connection on (nothing was heard before it)
    assert len(over_wifi) > 60
    k = on_uart.index(over_wifi[0])
    assert over_wifi == on_uart[k:k + len(over_wifi)]
    assert len(on_uart) - k - len(over_wifi) <= 3  # at most the last tick's, still on the wire at the end
    assert any(isinstance(m, Gap8Status) for m in over_wifi) and any(
        isinstance(m, GateDetection) and any(m.visible) for m in over_wifi)
    assert report["clients_accepted"] == 1 and report["dropped_total"] == 0
    assert report["detections_sent"] + report["status_sent"] == len(packets)


def _viewer_frames(sock: socket.socket, n: int) -> list[tuple[int, int, bytes]]:
    """The receive loop of aideck-gap8-examples wifi-img-streamer/opencv-viewer.py, unchanged but for the
    exit after ``n`` frames."""

    def rx_bytes(size):
        data = bytearray()
        while len(data) < size:
            data.extend(sock.recv(size - len(data)))
        return data

    frames = []
    while len(frames) < n:
        [length, routing, function] = struct.unpack('<HBB', rx_bytes(4))
        img_header = rx_bytes(length - 2)
        [magic, width, height, depth, format, size] = struct.unpack('<BHHBBI', img_header)
        if magic == 0xBC:
            img_stream = bytearray()
            while len(img_stream) < size:
                [length, dst, src] = struct.unpack('<HBB', rx_bytes(4))
                img_stream.extend(rx_bytes(length - 2))
            assert format == 0 and depth == 1
            frames.append((width, height, bytes(img_stream)))
    return frames


def test_the_image_stream_is_the_rendered_camera_frames_in_the_streamer_format():
    session, server = _session(**{"sitl.aideck_wifi.stream_images": True, "sitl.aideck_wifi.send_detections": False,
                                  "sitl.gap8.detector": "oracle"})
    rendered: dict[int, bytes] = {}

    def keep(sim):
        f = sim.latest_frame()
        if f is not None:
            rendered.setdefault(f.seq, f.image.tobytes())

    try:
        sock = socket.create_connection(("127.0.0.1", server.port), timeout=30)
        got: list = []
        reader = threading.Thread(target=lambda: got.extend(_viewer_frames(sock, 20)), daemon=True)
        reader.start()
        with _Runner(session.sim, 1.2, keep):
            pass
        reader.join(30)
        sock.close()
        report = server.report()
    finally:
        session.close()
    assert len(got) == 20
    assert {(w, h) for w, h, _ in got} == {(160, 160)}  # the camera's 160x160 crop, greyscale
    frames = list(rendered.values())  # in capture order
    k = frames.index(got[0][2])
    assert [img for _, _, img in got] == frames[k:k + 20]  # every frame, byte for byte, in order
    assert len(set(frames[k:k + 20])) == 20 and np.frombuffer(got[0][2], np.uint8).std() > 5  # real pictures
    assert report["frames_sent"] >= 20 and report["detections_sent"] == 0


def test_garbage_and_vanishing_clients_are_counted_never_raised():
    from fake_vehicle import FakeVehicle

    from gatenav.sitl.links.config import SitlAideckWifiConfig
    from gatenav.sitl.links.cpx_wifi import CpxWifiServer

    veh = FakeVehicle()
    server = CpxWifiServer(veh, SitlAideckWifiConfig(enabled=True, port=0))
    (gap8_uart,) = veh.listeners
    with pytest.raises(ValueError, match=r"^sitl\.aideck_wifi: cannot listen on TCP 127\.0\.0\.1:\d+"):
        CpxWifiServer(FakeVehicle(), SitlAideckWifiConfig(enabled=True, port=server.port))  # the port is taken

    def poll(n=20):
        for _ in range(n):
            server.poll()
            time.sleep(0.002)

    def recv_all(sock):
        sock.settimeout(0.5)
        data = b""
        try:
            while True:
                chunk = sock.recv(65536)
                if not chunk:
                    break
                data += chunk
        except socket.timeout:
            pass
        return data

    try:
        first = socket.create_connection(("127.0.0.1", server.port))
        second = socket.create_connection(("127.0.0.1", server.port))  # waits in the backlog, as on the ESP32
        poll()
        assert server.clients_accepted == 1
        to_gap8 = CpxRoute(int(CpxTarget.GAP8), int(CpxTarget.HOST), int(CpxFunction.APP))
        first.sendall(encode_wifi_packet(to_gap8, b"hello")
                      + bytes((2, 0, 0x1C, 0x45))  # CPX version 1: skipped, counted
                      + encode_wifi_packet(CpxRoute(int(CpxTarget.STM32), int(CpxTarget.HOST), 3), b"\x00"))
        det = GateDetection(7, 1.5, ((1.0, 2.0), (3.0, 4.0), (5.0, 6.0), (7.0, 8.0)), (True,) * 4, 0.5, 1, (160, 160))
        wire = encode_message(det)
        gap8_uart(wire[:10])  # the GAP8's UART bytes, in any chunking
        gap8_uart(wire[10:])
        poll()
        data = recv_all(first)
        assert data[:4] == struct.pack("<HBB", 2 + len(wire) - 5, 3 | 4 << 3 | 0x40, 5)  # GAP8 -> WIFI_HOST, APP
        assert decode_payload(data[4:]) == det and len(data) == 4 + len(wire) - 5  # exactly one whole message
        gap8_uart(wire[:30])
        gap8_uart(b"\x00\x07" + wire[30:])  # line noise inside a frame: that frame is lost, not sent half
        for _ in range(3):
            gap8_uart(wire)
        poll()
        dec = WifiPacketDecoder()
        got = [decode_payload(p.data) for p, _last in dec.feed(recv_all(first))]
        assert 1 <= len(got) <= 3 and set(got) == {det} and dec.pending == 0
        assert server.rx_by_destination == {"gap8": 1, "stm32": 1} and server.dropped == {"bad_version": 1}
        first.sendall(b"\xff\xff" + bytes(40))  # a length over the MTU: no CPX peer, nothing to resync on
        poll()
        assert server.dropped["bad_length"] == 1 and server.disconnects == {"bad_stream": 1}
        assert first.recv(10) == b""  # dropped
        poll()
        assert server.clients_accepted == 2  # the waiting client is served now
        second.sendall(bytes((0xE8, 0x03)) + bytes(100))  # a valid length (1000) with the rest never coming
        second.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        second.close()  # a reset mid-packet
        gap8_uart(wire)
        poll()
        assert server.client is None and server.clients_lost == 2
        gap8_uart(wire)  # nobody to hear it: counted, not queued
        poll()
        assert server.unheard.get("detection", 0) >= 1
        third = socket.create_connection(("127.0.0.1", server.port))
        poll()
        assert server.clients_accepted == 3 and server.client is not None
        third.close()
        poll()
        assert server.client is None and set(server.disconnects) <= {"bad_stream", "closed", "reset", "recv_error"}
        assert not any(k.startswith("error_") for k in server.dropped), server.dropped
    finally:
        server.close()


def _wifi_backend_config(ready: dict, **extra):
    return load_config(WIFI_CONFIG, {"crazyflie.uri": ready["crtp"],
                                     "crazyflie.aideck_wifi_address": ready["aideck_wifi"][len("tcp://"):], **extra})


FREE_PORTS = {"sitl.crtp.port": 0, "sitl.aideck_wifi.port": 0}


def test_the_wifi_backend_hands_the_gap8s_detections_to_the_hal():
    from gatenav.hal.backends.registry import build_hal
    from gatenav.sitl.serve import ServeProcess

    with ServeProcess(WIFI_CONFIG, {**FREE_PORTS, **ORACLE}) as sitl:
        assert sitl.ready["aideck_wifi"].startswith("tcp://127.0.0.1:")
        cfg = _wifi_backend_config(sitl.ready, **{"mission.kind": "scripted"})
        with build_hal(cfg) as hal:
            reader = GateLinkReader(hal.aideck_uart, hal.clock.now)
            t0 = hal.clock.now()
            while hal.clock.now() - t0 < 2.5:
                reader.poll()
                hal.clock.sleep(0.02)
            age = reader.age_s()  # from the frame's capture, through the GAP8, the Wi-Fi and cflib
            backend = hal.report()
        report = sitl.stop()
    assert reader.detections > 40 and reader.status is not None  # ~30 Hz, and the 1 Hz heartbeat
    st = reader.decoder.stats
    assert st.bad_crc == st.bad_checksum == st.wrong_route == st.duplicates == st.reordered == 0
    assert reader.latest.image_size == (160, 160) and age < 0.5
    assert backend["aideck_wifi"]["mode"] == "detections" and backend["aideck_wifi"]["other_route"] == 0
    assert report["aideck_wifi"]["clients_accepted"] == 1
    # nothing lost to garbage or errors; on a loaded machine the starved client can fall behind the
    # lockstep simulation, and then the deck's queue drops whole packets by design (queue_full_*)
    assert all(k.startswith("queue_full_") for k in report["aideck_wifi"]["dropped"]), report["aideck_wifi"]["dropped"]


def test_gate_mission_over_crazyflie_and_wifi_passes_a_gate_and_lands_when_the_wifi_goes():
    """One flight: the oracle's detections over the Wi-Fi CPX path through gate_a, then the deck's Wi-Fi
    goes silent 12 s after the take-off (a link_stop fault ``after: takeoff``, so a slow client still gets its
    passage first): no more bytes, so the mission lands on "link lost"."""
    from gatenav.mission.runner import run_mission
    from gatenav.sitl.serve import ServeProcess

    silence = [{"at_s": 12.0, "kind": "link_stop", "link": "aideck_wifi", "after": "takeoff"}]
    with ServeProcess(WIFI_CONFIG, {**FREE_PORTS, **ORACLE, "sitl.faults.inject": silence}) as sitl:
        cfg = _wifi_backend_config(sitl.ready, **{"mission.gates.duration_s": 30.0})
        s = run_mission(cfg, out=None)
        report = sitl.stop()
    assert s["backend"] == "crazyflie"
    assert report["gates_passed"] >= 1, report["judge"]
    assert report["n_collisions"] == 0 and not report["crashed"]
    assert s["outcome"] == "landed" and s["land_reason"] == "link lost", (s["land_reason"], s["phases"])
    wifi = report["aideck_wifi"]
    assert wifi["detections_sent"] > 200 and wifi["unheard"].get("detection", 0) > 0  # silent after the fault
    assert s["backend_report"]["link_losses"] == 0  # the CRTP link stayed up: only the deck went


def test_stream_mode_runs_the_gap8s_network_on_this_side_with_the_same_results():
    """The camera stream with the shipped CNN run host-side gives, frame for frame, what the simulated GAP8's
    own CNN gives on the same frames."""
    from gatenav.hal.backends.crazyflie import open_aideck_wifi
    from gatenav.hal.backends.assembly import WallClock

    session, server = _session(**{"sitl.aideck_wifi.stream_images": True, "sitl.aideck_wifi.send_detections": False,
                                  "sitl.gap8.detector": "cnn", "sitl.sensors.camera.render": True})
    try:
        cfg = load_config(WIFI_CONFIG, {"crazyflie.aideck_wifi_mode": "stream",
                                        "crazyflie.aideck_wifi_address": f"127.0.0.1:{server.port}"})
        clock = WallClock()
        stream = open_aideck_wifi(cfg, clock)
        on_uart: list = []
        uart = GateLinkDecoder()
        with _Runner(session.sim, 2.0, lambda _s: on_uart.extend(uart.feed(session.uart.flight_side.read(65536)))):
            pass
        deadline = time.monotonic() + 20
        while stream.inferences < session.sim.gap8.inferences - 5 and time.monotonic() < deadline:
            time.sleep(0.05)
        host = GateLinkDecoder().feed(stream.read(1 << 20))
        stats = stream.stats()
        stream.close()
    finally:
        session.close()
    gap8 = {m.corners_px + (m.visible,) for m in on_uart if isinstance(m, GateDetection)}
    assert len(host) >= 20 and all(isinstance(m, GateDetection) for m in host)
    same = sum((m.corners_px + (m.visible,)) in gap8 for m in host)
    assert same >= 0.9 * len(host), (same, len(host), stats)  # the same network on the same bytes
    assert any(any(m.visible) for m in host)
    assert stats["mode"] == "stream" and stats["wrong_size"] == stats["detector_errors"] == 0


def test_bad_wifi_config_is_one_line_naming_the_field():
    from gatenav.hal.backends.registry import build_hal

    with pytest.raises(ConfigError, match=r"crazyflie\.aideck_wifi_address: want host:port"):
        load_config(WIFI_CONFIG, {"crazyflie.aideck_wifi_address": "192.168.4.1"})
    with pytest.raises(ConfigError, match=r"crazyflie\.aideck_wifi_mode"):
        load_config(WIFI_CONFIG, {"crazyflie.aideck_wifi_mode": "video"})
    with pytest.raises(ConfigError, match=r"crazyflie\.aideck_wifi_detector: the oracle runs only inside the SITL"):
        load_config(WIFI_CONFIG, {"crazyflie.aideck_wifi_detector": "oracle"})
    with pytest.raises(ConfigError, match=r"crazyflie\.aideck_uart_url: .* is set but crazyflie\.aideck is wifi"):
        load_config(WIFI_CONFIG, {"crazyflie.aideck_uart_url": "/dev/ttyUSB0"})
    # nobody at the address: one line naming the field, before any cflib connection is tried
    free = socket.socket()
    free.bind(("127.0.0.1", 0))
    port = free.getsockname()[1]
    free.close()
    cfg = load_config(WIFI_CONFIG, {"crazyflie.aideck_wifi_address": f"127.0.0.1:{port}",
                                    "crazyflie.connect_timeout_s": 2.0})
    with pytest.raises(ConnectionError, match=r"cannot connect to the AI-deck at 127\.0\.0\.1:\d+ "
                                              r"\(crazyflie\.aideck_wifi_address\)"):
        build_hal(cfg)


def test_a_link_stop_fault_silences_the_wifi_and_only_it_and_ends():
    """``sitl.faults`` names the Wi-Fi link like the other two: silenced for its window, then back."""
    session, wifi = _session(**{"sitl.crtp.enabled": True, "sitl.crtp.port": 0,
                          "sitl.faults.inject": [{"at_s": 0.2, "kind": "link_stop", "link": "aideck_wifi",
                                                  "for_s": 0.3}]})
    try:
        sim = session.sim
        crtp = next(s for s in sim.link_servers if s.name == "crtp")
        sim.run_until(0.1)
        assert not wifi.silenced
        sim.run_until(0.3)
        assert wifi.silenced and not crtp.silenced
        sim.run_until(0.6)
        assert not wifi.silenced
    finally:
        session.close()
