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
  lab training split), as NNTool calibrates from sample images; with
  ``--calib-augment flight`` each of them also once through the training's
  flight augmentation (``calibration_images``), so that the ranges cover the
  clipped, blurred and noisy frames the network was trained for.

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


CALIB_AUGMENTS = ("none", "flight")


def calibration_images(images: np.ndarray, corners: np.ndarray, visible: np.ndarray, augment: str = "none",
                       seed: int = 0) -> np.ndarray:
    """The calibration set: ``images`` (uint8 (N, H, W)) and, with ``augment="flight"``, each of them once
    more through the training's flight augmentation (``data.TorchAugmenter``: gain up to x1.7 clipping at
    white, motion blur, read and shot noise, the column pattern) from a CPU generator seeded by ``seed``.

    Why: MinMax calibration sets each activation's range from what it sees. Calibrated on clean lab
    images only, the int8 network saturates on what flight brings and training covered: issue 13
    measured x1.6 exposure at 2.62 px float against 4.13 int8. The clean half keeps the clean ranges."""
    if augment not in CALIB_AUGMENTS:
        raise ValueError(f"calibration augment must be one of {', '.join(CALIB_AUGMENTS)}, got {augment!r}")
    images = np.asarray(images, dtype=np.uint8)
    if augment == "none":
        return images
    import torch

    from .data import TorchAugmenter

    g = torch.Generator().manual_seed(int(seed))
    x = torch.from_numpy(images.astype(np.float32) / 255.0)[:, None]
    xa, _, _ = TorchAugmenter()(x, torch.as_tensor(corners, dtype=torch.float32),
                                torch.as_tensor(visible, dtype=torch.bool), g)
    aug = (xa[:, 0].clamp(0.0, 1.0) * 255.0).round().to(torch.uint8).numpy()
    return np.concatenate([images, aug])


WEIGHTED_OPS = ("Conv", "Gemm", "MatMul")


def read_out_nodes(fm) -> list[str]:
    """The nodes after the network's last weighted layer (no Conv / Gemm / MatMul downstream of them): the
    read-out, kept in float as a host or the GAP8's MCU code does it. For Frontnet that is the output Concat
    alone (joining the corners and the aux logits, whose ranges one int8 scale would serve badly); for
    frontnet_hm also its argmax, gathers and cell arithmetic (quantized, each step rounds the corner to a
    fraction of a pixel: lab int8 3.17 px against float 2.16)."""
    consumers: dict[str, list] = {}
    for n in fm.graph.node:
        for t in n.input:
            consumers.setdefault(t, []).append(n)
    feeds_weighted: dict[str, bool] = {}

    def weighted_downstream(node) -> bool:
        if node.name in feeds_weighted:
            return feeds_weighted[node.name]
        feeds_weighted[node.name] = False  # a cycle cannot happen in ONNX; this only stops re-entry
        out = any(c.op_type in WEIGHTED_OPS or weighted_downstream(c) for t in node.output for c in consumers.get(t, []))
        feeds_weighted[node.name] = out
        return out

    return [n.name for n in fm.graph.node if n.op_type not in WEIGHTED_OPS and not weighted_downstream(n)]


def quantize_onnx(float_path: str | Path, out_path: str | Path, calib_images: np.ndarray,
                  calib_augment: str = "none") -> Path:
    """Static int8 QDQ quantization of a float gatenav ONNX model, calibrated on uint8 (N, H, W) images
    (``calib_augment``: how they were made, ``calibration_images``; written to the metadata)."""
    import onnx
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

    fm = onnx.load(str(float_path))
    meta = read_metadata(fm)
    exclude = read_out_nodes(fm)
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
    set_metadata(qm, **{**meta, "precision": "int8", "model_id": mid, "calibration_images": len(calib_images),
                          "calibration_augment": calib_augment})
    onnx.save(qm, str(out_path))
    return out_path
