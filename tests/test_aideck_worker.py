"""The simulated AI-deck in a worker process (``sitl.sensors.camera.aideck_worker``): the same frames,
the same network outputs, the same UART bytes and the same flight as in-process (``render_workers: 0``),
and a dead, stalled or misconfigured worker is a clear error, never a hang."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gatenav.config import CameraConfig, ConfigError, load_config
from gatenav.hal.aideck.bytepipe import pipe_pair
from gatenav.perception.registry import build_detector
from gatenav.sitl.camera import CameraPipeline, HimaxCamera
from gatenav.sitl.camera.aideck import AideckWorker
from gatenav.sitl.simulator import Simulation
from gatenav.sitl.world import load_world

ROOT = Path(__file__).resolve().parents[1]
NETWORK = ("cnn", None, "int8", "onnxruntime")
GL = {"sitl.sensors.camera.renderer": "gl", "sitl.sensors.camera.render_workers": 0}


def _frames(aideck: bool, n_ticks: int = 300, main_network_every: int = 2):
    """A made-up 0.6 s path past two_gates' first gate, blurred: each new frame and the worker's estimate."""
    cfg = CameraConfig(renderer="gl", render_workers=0, aideck_worker=aideck, motion_blur=True,
                       main_network_every=main_network_every)
    pipe = CameraPipeline(cfg, np.random.default_rng(np.random.SeedSequence(5)), load_world("two_gates"),
                          renderer="gl", network=NETWORK)
    out = []
    try:
        for k in range(n_ticks):
            t = k * 0.002
            pipe.on_tick(t, (0.3 + t, 0.05 * np.sin(4 * t), 1.0), (0.0, 0.0, np.sin(t / 2), np.cos(t / 2)),
                         (1.0, 0.2, 0.0), (0.0, 0.3, 1.5))
            f = pipe.latest()
            if f is not None and (not out or out[-1][0].seq != f.seq):
                out.append((f, pipe.estimate(f) if aideck else None))
        return out, pipe.report()
    finally:
        pipe.close()


@pytest.mark.parametrize("main_network_every", [2, 0])
def test_the_workers_frames_and_estimates_are_the_in_process_ones(main_network_every):
    here, _ = _frames(False)
    there, report = _frames(True, main_network_every=main_network_every)
    assert len(here) == len(there) == 18
    net = build_detector(*NETWORK, threads=1)
    for (a, _), (b, est) in zip(here, there):
        assert (a.seq, a.timestamp, a.capture_pose) == (b.seq, b.timestamp, b.capture_pose)
        np.testing.assert_array_equal(a.image, b.image)  # the noise is the in-process stream's
        ref = net.detect(a)
        np.testing.assert_array_equal(est.corners_px, ref.corners_px)
        np.testing.assert_array_equal(est.visible, ref.visible)
        assert est.confidence == ref.confidence
    assert any(e.n_visible for _, e in there) and np.mean([f.image.std() for f, _ in there]) > 5
    assert report["aideck_worker"] is True and report["bands"] == [[0, 160]]
    assert set(report["worker_ms_per_frame"]) == {"render", "postprocess", "network"}
    # main_network_every 2: the odd frames' networks ran here, the even ones' in the worker
    split = report["network_split"]
    want = (2, 9, 9) if main_network_every == 2 else (0, 18, 0)
    assert (split["main_network_every"], split["in_worker"], split["here"]) == want


def _ground_run(aideck: bool, seconds: float = 2.0, main_network_every: int = 0):
    """The moving_gates world with the drone on the floor: every UART byte and every frame."""
    cfg = load_config(None, {**GL, "sitl.world": "moving_gates", "sitl.gap8.detector": "cnn",
                             "sitl.sensors.camera.aideck_worker": aideck,
                             "sitl.sensors.camera.main_network_every": main_network_every})
    flight_side, gap8_side = pipe_pair()
    sim = Simulation(cfg, gap8_uart=gap8_side)
    wire, images = [], []
    sim.gap8.on_bytes(wire.append)
    try:
        while sim.t < seconds:
            sim.step()
            f = sim.latest_frame()
            if f is not None and (not images or images[-1][0] != f.seq):
                images.append((f.seq, f.image))
        assert sim.world_motion  # the gates moved while the frames were drawn
        return b"".join(wire), images, sim.gap8.report()
    finally:
        sim.close()


@pytest.mark.parametrize("main_network_every", [0, 2])
def test_the_gap8_sends_the_same_bytes_with_the_worker(main_network_every):
    wire_a, img_a, rep_a = _ground_run(False)
    wire_b, img_b, rep_b = _ground_run(True, main_network_every=main_network_every)
    assert len(img_a) == len(img_b) >= 59
    for (sa, a), (sb, b) in zip(img_a, img_b):
        assert sa == sb
        np.testing.assert_array_equal(a, b)
    assert rep_a["inferences"] >= 55 and len(wire_a) > 3000
    assert wire_a == wire_b
    for rep in (rep_a, rep_b):
        rep.pop("host_inference_ms_per_frame")  # wall time
    assert rep_a == rep_b


def _fly(d: Path, *sets: str):
    out = d / "summary.json"
    args = [a for s in sets for a in ("--set", s)]
    proc = subprocess.run([sys.executable, "-m", "gatenav.cli", "fly", "--quiet", "--duration", "8", "--seed", "3",
                           "--json", str(out), "--out", str(d / "run"), *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return (d / "run" / "flightlog.csv").read_bytes(), json.loads(out.read_text())


def test_a_cnn_flight_is_byte_identical_with_the_worker(tmp_path):
    gl = [f"{k}={v}" for k, v in GL.items()]
    log_a, s_a = _fly(tmp_path / "here", *gl, "sitl.sensors.camera.aideck_worker=false")
    log_b, s_b = _fly(tmp_path / "worker", *gl, "sitl.sensors.camera.aideck_worker=true")
    assert s_a["backend_report"]["camera"]["aideck_worker"] is False
    assert s_b["backend_report"]["camera"]["aideck_worker"] is True
    assert len(log_a) > 1000 and s_a["gates_passed"] >= 1
    assert log_a == log_b
    g_a, g_b = s_a["backend_report"]["gap8"], s_b["backend_report"]["gap8"]
    for g in (g_a, g_b):
        g.pop("host_inference_ms_per_frame")  # wall time
    assert g_a == g_b and g_a["detections_with_gate"] > 0
    cam = s_b["backend_report"]["camera"]
    assert cam["aideck_worker"] is True and cam["frames"] == s_a["backend_report"]["camera"]["frames"]


def test_a_dead_or_stalled_worker_is_an_error_not_a_hang():
    spec = load_world("empty_room")
    pipe = CameraPipeline(CameraConfig(renderer="gl", aideck_worker=True), np.random.default_rng(0), spec,
                          renderer="gl", network=NETWORK)
    pose = ((0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    try:
        pipe.network_detector()  # started
        worker = pipe._aideck
        os.kill(worker.pid, signal.SIGSTOP)  # alive but stuck
        try:
            worker.timeout_s = 0.5
            pipe.on_tick(0.0, *pose)
            pipe.on_tick(0.02, *pose)  # delivered; its pixels are collected when read (pipeline.DeferredFrame)
            with pytest.raises(RuntimeError, match=r"AI-deck worker: no frame 0 within 0.5 s"):
                pipe.latest().image
        finally:
            os.kill(worker.pid, signal.SIGCONT)
        os.kill(worker.pid, signal.SIGKILL)
        worker._proc.join(5)
        t0 = time.monotonic()
        with pytest.raises(RuntimeError, match=r"AI-deck worker \(pid \d+\) died"):
            pipe.on_tick(0.034, *pose)  # the next capture (broken pipe), or its delivery
            pipe.on_tick(0.054, *pose)
        assert time.monotonic() - t0 < 5
    finally:
        pipe.close()
    assert not worker.alive


def test_a_network_the_worker_cannot_build_is_a_config_error():
    cam = HimaxCamera(CameraConfig(), np.random.default_rng(0), load_world("empty_room"))
    with AideckWorker(cam, ("cnn", "/nonexistent/frontnet_int8.onnx", "int8", "onnxruntime")) as worker:
        with pytest.raises(ConfigError, match=r"detector error: no weights at /nonexistent/frontnet_int8.onnx"):
            worker.wait_ready(timeout=30)


def test_auto_runs_the_aideck_worker_only_where_two_cores_are_usable(monkeypatch):
    """The default, "auto", is on with two or more usable cores and off on one (where the worker would only
    take turns with the loop); true and false are obeyed whatever the cores; the config refuses other words."""
    from gatenav.sitl.sensors.config import aideck_worker_on

    assert CameraConfig().aideck_worker == "auto"
    for cores, want in (({0}, False), ({0, 1}, True), ({3, 5, 7}, True)):
        monkeypatch.setattr(os, "sched_getaffinity", lambda pid, c=cores: set(c))
        assert aideck_worker_on(CameraConfig()) is want, cores
        assert aideck_worker_on(CameraConfig(aideck_worker=True)) is True
        assert aideck_worker_on(CameraConfig(aideck_worker=False)) is False
    # macOS and Windows have no sched_getaffinity: the machine's core count decides
    monkeypatch.delattr(os, "sched_getaffinity")
    for count, want in ((1, False), (None, False), (8, True)):
        monkeypatch.setattr(os, "cpu_count", lambda n=count: n)
        assert aideck_worker_on(CameraConfig()) is want, count
    with pytest.raises(ConfigError, match="sitl.sensors.camera.aideck_worker"):
        load_config(None, {"sitl.sensors.camera.aideck_worker": "sometimes"})
