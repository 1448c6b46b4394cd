"""The main job end to end: ``gatenav fly`` with the default config, as the README runs it."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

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
        [sys.executable, "-m", "gatenav.cli", "fly", "--json", str(out), *args],
        capture_output=True,
        text=True,
        timeout=300,
    )
    return proc, (json.loads(out.read_text()) if out.exists() else None)


def test_gatenav_fly_default_config_lands_and_reports(tmp_path):
    proc, s = _fly(tmp_path)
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
    assert s["real_time_factor"] > 1.0
    cam = s["backend_report"]["camera"]
    assert cam["resolution"] == [160, 160]
    assert abs(cam["frames"] - 30.0 * s["sim_time_s"]) <= 2  # the camera rendered at 30 Hz throughout
    assert s["phases"][:3] == ["preflight", "takeoff", "hover"] and s["phases"][-1] == "landed"


@pytest.mark.parametrize(
    "args, code, text",
    [
        (["--set", "sitl.world=no_such_world"], 2, "world"),
        (["--set", "mission.takeoff_height_m=high"], 2, "mission.takeoff_height_m"),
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
        "--set", "sitl.sensors.camera.enabled=false",
        "--set", "sitl.start.position_m=[2.5,0.0]",
        "--set", "mission.script=[{name: ram, duration_s: 4.0, vx: 0.8}]",
    )
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert s["crashed"] is True and s["outcome"].startswith("aborted: crash")
