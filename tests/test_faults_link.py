"""Faults on the links: late detections, an old GAP8 binary, a rebooted GAP8, a dead UART peer, a silent CRTP link.

* the flight side ages detections from their capture (``gate_link.GateLinkReader``), on the GAP8's own
  clock, so a detection held up on the way is stale however recently its bytes arrived;
* ``gatenav uart sniff`` notices a peer that goes away (FIN, RST, garbage then close), keeps the first
  bytes after connecting, reconnects on request and prints its counters on SIGTERM;
* a hardware backend whose CRTP link goes silent does not report the landing it could not see.
"""

from __future__ import annotations

import signal
import socket
import struct
import subprocess
import sys
import threading
import time

import pytest

from gatenav.hal.aideck.bytepipe import pipe_pair
from gatenav.hal.aideck.gate_link import GateLinkReader
from gatenav.hal.aideck.gate_protocol import Gap8Status, GateDetection, encode_message
from gatenav.hal.aideck.serial_link import PtyPair, open_stream
from gatenav.mission.config import MissionConfig

STALE_S = MissionConfig().gates.detection_stale_s  # what the gate mission holds on (0.3 s)
GAP8_AHEAD_S = 123.456  # the GAP8's clock minus the flight side's: arbitrary, and never told to the reader
PIPELINE_S = 0.050  # capture -> first byte on the UART, as the GAP8 measures it (camera + inference)
WIRE_S = 0.002  # first byte out -> the reader sees the message
PERIOD_S = 1 / 30


def det(seq: int, capture_s: float, age_at_send_s: float | None = PIPELINE_S) -> GateDetection:
    return GateDetection(seq=seq, capture_time_s=capture_s,
                         corners_px=((40.0, 40.0), (40.0, 120.0), (120.0, 120.0), (120.0, 40.0)),
                         visible=(True, True, True, True), confidence=0.875, model_id=3, age_at_send_s=age_at_send_s)


class Link:
    """A GAP8 at one end of a byte stream, the flight side's reader at the other, on a settable clock.

    ``send(seq, t_rx, late_s)`` puts a detection on the wire that the reader sees at HAL time t_rx: its
    frame was captured PIPELINE_S + WIRE_S + late_s before that (late_s: held up on the link)."""

    def __init__(self, tx, rx, version: int = 2, ahead_s: float = GAP8_AHEAD_S, pump=None) -> None:
        self.tx, self.version, self.ahead_s = tx, version, ahead_s
        self.t = 0.0
        self.reader = GateLinkReader(rx, lambda: self.t)
        self.pump = pump  # for a real transport: wait until the bytes are through

    def _deliver(self, msg, t_rx: float) -> None:
        self.t = t_rx
        self.tx.write(encode_message(msg, self.version))
        got = self.reader.poll()
        end = time.monotonic() + 5.0  # a real transport: wait for the bytes (a bound on a hang only)
        while not got and self.pump and time.monotonic() < end:
            time.sleep(0.001)
            got = self.reader.poll()
        assert [m.seq for m in got] == [msg.seq], (got, msg)

    def send(self, seq: int, t_rx: float, late_s: float = 0.0, age_at_send_s: float | None = PIPELINE_S) -> None:
        capture = t_rx + self.ahead_s - WIRE_S - late_s - (PIPELINE_S if age_at_send_s is None else age_at_send_s)
        self._deliver(det(seq, capture, age_at_send_s if self.version == 2 else None), t_rx)

    def status(self, seq: int, t_rx: float) -> None:
        self._deliver(Gap8Status(seq, t_rx + self.ahead_s - WIRE_S, 3, 30.0, 30.0, 0, 0), t_rx)


def _pty_link(**kw):
    pty = PtyPair()
    rx = open_stream(pty.slave_path)  # the flight side's end through pyserial, as on a USB-UART adapter
    return pty, Link(pty.master, rx, pump=True, **kw)


# ---------------------------------------------------------------- ages from capture


@pytest.mark.parametrize("where", ["link", "gap8"])
def test_a_detection_delayed_one_second_is_stale(where):
    """Through a real pty: 30 detections at 30 Hz, then one whose frame is 1 s older than the others' were
    at arrival (held on the link, or held in the GAP8 with its age_at_send saying so). Its bytes are brand
    new; from arrival it would be 0 s old, from capture it is over a second: stale."""
    pty, link = _pty_link()
    try:
        for k in range(30):
            link.send(k, 1.0 + k * PERIOD_S)
        r = link.reader
        # the clocks are 123 s apart, the ages are the GAP8's 50 ms (the 2 ms on the wire is the unknowable part)
        assert r.latest.seq == 29 and r.age_s() == pytest.approx(PIPELINE_S, abs=1e-5)
        assert r.clock_offset_s() == pytest.approx(-GAP8_AHEAD_S + WIRE_S, abs=1e-5)
        t_late = 1.0 + 30 * PERIOD_S
        if where == "link":
            link.send(30, t_late, late_s=1.0)
        else:
            link.send(30, t_late, age_at_send_s=PIPELINE_S + 1.0)
        assert r.latest.seq == 30 and r.latest_rx_s == link.t  # it did just arrive
        assert r.age_s() == pytest.approx(1.0 + PIPELINE_S, abs=1e-5)
        assert r.age_s() > STALE_S
        link.send(31, t_late + PERIOD_S)  # the next one on time: fresh again
        assert r.age_s() == pytest.approx(PIPELINE_S, abs=1e-5)
        assert r.report()["max_age_at_rx_s"] == pytest.approx(1.0 + PIPELINE_S, abs=1e-5)
    finally:
        pty.close()


def test_a_link_that_starts_buffering_stays_late():
    """Every message from some point on 1 s late (a link that buffers): each is stale, not just the first."""
    a, b = pipe_pair()
    link = Link(a, b)
    for k in range(60):
        link.send(k, 1.0 + k * PERIOD_S)
    for k in range(60, 120):
        link.send(k, 1.0 + k * PERIOD_S, late_s=1.0)
        assert link.reader.age_s() > STALE_S


def test_version_1_detections_still_decode_and_are_aged_from_arrival():
    """An old GAP8 binary (protocol version 1: no age_at_send) and no heartbeat: the fastest detection of
    the window sets the clock offset, so an on-time detection is 0 s old on arrival (the GAP8's pipeline is
    not known), its age grows from there, and a detection 1 s late is still 1 s older than the others."""
    a, b = pipe_pair()
    link = Link(a, b, version=1)
    r = link.reader
    for k in range(30):
        link.send(k, 1.0 + k * PERIOD_S)
        assert r.latest.age_at_send_s is None
        assert r.latest_age_at_rx_s == pytest.approx(0.0, abs=1e-5)
    link.t += 0.1
    assert r.age_s() == pytest.approx(0.1, abs=1e-5)  # from arrival
    link.send(30, 2.5, late_s=1.0)
    assert r.age_s() == pytest.approx(1.0, abs=1e-5) and r.age_s() > STALE_S
    rep = r.report()
    assert rep["messages_v1"] == rep["messages_ok"] == 31 and rep["bad_payload"] == rep["unknown_version"] == 0


def test_version_1_with_its_heartbeat_is_aged_from_capture():
    """The old binary's status messages carry their send time: they set the offset, and the version-1
    detections' ages include the GAP8's pipeline again."""
    a, b = pipe_pair()
    link = Link(a, b, version=1)
    link.status(0, 0.9)
    for k in range(30):
        link.send(k, 1.0 + k * PERIOD_S)
        assert link.reader.latest_age_at_rx_s == pytest.approx(PIPELINE_S, abs=1e-5)


def test_mixed_old_and_new_messages_on_one_link():
    """A sniffed bench link with an old and a new binary's messages interleaved: all decode, both age right."""
    a, b = pipe_pair()
    link = Link(a, b)
    for k in range(40):
        link.version = 1 if k % 3 == 0 else 2
        link.send(k, 1.0 + k * PERIOD_S)
        assert link.reader.latest.seq == k
        # a version-2 message set the offset first: even version-1 ones are aged from capture
        assert link.reader.latest_age_at_rx_s == pytest.approx(PIPELINE_S if k else 0.0, abs=1e-5)
    assert link.reader.report()["messages_v1"] == 14


def test_clock_offset_estimate_survives_a_gap8_reboot():
    """The GAP8 reboots at t = 5 s: its clock starts again from 0 (the offset to the flight side jumps by
    its 128 s of uptime) and so do its sequence numbers. The reader takes the new sequence after the
    decoder's restart run and starts its offset window afresh: the new boot's detections are 50 ms old,
    not 128 s."""
    a, b = pipe_pair()
    link = Link(a, b)
    r = link.reader
    for k in range(100, 200):  # up for a while already: sequence numbers in the hundreds
        link.send(k, 1.0 + (k - 100) * PERIOD_S)
    old_offset = r.clock_offset_s()
    assert r.age_s() == pytest.approx(PIPELINE_S, abs=1e-5)
    t_boot = 5.0
    link.ahead_s = -t_boot  # GAP8 clock = HAL time - t_boot
    accepted = []
    for k in range(20):
        t = t_boot + 0.5 + k * PERIOD_S  # 0.5 s to boot, then 30 Hz again
        n = r.detections
        link.tx.write(encode_message(det(k, t + link.ahead_s - WIRE_S - PIPELINE_S)))
        link.t = t
        r.poll()
        if r.detections > n:
            accepted.append(k)
            assert r.latest_age_at_rx_s == pytest.approx(PIPELINE_S, abs=1e-5), k
    assert accepted == list(range(4, 20))  # the decoder's restart_after (5) drops the first four
    assert r.report()["peer_restarts"] == 1 and r.clock_resets == 1
    assert r.clock_offset_s() == pytest.approx(t_boot + WIRE_S, abs=1e-5)
    assert abs(r.clock_offset_s() - old_offset) > 100  # the window really had to start again
    assert r.age_s() < STALE_S


def test_a_wrapped_32_bit_gap8_clock_is_a_clock_restart_not_stale_detections():
    """A firmware that puts a wrapping 32-bit microsecond counter into the 64-bit field: its clock falls back
    by 4295 s with the sequence still counting. The reader starts its window again instead of calling every
    detection after the wrap 71 minutes old."""
    a, b = pipe_pair()
    link = Link(a, b, ahead_s=4294.0)
    for k in range(40):
        if k == 20:
            link.ahead_s -= 2**32 / 1e6
        link.send(k, 1.0 + k * PERIOD_S)
        assert link.reader.age_s() == pytest.approx(PIPELINE_S, abs=1e-5), k
    assert link.reader.clock_resets == 1 and link.reader.report()["peer_restarts"] == 0


def test_sitl_gap8_reboot_in_flight():
    """The simulated GAP8 rebooted in the air: its clock and sequence restart, the flight side follows
    within a few frames and its ages stay the true capture-to-arrival latency."""
    from sitl_helpers import hold, sitl_hal, takeoff

    hal = sitl_hal(world="two_gates", camera=True)
    reader = GateLinkReader(hal.aideck_uart, hal.clock.now)
    with hal:
        takeoff(hal, 1.0, settle_s=0.2)
        hold(hal, 0.5, every=lambda h: reader.poll())
        gap8 = hal.sim.gap8
        ages_before = reader.latest_age_at_rx_s
        gap8.reboot(hal.clock.now())
        seen: list[int] = []

        def watch(h):
            if reader.poll() and reader.latest.seq not in seen:
                seen.append(reader.latest.seq)

        hold(hal, 1.0, every=watch)
        assert gap8.reboots == 1 and reader.clock_resets == 1
        assert seen and seen[0] < 10 and seen[-1] > 20  # the new boot's numbers, followed
        assert reader.latest.capture_time_s < 1.5  # its new clock: ~1 s since the reboot
        assert reader.latest_age_at_rx_s == pytest.approx(ages_before, abs=0.0041)
        assert reader.age_s() < STALE_S


def test_pty_open_keeps_what_the_peer_sent_first():
    """pyserial's open() flushes the tty's input (reset_input_buffer): the frames a GAP8 sent just before
    the flight side opened its port would be lost. They are not."""
    with PtyPair() as pty:
        frames = b"".join(encode_message(det(k, 1.0 + k * PERIOD_S)) for k in range(30))
        pty.master.write(frames)
        time.sleep(0.05)
        s = open_stream(pty.slave_path)
        got = b""
        end = time.monotonic() + 3
        while len(got) < len(frames) and time.monotonic() < end:
            got += s.read(65536)
            time.sleep(0.002)
        s.close()
    assert got == frames


# ---------------------------------------------------------------- gatenav uart sniff and a dead peer

N_FRAMES = 30


def _frames(first_seq: int = 1) -> bytes:
    return b"".join(encode_message(det(first_seq + k, 10.0 + k * PERIOD_S)) for k in range(N_FRAMES))


class Peer:
    """A TCP server playing the GAP8 end: on each connection, N_FRAMES frames at once, then ``end``."""

    def __init__(self, ends: list[str], hold_s: float = 0.0) -> None:
        self.srv = socket.socket()
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(2)
        self.url = "socket://127.0.0.1:%d" % self.srv.getsockname()[1]
        self.ends, self.hold_s = ends, hold_s
        self.th = threading.Thread(target=self._serve, daemon=True)
        self.th.start()

    def _serve(self) -> None:
        for i, end in enumerate(self.ends):
            c, _ = self.srv.accept()
            c.sendall(_frames(1))  # a restarted GAP8 numbers from 1 again
            if end == "garbage":
                c.sendall(bytes(range(256)) * 3 + b"\xff\x3f\x61")  # noise, and a frame cut short
            elif end == "hold":
                time.sleep(self.hold_s)
            if end == "rst":
                c.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            time.sleep(0.05)
            c.close()  # FIN, or RST with SO_LINGER 0
        self.srv.close()


def _sniff(*args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess:
    """``gatenav uart sniff`` in its own process; a hang fails the test at timeout_s (a bound, not a speed)."""
    return subprocess.run([sys.executable, "-m", "gatenav.cli", "uart", "sniff", *args], capture_output=True,
                          text=True, timeout=timeout_s)


def _dets(stdout: str) -> list[str]:
    return [ln for ln in stdout.splitlines() if " det #" in ln]


@pytest.mark.parametrize("count", [None, 100])
@pytest.mark.parametrize("end,why", [("fin", "closed by the peer (FIN)"), ("rst", "reset by the peer (RST)"),
                                     ("garbage", "closed by the peer (FIN)")])
def test_sniff_reports_a_dead_peer_and_exits(end, why, count):
    peer = Peer([end])
    p = _sniff(peer.url, *(["--count", str(count)] if count else []))
    dets = _dets(p.stdout)
    assert len(dets) == N_FRAMES, p.stdout  # none lost at connect, none lost to the close
    assert "det #1 " in dets[0] and f"det #{N_FRAMES} " in dets[-1]
    assert p.returncode == 1, (p.returncode, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 2 and lines[0].startswith("counters: messages=30 "), p.stderr
    assert why in lines[1] and peer.url in lines[1] and "after 30 messages" in lines[1], lines[1]
    assert "Traceback" not in p.stderr
    if end == "garbage":
        assert " bytes_skipped=0 " not in lines[0]


def test_sniff_reconnects_to_a_peer_that_comes_back():
    peer = Peer(["fin", "fin"])
    p = _sniff(peer.url, "--reconnect", "--count", str(2 * N_FRAMES))
    dets = _dets(p.stdout)
    assert p.returncode == 0, p.stderr
    assert len(dets) == 2 * N_FRAMES  # the second connection's frames (numbered from 1 again) all taken
    assert "det #1 " in dets[N_FRAMES] and "closed by the peer (FIN); reconnecting" in p.stderr
    assert "reconnected" in p.stderr and "disconnects=1 " in p.stderr


def test_sniff_on_sigterm_prints_the_counters():
    peer = Peer(["hold"], hold_s=30.0)
    proc = subprocess.Popen([sys.executable, "-m", "gatenav.cli", "uart", "sniff", peer.url],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    th = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True)
    th.start()
    try:
        end = time.monotonic() + 30  # a bound on a hang, not a speed
        while len(_dets("".join(lines))) < N_FRAMES and time.monotonic() < end:
            time.sleep(0.02)
        assert len(_dets("".join(lines))) == N_FRAMES, lines
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert err.strip().splitlines()[-1].startswith(f"counters: messages={N_FRAMES} "), err
    assert "Traceback" not in err


# ---------------------------------------------------------------- the CRTP link goes silent


def _scripted_flight_over_a_link_that_goes_silent(config_name: str, link: str, silent_at_s: float, flight_side,
                                                  after: str = "start"):
    """The scripted mission flown by a hardware backend against ``serve``, whose ``link`` server goes silent
    at ``silent_at_s`` (with ``after="takeoff"``: that long after the vehicle rose, whenever the client got it
    there); ``flight_side(ready)`` gives the backend's overrides from serve's ready line."""
    from gatenav.config import REPO_ROOT, load_config
    from gatenav.mission.runner import run_mission
    from gatenav.sitl.serve import ServeProcess

    config = REPO_ROOT / "configs" / config_name
    served = {f"sitl.{link}.port": 0, "sitl.uart.port": 0, "sitl.sensors.camera.enabled": False}
    if after == "start":
        served[f"sitl.{link}.silence_after_s"] = silent_at_s
    else:
        served["sitl.faults.inject"] = [{"at_s": silent_at_s, "kind": "link_stop", "link": link, "after": after}]
    with ServeProcess(config, served) as sitl:
        s = run_mission(load_config(config, {**flight_side(sitl.ready), "mission.kind": "scripted"}), out=None)
        sitl.stop()
    return s


def test_silent_crtp_link_is_reported_as_link_lost_not_landed():
    """The SITL's CRTP server stops answering 2 s after the vehicle rose, mid-flight. The flight side lands
    blind (the estimate is invalid) and its landing ends on the timeout: the outcome says the link was lost,
    with the height and time last heard, and the flight does not count as landed."""
    s = _scripted_flight_over_a_link_that_goes_silent("crazyflie_sitl.yaml", "crtp", 2.0,
                                                     lambda ready: {"crazyflie.uri": ready["crtp"],
                                                                    "crazyflie.aideck_uart_url": None},
                                                     after="takeoff")
    out = s["outcome"]
    assert out.startswith("link lost: landing not seen"), (out, s["phases"])
    br = s["backend_report"]
    assert br["link_losses"] >= 1 and br["last_heard_s"] is not None
    z = float(out.split(" z ")[1].split(" m")[0])
    assert z > 0.2 and z == pytest.approx(br["last_z_m"], abs=0.01)  # it was last heard in the air
    heard = float(out.split("last heard at ")[1].split(" s")[0])
    assert heard == pytest.approx(br["last_heard_s"], abs=0.01)
    assert s["sim_time_s"] - heard > 5.0  # the landing flown after it was not seen


@pytest.mark.parametrize("valid,heard_ago_s,landed", [(True, 0.0, True), (False, 0.01, True), (False, 3.0, False)])
def test_a_landing_ends_as_link_lost_only_when_the_estimate_went_stale(valid, heard_ago_s, landed):
    """The landing's end (phases.py): a valid estimate, or an invalid but current one (the SITL's estimator
    saying it is lost), lands as before; an estimate last measured seconds ago is a link that went silent."""
    from gatenav.hal.types import StateEstimate
    from gatenav.mission.phases import PhaseMachine

    class Lander(PhaseMachine):
        def step(self, t, est, dt):
            return self._landing(t, est, dt)

    m = Lander(MissionConfig())
    m._z_sp, m.phase = 0.8, m.phase.__class__("land", 10.0)
    t = 10.0
    while not m.done and t < 40.0:
        t += 0.01
        z = 0.8  # frozen: a stale estimate never comes down, so the landing ends on its timeout
        m.step(t, StateEstimate(t - heard_ago_s, (0.0, 0.0, z), (0.0,) * 3, (0.0,) * 3, z, valid), 0.01)
    assert m.done
    if landed:
        assert m.outcome == "landed"
    else:
        assert m.outcome == f"link lost: landing not seen (last heard at {t - heard_ago_s:.2f} s, z 0.80 m)"


def test_silent_mavlink_link_is_reported_as_link_lost_not_landed():
    """The same on the MAVLink side: the SITL's endpoint goes silent 2 s after the vehicle rose (counted from
    the take-off, not the SITL's start: on a busy machine pymavlink's connect and arming can eat most of a
    6 s budget, and then the link went silent at 7 cm); the backend's estimate keeps the time it was last
    measured, so the blind landing ends as link lost, not as landed."""
    s = _scripted_flight_over_a_link_that_goes_silent("mavlink_sitl.yaml", "mavlink", 2.0,
                                                     lambda ready: {"mavlink.connection": ready["mavlink"],
                                                                    "mavlink.aideck_uart_url": None},
                                                     after="takeoff")
    out = s["outcome"]
    assert out.startswith("link lost: landing not seen"), (out, s["phases"])
    assert s["backend_report"]["link_losses"] >= 1
    z = float(out.split(" z ")[1].split(" m")[0])
    assert z > 0.2  # it was last heard in the air
    heard = float(out.split("last heard at ")[1].split(" s")[0])
    assert heard > 2.0 and s["sim_time_s"] - heard > 5.0


def test_a_fault_after_connect_counts_from_the_first_datagram_a_client_sent():
    """``after: connect``: at_s counts from the first datagram the link server heard (the client's own clock
    of "connected"), and a vehicle nobody talks to never gets the fault."""
    from gatenav.config import REPO_ROOT, load_config
    from gatenav.sitl.session import SitlSession

    fault = [{"at_s": 0.5, "kind": "link_stop", "link": "crtp", "after": "connect"}]
    session = SitlSession(load_config(REPO_ROOT / "configs" / "crazyflie_sitl.yaml",
                                      {"sitl.crtp.port": 0, "sitl.uart.port": 0, "sitl.sensors.camera.enabled": False,
                                       "sitl.realtime": False, "sitl.faults.inject": fault}))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sim = session.sim
        crtp = next(srv for srv in sim.link_servers if srv.name == "crtp")
        host, port = crtp.uri.removeprefix("udp://").split(":")
        sim.run_until(1.0)
        assert crtp.first_heard_t is None and not crtp.silenced  # nobody yet: no fault, whatever the time
        sock.sendto(bytes([0xFF]), (host, int(port)))  # a CRTP null packet (port 15, channel 3)
        for _ in range(200):
            sim.run_until(sim.t + 0.01)
            if crtp.first_heard_t is not None:
                break
        t_heard = crtp.first_heard_t
        assert t_heard is not None and t_heard >= 1.0
        sim.run_until(t_heard + 0.4)
        assert not crtp.silenced
        sim.run_until(t_heard + 0.6)
        assert crtp.silenced
        starts = [e["t"] for e in sim.faults.report()["log"] if e["event"] == "starts"]
        assert starts == pytest.approx([t_heard + 0.5], abs=0.003)
    finally:
        sock.close()
        session.close()
