"""int8 layers run as float32 sums of the same integers (perception/float_sums.py): the same bits as the
exact int8 graph on every shipped file, only where float32 sums are exact, and a rewritten graph that
onnxruntime would compute differently is refused."""

from __future__ import annotations

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

from gatenav.perception import float_sums
from gatenav.perception.model_files import WEIGHTS_DIR
from gatenav.perception.runtime import OnnxDetector, session_options

INT8_FILES = ("frontnet_int8.onnx", "fcnn_int8.onnx", "crupi_int8.onnx", "frontnet_hm_int8.onnx")


@pytest.fixture(scope="module")
def lab_images(tmp_path_factory):
    """Lab frames rendered by the SITL camera (16, seed 5) and the same at twice the exposure (clipped)."""
    from gatenav.perception.offline.data import load_arrays
    from gatenav.perception.offline.datasets.generate import generate_dataset
    from gatenav.perception.offline.datasets.spec import DatasetConfig

    d = tmp_path_factory.mktemp("lab")
    generate_dataset(DatasetConfig(domain="lab", n=16, shard_size=16, seed=5), d, workers=1)
    x = load_arrays(d)["image"].astype(np.float32)[:, None] / 255
    return np.concatenate([x, np.minimum(2 * x, 1.0)])


def _session(data: bytes, fast: bool = False) -> ort.InferenceSession:
    kw = {"disabled_optimizers": list(float_sums.DISABLED_OPTIMIZERS)} if fast else {}
    return ort.InferenceSession(data, session_options(1), providers=["CPUExecutionProvider"], **kw)


@pytest.mark.parametrize("name", INT8_FILES)
def test_every_shipped_int8_file_gives_the_same_bits_with_float_sums(name, lab_images):
    data = (WEIGHTS_DIR / name).read_bytes()
    fast, moved = float_sums.rewrite(data)
    assert moved >= 1
    onnx.checker.check_model(onnx.ModelProto.FromString(fast))
    a, b = _session(data), _session(fast, fast=True)
    inp = a.get_inputs()[0].name
    for batch in (lab_images[:1], lab_images[16:17], lab_images[:8], lab_images):  # one by one and batched
        assert np.array_equal(a.run(None, {inp: batch})[0], b.run(None, {inp: batch})[0])
    det = OnnxDetector(WEIGHTS_DIR / name)
    assert det.float_sum_layers == moved
    assert np.array_equal(det.raw(lab_images), a.run(None, {inp: lab_images})[0])


def test_frontnet_moves_its_stem_and_pool_and_keeps_the_rest_int8():
    fast, moved = float_sums.rewrite((WEIGHTS_DIR / "frontnet_int8.onnx").read_bytes())
    g = onnx.ModelProto.FromString(fast).graph
    ops = [n.op_type for n in g.node]
    # the stem (5x5x1, 25 products an output); the 3x3 layers (288 and more) stay int8
    assert moved == 1
    float_convs = [n for n in g.node if n.op_type == "Conv" and n.input[1].startswith("gatenav_float_sums")]
    assert len(float_convs) == 1 and ops.count("Conv") == 7  # the other six still DQ -> Conv -> Q
    first = ops.index("Conv")
    assert ops[first:first + 4] == ["Conv", "MaxPool", "Mul", "QuantizeLinear"]  # the pool on the integer sums
    assert ops.count("MaxPool") == 1


def _one_conv_model(w: np.ndarray, bias: np.ndarray) -> bytes:
    """DQ(x) -> Conv(DQ(w), DQ(b)) -> Q: one QDQ layer as the quantizer writes it."""
    sx, sw, sy = np.float32(1 / 255), np.float32(0.01), np.float32(0.05)
    inits = [
        numpy_helper.from_array(np.array(sx), "sx"), numpy_helper.from_array(np.array(0, np.uint8), "zx"),
        numpy_helper.from_array(w.astype(np.int8), "wq"), numpy_helper.from_array(np.array(sw), "sw"),
        numpy_helper.from_array(np.array(0, np.int8), "zw"),
        numpy_helper.from_array(bias.astype(np.int32), "bq"), numpy_helper.from_array(np.array(sx * sw), "sb"),
        numpy_helper.from_array(np.array(0, np.int32), "zb"),
        numpy_helper.from_array(np.array(sy), "sy"), numpy_helper.from_array(np.array(0, np.uint8), "zy"),
    ]
    nodes = [
        helper.make_node("QuantizeLinear", ["x", "sx", "zx"], ["xq"]),
        helper.make_node("DequantizeLinear", ["xq", "sx", "zx"], ["xd"]),
        helper.make_node("DequantizeLinear", ["wq", "sw", "zw"], ["wd"]),
        helper.make_node("DequantizeLinear", ["bq", "sb", "zb"], ["bd"]),
        helper.make_node("Conv", ["xd", "wd", "bd"], ["y"], pads=[1, 1, 1, 1]),
        helper.make_node("QuantizeLinear", ["y", "sy", "zy"], ["yq"]),
        helper.make_node("DequantizeLinear", ["yq", "sy", "zy"], ["out"]),
    ]
    c = w.shape[1]
    graph = helper.make_graph(nodes, "one", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, c, 12, 12])],
                              [helper.make_tensor_value_info("out", TensorProto.FLOAT, None)], inits)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]).SerializeToString()


def test_a_layer_whose_sums_could_pass_2_to_the_24_stays_int8():
    rng = np.random.default_rng(0)
    w = rng.integers(-127, 128, (4, 8, 3, 3))  # 72 products an output
    small = _one_conv_model(w, np.zeros(4))
    assert float_sums.rewrite(small)[1] == 1
    # the bound by hand: 255 * sum |w| of the worst channel, plus its bias
    assert float_sums.exact_bound(w.astype(np.int8), np.zeros(4, np.int32), 0, np.uint8) == 255 * np.abs(w).reshape(4, -1).sum(1).max()
    big_bias = np.array([0, 0, 2 ** 24 - 100, 0])  # |b| alone nearly at the limit: the sum may not be exact
    assert float_sums.rewrite(_one_conv_model(w, big_bias))[1] == 0
    # more products per output than MAX_SUM_TERMS: left as it is (slower as a float convolution)
    wide = rng.integers(-3, 4, (4, float_sums.MAX_SUM_TERMS // 9 + 1, 3, 3))  # 81 products an output
    assert float_sums.rewrite(_one_conv_model(wide, np.zeros(4)))[1] == 0


def test_the_small_layer_is_exact_on_extreme_inputs():
    w = np.full((4, 8, 3, 3), 127)
    w[1] = -127
    data = _one_conv_model(w, np.array([5, -5, 0, 7]))
    fast, moved = float_sums.rewrite(data)
    assert moved == 1
    a, b = _session(data), _session(fast, fast=True)
    rng = np.random.default_rng(1)
    for x in (np.ones((1, 8, 12, 12), np.float32), rng.random((1, 8, 12, 12), dtype=np.float32) * 3):
        assert np.array_equal(a.run(None, {"x": x})[0], b.run(None, {"x": x})[0])


def test_a_rewritten_graph_whose_bits_differ_is_refused(monkeypatch):
    """The probe images stand between a rewritten graph and the detector: one whose multiplier is off by
    0.1 % (what an optimiser folding it differently would do) is refused, and the file's graph is used."""
    rewrite = float_sums.rewrite

    def off_by_a_little(data, *a, **k):
        fast, moved = rewrite(data, *a, **k)
        m = onnx.ModelProto.FromString(fast)
        t = next(t for t in m.graph.initializer if t.name.endswith("_m"))
        t.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(t) * np.float32(1.001), t.name))
        return m.SerializeToString(), moved

    monkeypatch.setattr(float_sums, "rewrite", off_by_a_little)
    det = OnnxDetector(WEIGHTS_DIR / "frontnet_int8.onnx")
    assert det.float_sum_layers == 0
    x = np.random.default_rng(4).random((2, 1, 160, 160), dtype=np.float32)
    ref = _session((WEIGHTS_DIR / "frontnet_int8.onnx").read_bytes()).run(None, {det._input: x})[0]
    assert np.array_equal(det.raw(x), ref)


def test_float_models_and_the_saturating_kernel_are_left_alone():
    assert OnnxDetector(WEIGHTS_DIR / "frontnet.onnx").float_sum_layers == 0
    assert OnnxDetector(WEIGHTS_DIR / "frontnet_int8.onnx", exact_int8=False).float_sum_layers == 0
    assert OnnxDetector(WEIGHTS_DIR / "frontnet_int8.onnx", float_sums=False).float_sum_layers == 0
