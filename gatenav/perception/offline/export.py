"""ONNX export of the detectors (float), batch norm folded into the convolutions.

The graph takes ``image`` float32 (N, 1, 160, 160) in [0, 1] (N dynamic) and
gives ``output`` in the model's layout (``models.decode``). Metadata
(``onnx`` ``metadata_props``): ``gatenav.model`` (name), ``gatenav.kind``
(regression / heatmap), ``gatenav.model_id``, ``gatenav.precision``
(float / int8), and where training picked them ``gatenav.present_threshold`` and
``gatenav.visible_threshold`` (``offline/thresholds.py``). The TorchScript exporter (``dynamo=False``) is used: it needs
no extra package and gives plain Conv / Gemm / MaxPool graphs that
onnxruntime's quantizer handles.
"""

from __future__ import annotations

import copy
import io
import warnings
from pathlib import Path

import torch
from torch import nn

from gatenav.perception.model_files import INPUT_NAME, OUTPUT_NAME, read_metadata, set_metadata  # noqa: F401 (re-exported)
from gatenav.perception.registry import load_torch_model  # noqa: F401 (re-exported)
from gatenav.perception.registry import canonical_name, model_id


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """A copy of ``model`` (eval) with every Conv2d directly followed by a BatchNorm2d fused into one conv."""
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    m = copy.deepcopy(model).eval()
    for mod in m.modules():
        if isinstance(mod, nn.Sequential):
            keys = list(mod._modules.keys())
            for a, b in zip(keys, keys[1:]):
                conv, bn = mod._modules[a], mod._modules[b]
                if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                    mod._modules[a] = fuse_conv_bn_eval(conv, bn)
                    mod._modules[b] = nn.Identity()
    return m


def export_onnx(model: nn.Module, path: str | Path, name: str, opset: int = 17, size: int = 160,
                thresholds: dict | None = None) -> Path:
    """Write ``model`` (BN folded) as float ONNX to ``path``; returns the path. ``thresholds``: the
    ``present`` / ``visible`` cuts picked in training (``offline/thresholds.py``), kept as metadata."""
    import onnx

    name = canonical_name(name)
    m = fold_batchnorm(model).cpu().eval()
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(m, (torch.zeros(1, 1, size, size),), buf, dynamo=False, opset_version=opset,
                          input_names=[INPUT_NAME], output_names=[OUTPUT_NAME],
                          dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
                          do_constant_folding=True)
    om = onnx.load_from_string(buf.getvalue())
    set_metadata(om, model=name, kind=model.kind, model_id=model_id(name), precision="float",
                 **{f"{k}_threshold": repr(float(thresholds[k])) for k in ("present", "visible")
                    if thresholds and k in thresholds})
    onnx.checker.check_model(om)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(om, str(path))
    return path
