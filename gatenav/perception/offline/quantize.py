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


def quantize_onnx(float_path: str | Path, out_path: str | Path, calib_images: np.ndarray,
                  calib_augment: str = "none") -> Path:
    """Static int8 QDQ quantization of a float gatenav ONNX model, calibrated on uint8 (N, H, W) images
    (``calib_augment``: how they were made, ``calibration_images``; written to the metadata)."""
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
    set_metadata(qm, **{**meta, "precision": "int8", "model_id": mid, "calibration_images": len(calib_images),
                          "calibration_augment": calib_augment})
    onnx.save(qm, str(out_path))
    return out_path
