"""The heads' thresholds: picked on a validation split, carried in the weight files, applied at runtime."""

import itertools

import numpy as np
import onnx
import pytest
import torch

from gatenav.hal.config_base import ConfigError
from gatenav.hal.types import Frame
from gatenav.perception.model_files import save_weights, write_sidecar
from gatenav.perception.models.decode import decode
from gatenav.perception.offline.export import export_onnx
from gatenav.perception.offline.thresholds import best_threshold, pick_thresholds
from gatenav.perception.registry import build_detector, build_model
from gatenav.perception.runtime import recentre


def _balanced(score, y, t):
    called = np.asarray(score) >= t
    y = np.asarray(y, bool)
    return 0.5 * (called[y].mean() + (~called[~y]).mean())


def test_the_cut_maximises_balanced_accuracy_against_brute_force():
    rng = np.random.default_rng(3)
    for _ in range(20):
        y = rng.random(60) < rng.uniform(0.05, 0.5)  # a rare class, as gate-free frames are
        y[:2] = [True, False]
        score = np.clip(rng.normal(np.where(y, 0.7, 0.4), 0.2), 0, 1)
        t, bal = best_threshold(score, y)
        grid = np.unique(score)
        brute = max(_balanced(score, y, 0.5 * (a + b)) for a, b in zip(grid, grid[1:])
                    if 0.02 <= 0.5 * (a + b) <= 0.98)
        assert bal == pytest.approx(brute) and _balanced(score, y, t) == pytest.approx(brute)


def test_the_visibility_cut_maximises_the_f1_of_unseen_corners_against_brute_force():
    rng = np.random.default_rng(5)
    for _ in range(20):
        y = rng.random(80) > rng.uniform(0.03, 0.3)  # positive = visible; unseen corners are rare
        y[:2] = [True, False]
        score = np.clip(rng.normal(np.where(y, 0.75, 0.35), 0.2), 0, 1)
        t, f1 = best_threshold(score, y, "f1_below")

        def f1_at(c):
            below, unseen = score < c, ~y
            return 2 * (below & unseen).sum() / (below.sum() + unseen.sum())
        grid = np.unique(score)
        brute = max(f1_at(0.5 * (a + b)) for a, b in zip(grid, grid[1:]) if 0.02 <= 0.5 * (a + b) <= 0.98)
        assert f1 == pytest.approx(brute) and f1_at(t) == pytest.approx(brute)
        # it never buys recall with more seen corners called unseen than the balanced cut does
        tb, _ = best_threshold(score, y, "balanced")
        assert t <= tb + 1e-12 or f1_at(t) >= f1_at(tb)
    with pytest.raises(ValueError, match="rule must be"):
        best_threshold([0.1, 0.9], [False, True], "accuracy")


def test_a_split_without_both_classes_keeps_one_half():
    assert best_threshold([0.9, 0.95], [True, True]) == (0.5, None)
    t = pick_thresholds(np.full((3, 4), 0.9), np.array([0.2, 0.8, 0.9]), np.ones((3, 4), bool),
                        np.array([False, True, True]))
    assert t["visible"] == 0.5 and t["present"] == pytest.approx(0.5)  # the cut between 0.2 and 0.8
    assert t["n"] == {"frames": 3, "gate_free": 1, "corners_invisible": 0}


def test_recentre_puts_the_threshold_at_one_half_and_keeps_the_order():
    p = np.linspace(0.01, 0.99, 50)
    for t in (0.1, 0.5, 0.93):
        r = recentre(p, t)
        assert np.all(np.diff(r) > 0)
        assert float(recentre(t, t)) == pytest.approx(0.5)
        np.testing.assert_array_equal(r >= 0.5 - 1e-12, p >= t - 1e-12)
    np.testing.assert_allclose(recentre(p, 0.5), p, atol=1e-12)


@pytest.fixture(scope="module")
def frames():
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, size=(6, 160, 160), dtype=np.uint8)


def test_detectors_apply_the_thresholds_of_their_files(tmp_path, frames):
    torch.manual_seed(0)
    m = build_model("frontnet").eval()
    raw = m(torch.from_numpy(frames[:, None].astype(np.float32) / 255)).detach().numpy()
    _, vis, pres = decode(raw, "regression")
    # cuts that fall between this untrained model's outputs, so both sides are taken
    t = {"present": float(np.median(pres)), "visible": float(np.median(vis))}
    pt = tmp_path / "f.pt"
    save_weights(m, pt, {"thresholds": t})
    onnx_path = export_onnx(m, tmp_path / "f.onnx", "frontnet", thresholds=t)
    write_sidecar(onnx_path)
    for det in (build_detector("frontnet", pt, "float", "torch"), build_detector("frontnet", onnx_path, "float")):
        assert det.present_threshold == pytest.approx(t["present"]) and det.visible_threshold == pytest.approx(t["visible"])
        seen = set()
        for i, img in enumerate(frames):
            est = det.detect(Frame(image=img, timestamp=0.0, intrinsics=None, seq=i))
            want = (vis[i] >= t["visible"]) & (pres[i] >= t["present"])
            np.testing.assert_array_equal(est.visible, want)
            assert (est.confidence >= 0.5) == (pres[i] >= t["present"])
            seen.add(bool(pres[i] >= t["present"]))
        assert seen == {True, False}


def test_a_file_without_thresholds_uses_one_half_and_a_bad_one_is_refused(tmp_path):
    m = build_model("frontnet").eval()
    plain = export_onnx(m, tmp_path / "plain.onnx", "frontnet")
    write_sidecar(plain)
    det = build_detector("frontnet", plain, "float")
    assert det.present_threshold == det.visible_threshold == 0.5
    bad = tmp_path / "bad.pt"
    save_weights(m, bad, {"thresholds": {"present": 1.5}})
    with pytest.raises(ConfigError, match="present must be a probability"):
        build_detector("frontnet", bad, "float", "torch")
    om = onnx.load(str(plain))
    prop = om.metadata_props.add()
    prop.key, prop.value = "gatenav.visible_threshold", "nan"
    onnx.save(om, str(tmp_path / "bad.onnx"))
    write_sidecar(tmp_path / "bad.onnx")
    with pytest.raises(ConfigError, match="visible must be a probability"):
        build_detector("frontnet", tmp_path / "bad.onnx", "float")


def test_cli_picks_the_thresholds_of_shipped_weights_on_a_set_with_gate_free_frames(tmp_path, capsys):
    from gatenav.cli import main
    from gatenav.perception.model_files import load_torch
    from gatenav.perception.offline.datasets.generate import generate_dataset
    from gatenav.perception.offline.datasets.spec import DatasetConfig
    from gatenav.perception.runtime import WEIGHTS_DIR

    d = tmp_path / "val"
    generate_dataset(DatasetConfig(domain="lab", n=16, seed=9, visibility_mix=(0.5, 0, 0, 0, 0.5), no_gate_share=1.0), d)
    out = tmp_path / "with_thresholds.pt"
    assert main(["thresholds", "frontnet", "--weights", str(WEIGHTS_DIR / "frontnet.pt"), "--val", str(d),
                 "--out", str(out)]) == 0
    line = capsys.readouterr().out
    assert "gate present >=" in line and "8 gate-free" in line
    t = load_torch(out)["meta"]["thresholds"]
    assert t["n"] == {"frames": 16, "gate_free": 8, "corners_invisible": 0}
    det = build_detector("frontnet", out, "float", "torch")
    assert det.present_threshold == pytest.approx(t["present"]) and det.visible_threshold == 0.5
    assert main(["thresholds", "frontnet", "--weights", str(tmp_path / "nope.pt"), "--val", str(d),
                 "--out", str(out)]) == 2


def test_cli_picks_the_present_threshold_on_present_val_and_keeps_the_visible_one_of_val(tmp_path):
    from gatenav.cli import main
    from gatenav.perception.model_files import load_torch
    from gatenav.perception.offline.datasets.generate import generate_dataset
    from gatenav.perception.offline.datasets.spec import DatasetConfig
    from gatenav.perception.runtime import WEIGHTS_DIR

    lab, wide = tmp_path / "lab", tmp_path / "wide"
    generate_dataset(DatasetConfig(domain="lab", n=24, seed=9, visibility_mix=(0.6, 0, 0.2, 0, 0.2), no_gate_share=0.5), lab)
    generate_dataset(DatasetConfig(domain="synthetic_wide", n=24, seed=10, visibility_mix=(0.5, 0, 0, 0, 0.5),
                                   no_gate_share=1.0), wide)
    args = ["thresholds", "frontnet", "--weights", str(WEIGHTS_DIR / "frontnet.pt"), "--self-hidden-visible"]
    assert main(args + ["--val", str(lab), "--out", str(tmp_path / "lab.pt")]) == 0
    assert main(args + ["--val", str(lab), str(wide), "--out", str(tmp_path / "pooled.pt")]) == 0
    assert main(args + ["--val", str(lab), "--present-val", str(lab), str(wide), "--out", str(tmp_path / "mixed.pt")]) == 0
    t_lab, t_pool, t_mix = (load_torch(tmp_path / f"{n}.pt")["meta"]["thresholds"] for n in ("lab", "pooled", "mixed"))
    assert t_mix["present"] == t_pool["present"] and t_mix["visible"] == t_lab["visible"]
    assert t_pool["present"] != t_lab["present"] and t_pool["visible"] != t_lab["visible"]  # the sets differ
    assert t_mix["n"]["present_frames"] == 48 and t_mix["n"]["frames"] == 24
    assert "present: max balanced accuracy on" in t_mix["rule"]
    det = build_detector("frontnet", tmp_path / "mixed.pt", "float", "torch")
    assert (det.present_threshold, det.visible_threshold) == (t_mix["present"], t_mix["visible"])
