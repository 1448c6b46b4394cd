"""`gatenav eval`'s statistics: bootstrap intervals, negatives, visibility precision / recall, perturbations, CLI."""

import json
import math

import numpy as np
import pytest

from gatenav.cli import main
from gatenav.perception.offline.eval_stats import (Z95, bootstrap_rmse, error_stats, negatives, per_image_sums,
                                                   rmse_from_sums, visibility_pr, wilson)
from gatenav.perception.offline.evaluate import evaluate_detector
from gatenav.perception.offline.robustness import PERTURBATIONS, perturb
from gatenav.perception.registry import build_detector


def _random_errors(n, seed=0):
    """n images, 1..4 visible corners each, errors ~ N(0, 3 px)."""
    rng = np.random.default_rng(seed)
    corners = rng.uniform(20, 140, size=(n, 4, 2))
    pred = corners + rng.normal(0, 3.0, size=(n, 4, 2))
    visible = rng.random((n, 4)) < 0.7
    visible[:, 0] = True
    return pred, corners, visible


# --------------------------------------------------------------------------- bootstrap


def test_bootstrap_of_two_images_by_hand():
    # image a: one visible corner off by (3, 4) -> 25 px^2; image b: two visible corners, exact
    corners = np.zeros((2, 4, 2))
    pred = corners.copy()
    pred[0, 0] = (3, 4)
    visible = np.array([[True, False, False, False], [True, True, False, False]])
    sse, nvis = per_image_sums(pred, corners, visible)
    assert sse.tolist() == [25.0, 0.0] and nvis.tolist() == [1, 2]
    assert rmse_from_sums(sse, nvis) == pytest.approx(math.sqrt(25 / 3 / 2))
    # resamples: {a, a} -> sqrt(50 / 2 / 2), {a, b} -> sqrt(25 / 3 / 2), {b, b} -> 0, each pair 1/4 of
    # the time; with 1000 draws the 2.5 % point is 0 and the 97.5 % point is sqrt(12.5)
    lo, hi = bootstrap_rmse(sse, nvis, seed=0)
    assert lo == 0.0 and hi == pytest.approx(math.sqrt(12.5))


def test_bootstrap_matches_a_loop_over_resamples():
    pred, corners, visible = _random_errors(30)
    sse, nvis = per_image_sums(pred, corners, visible)
    rng = np.random.default_rng(7)
    ref = []
    for _ in range(1000):  # one resample at a time, RMSE from the corners themselves
        i = rng.integers(0, 30, size=30)
        d2 = ((pred[i] - corners[i]) ** 2).sum(-1)[visible[i]]
        ref.append(math.sqrt(d2.mean() / 2))
    assert bootstrap_rmse(sse, nvis, seed=7) == pytest.approx(tuple(np.percentile(ref, [2.5, 97.5])), rel=1e-12)


def test_bootstrap_brackets_the_estimate_narrows_with_data_and_is_deterministic():
    pred, corners, visible = _random_errors(40)
    small = error_stats(pred, corners, visible, seed=3)
    lo, hi = small["rmse_ci95"]
    assert lo < small["rmse_px"] < hi
    assert error_stats(pred, corners, visible, seed=3) == small  # same seed, same interval
    assert error_stats(pred, corners, visible, seed=4)["rmse_ci95"] != small["rmse_ci95"]
    big = error_stats(*(np.tile(a, (10,) + (1,) * (a.ndim - 1)) for a in (pred, corners, visible)), seed=3)
    assert big["rmse_px"] == pytest.approx(small["rmse_px"])
    assert big["rmse_ci95"][1] - big["rmse_ci95"][0] < 0.5 * (hi - lo)  # ~1/sqrt(10) of the width
    # the median and p99 are of the Euclidean corner error
    d = np.sqrt(((pred - corners) ** 2).sum(-1))[visible]
    assert small["median_px"] == pytest.approx(np.median(d)) and small["p99_px"] == pytest.approx(np.percentile(d, 99))


def test_one_image_has_no_interval():
    pred, corners, visible = _random_errors(1)
    assert error_stats(pred, corners, visible)["rmse_ci95"] == [None, None]


# --------------------------------------------------------------------------- rates


def test_wilson_bounds_at_zero_and_all():
    # closed forms for k = 0 and k = n
    assert wilson(0, 9)[0] == 0.0 and wilson(0, 9)[1] == pytest.approx(Z95**2 / (9 + Z95**2))
    assert wilson(9, 9)[0] == pytest.approx(9 / (9 + Z95**2)) and wilson(9, 9)[1] == 1.0
    lo, hi = wilson(30, 100)
    assert lo < 0.3 < hi and wilson(300, 1000)[1] - wilson(300, 1000)[0] < hi - lo
    assert wilson(0, 0) == (None, None)


def _negative_frames():
    """Five frames without visible corners (three gate-free, two bars-only) and one with a gate."""
    gp = np.array([False, False, False, True, True, True])
    visible = np.zeros((6, 4), bool)
    visible[5] = True
    present = np.array([0.9, 0.4, 0.6, 0.9, 0.9, 0.9])
    vis = np.array([[0.9] * 4,  # present and a corner: false present, phantom
                    [0.9] * 4,  # corners but not present: no phantom (the AND rule)
                    [0.8, 0, 0, 0],  # present at 0.5, not at 0.7
                    [0.2, 0.2, 0.2, 0.6],  # bars only, a corner at 0.6
                    [0.1] * 4,  # bars only, nothing
                    [0.9] * 4])  # a gate with corners: not a negative
    return vis, present, {"visible": visible, "gate_present": gp}


def test_false_present_and_phantom_rates():
    vis, present, labels = _negative_frames()
    r = negatives(vis, present, labels, 0.5, 0.5)
    assert (r["gate_free"]["false_present"]["k"], r["gate_free"]["false_present"]["n"]) == (2, 3)
    assert (r["gate_free"]["phantom_corner"]["k"], r["gate_free"]["phantom_corner"]["n"]) == (2, 3)
    assert (r["bars_only"]["phantom_corner"]["k"], r["bars_only"]["phantom_corner"]["n"]) == (1, 2)
    assert r["gate_free"]["false_present"]["rate"] == pytest.approx(2 / 3)
    assert r["gate_free"]["false_present"]["ci95"] == pytest.approx(list(wilson(2, 3)))
    strict = negatives(vis, present, labels, 0.7, 0.5)  # frame 2 is no longer present, so no phantom either
    assert strict["gate_free"]["false_present"]["k"] == 1 and strict["gate_free"]["phantom_corner"]["k"] == 1
    assert negatives(vis, present, labels, 0.5, 0.7)["bars_only"]["phantom_corner"]["k"] == 0


def test_visibility_precision_recall_of_invisible():
    visible = np.array([[True, True, False, False], [True, True, True, False], [False] * 4])
    vis = np.array([[0.9, 0.2, 0.3, 0.8], [0.9] * 4, [0.9] * 4])
    present = np.array([0.9, 0.3, 0.9])  # frame 1: not present, so every corner is called invisible
    labels = {"visible": visible, "gate_present": np.array([True, True, False])}  # frame 2 is not counted
    r = visibility_pr(vis, present, labels, 0.5, 0.5)
    # invisible: f0 c2, c3; f1 c3 -> 3. called invisible: f0 c1, c2; f1 all -> 6. both: f0 c2, f1 c3 -> 2
    assert (r["invisible"], r["called_invisible"], r["both"], r["n_corners"]) == (3, 6, 2, 8)
    assert r["recall"] == pytest.approx(2 / 3) and r["precision"] == pytest.approx(2 / 6)


def test_self_hidden_corners_counted_as_seen():
    """``in_view_rates``: a bars-only frame whose reported corner is self-hidden (state 5) is no phantom when
    self-hidden corners count as visible (it is not a bars-only frame then), and that corner, called visible,
    is no longer a missed invisible one."""
    from gatenav.perception.offline.datasets.format import STATE_OUTSIDE, STATE_SELF_HIDDEN, STATE_VISIBLE
    from gatenav.perception.offline.evaluate import in_view_rates

    O, S, V = STATE_OUTSIDE, STATE_SELF_HIDDEN, STATE_VISIBLE
    state = np.array([[S, O, O, O],  # bars only by the label; its self-hidden corner is reported
                      [O, O, O, O],  # bars only, a corner reported outside the image: a phantom either way
                      [V, V, S, O]])
    labels = {"visible": state == V, "gate_present": np.array([True, True, True]), "corner_state": state}
    vis = np.array([[0.9, 0.1, 0.1, 0.1], [0.1, 0.9, 0.1, 0.1], [0.9, 0.9, 0.9, 0.1]])
    present = np.full(3, 0.9)
    strict = negatives(vis, present, labels, 0.5, 0.5)["bars_only"]["phantom_corner"]
    assert (strict["k"], strict["n"]) == (2, 2)
    r = in_view_rates(vis, present, labels, 0.5, 0.5)
    assert r["self_hidden_corners"] == 2
    iv = r["negatives"]["bars_only"]["phantom_corner"]
    assert (iv["k"], iv["n"]) == (1, 1)
    # invisible by the label: 4 + 4 + 2 = 10, called invisible 3 + 3 + 1 = 7, all of them rightly: recall 0.7;
    # self-hidden as seen the two reported self-hidden corners are no longer missed: 8 invisible, recall 7/8
    s = visibility_pr(vis, present, labels, 0.5, 0.5)
    assert (s["invisible"], s["called_invisible"], s["both"]) == (10, 7, 7)
    pr = r["visibility_pr"]
    assert (pr["invisible"], pr["called_invisible"], pr["both"]) == (8, 7, 7)


def test_self_hidden_corners_have_their_own_error_column():
    """``metrics``' ``self_hidden_errors``: the error over the self-hidden corners alone (hand-computed), none
    of which enters the label's RMSE; the Markdown shows it beside the visible-count columns."""
    from gatenav.perception.offline.datasets.format import STATE_OUTSIDE, STATE_SELF_HIDDEN, STATE_VISIBLE
    from gatenav.perception.offline.evaluate import errors_markdown, metrics

    O, S, V = STATE_OUTSIDE, STATE_SELF_HIDDEN, STATE_VISIBLE
    state = np.array([[V, V, V, S], [V, V, S, O]])
    corners = np.full((2, 4, 2), 80.0)
    pred = corners.copy()
    pred[0, 3] += (3.0, 4.0)  # a self-hidden corner 5 px off
    pred[1, 2] += (0.0, 1.0)  # the other 1 px off
    pred[0, 0] += (6.0, 8.0)  # a visible corner 10 px off
    labels = {"corners": corners, "visible": state == V, "gate_present": np.array([True, True]),
              "corner_state": state}
    m = metrics(pred, np.full((2, 4), 0.9), np.full(2, 0.9), labels)
    e = m["self_hidden_errors"]
    assert e["n_corners"] == 2 and e["median_px"] == pytest.approx(3.0)
    assert e["rmse_px"] == pytest.approx(np.sqrt((25 + 1) / 2 / 2))  # per coordinate, as every RMSE here
    assert m["rmse_px"] == pytest.approx(np.sqrt(100 / 5 / 2))  # the label's five visible corners only
    table = {"splits": {"lab": ["a"]}, "models": {"frontnet": {"results": {"lab": {"float": {**m, "rmse_per_set": [1.0]}}}}}}
    md = "\n".join(errors_markdown(table, "lab"))
    assert "self-hidden corners (n=2)" in md and "/ 3.00 /" in md


def test_views_with_a_second_gate_have_their_own_error_columns():
    """``two_gate_errors``: the views whose frame also holds another gate (>= GATE_PRESENT_MIN_PX of its
    pixels) apart from the rest; together they are the whole set."""
    from gatenav.perception.offline.datasets.format import GATE_PRESENT_MIN_PX
    from gatenav.perception.offline.evaluate import two_gate_errors

    corners = np.full((3, 4, 2), 80.0)
    pred = corners.copy()
    pred[1] += 4.0  # the two-gate view: 4 px off in u and v
    visible = np.ones((3, 4), bool)
    other = np.array([0, GATE_PRESENT_MIN_PX, GATE_PRESENT_MIN_PX - 1])  # a 9 px sliver is not a second gate
    e = two_gate_errors(pred, corners, visible, other)
    assert (e["1"]["n_images"], e["2+"]["n_images"]) == (2, 1)
    assert e["1"]["rmse_px"] == 0.0 and e["2+"]["rmse_px"] == pytest.approx(4.0)
    assert "nearer" not in e  # a set made before the distance label
    # with the distances: a two-gate view whose other gate is nearer than the labelled one (seen through it)
    corners, visible = np.full((4, 4, 2), 80.0), np.ones((4, 4), bool)
    pred = corners.copy()
    pred[0] += 6.0
    pred[1] += 2.0
    other = np.array([50, 50, 0, 50])
    e = two_gate_errors(pred, corners, visible, other, 0, np.array([0.7, 5.0, np.inf, 3.0]),
                        np.array([4.6, 1.7, 2.0, 3.0]))
    assert (e["nearer"]["n_images"], e["farther"]["n_images"], e["2+"]["n_images"]) == (1, 2, 3)
    assert e["nearer"]["rmse_px"] == pytest.approx(6.0)
    assert e["farther"]["rmse_px"] == pytest.approx(np.sqrt(2.0 ** 2 / 2))  # one view 2 px off, one exact


# --------------------------------------------------------------------------- detectors, perturbations, CLI


def _make(d, seed, n, mix=None, domain="lab"):
    from gatenav.perception.offline.datasets.generate import generate_dataset
    from gatenav.perception.offline.datasets.spec import DatasetConfig

    extra = {"visibility_mix": mix} if mix else {}
    generate_dataset(DatasetConfig(domain=domain, n=n, shard_size=n, seed=seed, **extra), d, workers=1)
    return str(d)


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    return {"lab": [_make(root / "lab1", 1, 8), _make(root / "lab2", 2, 8)],
            "no_gate": _make(root / "neg", 4, 10, mix=(0, 0, 0, 0, 1))}


def test_the_detectors_thresholds_are_the_ones_used(sets):
    from gatenav.perception.offline.data import load_arrays

    lab = load_arrays(sets["no_gate"])
    assert (~lab["gate_present"]).any() and lab["gate_present"].any()  # both kinds of negatives
    det = build_detector("dummy", precision="float", runtime="torch")
    r = evaluate_detector(det, lab)  # the dummy's present and corner probabilities are ~1: all phantoms
    assert r["thresholds"] == {"present": 0.5, "visible": 0.5}
    assert r["negatives"]["gate_free"]["phantom_corner"]["rate"] == 1.0
    det.present_threshold = 1.01  # what a threshold from the weight file's metadata would do
    r = evaluate_detector(det, lab)
    assert r["thresholds"]["present"] == 1.01
    assert r["negatives"]["gate_free"]["false_present"]["k"] == 0
    assert r["negatives"]["bars_only"]["phantom_corner"]["k"] == 0


def test_perturbations_are_a_function_of_index_and_seed(sets):
    from gatenav.perception.offline.data import load_arrays

    lab = load_arrays(sets["lab"][0])
    im, c, v = lab["image"], lab["corners"], lab["visible"]
    for name in PERTURBATIONS:
        a, va = perturb(name, im, c, v, seed=0)
        b, vb = perturb(name, im, c, v, seed=0)
        assert np.array_equal(a, b) and np.array_equal(va, vb), name
        assert (a != im).any(axis=(1, 2)).all(), f"{name} left an image unchanged"
        # image 3 alone, given its index, gets the same pixels as in the whole batch
        one, _ = perturb(name, im[3:4], c[3:4], v[3:4], seed=0, indices=[3])
        assert np.array_equal(one[0], a[3]), name
    for name in ("motion blur 8 px", "noise 16 DN", "Himax look (strength 1)"):
        assert not np.array_equal(perturb(name, im, c, v, seed=1)[0], perturb(name, im, c, v, seed=0)[0]), name
    occl = next(n for n in PERTURBATIONS if n.startswith("occlusion"))
    _, vo = perturb(occl, im, c, v, seed=0)
    has = v.any(1)
    assert (vo.sum(1)[has] < v.sum(1)[has]).all() and not (vo & ~v).any()  # >= 1 corner hidden, none revealed


def test_cli_eval_several_sets_negatives_and_robustness(sets, tmp_path, capsys):
    out = tmp_path / "t.json"
    assert main(["eval", "--lab-test", *sets["lab"], "--no-gate", sets["no_gate"], "--models", "fcnn,dummy",
                 "--robustness", "--robustness-limit", "10", "--json", str(out)]) == 0
    md = capsys.readouterr().out
    t = json.loads(out.read_text())
    assert t["splits"] == {"lab": sets["lab"], "no_gate": [sets["no_gate"]]}
    assert t["robustness"]["n_images"] == 10
    for name, precs in (("fcnn", ("float", "int8")), ("dummy", ("float",))):
        row = t["models"][name]
        assert set(row["results"]["lab"]) == set(precs) and set(row["thresholds"]) == set(precs)
        for p in precs:
            lab = row["results"]["lab"][p]
            assert [s["dir"] for s in lab["per_set"]] == sets["lab"] and len(lab["rmse_per_set"]) == 2
            assert sum(s["n_images"] for s in lab["per_set"]) == lab["n_images"] == 16
            lo, hi = lab["errors"]["all"]["rmse_ci95"]
            assert lo <= lab["rmse_px"] <= hi
            assert min(lab["rmse_per_set"]) <= lab["rmse_px"] <= max(lab["rmse_per_set"])  # pooled between sets
            neg = row["results"]["no_gate"][p]["negatives"]
            assert neg["gate_free"]["false_present"]["n"] + neg["bars_only"]["phantom_corner"]["n"] == 10
            rob = row["robustness"]
            assert list(rob) == ["none", *PERTURBATIONS] and all(rob[k][p]["rmse_px"] is not None for k in rob)
            assert rob["none"][p]["n_images"] == 10
    # the dummy ignores its input: every perturbation but the occlusion (which drops corners) leaves its RMSE
    d = t["models"]["dummy"]
    rob = d["robustness"]
    assert rob["noise 25 DN"]["float"]["rmse_px"] == pytest.approx(rob["none"]["float"]["rmse_px"])
    for heading in ("| model | params |", "Corner error (px), lab (2 sets)", "Negatives and visibility, no_gate",
                    "| motion blur 8 px |", "| exposure x1.6 (clipping) |"):
        assert heading in md
    assert "RMSE no_gate" not in md  # a split without corners has no Table II column
