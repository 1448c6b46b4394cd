"""A mission's start-up: what it imports and what it leaves running when it fails half way.

An experiment grid starts a fresh process per flight (and an AI-deck worker beside it), so every second
of start-up is paid per flight. The kalman filter holds its own arrays (no filterpy, which imports
scipy.stats), ONNX detectors read their metadata through onnxruntime (no onnx package, whose ml_dtypes
import is ~1.2 s), and the camera's worker starts before the rest of the simulation is built.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import subprocess
import sys

import pytest

from gatenav.config import load_config
from gatenav.hal.aideck.bytepipe import pipe_pair

_PROBE = """
import json, sys
from gatenav.config import load_config
from gatenav.hal.aideck.bytepipe import pipe_pair
from gatenav.perception.registry import build_detector
from gatenav.sitl.simulator import Simulation

if __name__ == "__main__":
    cfg = load_config(None, {"sitl.gap8.detector": "oracle", "sitl.sensors.camera.render": False})
    sim = Simulation(cfg, gap8_uart=pipe_pair()[1])
    sim.run_until(0.2)
    det = build_detector("frontnet", None, "int8", "onnxruntime", threads=1)
    print(json.dumps({"modules": sorted(sys.modules), "detector": [det.name, det.model_id,
                      det.present_threshold, det.visible_threshold, det.kind]}))
    sim.close()
"""


def test_a_kalman_flight_and_an_onnx_detector_import_neither_filterpy_nor_onnx():
    out = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    heavy = [m for m in got["modules"] if m.split(".")[0] in ("filterpy", "onnx", "ml_dtypes", "torch")
             or m.startswith("scipy.stats")]
    assert heavy == []
    # the metadata onnxruntime read is the file's (the onnx package's reading of it, here in the test)
    import onnx

    from gatenav.perception.model_files import WEIGHTS_DIR, read_metadata

    meta = read_metadata(onnx.load(str(WEIGHTS_DIR / "frontnet_int8.onnx")))
    assert got["detector"] == [f"{meta['model']}-int8", int(meta["model_id"]), float(meta["present_threshold"]),
                               float(meta["visible_threshold"]), meta["kind"]]


def test_the_mahony_filter_still_runs_on_filterpy():
    from filterpy.kalman import ExtendedKalmanFilter

    from gatenav.sitl.simulator import Simulation

    cfg = load_config(None, {"sitl.estimator.attitude": "mahony", "sitl.sensors.camera.enabled": False})
    sim = Simulation(cfg)
    try:
        assert isinstance(sim.estimator._ekf, ExtendedKalmanFilter)
        sim.run_until(0.5)
        assert sim.estimator.estimate().position[2] == pytest.approx(sim._state[0][2], abs=0.05)
    finally:
        sim.close()


def test_a_simulation_that_fails_after_its_camera_started_leaves_no_worker_running(monkeypatch):
    import gatenav.sitl.simulator as simulator

    def broken(*args, **kwargs):
        raise RuntimeError("the vehicle could not be built")

    import gatenav.sitl.camera as camera

    started = []

    class Recorded(camera.CameraPipeline):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            started.append(self._aideck)

    monkeypatch.setattr(simulator, "Vehicle", broken)
    monkeypatch.setattr(camera, "CameraPipeline", Recorded)
    cfg = load_config(None, {"sitl.sensors.camera.renderer": "gl", "sitl.sensors.camera.aideck_worker": True,
                             "sitl.sensors.camera.render_workers": 0, "sitl.gap8.detector": "cnn"})
    before = {p.pid for p in mp.active_children()}
    with pytest.raises(RuntimeError, match="the vehicle could not be built"):
        simulator.Simulation(cfg, gap8_uart=pipe_pair()[1])
    assert len(started) == 1 and started[0] is not None  # the worker had started
    assert not started[0].alive
    assert [p for p in mp.active_children() if p.pid not in before] == []


def test_the_physics_client_has_no_visual_meshes_unless_the_gui_draws_it():
    """Only the GUI draws the simulation's own client (the renderers build their own scenes), so it is built
    with collision shapes only: PyBullet then shows each collision shape itself, never a textured mesh, while
    a client built for drawing has meshes (the room's textured faces)."""
    import pybullet as p

    from gatenav.sitl.simulator import Simulation
    from gatenav.sitl.world import build_world

    sim = Simulation(load_config(None, {"sitl.gap8.detector": "oracle", "sitl.sensors.camera.render": False}))
    try:
        c = sim.client
        shapes = {d[2] for b in sim.world.body_names for d in p.getVisualShapeData(b, physicsClientId=c)}
        assert shapes and p.GEOM_MESH not in shapes
        drawn = p.connect(p.DIRECT)
        try:
            built = build_world(drawn, sim.world_spec)
            assert built.body_names == sim.world.body_names
            assert p.GEOM_MESH in {d[2] for b in built.body_names for d in p.getVisualShapeData(b, physicsClientId=drawn)}
        finally:
            p.disconnect(physicsClientId=drawn)
    finally:
        sim.close()
