"""`gatenav experiment`: a grid of real SITL flights (oracle, no pixels, 8 s), resumed, in a process pool,
tabulated with bootstrap intervals; bad files and failing flights."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from gatenav.cli import main
from gatenav.experiment import builtin_names, expand, load_experiment, run_experiment
from gatenav.mission.runner.experiment import bootstrap_ci, read_results, run_flights
from gatenav.mission.runner.experiment.report import compress_log, draw_cell, plot_cells, read_log

# what differs between two flights of one config: the wall clock, and where the folder is
_WALL = {"wall_time_s", "setup_time_s", "real_time_factor", "run_dir"}

TINY = """
name: tiny
config: configs/sitl.yaml
fixed: {sitl.gap8.detector: oracle, sitl.sensors.camera.render: false, mission.gates.duration_s: 8}
axes:
  world: WORLDS
  seeds: [0, 1]
metrics: [gates_passed, distance_m, {field: mission_success, stat: rate}]
"""


def _write(tmp: Path, text: str, name: str = "exp.yaml") -> Path:
    p = tmp / name
    p.write_text(text)
    return p


def _lines(path: Path) -> dict:
    out = {}
    for line in path.read_text().splitlines():
        r = json.loads(line)
        summary = {k: v for k, v in r["summary"].items() if k not in _WALL} if r["status"] == "ok" else None
        out[(r["config_hash"], r["seed"])] = (r["cell"], r["status"], summary, r.get("derived"))
    return out


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("exp1")
    exp = load_experiment(str(_write(tmp, TINY.replace("WORLDS", "[two_gates]"))))
    res = run_experiment(exp, tmp / "out", workers=1, progress=None)
    return exp, tmp / "out", res


def test_two_flights_end_to_end_then_resume_flies_nothing(one_worker):
    exp, out, res = one_worker
    assert (res["flights"], res["flown"], res["skipped"]) == (2, 2, 0)
    recs = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]
    assert sorted(r["seed"] for r in recs) == [0, 1] and all(r["status"] == "ok" for r in recs)
    assert len({r["config_hash"] for r in recs}) == 2
    for r in recs:
        assert r["summary"]["outcome"] == "landed" and r["summary"]["gates_passed"] >= 1
        run = Path(r["run_dir"])
        assert (run / "summary.json").exists() and not (run / "onboard.gif").exists()
        # the log is gzipped after the flight, the .csv removed; it holds the whole flight
        assert (run / "flightlog.csv.gz").exists() and not (run / "flightlog.csv").exists()
        rows = read_log(run)
        assert rows[0]["phase"] == "preflight" and rows[-1]["phase"] == "landed" and "true_x" in rows[0]
        assert r["summary"]["sim_time_s"] - 0.5 < float(rows[-1]["t"]) <= r["summary"]["sim_time_s"]
    table = json.loads((out / "table.json").read_text())
    (cell,) = table["cells"]
    gp = cell["metrics"]["gates_passed"]
    vals = [r["summary"]["gates_passed"] for r in recs]
    assert gp["n"] == 2 and gp["value"] == pytest.approx(np.mean(vals))
    assert gp["ci95"][0] <= gp["value"] <= gp["ci95"][1]
    assert "| world=two_gates | 2 (2) |" in (out / "table.md").read_text()
    if importlib.util.find_spec("matplotlib"):
        assert (out / "plots" / "world=two_gates.png").stat().st_size > 0
    before = (out / "results.jsonl").read_text()
    again = run_experiment(exp, out, workers=1, progress=None)
    assert (again["flown"], again["skipped"]) == (0, 2)
    assert (out / "results.jsonl").read_text() == before
    assert json.loads((out / "table.json").read_text()) == table


def test_two_workers_fly_the_same_flights(one_worker, tmp_path):
    exp, out1, _ = one_worker
    run_experiment(exp, tmp_path / "out2", workers=2, progress=None)
    assert _lines(tmp_path / "out2" / "results.jsonl") == _lines(out1 / "results.jsonl")
    # the same flights twice: every pair is level (gatenav compare, a field of summary.json by its path too)
    from gatenav.mission.runner.experiment.compare import compare

    cmp, rows = compare(out1, tmp_path / "out2", fields=("gates_passed", "estimator_rms_error_m",
                                                          "backend_report.judge.gates_passed"))
    assert cmp.label == "the two sources (no axis differs)" and list(cmp.cells) == ["world=two_gates"]
    assert [(r["pairs"], r["diff"], r["level"]) for r in rows] == [(2, 0.0, 2)] * 3
    assert rows[0]["a"] >= 1


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed (optional extra)")
def test_ray_executor_flies_the_same_flights(one_worker, tmp_path):
    exp, out1, _ = one_worker
    run_experiment(exp, tmp_path / "out_ray", workers=2, executor="ray", progress=None)
    assert _lines(tmp_path / "out_ray" / "results.jsonl") == _lines(out1 / "results.jsonl")


def test_a_flight_that_raises_is_failed_and_the_others_complete(tmp_path, capsys):
    text = TINY.replace("WORLDS", f"[two_gates, {{name: {tmp_path}/no_such_world.yaml, label: missing}}]")
    text = text.replace("seeds: [0, 1]", "seeds: [0]")
    spec = _write(tmp_path, text)
    assert main(["experiment", str(spec), "--out", str(tmp_path / "out"), "--workers", "2"]) == 1
    recs = {r["cell"]: r for r in map(json.loads, (tmp_path / "out" / "results.jsonl").read_text().splitlines())}
    assert recs["world=two_gates"]["status"] == "ok"
    bad = recs["world=missing"]
    assert bad["status"] == "failed" and "no_such_world" in bad["error"] and "\n" not in bad["error"]
    table = json.loads((tmp_path / "out" / "table.json").read_text())
    missing = next(c for c in table["cells"] if c["cell"] == "world=missing")
    assert (missing["failed"], missing["metrics"]["gates_passed"]["n"]) == (1, 0)
    # a rerun does not fly the failed one again; --retry-failed does
    assert main(["experiment", str(spec), "--out", str(tmp_path / "out"), "--workers", "0"]) == 1
    assert "(0 flown, 2 from an earlier run, 1 failed)" in capsys.readouterr().out
    assert main(["experiment", str(spec), "--out", str(tmp_path / "out"), "--workers", "0", "--retry-failed"]) == 1
    captured = capsys.readouterr()
    assert "(1 flown, 1 from an earlier run, 1 failed)" in captured.out
    assert "1 to fly" in captured.err and "1/1 done, 0 running, 1 failed" in captured.err
    assert len((tmp_path / "out" / "results.jsonl").read_text().splitlines()) == 3


def test_a_worker_that_dies_is_crashed_and_the_others_complete(tmp_path):
    from experiment_workers import exit_on_seed_1

    tasks = [{"index": i, "cell": "c", "seed": i, "config_hash": f"h{i}", "run_dir": ""} for i in range(4)]
    run_flights(exit_on_seed_1, tasks, tmp_path / "results.jsonl", workers=2)
    recs = read_results(tmp_path / "results.jsonl")
    assert sorted(recs) == [(f"h{i}", i) for i in range(4)]
    assert recs[("h1", 1)]["status"] == "crashed-process" and "died" in recs[("h1", 1)]["error"]
    assert all(recs[(f"h{i}", i)]["status"] == "ok" for i in (0, 2, 3))
    # one flight per process
    assert len({recs[(f"h{i}", i)]["summary"]["pid"] for i in (0, 2, 3)}) == 3


@pytest.mark.parametrize("workers", [1, 2])
def test_each_flight_is_told_its_share_of_the_cores_and_auto_starts_no_aideck_worker_without_one(
        tmp_path, monkeypatch, workers):
    import os

    from experiment_workers import report_cores
    from gatenav.config import ConfigError
    from gatenav.sitl.sensors.config import CORES_ENV, usable_cores

    monkeypatch.delenv(CORES_ENV, raising=False)
    n = len(os.sched_getaffinity(0))
    tasks = [{"index": i, "cell": "c", "seed": i, "config_hash": f"h{i}", "run_dir": ""} for i in range(2)]
    run_flights(report_cores, tasks, tmp_path / "results.jsonl", workers=workers)
    share = max(1, n // workers)
    for rec in read_results(tmp_path / "results.jsonl").values():
        assert rec["summary"] == {"env": str(share), "cores": share, "aideck_worker": share >= 2}
    assert os.environ.get(CORES_ENV) is None  # this process is left as it was
    monkeypatch.setenv(CORES_ENV, "1")
    assert usable_cores() == 1
    monkeypatch.setenv(CORES_ENV, "64")
    assert usable_cores() == n  # a share, never more than the process may use
    for bad in ("0", "two"):
        monkeypatch.setenv(CORES_ENV, bad)
        with pytest.raises(ConfigError, match=CORES_ENV):
            usable_cores()


@pytest.mark.parametrize("start", ["forkserver", "spawn"])
def test_flights_fork_from_a_preloaded_server_each_in_a_fresh_process(tmp_path, monkeypatch, start):
    """The pool's processes are forked from a server that imported what a flight needs (``preload``), one
    flight each, none seeing what another left behind; GATENAV_POOL_START=spawn starts them bare."""
    import os

    from experiment_workers import report_start

    monkeypatch.setenv("GATENAV_POOL_START", start)
    tasks = [{"index": i, "cell": "c", "seed": i, "config_hash": f"h{i}", "run_dir": ""} for i in range(4)]
    run_flights(report_start, tasks, tmp_path / "results.jsonl", workers=2)
    recs = [r["summary"] for r in read_results(tmp_path / "results.jsonl").values()]
    assert len(recs) == 4 and len({r["pid"] for r in recs}) == 4
    assert all(r["mark_before"] is None for r in recs)
    if start == "forkserver":
        assert all(r["preloaded"] for r in recs)
        assert len({r["ppid"] for r in recs}) == 1 and recs[0]["ppid"] != os.getpid()  # the server's children
    else:
        assert not any(r["preloaded"] for r in recs)


def test_the_pools_preload_runs_whole():
    """The forkserver's preload swallows errors (a broken one must not fail every flight), so run its body
    here where an error shows: every module imports, every kernel warms up."""
    import importlib
    import sys

    from gatenav.mission.runner.experiment import preload
    from gatenav.sitl.camera.postprocess import noise_table
    from gatenav.sitl.kernels import KERNELS

    preload._warm()
    assert all(m in sys.modules for m in preload.MODULES + KERNELS)
    for name in KERNELS:
        mod = importlib.import_module(name)
        assert getattr(mod, "_warm", True) is True, name
    assert noise_table.cache_info().currsize == 1


def test_bootstrap_interval():
    assert bootstrap_ci([3.0] * 7, resamples=500, seed=1) == (3.0, 3.0)
    # the mean of two draws from {0, 1}: 0, 0.5, 1 with p = 1/4, 1/2, 1/4, so the 2.5 % and 97.5 %
    # quantiles of 4000 resamples are 0 and 1
    assert bootstrap_ci([0.0, 1.0], resamples=4000, seed=0) == (0.0, 1.0)
    x = [1.0, 2.0, 3.0, 4.0, 10.0]
    rng = np.random.default_rng(7)
    means = np.asarray(x)[rng.integers(0, 5, size=(300, 5))].mean(axis=1)
    assert bootstrap_ci(x, resamples=300, seed=7) == pytest.approx(tuple(np.quantile(means, [0.025, 0.975])))
    assert bootstrap_ci(x, resamples=300, seed=7) == bootstrap_ci(x, resamples=300, seed=7)
    lo, hi = bootstrap_ci(x, "max", resamples=300, seed=7)
    assert lo <= 10.0 and hi == 10.0
    assert bootstrap_ci([], resamples=10) is None


@pytest.mark.parametrize("edit, field", [
    (("metrics: [", "metrics: [{field: gates_passed, stat: average}, "), "metrics.0.stat"),
    (("axes:", "axez: {}\naxes:"), "axez: unknown key"),
    (("world: WORLDS", "worlds: [two_gates]"), "axes.worlds: unknown axis"),
    (("seeds: [0, 1]", "seeds: [0, 0]"), "axes.seeds"),
    (("mission.gates.duration_s: 8", "mission.gates.duration_s: soon"), "mission.gates.duration_s"),
    (("world: WORLDS", "start: [{gate: gate_z, distance_m: 2}]"), "axes.start.0.gate"),
])
def test_a_bad_experiment_file_is_one_line_naming_the_field(tmp_path, capsys, edit, field):
    spec = _write(tmp_path, TINY.replace(*edit).replace("WORLDS", "[two_gates]"))
    assert main(["experiment", str(spec), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err and str(spec) in err
    assert not (tmp_path / "out" / "results.jsonl").exists()


def test_builtins_expand_to_the_papers_tables():
    assert {"approaches", "endurance"} <= set(builtin_names())
    endurance = expand(load_experiment("endurance"))
    assert len(endurance) == 15 and {f.overrides["sitl.gap8.detector"] for f in endurance} == {"cnn", "fcnn", "oracle"}
    appr = expand(load_experiment("approaches"))
    assert len(appr) == 30 and sorted({f.seed for f in appr}) == [100, 101, 102, 103, 104]
    # -45 deg at 2.0 m from gate_a (1.5, 0), facing it, as benchmarks/bench_mission.py approaches
    f = next(f for f in appr if "start=-45deg" in f.cell)
    x, y = f.overrides["sitl.start.position_m"]
    assert (x, y) == pytest.approx((1.5 - 2 ** 0.5, 2 ** 0.5), abs=1e-5) and f.overrides["sitl.start.yaw_deg"] == pytest.approx(-45.0)
    assert len(expand(load_experiment("approaches"), seeds=1)) == 6
    assert len(expand(load_experiment("approaches"), limit=4)) == 4
    # the oracle never reads pixels: its cells fly without rendering, the networks' with
    oracle = [f for f in endurance if f.overrides["sitl.gap8.detector"] == "oracle"]
    assert len(oracle) == 5 and all(f.overrides["sitl.sensors.camera.render"] is False for f in oracle)
    assert all("sitl.sensors.camera.render" not in f.overrides for f in endurance if f not in oracle)


def test_layouts_builtin_is_both_non_straight_worlds_by_detector_over_5_seeds():
    from gatenav.sitl.world import load_world

    flights = expand(load_experiment("layouts"))
    cells: dict[str, list] = {}
    for f in flights:
        cells.setdefault(f.cell, []).append(f)
    assert list(cells) == [f"world={w}/detector={d}" for w in ("offset_gates", "gate_track") for d in ("cnn", "oracle")]
    for cell, fs in cells.items():
        assert [f.seed for f in fs] == [0, 1, 2, 3, 4]
        assert all(f.overrides["mission.gates.duration_s"] == 150.0 for f in fs)
        assert all(f.overrides.get("sitl.sensors.camera.render", True) is ("cnn" in cell) for f in fs)
    assert len({(f.config_hash, f.seed) for f in flights}) == 20
    assert len(load_world("gate_track").gates) == 4 and len(load_world("offset_gates").gates) == 2
    metrics = {m.field for m in load_experiment("layouts").metrics}
    assert metrics == {"gates_passed", "collisions", "mission_success", "forward_passages"}


def test_compress_log_is_gzip_of_the_same_bytes_and_read_log_reads_either(tmp_path):
    import gzip

    text = "t,phase,true_x,true_y\n" + "".join(f"{i * 0.01:.2f},navigate,{i * 0.1},{-i * 0.05}\n" for i in range(500))
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        d.mkdir()
        (d / "flightlog.csv").write_text(text)
    plain = read_log(a)
    assert len(plain) == 500 and plain[7] == {"t": "0.07", "phase": "navigate", "true_x": "0.7000000000000001",
                                              "true_y": "-0.35000000000000003"}
    assert compress_log(a) == a / "flightlog.csv.gz"
    assert sorted(p.name for p in a.iterdir()) == ["flightlog.csv.gz"]
    assert gzip.decompress((a / "flightlog.csv.gz").read_bytes()).decode() == text
    assert read_log(a) == plain
    compress_log(b)  # no name or time in the header: the same log, the same bytes
    assert (b / "flightlog.csv.gz").read_bytes() == (a / "flightlog.csv.gz").read_bytes()
    assert compress_log(tmp_path) is None  # no log: nothing to do


def _fake_run(run: Path, seed: int, path_xy, motion: dict | None) -> dict:
    """A run folder as a flight leaves it (summary.json, flightlog.csv.gz) without the SITL."""
    run.mkdir(parents=True)
    rows = "t,phase,true_x,true_y\n" + "".join(f"{i * 0.5},navigate,{x},{y}\n" for i, (x, y) in enumerate(path_xy))
    (run / "flightlog.csv").write_text(rows)
    compress_log(run)
    report = {"gates": [{"name": "gate_a", "centre": [1.5, 0.0, 1.0], "normal": [1.0, 0.0, 0.0], "opening_m": [0.8, 0.8]},
                        {"name": "gate_b", "centre": [-2.5, 0.0, 1.0], "normal": [-1.0, 0.0, 0.0], "opening_m": [0.6, 0.8]}],
              "room": {"min": [-5.0, -2.5, 0.0], "max": [4.0, 2.5, 3.0]}}
    if motion is not None:
        report["gate_motion"] = motion
    (run / "summary.json").write_text(json.dumps({"gates_passed": 1, "backend_report": report}))
    return {"cell": "world=moving", "seed": seed, "status": "ok", "run_dir": str(run)}


def test_overlay_draws_each_moving_gates_path_and_its_pose_at_the_end(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # gate_b slides +y and turns from 180 to 270 deg over 2 s (samples every 0.5 s of simulated time)
    motion = {"gate_b": [[0.5 * i, -2.5, 0.25 * i, 180.0 + 22.5 * i] for i in range(5)]}
    recs = [_fake_run(tmp_path / "s0", 0, [(0, 0), (1, 0), (1.8, 0.1)], motion),
            _fake_run(tmp_path / "s1", 1, [(0, 0), (1, 0.2)], None)]
    fig, ax = plt.subplots()
    draw_cell(ax, recs, "world=moving")
    lines = ax.get_lines()
    paths = [ln for ln in lines if ln.get_linestyle() == ":"]
    assert len(paths) == 1  # the flight without gate_motion adds none
    np.testing.assert_allclose(paths[0].get_xydata(), [[-2.5, 0.25 * i] for i in range(5)])
    flight0 = next(ln for ln in lines if ln.get_label() == "seed 0")
    assert paths[0].get_color() == flight0.get_color()
    np.testing.assert_allclose(flight0.get_xydata(), [[0, 0], [1, 0], [1.8, 0.1]])
    # the end pose: at (-2.5, 1.0) facing 270 deg, so its 0.6 m bar runs along x; the t = 0 gates stay
    segments = [np.round(ln.get_xydata(), 6).tolist() for ln in lines if ln.get_linestyle() == "-" and len(ln.get_xydata()) == 2]
    assert [[-2.2, 1.0], [-2.8, 1.0]] in segments or [[-2.8, 1.0], [-2.2, 1.0]] in segments
    assert [[1.5, 0.4], [1.5, -0.4]] in segments and [[-2.5, -0.3], [-2.5, 0.3]] in segments
    plt.close(fig)
    plot_cells(recs, tmp_path)
    assert (tmp_path / "plots" / "world=moving.png").stat().st_size > 0
