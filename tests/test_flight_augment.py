"""The flight effects of the batched augmentation (issue 13): motion blur from the drone's own motion,
gain drift that clips, sensor noise with the column pattern; drawn from the generator handed in."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from gatenav.perception.offline.data import (BlurCamera, TorchAugmentConfig, TorchAugmenter, blur_px,
                                             directional_blur)
from gatenav.sitl.camera import blur_vector, camera_intrinsics, directional_box_blur
from gatenav.sitl.sensors.config import CameraConfig

OFF = dict(p_flip=0, p_affine=0, p_erase=0, p_gamma=0, p_vignette=0, p_blur=0, p_noise=0, p_motion=0, p_gain=0)


def _only(**on):
    return TorchAugmentConfig(**{**OFF, **on})


@pytest.mark.parametrize("pitch_up,output", [(0.0, "crop"), (20.0, "full")])
def test_blur_vector_is_the_simulators(pitch_up, output):
    cfg = CameraConfig(mount_pitch_up_deg=pitch_up, output=output)
    cam = BlurCamera.from_config(cfg)
    rng = np.random.default_rng(4)
    omega = rng.uniform(-3, 3, (6, 3))
    vel = rng.uniform(-1.5, 1.5, (6, 3))
    depth = rng.uniform(0.5, 4, 6)
    exposure = rng.uniform(0.005, 0.03, 6)
    got = blur_px(cam, torch.tensor(omega), torch.tensor(vel), torch.tensor(depth), torch.tensor(exposure)).numpy()
    for i in range(6):
        c = cfg.model_copy(update={"exposure_s": float(exposure[i])})
        # identity attitude: the world-frame velocity blur_vector takes is the body-frame one
        want = blur_vector(c, camera_intrinsics(c), (0, 0, 0, 1), vel[i], omega[i], float(depth[i]))
        np.testing.assert_allclose(got[i], want, rtol=1e-6, atol=1e-9)
    assert np.abs(got).max() > 2.0  # not a vacuous match


def test_blur_spreads_a_point_along_the_motion_and_keeps_its_centroid():
    x = torch.zeros(2, 1, 64, 64)
    x[:, 0, 30, 33] = 1.0
    d = torch.tensor([[9.0, 4.0], [-3.0, 11.0]])
    y = directional_blur(x, d, taps=13)
    vv, uu = torch.meshgrid(torch.arange(64.0), torch.arange(64.0), indexing="ij")
    for i in range(2):
        m = y[i, 0]
        assert abs(float(m.sum()) - 1.0) < 1e-4
        cu, cv = float((m * uu).sum() / m.sum()), float((m * vv).sum() / m.sum())
        assert abs(cu - 33) < 0.5 and abs(cv - 30) < 0.5
        # second moments: the mass lies along d; K taps evenly over [-0.5, 0.5] d have variance
        # |d|^2 (K + 1) / (12 (K - 1)) along it
        du, dv = uu - cu, vv - cv
        cov = torch.tensor([[float((m * du * du).sum()), float((m * du * dv).sum())],
                            [float((m * du * dv).sum()), float((m * dv * dv).sum())]])
        evals, evecs = torch.linalg.eigh(cov)
        axis = evecs[:, 1]
        dirn = d[i] / d[i].norm()
        assert abs(float(axis @ dirn)) > 0.99
        assert float(evals[1]) == pytest.approx(float(d[i].norm()) ** 2 * 14 / (12 * 12), rel=0.03)
        assert float(evals[0]) < 0.3


@pytest.mark.parametrize("du,dv", [(6.0, 0.0), (0.0, -8.0)])
def test_blur_agrees_with_the_simulators_box_blur(du, dv):
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 255, (48, 56)).astype(np.float32)
    # |d| + 1 taps of whole pixels: where the SITL's rounded taps and the bilinear ones coincide
    want = directional_box_blur(img, du, dv)
    got = directional_blur(torch.from_numpy(img)[None, None], torch.tensor([[du, dv]]), taps=int(abs(du) + abs(dv)) + 1)[0, 0].numpy()
    np.testing.assert_allclose(got, want, atol=1e-3)


def test_augmenter_blur_reaches_the_evaluations_lengths():
    aug = TorchAugmenter()
    d = aug.draw_motion(20000, torch.Generator().manual_seed(0), "cpu").norm(dim=1)
    assert float((d >= 8).float().mean()) > 0.08
    assert float((d >= 12).float().mean()) > 0.02
    assert float(d.median()) < 6  # most frames mildly blurred


def _batch(b=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand((b, 1, 48, 64), generator=g)
    c = torch.rand((b, 4, 2), generator=g) * 40
    return x, c, torch.ones(b, 4, dtype=torch.bool)


def test_gain_above_one_clips_and_labels_stay():
    x, c, v = _batch()
    x[:] = 0.8
    aug = TorchAugmenter(_only(p_gain=1.0, gain=(1.5, 1.7)))
    y, c2, v2 = aug(x, c, v, torch.Generator().manual_seed(1))
    assert torch.equal(y, torch.ones_like(y))
    assert torch.equal(c2, c) and torch.equal(v2, v)


def test_column_pattern_is_constant_down_each_column():
    x, c, v = _batch()
    x[:] = 0.5
    aug = TorchAugmenter(_only(p_noise=1.0, read_noise_dn=(1e-6, 2e-6), max_shot_noise_dn=0.0,
                               max_row_noise_dn=0.0, max_col_noise_dn=3.0))
    y, _, _ = aug(x, c, v, torch.Generator().manual_seed(2))
    off = y - 0.5
    assert float((off - off[:, :, :1, :]).abs().max()) < 1e-4  # the same offset in every row of a column
    assert float(off.std()) > 0.3 / 255  # and there is a pattern


def test_shot_noise_grows_with_the_signal():
    x, c, v = _batch(64)
    x[:, :, :24] = 0.05
    x[:, :, 24:] = 0.95
    aug = TorchAugmenter(_only(p_noise=1.0, read_noise_dn=(1e-6, 2e-6), max_shot_noise_dn=8.0,
                               max_row_noise_dn=0.0, max_col_noise_dn=0.0))
    y, _, _ = aug(x, c, v, torch.Generator().manual_seed(3))
    dark, bright = (y[:, :, :24] - 0.05).std(), (y[:, :, 24:] - 0.95).std()
    assert float(bright) > 3 * float(dark)


@pytest.mark.parametrize("preset", ["flight", "basic"])
def test_all_effects_stay_in_range_are_seeded_and_leave_photometric_labels(preset):
    x, c, v = _batch(32)
    cfg = dataclasses.replace(TorchAugmentConfig.preset(preset), p_flip=0, p_affine=0, p_erase=0)
    aug = TorchAugmenter(cfg)
    y1, c1, v1 = aug(x, c, v, torch.Generator().manual_seed(5))
    y2, _, _ = aug(x, c, v, torch.Generator().manual_seed(5))
    y3, _, _ = aug(x, c, v, torch.Generator().manual_seed(6))
    assert float(y1.min()) >= 0 and float(y1.max()) <= 1
    assert torch.equal(y1, y2) and not torch.equal(y1, y3)
    assert torch.equal(c1, c) and torch.equal(v1, v)


def test_presets():
    assert TorchAugmenter(TorchAugmentConfig.preset("basic")).camera is None
    assert TorchAugmentConfig.preset("flight") == TorchAugmentConfig()
    with pytest.raises(ValueError, match="preset"):
        TorchAugmentConfig.preset("paper")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_runs_on_the_device_with_a_device_generator():
    x, c, v = (t.cuda() for t in _batch(16))
    aug = TorchAugmenter(dataclasses.replace(TorchAugmentConfig(), p_motion=1.0, p_erase=0.5))
    y, c2, v2 = aug(x, c, v, torch.Generator(device="cuda").manual_seed(0))
    assert y.is_cuda and c2.is_cuda and v2.is_cuda
    assert float(y.min()) >= 0 and float(y.max()) <= 1


def test_train_records_the_preset_and_resumes_to_the_same_losses(tiny_lab, tmp_path):
    import json

    from gatenav.hal.config_base import ConfigError
    from gatenav.perception.offline.train import TrainConfig, train

    cfg = TrainConfig(model="crupi", train=[str(tiny_lab)], out=str(tmp_path / "a"), epochs=2, batch_size=8,
                      threads=1)
    straight = train(cfg, log=None)["history"]
    assert json.loads((tmp_path / "a" / "history.json").read_text())["config"]["augment_preset"] == "flight"
    half = TrainConfig(**{**cfg.__dict__, "out": str(tmp_path / "b"), "epochs": 1})
    train(half, log=None)
    resumed = train(TrainConfig(**{**half.__dict__, "epochs": 2}), log=None)["history"]
    assert resumed[1]["train_loss"] == straight[1]["train_loss"]
    assert resumed[1]["val_loss"] == straight[1]["val_loss"]
    basic = train(TrainConfig(**{**cfg.__dict__, "out": str(tmp_path / "c"), "epochs": 1,
                                 "augment_preset": "basic"}), log=None)["history"]
    assert basic[0]["train_loss"] != straight[0]["train_loss"]  # the preset reaches the batches
    with pytest.raises(ConfigError, match="augment_preset"):
        train(TrainConfig(**{**cfg.__dict__, "out": str(tmp_path / "d"), "augment_preset": "paper"}), log=None)


def test_cli_takes_the_preset(tiny_lab, tmp_path):
    import json

    from gatenav.cli import main

    out = tmp_path / "run"
    assert main(["train", "crupi", "--train", str(tiny_lab), "--out", str(out), "--epochs", "1",
                 "--batch-size", "8", "--augment", "basic"]) == 0
    assert json.loads((out / "history.json").read_text())["config"]["augment_preset"] == "basic"
