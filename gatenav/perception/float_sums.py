"""int8 convolutions run as float32 convolutions of the same integers, where float32 sums them exactly.

Why: onnxruntime's exact int8 convolution on x86 without VNNI (``runtime.X64_QUANT_PRECISION``, uint8 x
uint8) is slow where a layer sums few products: the first layer of a 1-channel image (Frontnet's stem: 25
products an output) took ~40 % of Frontnet's inference, and the FCNN's and Crupi's small-channel layers most
of theirs. A float32 convolution of the integers themselves is far faster there and gives the same sums,
bit for bit, whenever every partial sum is an integer below 2^24 (float32's 24-bit significand: each product
and each partial sum is then represented exactly, in any order and with FMA):

    max |x - zx| * sum_k |w_ck| + |b_c| < 2^24   for every output channel c

(``exact_bound``; Frontnet's largest layer: 5.7e6 < 1.68e7). Such a QDQ group, DQ(x) -> Conv(DQ(w), DQ(b))
-> Q(y), becomes

    DQ(x_q, scale 1, zx) -> Conv(w_q, b_q as float32) [-> MaxPool] -> Mul(M) -> Q(scale 1, zy)

with M = float32(sx * sw) / sy in float32, the multiplier onnxruntime's QLinearConv requantises its int32 sum
with (``float(acc) * M``, round half to even, saturate: QuantizeLinear at scale 1 does the same). A MaxPool
between two Qs of the same scale (Q -> DQ -> MaxPool -> Q) moves onto the sums before the multiplier: max
commutes with a positive multiplier and with rounding, both monotonic, and pooling the float sums keeps
onnxruntime in its fast NCHWc layout (pooling the uint8 tensor in NCHW was 1.3 ms). onnxruntime's
``ConvMulFusion`` is kept off for such a graph (``DISABLED_OPTIMIZERS``): it may fold the Mul into the weights,
which are then no longer integers (a first version of this rewrite, on onnxruntime 1.32, changed 23 % of
Frontnet's stem outputs so).

Only layers that sum at most ``MAX_SUM_TERMS`` products are moved (measured, docs/models.md, "int8 run as
float sums"): with the caches cold, as in flight, Frontnet with its 5x5x1 stem moved ran 0.90-1.02 ms against
0.95-1.13 with its 3x3x32 layers moved too and 1.21-1.29 for the file's graph; the FCNN and Crupi gain most from
their layers of up to 72 products, and nothing more from the larger ones. ``runtime.OnnxDetector`` builds the rewritten graph next to the original and uses it
only if both give the same bits on fixed probe images, so an onnxruntime whose optimiser fuses differently
falls back to the original graph; ``tests/test_float_sums.py`` compares every shipped int8 file on real images.

The ONNX protobuf classes come from the onnx package's generated module loaded on its own (``_onnx_pb``):
``import onnx`` costs ~1.5 s (its ml_dtypes import), every AI-deck worker's start-up.
"""

from __future__ import annotations

import importlib.util
import os

import numpy as np

MAX_SUM_TERMS = 72  # products per output (C_in x kh x kw) up to which a layer runs as float sums
EXACT_LIMIT = 2 ** 24  # float32 represents every integer below this
DISABLED_OPTIMIZERS = ("ConvMulFusion",)
_ONE = "gatenav_float_sums_one"

# TensorProto.DataType codes (onnx/onnx.proto) of the tensors a QDQ model holds
_DTYPES = {1: np.float32, 2: np.uint8, 3: np.int8, 6: np.int32}
_CODES = {np.dtype(v): k for k, v in _DTYPES.items()}

_pb_module = None


def _onnx_pb():
    """onnx's generated protobuf module (ModelProto, NodeProto, ...), without the onnx package's import."""
    global _pb_module
    if _pb_module is None:
        spec = importlib.util.find_spec("onnx")
        path = None
        if spec is not None and spec.submodule_search_locations:
            path = os.path.join(list(spec.submodule_search_locations)[0], "onnx_ml_pb2.py")
        if path is None or not os.path.exists(path):  # pragma: no cover - an onnx laid out otherwise
            import onnx

            _pb_module = onnx
        else:
            s = importlib.util.spec_from_file_location("gatenav_onnx_ml_pb2", path)
            mod = importlib.util.module_from_spec(s)
            s.loader.exec_module(mod)
            _pb_module = mod
    return _pb_module


def to_array(t) -> np.ndarray:
    """A TensorProto of one of ``_DTYPES`` as a numpy array."""
    dtype = _DTYPES.get(t.data_type)
    if dtype is None:
        raise ValueError(f"tensor {t.name!r}: data type {t.data_type} not handled")
    shape = tuple(t.dims)
    if t.raw_data:
        return np.frombuffer(t.raw_data, dtype=dtype).reshape(shape).copy()
    data = t.float_data if dtype is np.float32 else t.int32_data
    return np.asarray(list(data), dtype=dtype).reshape(shape)


def from_array(pb, a: np.ndarray, name: str):
    a = np.ascontiguousarray(a)
    t = pb.TensorProto()
    t.name = name
    t.data_type = _CODES[a.dtype]
    t.dims.extend(a.shape)
    t.raw_data = a.tobytes()
    return t


def exact_bound(w_q: np.ndarray, b_q: np.ndarray, x_zero_point: int, x_dtype) -> int:
    """The largest |partial sum| a QDQ convolution can reach: max |x - zx| * sum |w| + |b| over channels."""
    info = np.iinfo(x_dtype)
    x_max = max(int(x_zero_point) - info.min, info.max - int(x_zero_point))
    w_abs = np.abs(w_q.astype(np.int64)).reshape(w_q.shape[0], -1).sum(axis=1)
    return int((x_max * w_abs + np.abs(b_q.astype(np.int64)).reshape(-1)).max())


def rewrite(data: bytes, max_terms: int = MAX_SUM_TERMS) -> tuple[bytes, int]:
    """(the model with its eligible int8 convolutions as float sums, how many were moved); ``data`` when none."""
    pb = _onnx_pb()
    model = pb.ModelProto()
    model.ParseFromString(data)
    g = model.graph
    inits = {t.name: t for t in g.initializer}
    producer = {o: n for n in g.node for o in n.output}
    consumers: dict[str, list] = {}
    for n in g.node:
        for i in n.input:
            consumers.setdefault(i, []).append(n)

    def const(name):
        return to_array(inits[name]) if name in inits else None

    def only_consumer(name):
        c = consumers.get(name, [])
        return c[0] if len(c) == 1 and name not in {o.name for o in g.output} else None

    moved = 0
    dead: set[int] = set()
    replace: dict[int, list] = {}
    new_inits = []
    for conv in [n for n in g.node if n.op_type == "Conv" and len(n.input) == 3]:
        dqx, dqw, dqb = (producer.get(i) for i in conv.input)
        if not all(d is not None and d.op_type == "DequantizeLinear" and len(d.input) == 3 for d in (dqx, dqw, dqb)):
            continue
        q = only_consumer(conv.output[0])
        if q is None or q.op_type != "QuantizeLinear" or len(q.input) != 3:
            continue
        w_q, sw, zw = const(dqw.input[0]), const(dqw.input[1]), const(dqw.input[2])
        b_q, sb, zb = const(dqb.input[0]), const(dqb.input[1]), const(dqb.input[2])
        sx, zx, sy, zy = const(dqx.input[1]), const(dqx.input[2]), const(q.input[1]), const(q.input[2])
        if any(v is None for v in (w_q, sw, zw, b_q, sb, zb, sx, zx, sy, zy)):
            continue
        if (sx.size != 1 or zx.size != 1 or sy.size != 1 or np.any(zw) or np.any(zb) or w_q.dtype != np.int8
                or b_q.dtype != np.int32 or int(np.prod(w_q.shape[1:])) > max_terms):
            continue
        if any(a.name == "auto_pad" and a.s not in (b"", b"NOTSET") for a in conv.attribute):
            continue
        sx32, sy32 = np.float32(sx.reshape(())), np.float32(sy.reshape(()))
        # the bias must be on the integer sum's own scale (QLinearConv adds it to the int32 sum)
        if not np.allclose(sb.astype(np.float64).reshape(-1), (sx32 * sw.astype(np.float64)).reshape(-1), rtol=1e-6):
            continue
        if exact_bound(w_q, b_q, int(zx.reshape(())), zx.dtype) >= EXACT_LIMIT:
            continue
        mult = ((sx32 * sw.astype(np.float32)) / sy32).astype(np.float32)
        if mult.size > 1:
            mult = mult.reshape(1, -1, 1, 1)
        p = f"gatenav_float_sums_{moved}"
        new_inits += [from_array(pb, w_q.astype(np.float32), p + "_w"), from_array(pb, b_q.astype(np.float32), p + "_b"),
                      from_array(pb, mult, p + "_m")]
        nodes = [_node(pb, "DequantizeLinear", [dqx.input[0], _ONE, dqx.input[2]], [p + "_x"]),
                 _node(pb, "Conv", [p + "_x", p + "_w", p + "_b"], [p + "_acc"], conv.attribute)]
        last, out = p + "_acc", q.output[0]
        dead.update((id(conv), id(q)))
        # Q -> DQ -> MaxPool -> Q of the same scale and zero point: pool the sums (module doc)
        dq2 = only_consumer(q.output[0])
        mp = only_consumer(dq2.output[0]) if dq2 is not None and dq2.op_type == "DequantizeLinear" else None
        q2 = only_consumer(mp.output[0]) if mp is not None and mp.op_type == "MaxPool" and len(mp.output) == 1 else None
        if (q2 is not None and q2.op_type == "QuantizeLinear" and list(dq2.input[1:]) == list(q.input[1:])
                and list(q2.input[1:]) == list(q.input[1:]) and np.all(mult > 0)):
            nodes.append(_node(pb, "MaxPool", [last], [p + "_pool"], mp.attribute))
            last, out = p + "_pool", q2.output[0]
            dead.update((id(dq2), id(mp), id(q2)))
        nodes += [_node(pb, "Mul", [last, p + "_m"], [p + "_y"]),
                  _node(pb, "QuantizeLinear", [p + "_y", _ONE, q.input[2]], [out])]
        replace[id(conv)] = nodes
        moved += 1
    if not moved:
        return data, 0
    kept = []
    for n in g.node:
        if id(n) in replace:
            kept.extend(replace[id(n)])
        elif id(n) not in dead:
            kept.append(n)
    # what only the moved layers used (their weights' DQ nodes, then initializers) goes
    used = {o.name for o in g.output}
    live = []
    for n in reversed(kept):
        if any(o in used for o in n.output):
            live.append(n)
            used.update(n.input)
    live.reverse()
    one = from_array(pb, np.array(1.0, dtype=np.float32), _ONE)
    # copies: the kept messages belong to the repeated fields cleared below
    tensors = [pb.TensorProto.FromString(t.SerializeToString()) for t in g.initializer if t.name in used]
    tensors += [t for t in new_inits + [one] if t.name in used]
    nodes = [pb.NodeProto.FromString(n.SerializeToString()) for n in live]
    del g.node[:]
    g.node.extend(nodes)
    del g.initializer[:]
    g.initializer.extend(tensors)
    return model.SerializeToString(), moved


def _node(pb, op: str, inputs: list[str], outputs: list[str], attributes=()):
    n = pb.NodeProto()
    n.op_type = op
    n.name = outputs[0] + "_node"
    n.input.extend(inputs)
    n.output.extend(outputs)
    for a in attributes:
        n.attribute.add().CopyFrom(a)
    return n
