"""Frontnet's aux head shapes and ``gatenav heads`` (refitting them on the frozen backbone)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from gatenav.hal.config_base import ConfigError
from gatenav.perception.model_files import load_torch, save_torch, save_weights
from gatenav.perception.models.frontnet import Frontnet
from gatenav.perception.offline.counting import count
from gatenav.perception.offline.heads import HeadsConfig, _fold_standardisation, refit_heads
from gatenav.perception.registry import build_model, load_torch_model


@pytest.fixture(scope="module")
def with_negatives(tmp_path_factory):
    """36 lab images, a third of them with no visible corner (gate-free or bars only)."""
    from gatenav.perception.offline.datasets.generate import generate_dataset
    from gatenav.perception.offline.datasets.spec import DatasetConfig

    d = tmp_path_factory.mktemp("neg")
    generate_dataset(DatasetConfig(domain="lab", n=36, shard_size=36, seed=5, visibility_mix=(0.6, 0.0, 0.1, 0.0, 0.3),
                                   no_gate_share=0.5), d, workers=1)
    return d


def test_the_two_head_shapes_and_the_pooled_one_is_what_it_was():
    assert build_model("frontnet").aux_head == "pooled"
    spatial = Frontnet(aux_head="spatial")
    # conv 1x1 128 -> 8 on 5 x 5, linear 200 -> 32, linear 32 -> 5
    assert count(spatial, include_aux=True)["params"] == 322_280 + (128 * 8 + 8) + (200 * 32 + 32) + (32 * 5 + 5)
    assert count(spatial, include_aux=True)["macs"] == 23_577_600 + 25 * 8 * 128 + 200 * 32 + 32 * 5
    pooled = Frontnet(aux_head="pooled")
    assert count(pooled, include_aux=True)["params"] == 322_280 + 645
    # the pooled head computes what the files before it hold: a linear layer on the features' spatial mean
    torch.manual_seed(0)
    pooled.eval()
    x = torch.rand(3, 1, 160, 160)
    f = pooled.features(x)
    lin = pooled.aux[2]
    want = f.mean(dim=(2, 3)) @ lin.weight.T + lin.bias
    torch.testing.assert_close(pooled(x)[:, 8:], want, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="aux head must be one of pooled, spatial"):
        Frontnet(aux_head="round")


def test_weights_load_into_the_head_shape_they_hold(tmp_path):
    """A file of the old layout (``aux.weight``: a bare Linear after the pool) loads into a spatial
    Frontnet as the pooled head with its values; a spatial file loads into a pooled one."""
    torch.manual_seed(1)
    old = Frontnet(aux_head="pooled").eval()
    state = {k: v for k, v in old.state_dict().items()}
    state["aux.weight"], state["aux.bias"] = state.pop("aux.2.weight"), state.pop("aux.2.bias")
    save_torch({"model": state, "meta": {}}, tmp_path / "old.pt")
    m = Frontnet(aux_head="spatial")
    m.load_state_dict(load_torch(tmp_path / "old.pt")["model"])
    assert m.aux_head == "pooled"
    m.eval()
    x = torch.rand(2, 1, 160, 160)
    torch.testing.assert_close(m(x), old(x))
    spatial = Frontnet(aux_head="spatial").eval()
    save_weights(spatial, tmp_path / "spatial.pt")
    m = Frontnet(aux_head="pooled")
    m.load_state_dict(load_torch(tmp_path / "spatial.pt")["model"])
    assert m.aux_head == "spatial"
    torch.testing.assert_close(m.eval()(x), spatial(x))


@pytest.mark.parametrize("layer", [nn.Conv2d(6, 4, 1), nn.Linear(6, 4)], ids=["conv1x1", "linear"])
def test_the_standardisation_folds_into_the_first_layer(layer):
    torch.manual_seed(2)
    mu, sd = torch.randn(6), torch.rand(6) + 0.5
    x = torch.randn(5, 6, 3, 3) if isinstance(layer, nn.Conv2d) else torch.randn(5, 6)
    shape = (1, 6, 1, 1) if x.dim() == 4 else (1, 6)
    with torch.no_grad():
        want = layer((x - mu.view(shape)) / sd.view(shape))
        _fold_standardisation(layer, mu, sd)
        torch.testing.assert_close(layer(x), want, rtol=1e-5, atol=1e-5)


def test_refitting_the_heads_keeps_the_corners_and_learns_the_negatives(tmp_path, tiny_lab, with_negatives):
    """The corners (outputs 0..7) stay the input file's bit for bit; the new head fits its training frames
    better than the head it replaced did on them; the thresholds and how the head was made are in the
    file; the same seed gives the same head."""
    from gatenav.perception.models.decode import decode
    from gatenav.perception.offline.data import images_to_input, load_arrays
    from gatenav.perception.offline.train import TrainConfig, train

    train(TrainConfig(model="frontnet", train=(str(tiny_lab),), out=str(tmp_path / "run"), epochs=1, batch_size=12,
                      augment=False))
    src = tmp_path / "run" / "best.pt"
    cfg = HeadsConfig(train=(str(with_negatives),), val=(str(with_negatives),), aux_head="spatial", epochs=100,
                      lr=1e-2, augment_passes=1)
    r = refit_heads("frontnet", src, cfg, tmp_path / "h.pt")
    r2 = refit_heads("frontnet", src, cfg, tmp_path / "h2.pt")
    a = load_torch_model("frontnet", src)
    b = load_torch_model("frontnet", tmp_path / "h.pt")
    assert a.aux_head == "pooled" and b.aux_head == "spatial"
    data = load_arrays([with_negatives])
    x = images_to_input(data["image"])
    with torch.no_grad():
        oa, ob = a(x).numpy(), b(x).numpy()
    np.testing.assert_array_equal(oa[:, :8], ob[:, :8])
    ck, ck2 = load_torch(tmp_path / "h.pt"), load_torch(tmp_path / "h2.pt")
    for k, v in ck["model"].items():
        assert torch.equal(v, ck2["model"][k]), k

    def bce(out):
        target = np.concatenate([data["visible"], data["gate_present"][:, None]], 1).astype(np.float64)
        p = np.clip(1 / (1 + np.exp(-out[:, 8:].astype(np.float64))), 1e-7, 1 - 1e-7)
        return float(-(target * np.log(p) + (1 - target) * np.log(1 - p)).mean())

    assert bce(ob) < 0.6 * bce(oa)
    _, vis, pres = decode(ob, "regression")
    gp = data["gate_present"].astype(bool)
    assert gp.any() and (~gp).any()
    t = ck["meta"]["thresholds"]
    assert t == r["thresholds"] and 0 < t["present"] < 1 and 0 < t["visible"] < 1
    # balanced accuracy of "present" on its own training frames (the replaced head, trained on the paper's
    # mix, says the same for every frame: 0.5)
    called = pres >= t["present"]
    assert 0.5 * (called[gp].mean() + (~called[~gp]).mean()) >= 0.8
    assert ck["meta"]["heads"]["aux_head"] == "spatial" and ck["meta"]["heads"]["from"] == "best.pt"
    assert r["fit"]["best_val_loss"] == r2["fit"]["best_val_loss"]


def test_the_heads_command_refuses_what_it_cannot_refit(tmp_path, tiny_lab, capsys):
    from gatenav.cli import main

    (tmp_path / "f.onnx").write_bytes(b"x")
    assert main(["heads", "frontnet", "--weights", str(tmp_path / "f.onnx"), "--train", str(tiny_lab),
                 "--val", str(tiny_lab), "--out", str(tmp_path / "o.pt")]) == 2
    assert "heads error: --weights must be float torch weights (.pt)" in capsys.readouterr().err
    save_weights(build_model("fcnn"), tmp_path / "fcnn.pt")
    assert main(["heads", "frontnet", "--weights", str(tmp_path / "fcnn.pt"), "--train", str(tiny_lab),
                 "--val", str(tiny_lab), "--out", str(tmp_path / "o.pt")]) == 2
    assert "does not hold frontnet weights" in capsys.readouterr().err


def test_the_usable_target_is_visible_and_placed_within_the_distance(tiny_lab):
    """``usable_px``: a corner is taught visible when the label says so *and* the frozen regressor's corner on
    that input lies within the distance; the distances are the ones the network's decoded output gives."""
    from gatenav.perception.models.decode import decode
    from gatenav.perception.offline.data import images_to_input, load_arrays, to_tensors
    from gatenav.perception.offline.heads import _target_visible, backbone_features

    torch.manual_seed(3)
    model = build_model("frontnet").eval()
    data = to_tensors(load_arrays([tiny_lab]))
    f, vis, err = backbone_features(model, data, batch_size=7)  # batches that do not divide the set
    assert f.shape == (len(data["image"]), 128, 5, 5) and torch.equal(vis, data["visible"])
    with torch.no_grad():
        corners, _, _ = decode(model(images_to_input(data["image"])).numpy(), "regression")
    want = np.linalg.norm(corners - data["corners"].numpy(), axis=-1)
    v = vis.numpy()
    np.testing.assert_allclose(err.numpy()[v], want[v], rtol=1e-4, atol=1e-3)
    assert torch.equal(_target_visible(vis, err, None), vis)
    cut = float(err[vis].median())
    usable = _target_visible(vis, err, cut)
    assert not (usable & ~vis).any()  # never a corner the label calls unseen
    assert 0 < int(usable.sum()) < int(vis.sum())
    assert torch.equal(usable, vis & (err < cut))


def test_self_hidden_corners_are_taught_visible_when_asked(oblique_lab):
    """``self_hidden_visible``: the head's target, train and validation, is visible or self-hidden
    (corner_state 5); without it the label's visible."""
    from gatenav.perception.offline.data import load_arrays
    from gatenav.perception.offline.datasets import format as fmt
    from gatenav.perception.offline.heads import fit_heads

    d = oblique_lab
    state = load_arrays(d, extra=("corner_state",))["corner_state"]
    assert (state == fmt.STATE_SELF_HIDDEN).any()
    torch.manual_seed(0)
    for flag in (False, True):
        cfg = HeadsConfig(train=(str(d),), val=(str(d),), epochs=1, self_hidden_visible=flag)
        val = fit_heads(build_model("frontnet"), cfg)["val"]
        want = (state == fmt.STATE_VISIBLE) | (flag & (state == fmt.STATE_SELF_HIDDEN))
        np.testing.assert_array_equal(val["visible"].numpy(), want)
    # only on views with >= 3 visible corners: a self-hidden corner of a view with fewer stays hidden
    cfg = HeadsConfig(train=(str(d),), val=(str(d),), epochs=1, self_hidden_visible=True, self_hidden_min_visible=3)
    val = fit_heads(build_model("frontnet"), cfg)["val"]
    nvis = (state == fmt.STATE_VISIBLE).sum(1, keepdims=True)
    want = (state == fmt.STATE_VISIBLE) | ((state == fmt.STATE_SELF_HIDDEN) & (nvis >= 3))
    np.testing.assert_array_equal(val["visible"].numpy(), want)
    with pytest.raises(ConfigError, match="needs self_hidden_visible"):
        fit_heads(build_model("frontnet"), HeadsConfig(train=(str(d),), val=(str(d),), self_hidden_min_visible=2))


def test_the_self_hidden_flag_refuses_a_dataset_made_before_the_state(tmp_path, tiny_lab, capsys):
    import json
    import shutil

    from gatenav.cli import main

    old = tmp_path / "old"
    shutil.copytree(tiny_lab, old)
    m = json.loads((old / "manifest.json").read_text())
    m["labels"]["corner_state"].pop("5")
    (old / "manifest.json").write_text(json.dumps(m))
    save_weights(build_model("frontnet"), tmp_path / "f.pt")
    w = ["--weights", str(tmp_path / "f.pt")]
    for cmd in (["heads", "frontnet", "--train", str(tiny_lab)] + w, ["thresholds", "frontnet"] + w,
                ["train", "frontnet", "--train", str(tiny_lab), "--init", str(tmp_path / "f.pt")]):
        assert main(cmd + ["--val", str(old), "--self-hidden-visible", "--out", str(tmp_path / "o.pt")]) == 2
        err = capsys.readouterr().err
        assert f"{old} was made before self-hidden corners" in err and "run the command that made it again" in err
    assert not (tmp_path / "o.pt").exists()
