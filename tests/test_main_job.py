"""The main job end to end: ``gatenav fly`` with the default config, as the README runs it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

REQUIRED = (
    "sim_time_s",
    "wall_time_s",
    "real_time_factor",
    "crashed",
    "distance_m",
    "peak_speed_mps",
    "estimator_rms_error_m",
    "hover_height_rms_error_m",
)


def _fly(tmp_path, *args):
    out = tmp_path / "summary.json"
    proc = subprocess.run(
        [sys.executable, "-m", "gatenav.cli", "fly", "--json", str(out), "--out", str(tmp_path / "run"), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    return proc, (json.loads(out.read_text()) if out.exists() else None)


def test_gatenav_fly_default_config_flies_gates_and_reports(tmp_path):
    """The README's main job, shortened to 25 s of mission: the shipped int8 CNN on rendered frames."""
    proc, s = _fly(tmp_path, "--set", "mission.gates.duration_s=25")
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "phase: navigate" in proc.stdout and "summary:" in proc.stdout and "gates 1" in proc.stdout
    for key in REQUIRED + ("gates_passed", "collisions", "mission_success", "time_per_gate_s", "detector"):
        assert key in s, key
    assert s["outcome"] == "landed" and s["crashed"] is False and s["collisions"] == 0
    assert s["gates_passed"] >= 2 and s["mission_success"] is True and s["detector"] == "frontnet-int8"
    assert s["hover_height_rms_error_m"] < 0.05 and s["estimator_rms_error_m"] < 0.08
    cam = s["backend_report"]["camera"]
    assert cam["rendered"] is True and cam["resolution"] == [160, 160]
    assert abs(cam["frames"] - 30.0 * s["sim_time_s"]) <= 2
    gap8 = s["backend_report"]["gap8"]
    assert gap8["detections_sent"] >= 0.95 * cam["frames"] - 5  # the GAP8 keeps up with the camera
    # scored against the true corners by the simulator: the network sees the gate it flies through
    assert gap8["in_flight_scored_frames"] > 0.5 * cam["frames"]
    assert gap8["in_flight_median_frame_rmse_px"] < 4.0
    run = tmp_path / "run"
    for name in ("summary.json", "flightlog.csv", "trajectory.png", "onboard.gif", "config.json"):
        assert (run / name).stat().st_size > 100, name
    assert (run / "onboard.gif").stat().st_size < 6_000_000
    header = (run / "flightlog.csv").read_text().splitlines()[0]
    assert "ibvs_error_px" in header and "det_visible" in header


def test_gatenav_fly_scripted_flight_lands_and_reports(tmp_path):
    proc, s = _fly(tmp_path, "-c", "configs/scripted.yaml")
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "phase: takeoff" in proc.stdout and "summary:" in proc.stdout  # progress while it runs
    for key in REQUIRED:
        assert key in s, key
    assert s["outcome"] == "landed" and s["crashed"] is False
    # the script: takeoff 1 m, forward 2 m, sideways 1 m, up 0.3 m, land 1.3 m
    assert 5.0 < s["distance_m"] < 6.5
    assert 0.45 < s["peak_speed_mps"] < 0.8
    assert s["hover_height_rms_error_m"] < 0.03
    assert s["estimator_rms_error_m"] < 0.05
    # the real-time factor is reported (REQUIRED) but never asserted: it measures the machine, not
    # gatenav (benchmarks/bench_mission.py tracks it)
    cam = s["backend_report"]["camera"]
    assert cam["resolution"] == [160, 160]
    assert abs(cam["frames"] - 30.0 * s["sim_time_s"]) <= 2  # the camera rendered at 30 Hz throughout
    assert s["phases"][:3] == ["preflight", "takeoff", "hover"] and s["phases"][-1] == "landed"
    assert s["gates_passed"] == 1  # the script's forward leg goes through gate_a


@pytest.mark.parametrize(
    "args, code, text",
    [
        (["--set", "sitl.world=no_such_world"], 2, "world"),
        (["--set", "mission.takeoff_height_m=high"], 2, "mission.takeoff_height_m"),
        (["--set", "mission.kind=nope"], 2, "mission.kind: unknown mission kind 'nope' (allowed: scripted, gates)"),
        (["--detector", "yolo"], 2, "sitl.gap8.detector: unknown detector 'yolo' (allowed: oracle, frontnet, cnn"),
        (["--set", "sitl.start.position_m=[-0.5,2.0]"], 2, "sitl.start.position_m [-0.5, 2.0] is on object 'cabinet'"),
    ],
)
def test_gatenav_fly_bad_config_is_a_usage_error(tmp_path, args, code, text):
    proc, s = _fly(tmp_path, *args)
    assert proc.returncode == code
    assert text in proc.stderr and "Traceback" not in proc.stderr
    assert s is None


def test_gatenav_fly_into_a_wall_exits_1(tmp_path):
    # 4 s forward at 0.8 m/s from x = 2.5 m, 1.5 m from the +x wall of two_gates
    proc, s = _fly(
        tmp_path,
        "--quiet",
        "-c", "configs/scripted.yaml",
        "--set", "sitl.sensors.camera.enabled=false",
        "--set", "sitl.start.position_m=[2.5,0.0]",
        "--set", "mission.script=[{name: ram, duration_s: 4.0, vx: 0.8}]",
    )
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert s["crashed"] is True and s["outcome"].startswith("aborted: crash")


@pytest.mark.parametrize("aideck_worker", [False, True], ids=["in_process", "aideck_worker"])
def test_the_same_seed_flies_the_same_flight_in_another_process(tmp_path, aideck_worker):
    """Same config and seed, two processes (the CNN included, and with the AI-deck worker drawing the
    frames and running the CNN): byte-identical flight logs; another seed flies differently (the seed
    reaches the sensors; once is enough, in process). The flights run side by side: lockstep flights do
    not depend on the wall clock, so sharing the cores must not change a byte."""
    seeds = (3, 3, 4) if not aideck_worker else (3, 3)
    procs = []
    for k, seed in enumerate(seeds):
        d = tmp_path / str(k)
        args = ["--quiet", "--duration", "6", "--seed", str(seed),
                "--set", f"sitl.sensors.camera.aideck_worker={str(aideck_worker).lower()}"]
        procs.append((d, subprocess.Popen(
            [sys.executable, "-m", "gatenav.cli", "fly", "--json", str(d / "summary.json"), "--out", str(d / "run"),
             *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)))
    logs = []
    for d, proc in procs:
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, out[-2000:] + err[-2000:]
        logs.append((d / "run" / "flightlog.csv").read_bytes())
    assert len(logs[0]) > 1000
    assert logs[0] == logs[1]
    if len(logs) > 2:
        assert logs[0] != logs[2]
