"""benchmarks/bench_speed.py's logic that is not a timing: its options, the machine line, the peer's skip line."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_speed.py"
_spec = importlib.util.spec_from_file_location("bench_speed", _PATH)
bench_speed = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_speed)


def test_options_default_short_and_refuse_what_cannot_run(capsys):
    args = bench_speed.parse_args([])
    assert args.seconds == 20.0 and args.only == ["gatenav", "gym", "render", "dataset"]
    assert args.core == min(os.sched_getaffinity(0))
    assert bench_speed.parse_args(["--seconds", "120", "--only", "render"]).only == ["render"]
    for bad in (["--seconds", "0"], ["--frames", "0"], ["--only", "everything"], ["--core", "100000"]):
        with pytest.raises(SystemExit) as e:
            bench_speed.parse_args(bad)
        assert e.value.code == 2
    assert "--core 100000: this process may run on cores" in capsys.readouterr().err


def test_the_cpu_model_is_read_from_cpuinfo():
    x86 = "processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel\t\t: 1\nmodel name\t: AMD EPYC 7B13\n"
    assert bench_speed.cpu_model(x86) == "AMD EPYC 7B13"  # "model name", not the bare "model" number
    assert bench_speed.cpu_model("processor\t: 0\nBogoMIPS\t: 50.00\n\nModel\t\t: Raspberry Pi 4 Model B\n") \
        == "Raspberry Pi 4 Model B"
    assert bench_speed.cpu_model() != ""


def test_the_peer_is_one_line_when_not_given_and_runs_when_given(tmp_path):
    for env in ({}, {"GYM_PYBULLET_DRONES": ""}, {"GYM_PYBULLET_DRONES": str(tmp_path)}):
        line = bench_speed.gym_skip_line(env)
        assert line.startswith("gym-pybullet-drones: skipped (GYM_PYBULLET_DRONES") and "\n" not in line
    (tmp_path / "gym_pybullet_drones").mkdir()
    assert bench_speed.gym_skip_line({"GYM_PYBULLET_DRONES": str(tmp_path)}) is None
