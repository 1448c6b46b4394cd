"""`gatenav compare`: flights of two configurations paired by seed and the axes they share; the paired mean and
its bootstrap interval against hand-computed figures; one source split by an axis; one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gatenav.cli import main
from gatenav.mission.runner.experiment import bootstrap_ci
from gatenav.mission.runner.experiment.compare import CompareError, compare


def _write(path, flights):
    """flights: (cell, seed, status, summary) -> a results.jsonl of those records (and their summary.json)."""
    path.mkdir(parents=True, exist_ok=True)
    lines = []
    for k, (cell, seed, status, summary) in enumerate(flights):
        run = path / "flights" / f"{k}"
        run.mkdir(parents=True)
        (run / "summary.json").write_text(json.dumps({**summary, "backend_report": {"gap8": {"px": summary["px"]}}}))
        lines.append(json.dumps({"cell": cell, "seed": seed, "status": status, "run_dir": str(run),
                                 "summary": {"gates_passed": summary["gates"]}, "derived": {}}))
    (path / "results.jsonl").write_text("\n".join(lines) + "\n")
    return path


A_GATES = {0: 40, 1: 38, 2: 38, 3: 36, 4: 30}
B_GATES = {0: 38, 1: 38, 2: 40, 3: 38, 4: 36}


def _grids(tmp_path):
    a = _write(tmp_path / "a", [(f"world=moving/detector=cnn", s, "ok", {"gates": g, "px": 1.5 + 0.01 * s})
                                for s, g in A_GATES.items()] + [("world=moving/detector=cnn", 9, "failed", {"gates": 0, "px": 0})])
    b = _write(tmp_path / "b", [(f"world=moving/detector=hm", s, "ok", {"gates": g, "px": 1.0 + 0.02 * s})
                                for s, g in B_GATES.items()] + [("world=moving/detector=hm", 7, "ok", {"gates": 44, "px": 1})])
    return a, b


def test_two_sources_pair_by_seed_and_the_axes_they_share(tmp_path):
    a, b = _grids(tmp_path)
    cmp, rows = compare(a, b, fields=("gates_passed", "backend_report.gap8.px"))
    assert cmp.label == "detector: cnn -> hm" and list(cmp.cells) == ["world=moving"]
    assert cmp.unpaired == (0, 1) and cmp.failed == (1, 0)  # seed 7 of B has no partner; seed 9 of A failed
    gates, px = rows
    d = np.array([B_GATES[s] - A_GATES[s] for s in A_GATES], dtype=float)  # -2, 0, 2, 2, 6
    assert gates["pairs"] == 5 and gates["diff"] == pytest.approx(1.6)
    assert (gates["a"], gates["b"]) == (pytest.approx(36.4), pytest.approx(38.0))
    assert gates["ci95"] == pytest.approx(list(bootstrap_ci(d, "mean", 2000, 0)))
    assert gates["ci95"][0] < 1.6 < gates["ci95"][1]
    assert (gates["above"], gates["level"], gates["below"]) == (3, 1, 1)
    # a field the record lacks comes from the flight's summary.json by its dotted path
    assert px["pairs"] == 5 and px["diff"] == pytest.approx(np.mean([(1.0 + 0.02 * s) - (1.5 + 0.01 * s) for s in A_GATES]))
    assert px["below"] == 5


def test_one_source_split_by_an_axis(tmp_path):
    grid = _write(tmp_path / "g", [(f"detector={d}/start={s}", seed, "ok", {"gates": g + (2 if d == "hm" else 0), "px": 1})
                                   for d in ("cnn", "hm") for s in ("-45deg", "+45deg") for seed, g in ((0, 4), (1, 5))])
    cmp, rows = compare(grid, axis="detector")
    assert cmp.label == "detector: cnn -> hm" and list(cmp.cells) == ["start=-45deg", "start=+45deg"]
    assert [(r["cell"], r["pairs"], r["diff"]) for r in rows if r["field"] == "gates_passed"] == [
        ("start=-45deg", 2, 2.0), ("start=+45deg", 2, 2.0)]
    cmp, rows = compare(grid, axis="start", a_value="+45deg", b_value="-45deg", fields=("gates_passed",))
    assert cmp.label == "start: +45deg -> -45deg" and list(cmp.cells) == ["detector=cnn", "detector=hm"]
    assert [(r["pairs"], r["diff"]) for r in rows] == [(2, 0.0), (2, 0.0)]


def test_errors_are_one_line_naming_the_problem(tmp_path, capsys):
    a, b = _grids(tmp_path)
    cases = [
        (["compare", str(tmp_path / "nothing"), str(b)], "no results.jsonl at"),
        (["compare", str(a)], "one source needs --axis"),
        (["compare", str(a), "--axis", "colour"], "--axis 'colour' is not an axis of these flights (axes: detector, world)"),
        (["compare", str(a), "--axis", "detector"], "--b: axis 'detector' has the values cnn; need two of them"),
        (["compare", str(a), str(b), "--a", "cnn"], "--a / --b choose an axis's values within one source"),
    ]
    other = _write(tmp_path / "c", [("world=other/detector=hm", s, "ok", {"gates": 1, "px": 1}) for s in (0, 1)])
    cases.append((["compare", str(a), str(other), "--axis", "detector"], "no flight of the first pairs with one of the second"))
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "results.jsonl").write_text('{"cell": "x=1"}\n')
    cases.append((["compare", str(tmp_path / "bad"), str(b)], "line 1: not a flight record"))
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, (argv, err)
    with pytest.raises(CompareError, match="no flight of the first pairs"):
        compare(a, b, axis="world")  # detector then is an axis both must share: nothing pairs
    assert main(["compare", str(a), str(b), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["compared"] == "detector: cnn -> hm" and out["rows"][0]["diff"] == pytest.approx(1.6)
    assert main(["compare", str(a), str(b)]) == 0
    assert "| world=moving | gates_passed | 5 | 36.4 | 38 | +1.6 [" in capsys.readouterr().out


def test_a_flight_flown_again_counts_once(tmp_path):
    """``gatenav experiment --retry-failed`` appends a flight's new line: its newest line is the flight."""
    lines = [{"cell": "detector=cnn", "seed": s, "config_hash": f"h{s}", "status": st, "summary": {"gates_passed": g}}
             for s, st, g in ((0, "failed", 0), (1, "ok", 30), (0, "ok", 34))]
    lines += [{"cell": "detector=hm", "seed": s, "config_hash": f"k{s}", "status": "ok", "summary": {"gates_passed": 35}}
              for s in (0, 1)]
    (tmp_path / "results.jsonl").write_text("\n".join(json.dumps(r) for r in lines) + "\n")
    cmp, rows = compare(tmp_path, axis="detector", fields=("gates_passed",))
    assert cmp.failed == (0, 0) and rows[0]["pairs"] == 2 and rows[0]["diff"] == pytest.approx(3.0)
