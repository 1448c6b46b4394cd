"""The detectors' sizes and costs (the paper's counts), output shapes and read-outs, and their registry."""

import numpy as np
import pytest
import torch

from gatenav.perception.offline.counting import count, receptive_field
from gatenav.perception.offline.evaluate import metrics, rmse_px
from gatenav.perception.offline.export import fold_batchnorm
from gatenav.perception import registry
from gatenav.perception.registry import (DetectorSpec, build_model, canonical_name, detector_choices, detector_names,
                                         shipped_detector_names,
                                         detector_spec, model_id, register_detector)
from gatenav.perception.models.decode import decode, gaussian_heatmaps, heatmap_argmax


def test_frontnet_counts_are_the_papers():
    c = count(build_model("frontnet"))
    assert c["params"] == 322_280  # paper: 322k
    assert c["macs"] == 23_577_600  # conv + linear; paper 23.87 MMAC
    assert c["macs_with_bn"] == 23_827_200
    assert round(c["memory_mib"], 2) == 5.14  # the paper's memory column
    # our aux head (pooled, the default): linear 128 -> 5 after the global pool
    aux = count(build_model("frontnet"), include_aux=True)
    assert aux["params"] == 322_280 + 128 * 5 + 5 and aux["macs"] == 23_577_600 + 128 * 5


def test_fcnn_meets_the_papers_figures():
    m = build_model("fcnn")
    c = count(m)
    assert 37_000 <= c["params"] <= 39_000  # paper ~38k
    assert 23.0e6 <= c["macs"] <= 23.6e6  # paper 23.3 MMAC
    assert receptive_field(m) >= 88


def test_crupi_meets_the_papers_figures():
    m = build_model("crupi")
    c = count(m)
    assert 6_300 <= c["params"] <= 6_700  # ~6.5k
    assert 7.7e6 <= c["macs"] <= 8.1e6  # ~7.9 MMAC
    assert receptive_field(m) == 40


def test_dummy_has_no_parameters_and_aliases():
    assert count(build_model("dummy"))["params"] == 0
    assert canonical_name("cnn") == "frontnet"
    ids = [model_id(n) for n in detector_names()]
    assert len(set(ids)) == len(ids) and 0 not in ids  # 0 is the oracle
    with pytest.raises(KeyError):
        canonical_name("resnet")


@pytest.mark.parametrize("name,shape", [("frontnet", (3, 13)), ("fcnn", (3, 4, 20, 20)), ("crupi", (3, 4, 20, 20)),
                                        ("dummy", (3, 13))])
def test_output_shapes(name, shape):
    m = build_model(name).eval()
    with torch.no_grad():
        out = m(torch.rand(3, 1, 160, 160))
    assert tuple(out.shape) == shape
    corners, vis, present = decode(out.numpy(), m.kind)
    assert corners.shape == (3, 4, 2) and vis.shape == (3, 4) and present.shape == (3,)


def test_argmax_rescaling_on_a_synthetic_heatmap():
    maps = np.zeros((1, 4, 20, 20), dtype=np.float32)
    maps[0, 0, 0, 0] = 1.0  # top-left cell -> (0, 0)
    maps[0, 1, 19, 0] = 0.9  # bottom-left -> (0, 159)
    maps[0, 2, 19, 19] = 0.8  # -> (159, 159)
    maps[0, 3, 10, 5] = 0.7  # row 10, column 5 -> u = 5 * 159 / 19, v = 10 * 159 / 19
    corners, peak = heatmap_argmax(maps)
    np.testing.assert_allclose(corners[0], [[0, 0], [0, 159], [159, 159], [5 * 159 / 19, 10 * 159 / 19]])
    np.testing.assert_allclose(peak[0], [1.0, 0.9, 0.8, 0.7])
    # Gaussian targets read back within half a cell, invisible corners give empty maps
    c = np.array([[[12.3, 20.0], [14.0, 140.2], [150.0, 138.0], [147.7, 18.5]]])
    vis = np.array([[True, True, True, False]])
    t = gaussian_heatmaps(c, vis)
    back, pk = heatmap_argmax(t)
    assert np.abs(back[0, :3] - c[0, :3]).max() <= 0.5 * 159 / 19 + 1e-9
    assert pk[0, 3] == 0 and (pk[0, :3] > 0.5).all()


def test_dummy_rmse_equals_the_label_spread():
    rng = np.random.default_rng(0)
    n = 400
    corners = rng.normal([[40, 40], [40, 120], [120, 120], [120, 40]], 9.0, size=(n, 4, 2))
    visible = rng.random((n, 4)) > 0.2
    present = visible.any(1)
    m = build_model("dummy").fit(corners, visible, present)
    pred, _, _ = decode(m(torch.zeros(n, 1, 160, 160)).detach().numpy(), "regression")
    # spread: per corner, the RMS deviation of its visible labels from their mean, pooled over coordinates
    dev2 = [((corners[visible[:, k], k] - corners[visible[:, k], k].mean(0)) ** 2) for k in range(4)]
    spread = np.sqrt(np.concatenate(dev2).mean())
    assert rmse_px(pred, corners, visible) == pytest.approx(spread, rel=1e-5)
    r = metrics(pred, np.ones((n, 4)), np.ones(n), {"corners": corners, "visible": visible, "gate_present": present})
    assert r["rmse_px"] == pytest.approx(spread, rel=1e-5)
    assert sum(v["n"] for v in r["rmse_by_visible"].values()) == n


@pytest.mark.parametrize("name", ["frontnet", "fcnn"])
def test_folding_batchnorm_keeps_the_output(name):
    torch.manual_seed(0)
    m = build_model(name)
    for mod in m.modules():  # non-trivial BN statistics
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.uniform_(-0.2, 0.2)
            mod.running_var.uniform_(0.5, 2.0)
            mod.weight.data.uniform_(0.5, 1.5)
            mod.bias.data.uniform_(-0.1, 0.1)
    m.eval()
    f = fold_batchnorm(m)
    assert not any(isinstance(x, torch.nn.BatchNorm2d) for x in f.modules())
    x = torch.rand(2, 1, 160, 160)
    with torch.no_grad():
        torch.testing.assert_close(f(x), m(x), rtol=1e-4, atol=1e-4)


def test_the_registry_holds_names_aliases_ids_kinds_and_precisions():
    assert detector_names() == ("frontnet", "fcnn", "crupi", "dummy", "frontnet_hm")
    assert shipped_detector_names() == ("frontnet", "fcnn", "crupi", "dummy", "frontnet_hm")
    assert detector_choices() == ("frontnet", "cnn", "fcnn", "crupi", "dummy", "frontnet_hm")
    assert detector_choices("int8") == ("frontnet", "cnn", "fcnn", "crupi", "frontnet_hm")  # the dummy: float only
    assert [detector_spec(n).kind for n in detector_names()] == ["regression", "heatmap", "heatmap", "regression",
                                                                 "regression"]
    assert all(build_model(n).kind == detector_spec(n).kind for n in detector_names())
    assert model_id("cnn", "int8") == 0x101 and model_id("crupi") == 3
    with pytest.raises(ValueError, match="taken"):
        register_detector(DetectorSpec("cnn", 9, "gatenav.perception.models.dummy:DummyDetectorNet"))
    with pytest.raises(ValueError, match="model_id 2 must be new"):
        register_detector(DetectorSpec("other", 2, "gatenav.perception.models.dummy:DummyDetectorNet"))
    assert detector_names() == ("frontnet", "fcnn", "crupi", "dummy", "frontnet_hm")  # refused ones leave no trace


def _subparser(parser, name):
    import argparse

    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices[name]


def _option(parser, dest):
    return next(a for a in parser._actions if a.dest == dest)


def _cli_offers():
    from gatenav.cli import build_parser

    p = build_parser()
    return ({cmd: tuple(_option(_subparser(p, cmd), "model").choices) for cmd in ("train", "export", "quantize")},
            _option(_subparser(p, "eval"), "models").default, _option(_subparser(p, "fly"), "detector").help)


def test_the_cli_offers_exactly_the_registry(monkeypatch):
    from gatenav.config import load_config

    choices, eval_default, fly_help = _cli_offers()
    assert choices == {"train": detector_choices(), "export": detector_choices(), "quantize": detector_choices("int8")}
    assert eval_default == ",".join(shipped_detector_names())
    assert fly_help.split(": ", 1)[1].startswith(", ".join(("oracle",) + detector_choices()) + " (")
    # a network registered at run time is offered everywhere, and a config may fly it
    monkeypatch.setattr(registry, "_DETECTORS", dict(registry._DETECTORS))
    monkeypatch.setattr(registry, "_ALIASES", dict(registry._ALIASES))
    register_detector(DetectorSpec("tiny", 9, "gatenav.perception.models.dummy:DummyDetectorNet", ("float",), ("t",)))
    choices, eval_default, fly_help = _cli_offers()
    assert choices["train"][-2:] == ("tiny", "t") and "tiny" not in choices["quantize"]
    assert eval_default.endswith(",tiny") and "frontnet_hm, tiny, t (" in fly_help
    assert load_config(None, {"sitl.gap8.detector": "t"}).sitl.gap8.detector == "t"
    assert canonical_name("t") == "tiny" and model_id("t", "int8") == 0x109
