"""Training: the losses go down in a few steps, runs resume, the CLI answers."""

import json

import numpy as np
import pytest
import torch

from gatenav.cli import main
from gatenav.perception.offline.data import TorchAugmenter, images_to_input
from gatenav.perception.registry import build_model
from gatenav.perception.offline.train import TrainConfig, loss_fn, train


def _toy_set(n=16, seed=0):
    """Grey images with a bright square outline; its corners are the labels (TL, BL, BR, TR)."""
    rng = np.random.default_rng(seed)
    imgs = np.full((n, 160, 160), 60, np.uint8)
    corners = np.zeros((n, 4, 2), np.float32)
    for i in range(n):
        u0, v0 = rng.integers(20, 70, size=2)
        s = int(rng.integers(40, 80))
        imgs[i, v0:v0 + s, u0:u0 + 4] = imgs[i, v0:v0 + s, u0 + s - 4:u0 + s] = 220
        imgs[i, v0:v0 + 4, u0:u0 + s] = imgs[i, v0 + s - 4:v0 + s, u0:u0 + s] = 220
        corners[i] = [[u0, v0], [u0, v0 + s], [u0 + s, v0 + s], [u0 + s, v0]]
    return imgs, corners, np.ones((n, 4), bool), np.ones(n, bool)


@pytest.mark.parametrize("name,steps", [("frontnet", 25), ("fcnn", 25)])
def test_a_few_steps_lower_the_loss(name, steps):
    torch.manual_seed(0)
    imgs, corners, vis, present = _toy_set()
    x, c, v, p = images_to_input(imgs), torch.from_numpy(corners), torch.from_numpy(vis), torch.from_numpy(present)
    m = build_model(name)
    opt = torch.optim.Adam(m.parameters(), lr=1e-3)

    def eval_loss():
        m.eval()
        with torch.no_grad():
            return float(loss_fn(m.kind, m(x), c, v, p)[0])

    m.train()
    with torch.no_grad():  # settle the BN running statistics on this set so eval mode is comparable
        for _ in range(5):
            m(x)
    before = eval_loss()
    m.train()
    for _ in range(steps):
        loss, _ = loss_fn(m.kind, m(x), c, v, p)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = eval_loss()
    assert after < 0.8 * before, (before, after)


def test_batched_augmentation_moves_labels_with_pixels():
    img = torch.zeros(6, 1, 160, 160)
    cs = torch.tensor([[40.0, 50.0], [45, 120], [110, 115], [120, 40]]).expand(6, 4, 2).clone()
    for k in range(4):
        img[:, 0, int(cs[0, k, 1]), int(cs[0, k, 0])] = 1.0
    from gatenav.perception.offline.data import TorchAugmentConfig

    aug = TorchAugmenter(TorchAugmentConfig(p_flip=0.5, p_affine=1.0, p_erase=0, p_gamma=0, p_vignette=0, p_blur=0,
                                            p_noise=0, p_motion=0, p_gain=0))
    y, c2, v2 = aug(img, cs, torch.ones(6, 4, dtype=bool), torch.Generator().manual_seed(1))
    yy, xx = torch.meshgrid(torch.arange(-2, 3.0), torch.arange(-2, 3.0), indexing="ij")
    for i in range(6):
        for k in range(4):
            if v2[i, k]:
                u, v = (float(t) for t in c2[i, k])
                iu, iv = round(u), round(v)
                patch = y[i, 0, iv - 2:iv + 3, iu - 2:iu + 3]
                s = float(patch.sum())
                assert s > 0
                assert abs(float((patch * xx).sum()) / s + iu - u) < 0.3
                assert abs(float((patch * yy).sum()) / s + iv - v) < 0.3


def test_train_writes_curves_and_resumes(tiny_lab, tmp_path):
    out = tmp_path / "run"
    cfg = TrainConfig(model="crupi", train=[str(tiny_lab)], out=str(out), epochs=1, batch_size=8, threads=2)
    r1 = train(cfg, log=None)
    assert len(r1["history"]) == 1 and (out / "checkpoint.pt").exists() and (out / "best.pt").exists()
    assert (out / "loss.png").stat().st_size > 1000
    r2 = train(TrainConfig(**{**cfg.__dict__, "epochs": 2}), log=None)  # resumes at epoch 1
    assert [h["epoch"] for h in r2["history"]] == [1, 2]
    assert r2["history"][0] == r1["history"][0]
    assert json.loads((out / "history.json").read_text())["history"][-1]["epoch"] == 2
    # the heads' thresholds are picked on the validation split and written into the best weights
    from gatenav.perception.model_files import load_torch

    t = load_torch(out / "best.pt")["meta"]["thresholds"]
    assert t == r2["thresholds"] and 0 < t["present"] < 1 and 0 < t["visible"] < 1
    assert t["n"]["frames"] == 1  # the last 5 % of 24 images
    # the dummy is fitted, not trained
    rd = train(TrainConfig(model="dummy", train=[str(tiny_lab)], out=str(tmp_path / "d")), log=None)
    assert rd["stopped"] == "fitted"


@pytest.mark.parametrize("cmd", ["train", "eval", "thresholds", "quantize", "export"])
def test_cli_help(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        main([cmd, "--help"])
    assert e.value.code == 0
    assert "usage" in capsys.readouterr().out


def test_cli_usage_errors_exit_2(tmp_path, capsys):
    assert main(["train", "frontnet", "--train", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("gatenav:") and "no manifest.json" in err and "\n" not in err
    assert main(["export", "fcnn", "--weights", str(tmp_path / "x.pt"), "--out", str(tmp_path / "x.onnx")]) == 2
    with pytest.raises(SystemExit) as e:
        main(["train", "resnet", "--train", "x", "--out", "y"])
    assert e.value.code == 2


def test_self_hidden_corners_count_as_visible_in_training_when_asked(oblique_lab, tmp_path):
    """``self_hidden_visible``: the corner loss, the visibility target and the validation RMSE see corner_state 5
    as visible, train and validation alike; the run's history says so."""
    from gatenav.perception.offline.data import load_arrays
    from gatenav.perception.offline.datasets import format as fmt
    from gatenav.perception.offline.train import _split

    state = load_arrays(oblique_lab, extra=("corner_state",))["corner_state"]
    assert (state == fmt.STATE_SELF_HIDDEN).any()
    for flag in (False, True):
        tr, va = _split(TrainConfig(train=[str(oblique_lab)], val=[str(oblique_lab)], self_hidden_visible=flag))
        want = (state == fmt.STATE_VISIBLE) | (flag & (state == fmt.STATE_SELF_HIDDEN))
        np.testing.assert_array_equal(tr["visible"], want)
        np.testing.assert_array_equal(va["visible"], want)
    # only on views with >= 2 visible corners: a self-hidden corner of a view with fewer stays hidden
    nvis = (state == fmt.STATE_VISIBLE).sum(1, keepdims=True)
    _, va = _split(TrainConfig(train=[str(oblique_lab)], val=[str(oblique_lab)], self_hidden_visible=True,
                               self_hidden_min_visible=3))
    want = (state == fmt.STATE_VISIBLE) | ((state == fmt.STATE_SELF_HIDDEN) & (nvis >= 3))
    np.testing.assert_array_equal(va["visible"], want)
    few = (state == fmt.STATE_SELF_HIDDEN) & (nvis < 3)
    assert few.any() and (want & (state == fmt.STATE_SELF_HIDDEN)).any()  # the fixture holds both kinds
    with pytest.raises(Exception, match="self_hidden_min_visible needs self_hidden_visible"):
        train(TrainConfig(model="frontnet", train=[str(oblique_lab)], out=str(tmp_path / "x"),
                          self_hidden_min_visible=2), log=None)
    out = tmp_path / "run"
    r = train(TrainConfig(model="frontnet", train=[str(oblique_lab)], val=[str(oblique_lab)], out=str(out), epochs=1,
                          batch_size=16, threads=2, self_hidden_visible=True), log=None)
    assert json.loads((out / "history.json").read_text())["config"]["self_hidden_visible"] is True
    # the validation RMSE counts the self-hidden corners: it differs from the label's on the same weights
    assert r["history"][0]["val_rmse_px"] > 0


def test_two_gate_views_come_k_times_per_epoch_and_an_old_dataset_is_refused(oblique_lab, tmp_path):
    """``two_gate_repeat`` K: a view with >= 10 pixels of another gate is drawn K times per epoch, every other
    view once; a dataset made before the other_gate_pixels label is refused by name, leaving no run folder."""
    import shutil

    from gatenav.perception.offline.data import load_arrays
    from gatenav.perception.offline.datasets.spec import DatasetError
    from gatenav.perception.offline.train import epoch_views

    a = load_arrays(oblique_lab, extra=("other_gate_pixels",))
    two = a["other_gate_pixels"] >= 10
    assert 0 < two.sum() < len(two)  # the fixture holds both kinds
    counts = np.bincount(epoch_views(a, 3).numpy(), minlength=len(two))
    np.testing.assert_array_equal(counts, np.where(two, 3, 1))
    np.testing.assert_array_equal(epoch_views(a, 1).numpy(), np.arange(len(two)))
    out = tmp_path / "run"
    r = train(TrainConfig(model="frontnet", train=[str(oblique_lab)], val=[str(oblique_lab)], out=str(out), epochs=1,
                          batch_size=16, threads=2, two_gate_repeat=3), log=None)
    assert r["history"][0]["views"] == len(two) + 2 * int(two.sum())
    old = tmp_path / "old"
    shutil.copytree(oblique_lab, old)
    m = json.loads((old / "manifest.json").read_text())
    del m["labels"]["other_gate_pixels"]
    (old / "manifest.json").write_text(json.dumps(m))
    # the views seen through a nearer gate: at least K times, whatever the two-gate repeat
    a = load_arrays(oblique_lab, extra=("other_gate_pixels", "other_gate_distance", "distance"))
    nearer = two & (a["other_gate_distance"] < a["distance"])
    assert nearer.any() and (two & ~nearer).any()
    counts = np.bincount(epoch_views(a, 2, 5).numpy(), minlength=len(two))
    np.testing.assert_array_equal(counts, np.where(nearer, 5, np.where(two, 2, 1)))
    with pytest.raises(DatasetError, match=r"two_gate_repeat needs the other_gate_pixels label, which .*old was made"):
        train(TrainConfig(model="frontnet", train=[str(old)], out=str(tmp_path / "x"), two_gate_repeat=2), log=None)
    assert not (tmp_path / "x").exists()
    m = json.loads((oblique_lab / "manifest.json").read_text())
    del m["labels"]["other_gate_distance"]
    (old / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match=r"nearer_gate_repeat needs the other_gate_distance label"):
        train(TrainConfig(model="frontnet", train=[str(old)], out=str(tmp_path / "x"), nearer_gate_repeat=3), log=None)
    with pytest.raises(Exception, match="two_gate_repeat must be a whole number >= 1"):
        train(TrainConfig(model="frontnet", train=[str(oblique_lab)], out=str(tmp_path / "y"), two_gate_repeat=0),
              log=None)


def test_aux_weight_from_the_command_line_scales_the_heads_loss(tiny_lab, tmp_path):
    """``gatenav train --aux-weight W``: the run's config records W, and the validation loss of the same
    weights is the corner loss plus W times the heads' cross-entropy (the corner part does not move)."""
    import torch

    from gatenav.perception.offline.data import load_arrays, to_tensors
    from gatenav.perception.offline.train import evaluate_loss
    from gatenav.perception.model_files import load_weights
    from gatenav.perception.registry import build_model

    out = tmp_path / "run"
    assert main(["train", "frontnet", "--train", str(tiny_lab), "--out", str(out), "--epochs", "1",
                 "--batch-size", "8", "--threads", "2", "--aux-weight", "3.5"]) == 0
    assert json.loads((out / "history.json").read_text())["config"]["aux_weight"] == 3.5
    m = build_model("frontnet")
    load_weights(m, out / "best.pt")
    data = to_tensors(load_arrays(tiny_lab))
    one, w = (evaluate_loss(m, m.kind, data, torch.device("cpu"), aux_weight=a) for a in (1.0, 3.5))
    assert one["corner_loss"] == w["corner_loss"]
    bce = one["loss"] - one["corner_loss"]
    assert bce > 0 and w["loss"] - w["corner_loss"] == pytest.approx(3.5 * bce, rel=1e-5)
    with pytest.raises(SystemExit) as err:  # argparse: usage, exit 2
        main(["train", "frontnet", "--train", str(tiny_lab), "--out", str(tmp_path / "x"), "--aux-weight", "0"])
    assert err.value.code == 2
