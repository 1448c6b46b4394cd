"""frontnet_hm (models/frontnet_hm.py): the read-out inverts the training targets and looks only near the
regressed corner, a Frontnet file initialises it, its loss trains it, and it exports to the regression layout
every tool reads."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gatenav.perception.models.decode import CENTRE, SCALE
from gatenav.perception.offline import counting
from gatenav.perception.offline.train import loss_fn
from gatenav.perception.registry import build_model, detector_spec, shipped_detector_names


def _targets(corners: torch.Tensor, side: int = 10, cell: float = 16.0):
    """One-hot logits at each corner's cell and the offsets that put it back: what the loss asks for."""
    b = corners.shape[0]
    cu = corners / cell
    j, i = cu[..., 0].floor().clamp(0, side - 1), cu[..., 1].floor().clamp(0, side - 1)
    idx = (i * side + j).long()
    logits = torch.full((b, 4, side * side), -10.0)
    logits.scatter_(2, idx[..., None], 10.0)
    offsets = torch.zeros(b, 4, 2, side * side)
    off = cu - torch.stack([j, i], dim=-1) - 0.5
    offsets.scatter_(3, idx[:, :, None, None].expand(b, 4, 2, 1), off[..., None])
    return logits, offsets


def test_the_read_out_returns_the_corner_the_targets_encode():
    m = build_model("frontnet_hm").eval()
    rng = np.random.default_rng(0)
    corners = torch.from_numpy(rng.uniform(0.0, 159.99, size=(16, 4, 2))).float()
    logits, offsets = _targets(corners)
    out = m._read_out(logits, offsets).reshape(-1, 4, 2) * SCALE + CENTRE
    assert torch.allclose(out, corners, atol=1e-3)
    # and the loss is at its floor there: no offset error, a near-zero cross-entropy
    v = torch.ones(16, 4, dtype=torch.bool)
    reg = ((corners - CENTRE) / SCALE).reshape(16, 8)
    _, corner = loss_fn("heatmap_offset", (logits, offsets, torch.zeros(16, 5), reg), corners, v, torch.ones(16))
    assert float(corner) < 1e-3


def test_the_heatmap_picks_only_near_the_regressed_corner():
    m = build_model("frontnet_hm").eval()
    corners = torch.tensor([[[40.0, 40.0], [120.0, 40.0], [120.0, 120.0], [40.0, 120.0]]])
    logits, offsets = _targets(corners)
    logits[0, 0, 9 * 10 + 9] = 50.0  # a stronger peak far from corner 0 (cell (9, 9), 100 px away)
    reg = ((corners + 10.0 - CENTRE) / SCALE).reshape(1, 8)  # the regression 14 px off: the right cell is a neighbour
    m.window = 1
    near = m._read_out(logits, offsets, reg).reshape(4, 2) * SCALE + CENTRE
    assert torch.allclose(near, corners[0], atol=1e-3)
    m.window = -1
    anywhere = m._read_out(logits, offsets, reg).reshape(4, 2) * SCALE + CENTRE
    assert anywhere[0].tolist() == pytest.approx([152.0, 152.0], abs=1e-3)  # cell (9, 9)'s centre


def test_a_frontnet_file_initialises_all_but_the_heatmap_head():
    fn = build_model("frontnet")
    torch.manual_seed(3)
    for prm in fn.parameters():
        prm.data.normal_()
    hm = build_model("frontnet_hm")
    head0 = hm.head[0].weight.detach().clone()
    hm.load_state_dict(fn.state_dict())
    assert torch.equal(hm.block3[1][0].weight, fn.block3[1][0].weight)
    assert torch.equal(hm.aux[2].weight, fn.aux[2].weight)
    assert torch.equal(hm.fc.weight, fn.fc.weight)  # the regression that proposes the corners
    assert torch.equal(hm.head[0].weight, head0)  # left as it was
    bad = dict(fn.state_dict())
    del bad["block2.0.0.weight"]
    with pytest.raises(RuntimeError, match="block2.0.0.weight"):
        hm.load_state_dict(bad)


def test_its_cost_is_the_papers_budget_and_its_weights_ship():
    c = counting.count(build_model("frontnet_hm").eval())
    assert 23.0e6 < c["macs"] < 24.5e6  # the paper's Frontnet: 23.87 MMAC
    assert detector_spec("frontnet_hm").kind == "regression"
    assert "frontnet_hm" in shipped_detector_names()


def test_the_loss_trains_the_corner_head():
    """A few steps on one batch of random images with fixed corners bring the heatmap's read-out to them."""
    torch.manual_seed(0)
    m = build_model("frontnet_hm")
    m.window = -1  # the heatmap's own read-out (the regression, from scratch, learns slower)
    x = torch.rand(8, 1, 160, 160)
    corners = torch.from_numpy(np.random.default_rng(1).uniform(10, 150, size=(8, 4, 2))).float()
    v = torch.ones(8, 4, dtype=torch.bool)

    def error() -> float:
        m.eval()
        with torch.no_grad():
            e = (m(x)[:, :8].reshape(-1, 4, 2) * SCALE + CENTRE - corners).norm(dim=-1)
        m.train()
        return float(e.median())

    before = error()
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    for _ in range(60):
        loss, _ = loss_fn("heatmap_offset", m.forward_train(x), corners, v, torch.ones(8))
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = error()
    assert after < 8.0 and after < 0.3 * before, (before, after)  # within half a cell


def test_it_exports_to_the_regression_layout(tmp_path):
    import onnxruntime as ort

    from gatenav.perception.offline.export import export_onnx

    m = build_model("frontnet_hm").eval()
    export_onnx(m, tmp_path / "hm.onnx", "frontnet_hm")
    s = ort.InferenceSession(str(tmp_path / "hm.onnx"))
    x = np.random.default_rng(2).random((2, 1, 160, 160), dtype=np.float32)
    got = s.run(None, {s.get_inputs()[0].name: x})[0]
    want = m(torch.from_numpy(x)).detach().numpy()
    assert got.shape == (2, 13)
    assert np.abs(got - want).max() < 1e-3


def test_int8_keeps_the_read_out_in_float(tmp_path):
    """quantize.read_out_nodes: Frontnet's is its output Concat alone (the shipped int8 files stay as they
    were made); frontnet_hm's is its argmax and cell arithmetic, and no weighted layer."""
    import onnx

    from gatenav.perception.model_files import WEIGHTS_DIR
    from gatenav.perception.offline.export import export_onnx
    from gatenav.perception.offline.quantize import read_out_nodes

    fm = onnx.load(str(WEIGHTS_DIR / "frontnet.onnx"))
    assert [n.op_type for n in fm.graph.node if n.name in read_out_nodes(fm)] == ["Concat"]
    export_onnx(build_model("frontnet_hm").eval(), tmp_path / "hm.onnx", "frontnet_hm")
    hm = onnx.load(str(tmp_path / "hm.onnx"))
    ops = {n.op_type for n in hm.graph.node if n.name in read_out_nodes(hm)}
    assert {"ArgMax", "GatherElements", "Concat"} <= ops and not ops & {"Conv", "Gemm", "Resize"}
