"""int8 the way the GAP8 toolchain does it, with onnxruntime's static (post-training) quantization.

GAP8 deployments (NEMO / QuantLab, GreenWaves' NNTool) run per-tensor
("per-layer") quantized networks: 8-bit weights with one scale per tensor,
8-bit unsigned activations after each ReLU, batch norm folded into the
convolutions, requantisation between layers. The closest standard path on a
host is onnxruntime's ``quantize_static``:

* QDQ format, ``per_channel=False`` (one scale per weight tensor),
  symmetric int8 weights (``WeightSymmetric``), asymmetric uint8 activations;
* batch norm folded before quantization (``export.fold_batchnorm``), so no
  BN node survives to be quantized separately;
* MinMax calibration on lab-domain images (``n_calib``, default 256 from the
  lab training split), as NNTool calibrates from sample images.

We chose calibrated post-training quantization over quantization-aware
fine-tuning because it is what NNTool itself does, it needs no training time
(scarce on this 2-core CPU), and the paper's own float -> int8 loss was only
0.05 px: if PTQ stays that close, QAT has nothing to win. The one place we
depart from "everything int8": the regression models' final ``Concat`` (the
corner coordinates next to the visibility / gate-present logits) is left in
float, so the coordinates keep their own output scale (one shared scale would
be set by the logits' range and cost pixels); each Gemm still outputs int8.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from .export import INPUT_NAME, read_metadata, set_metadata
from gatenav.perception.registry import INT8_MODEL_ID_OFFSET


class _Reader:
    def __init__(self, images: np.ndarray) -> None:  # one image per calibration batch
        x = np.asarray(images, dtype=np.float32)[:, None] / 255.0
        self._batches = [x[i:i + 1] for i in range(len(x))]
        self._it = iter(self._batches)

    def get_next(self):
        b = next(self._it, None)
        return None if b is None else {INPUT_NAME: b}

    def rewind(self):
        self._it = iter(self._batches)


def quantize_onnx(float_path: str | Path, out_path: str | Path, calib_images: np.ndarray) -> Path:
    """Static int8 QDQ quantization of a float gatenav ONNX model, calibrated on uint8 (N, H, W) images."""
    import onnx
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

    fm = onnx.load(str(float_path))
    meta = read_metadata(fm)
    exclude = [n.name for n in fm.graph.node if n.op_type == "Concat" and fm.graph.output[0].name in n.output]
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td) / "q.onnx"
        quantize_static(str(float_path), str(tmp), _Reader(calib_images), quant_format=QuantFormat.QDQ,
                        per_channel=False, weight_type=QuantType.QInt8, activation_type=QuantType.QUInt8,
                        calibrate_method=CalibrationMethod.MinMax, nodes_to_exclude=exclude,
                        extra_options={"WeightSymmetric": True, "ActivationSymmetric": False})
        qm = onnx.load(str(tmp))
    mid = int(meta.get("model_id", 0)) + INT8_MODEL_ID_OFFSET
    set_metadata(qm, **{**meta, "precision": "int8", "model_id": mid, "calibration_images": len(calib_images)})
    onnx.save(qm, str(out_path))
    return out_path
