"""The AI-deck UART link end to end: real ptys, loopback sockets, the SITL's GAP8, the tools."""

from __future__ import annotations

import io
import math
import threading
import time

import numpy as np
import pytest
import serial

from gatenav.hal.aideck.gate_link import GateLinkReader
from gatenav.hal.aideck.gate_protocol import Gap8Status, GateDetection, GateLinkDecoder, encode_message
from gatenav.hal.aideck.serial_link import PtyPair, TcpFanout, line_budget, open_stream
from gatenav.hal.aideck.uart_tools import load_capture, record, replay, sniff
from gatenav.sitl.camera import camera_pose, project_points
from gatenav.sitl.gap8 import GAP8_UPTIME_AT_START_S

from sitl_helpers import sitl_hal, takeoff


def det(seq: int, t: float = 0.0, u0: float = 40.0) -> GateDetection:
    return GateDetection(
        seq=seq,
        capture_time_s=t,
        corners_px=((u0, 40.0), (u0, 120.0), (u0 + 80.0, 120.0), (u0 + 80.0, 40.0)),
        visible=(True, True, True, False),
        confidence=0.75,  # exact in float32
        model_id=7,
    )


def read_until(stream, decoder, n: int, timeout_s: float = 3.0) -> list:
    got: list = []
    end = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < end:
        data = stream.read(65536)
        if data:
            got.extend(decoder.feed(data))
        else:
            time.sleep(0.002)
    return got


def test_line_budget_detections_at_30hz_fit_with_room_to_spare():
    frame = len(encode_message(det(1)))
    assert frame <= 102  # one CPX frame: 0xFF, length, 2-byte header, <= 98 data bytes, checksum
    for baud in (115200, 576000):
        b = line_budget(baud, frame, 30.0)
        assert b.fits and b.utilisation < 0.25, b.describe()
    assert not line_budget(9600, frame, 30.0).fits  # the check can fail


def test_pty_pyserial_on_both_ends():
    """GAP8 side and flight side are both real serial.Serial ports on two ptys, bridged like a wire."""
    with PtyPair() as a, PtyPair() as b:
        gap8 = serial.Serial(a.slave_path, baudrate=115200, timeout=0)
        flight = serial.Serial(b.slave_path, baudrate=115200, timeout=0)
        stop = threading.Event()

        def wire():  # master a -> master b, byte-exact
            while not stop.is_set():
                data = a.master.read(4096)
                if data:
                    b.master.write(data)
                else:
                    time.sleep(0.001)

        th = threading.Thread(target=wire, daemon=True)
        th.start()
        try:
            sent = [det(i, 0.033 * i) for i in range(1, 21)]
            for m in sent:
                gap8.write(encode_message(m))
            gap8.write(encode_message(Gap8Status(1, 1.0, 7, 30.0, 33.0, 0, 0)))
            from gatenav.hal.aideck.serial_link import SerialStream

            got = read_until(SerialStream(flight), GateLinkDecoder(), 21)
        finally:
            stop.set()
            th.join(1)
            gap8.close()
            flight.close()
    assert [g.seq for g in got if isinstance(g, GateDetection)] == [m.seq for m in sent]
    assert isinstance(got[-1], Gap8Status) and got[-1].fps == pytest.approx(30.0)


def test_pty_bytes_pass_untouched():
    """Raw mode: 0xFF, 0x00, newlines and XON/XOFF bytes cross the tty unchanged."""
    with PtyPair() as pty:
        s = pty.open_slave()
        payload = bytes(range(256)) * 4
        pty.master.write(payload)
        got = b""
        end = time.monotonic() + 2
        while len(got) < len(payload) and time.monotonic() < end:
            got += s.read(4096) or b""
            time.sleep(0.001)
        s.close()
    assert got == payload


def test_socket_loopback_fanout_two_clients():
    server = TcpFanout("127.0.0.1", 0)
    try:
        flight = open_stream(server.url)
        sniffer = open_stream(server.url)
        end = time.monotonic() + 2
        while server.clients < 2 and time.monotonic() < end:
            time.sleep(0.005)
        sent = [det(i) for i in range(1, 11)]
        stream = b"".join(encode_message(m) for m in sent)
        for i in range(0, len(stream), 7):  # odd chunking on the wire
            server.write(stream[i:i + 7])
        a = read_until(flight, GateLinkDecoder(), 10)
        b = read_until(sniffer, GateLinkDecoder(), 10)
        assert [m.seq for m in a] == [m.seq for m in b] == list(range(1, 11))
        assert a[3] == sent[3]
        sniffer.close()
        time.sleep(0.05)
        server.write(encode_message(det(11)))
        server.write(encode_message(det(12)))
        assert [m.seq for m in read_until(flight, GateLinkDecoder(), 2)] == [11, 12]
        assert server.clients_dropped >= 1
    finally:
        server.close()
    # the peer going away is silence for the reader, never an exception
    time.sleep(0.05)
    assert flight.read() == b""
    flight.close()


def test_bad_urls_are_clear_errors():
    with pytest.raises(ValueError, match="/dev/no-such-uart"):
        open_stream("/dev/no-such-uart")
    with pytest.raises(ValueError, match="cannot open UART"):
        open_stream("socket://127.0.0.1:1")  # nothing listens on port 1


def _sitl_gap8_run(seconds: float, **overrides):
    hal = sitl_hal(world="two_gates", camera=True, **overrides)
    reader = GateLinkReader(hal.aideck_uart, hal.clock.now)
    arrivals: list[tuple[float, GateDetection, tuple, float]] = []
    with hal:
        takeoff(hal, 1.0, settle_s=0.2)
        reader.poll()  # what queued up during the take-off
        t_end = hal.clock.now() + seconds
        from gatenav.hal.types import HoverSetpoint

        while hal.clock.now() < t_end:
            hal.commander.send_hover(HoverSetpoint(0.0, 0.0, 0.0, 1.0, hal.clock.now()))
            for m in reader.poll():
                if isinstance(m, GateDetection):
                    arrivals.append((hal.clock.now(), m, hal.truth.read(), reader.latest_age_at_rx_s))
            hal.clock.sleep(0.002)  # poll at the physics rate to time arrivals to one tick
        report = hal.report()
    return arrivals, reader, report


def test_sitl_flight_side_gets_oracle_detections_with_the_expected_latency():
    arrivals, reader, report = _sitl_gap8_run(2.0, **{"sitl.gap8.oracle.noise_px": 0.0})
    gap8 = report["gap8"]
    assert gap8["frames_dropped_busy"] == 0
    assert len(arrivals) >= 55  # 30 Hz for 2 s
    cfg_latency = 0.02 + 0.030  # camera latency + inference (config defaults)
    frame_bytes = len(encode_message(arrivals[0][1]))
    wire = frame_bytes * 10 / 576000
    # the GAP8's clock is its own: the true capture time on the HAL clock is known here only because
    # this is the SITL (the flight side is never told the offset)
    boot = -GAP8_UPTIME_AT_START_S
    lat = np.array([t_rx - (m.capture_time_s + boot) for t_rx, m, _, _ in arrivals])
    assert np.all(lat >= cfg_latency + wire - 1e-6)
    # the wire time rounds up to the next 2 ms physics tick, and the reader sees the bytes after it
    assert np.all(lat <= cfg_latency + wire + 0.0041)
    assert np.ptp(lat) < 2e-6  # lockstep: the same latency every frame (to the wire's microseconds)
    # the GAP8 measured its own capture -> UART time: camera latency + inference, nothing queued
    assert all(abs(m.age_at_send_s - cfg_latency) < 2e-6 for _, m, _, _ in arrivals)
    # the flight side's age from capture, with the clock offset estimated from the messages alone:
    # short of the truth only by the fastest message's transport (a status message's wire time, at
    # most one physics tick of rounding), never by the 7 s between the clocks
    ages = np.array([a for *_, a in arrivals])
    assert np.all(ages <= lat + 1e-6) and np.all(ages >= lat - wire - 0.0041), (ages - lat).min()
    assert reader.clock_offset_s() == pytest.approx(boot, abs=0.005)
    seqs = [m.seq for _, m, _, _ in arrivals]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    # the drone hovers at the start of two_gates facing gate_a: all four corners, where the camera model puts them
    _, m, _, _ = arrivals[-1]
    assert all(m.visible) and m.confidence == 1.0 and m.model_id == 0
    assert reader.report()["bad_checksum"] == 0
    # corner order TL, BL, BR, TR: left corners left of right ones, top above bottom
    (tl, bl, br, tr) = m.corners_px
    assert tl[0] < tr[0] and bl[0] < br[0] and tl[1] < bl[1] and tr[1] < br[1]


def test_sitl_oracle_corners_match_the_projection_of_the_true_pose():
    arrivals, _, _ = _sitl_gap8_run(0.5, **{"sitl.gap8.oracle.noise_px": 0.0})
    from gatenav.config import CameraConfig
    from gatenav.sitl.camera import camera_intrinsics
    from gatenav.sitl.world import build_world, load_world
    import pybullet as p

    c = p.connect(p.DIRECT)
    try:
        gate = build_world(c, load_world("two_gates")).gate("gate_a")
    finally:
        p.disconnect(physicsClientId=c)
    cfg = CameraConfig()
    intr = camera_intrinsics(cfg)
    # a hovering drone barely moves in 53 ms: the truth at arrival is close to the truth at capture
    t_rx, m, truth, _ = arrivals[-1]
    quat = p.getQuaternionFromEuler(truth.attitude)
    cam_pos, R = camera_pose(cfg, truth.position, quat)
    uv, _ = project_points(intr, cam_pos, R, gate.corners_seen_from(cam_pos))
    err = np.abs(np.array(m.corners_px) - uv).max()
    assert err < 2.0, err


@pytest.mark.parametrize("transport", ["pty", "socket"])
def test_sitl_link_over_a_real_transport(transport):
    arrivals, reader, report = _sitl_gap8_run(1.0, **{"sitl.uart.transport": transport})
    assert report["uart"]["transport"] == transport and report["uart"]["url"]
    assert len(arrivals) >= 20, report
    assert reader.report()["bad_checksum"] == 0


def test_uart_record_replay_sniff_roundtrip(tmp_path):
    """record a live socket link, replay it into a listening endpoint, sniff it: same messages, same spacing."""
    server = TcpFanout("127.0.0.1", 0)
    cap = tmp_path / "cap.jsonl"
    rec_stats: dict = {}
    th = threading.Thread(target=lambda: rec_stats.update(record(server.url, cap, 576000, duration_s=0.8)))
    th.start()
    end = time.monotonic() + 2
    while server.clients < 1 and time.monotonic() < end:
        time.sleep(0.005)
    sent = [det(i, 0.05 * i) for i in range(1, 11)]
    for m in sent:
        server.write(encode_message(m))
        time.sleep(0.05)
    th.join()
    server.close()
    assert rec_stats["messages"] == 10 and rec_stats["bad_checksum"] == 0
    header, chunks = load_capture(cap)
    assert header["url"] == server.url and sum(len(d) for _, d in chunks) == rec_stats["bytes"]
    span = chunks[-1][0] - chunks[0][0]
    assert 0.35 < span < 0.7  # 9 gaps of 50 ms

    urls: list[str] = []
    out = io.StringIO()
    sn_stats: dict = {}

    def announce(msg: str) -> None:
        urls.append(msg.rsplit(" ", 1)[-1])

    rp = threading.Thread(target=lambda: replay(cap, "tcp-listen://127.0.0.1:0", 576000, speed=2.0, announce=announce,
                                                 wait_for_peer_s=5.0))
    rp.start()
    end = time.monotonic() + 2
    while not urls and time.monotonic() < end:
        time.sleep(0.005)
    t0 = time.monotonic()
    sn_stats = sniff(urls[0], 576000, out, raw=True, duration_s=3.0, count=10)
    elapsed = time.monotonic() - t0
    rp.join()
    lines = [ln for ln in out.getvalue().splitlines() if " det #" in ln]
    assert len(lines) == 10 and sn_stats["messages"] == 10
    assert "det #1 " in lines[0] and "det #10" in lines[-1]
    assert any(" B  ff " in ln for ln in out.getvalue().splitlines())  # --raw hex lines
    # replayed at 2x: ~0.23 s of spacing, not instantaneous (no upper bound: a busy machine is only slower)
    assert elapsed > 0.15


def test_capture_file_errors_name_the_line(tmp_path):
    f = tmp_path / "bad.jsonl"
    f.write_text('{"format": "gatenav-uart-capture", "version": 1}\n{"t": 0.1, "data": "zz"}\n')
    with pytest.raises(ValueError, match=r"bad.jsonl:2"):
        load_capture(f)
    f.write_text("hello\n")
    with pytest.raises(ValueError, match="not a gatenav-uart-capture"):
        load_capture(f)


def test_cli_uart_bad_url_is_a_usage_error(capsys):
    from gatenav.cli import main

    assert main(["uart", "sniff", "/dev/no-such-uart", "--duration", "0.1"]) == 2
    assert "no-such-uart" in capsys.readouterr().err


def test_flight_side_follows_a_rebooted_gap8():
    from gatenav.hal.aideck.bytepipe import pipe_pair

    a, b = pipe_pair()
    now = [0.0]
    reader = GateLinkReader(b, lambda: now[0])
    for i in range(1000, 1010):
        a.write(encode_message(det(i)))
    reader.poll()
    assert reader.latest.seq == 1009
    for i in range(0, 10):  # rebooted: counts from 0 again
        a.write(encode_message(det(i)))
    reader.poll()
    assert reader.latest.seq == 9  # followed after a few messages, not minutes
    assert reader.report()["peer_restarts"] == 1
