"""int8 inference computes the exact integer sums the GAP8 computes (runtime.session_options).

onnxruntime's default x86 int8 kernel (uint8 x int8 through VPMADDUBSW) adds pairs of products into a
saturating int16 on CPUs without VNNI, so its results depend on the CPU. The detectors' session options
ask for exact products; these tests check the result against independent truth: numpy's integer
convolution for the first layer, and the whole network against its uint8-weight twin (weights + 128 with
zero point 128: the same integers, through a kernel that cannot saturate).
"""

from __future__ import annotations

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

from gatenav.perception.model_files import WEIGHTS_DIR
from gatenav.perception.runtime import OnnxDetector, session_options

INT8_FILES = ("frontnet_int8.onnx", "fcnn_int8.onnx", "crupi_int8.onnx", "frontnet_hm_int8.onnx")


def _bright_images(n: int, seed: int = 1) -> np.ndarray:
    """Uniform pixels: bright neighbours under large weights, where a saturating int16 pair sum clips."""
    return np.random.default_rng(seed).random((n, 1, 160, 160)).astype(np.float32)


def _session(model: onnx.ModelProto | bytes) -> ort.InferenceSession:
    data = model if isinstance(model, bytes) else model.SerializeToString()
    return ort.InferenceSession(data, session_options(1), providers=["CPUExecutionProvider"])


def _uint8_twin(model: onnx.ModelProto) -> onnx.ModelProto:
    """Every int8 weight (zero point 0) as uint8 with zero point 128: (w + 128) - 128 == w."""
    model = onnx.ModelProto.FromString(model.SerializeToString())
    init = {i.name: i for i in model.graph.initializer}
    moved = 0
    for node in model.graph.node:
        if node.op_type != "DequantizeLinear" or node.input[0] not in init:
            continue
        w = numpy_helper.to_array(init[node.input[0]])
        if w.dtype != np.int8:
            continue
        zp = numpy_helper.to_array(init[node.input[2]])
        assert np.all(zp == 0), "symmetric weights (quantize.py: WeightSymmetric)"
        init[node.input[0]].CopyFrom(numpy_helper.from_array((w.astype(np.int16) + 128).astype(np.uint8), node.input[0]))
        init[node.input[2]].CopyFrom(numpy_helper.from_array((zp.astype(np.int16) + 128).astype(np.uint8), node.input[2]))
        moved += 1
    assert moved > 0
    return model


def test_first_layer_is_the_exact_integer_convolution():
    """Frontnet's stem (5x5, stride 2, 32 channels) as the GAP8 computes it: int32 sums of int8 products,
    the bias, one float32 requantisation with round-half-even. A saturating kernel is off by up to ~77
    levels on these images; rounding of the requantisation may differ by one level at most."""
    model = onnx.load(str(WEIGHTS_DIR / "frontnet_int8.onnx"))
    g = model.graph
    init = {i.name: numpy_helper.to_array(i) for i in g.initializer}
    by_output = {o: n for n in g.node for o in n.output}
    conv = next(n for n in g.node if n.op_type == "Conv")
    quant_out = next(n for n in g.node if n.op_type == "QuantizeLinear" and n.input[0] == conv.output[0])
    x_dq, w_dq = by_output[conv.input[0]], by_output[conv.input[1]]
    sx, zx = float(init[x_dq.input[1]]), int(init[x_dq.input[2]])
    w, sw = init[w_dq.input[0]].astype(np.int64), float(init[w_dq.input[1]])
    bias = init[by_output[conv.input[2]].input[0]].astype(np.int64)
    so, zo = float(init[quant_out.input[1]]), int(init[quant_out.input[2]])
    attrs = {a.name: helper.get_attribute_value(a) for a in conv.attribute}
    assert w.shape[1] == 1 and attrs["strides"] == [2, 2] and attrs["kernel_shape"] == [5, 5]
    g.output.append(helper.make_tensor_value_info(quant_out.output[0], TensorProto.UINT8, None))

    x = _bright_images(4)
    got = _session(model).run([quant_out.output[0]], {g.input[0].name: x})[0].astype(np.int64)

    xq = np.clip(np.rint(x / np.float32(sx)) + zx, 0, 255).astype(np.int64) - zx
    pad = attrs["pads"][0]
    xp = np.pad(xq, ((0, 0), (0, 0), (pad, pad), (pad, pad)))
    h, wd = got.shape[2], got.shape[3]
    acc = np.zeros(got.shape, np.int64)
    for kh in range(5):
        for kw in range(5):
            acc += w[None, :, 0, kh, kw, None, None] * xp[:, :, kh:kh + 2 * h:2, kw:kw + 2 * wd:2]
    acc += bias[None, :, None, None]
    scale = np.float32(sx) * np.float32(sw) / np.float32(so)
    want = np.clip(np.rint(acc.astype(np.float32) * scale) + zo, 0, 255).astype(np.int64)
    diff = np.abs(got - want)
    assert diff.max() <= 1
    assert (diff == 0).mean() > 0.9999


@pytest.mark.parametrize("name", INT8_FILES)
def test_whole_network_equals_its_uint8_weight_twin(name):
    """Every layer exact, for every shipped int8 file: the same integers through a kernel that cannot
    saturate give the same outputs, bit for bit."""
    model = onnx.load(str(WEIGHTS_DIR / name))
    x = _bright_images(8, seed=2)
    inp = model.graph.input[0].name
    got = _session(model).run(None, {inp: x})[0]
    want = _session(_uint8_twin(model)).run(None, {inp: x})[0]
    assert np.array_equal(got, want)


def test_the_runtime_detector_uses_these_options():
    det = OnnxDetector(WEIGHTS_DIR / "frontnet_int8.onnx")
    x = _bright_images(2, seed=3)
    want = _session(onnx.load(str(WEIGHTS_DIR / "frontnet_int8.onnx"))).run(None, {det._input: x})[0]
    assert np.array_equal(det.raw(x), want)


@pytest.mark.parametrize("exact", [True, False])
def test_the_sitl_gap8_takes_the_config_switch(exact):
    from gatenav.config import load_config
    from gatenav.hal.aideck.bytepipe import pipe_pair
    from gatenav.sitl.simulator import Simulation

    cfg = load_config(None, {"sitl.gap8.detector": "cnn", "sitl.sensors.camera.aideck_worker": False,
                             "sitl.sensors.camera.render_workers": 0, "sitl.gap8.int8_exact": exact})
    _, gap8_side = pipe_pair()
    sim = Simulation(cfg, gap8_uart=gap8_side)
    try:
        opts = sim.gap8.detector.session.get_session_options()
        if exact:
            assert opts.get_session_config_entry("session.x64quantprecision") == "1"
        else:
            with pytest.raises(Exception):
                opts.get_session_config_entry("session.x64quantprecision")
    finally:
        sim.close()
