"""The runtime gate detectors: the trained networks behind the ``GateDetector`` interface.

``load_detector(name, weights=None, precision="int8", backend="onnxruntime")``
gives a ``GateDetector`` (``detect(frame) -> GateEstimate``) and, for tools,
``predict(images)`` on a uint8 batch. Backends:

* ``torch``: the float model from a ``.pt`` state dict (``precision="float"``
  only; int8 runs through onnxruntime, as the GAP8 toolchain's graph would);
* ``onnxruntime``: a float or int8 (QDQ) ``.onnx`` file, one intra-op thread
  by default (the benchmark's setting).

``weights=None`` means the shipped file in ``gatenav/perception/weights/``:
``{name}.pt`` (float torch), ``{name}.onnx`` (float ONNX),
``{name}_int8.onnx`` (int8 ONNX). The dummy has only ``dummy.pt`` and always
runs in torch. ``model_id``: frontnet 1, fcnn 2, crupi 3, dummy 4; int8
versions + 0x100.

What a detection says: ``corners_px`` (4, 2) in network-input pixels, TL, BL,
BR, TR; ``visible`` a corner's probability >= 0.5 *and* the gate-present
probability >= 0.5 (corners of a gate the model says is not there are not
visible); ``confidence`` the gate-present probability (regression models:
the gate-present head; heatmap models: the largest map peak).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gatenav.hal.config_base import ConfigError
from gatenav.hal.types import Frame

from .detector import GateDetector, GateEstimate
from .models import INT8_MODEL_ID_OFFSET, MODEL_IDS, canonical_name
from .models.decode import VIS_THRESHOLD, decode

WEIGHTS_DIR = Path(__file__).parent / "weights"
PRECISIONS = ("float", "int8")
BACKENDS = ("torch", "onnxruntime")


def shipped_weights(name: str, precision: str = "int8", backend: str = "onnxruntime") -> Path:
    name = canonical_name(name)
    if name == "dummy" or backend == "torch":
        return WEIGHTS_DIR / f"{name}.pt"
    return WEIGHTS_DIR / (f"{name}_int8.onnx" if precision == "int8" else f"{name}.onnx")


class _NetworkDetector(GateDetector):
    kind = "regression"

    def __init__(self, name: str, model_id: int) -> None:
        self.name = name
        self.model_id = model_id
        self.image_size = (160, 160)

    def raw(self, x: np.ndarray) -> np.ndarray:  # x float32 (N, 1, H, W)
        raise NotImplementedError

    def predict(self, images: np.ndarray, batch_size: int = 64):
        """uint8 (N, H, W) -> corners (N, 4, 2) px, visible prob (N, 4), present prob (N,)."""
        images = np.asarray(images)
        outs = []
        for i in range(0, len(images), batch_size):
            x = images[i:i + batch_size].astype(np.float32)[:, None] / np.float32(255.0)
            outs.append(self.raw(x))
        return decode(np.concatenate(outs), self.kind)

    def detect(self, frame: Frame) -> GateEstimate:
        img = np.asarray(frame.image)
        if img.shape != (self.image_size[1], self.image_size[0]):
            raise ValueError(f"{self.name}: expected a {self.image_size[0]}x{self.image_size[1]} frame, got {img.shape}")
        corners, vis, present = decode(self.raw(img.astype(np.float32)[None, None] / np.float32(255.0)), self.kind)
        conf = float(present[0])
        visible = (vis[0] >= VIS_THRESHOLD) & (conf >= VIS_THRESHOLD)
        return GateEstimate(corners[0].astype(np.float64), visible, conf)


class TorchDetector(_NetworkDetector):
    def __init__(self, model, name: str, threads: int | None = None) -> None:
        import torch

        super().__init__(name, MODEL_IDS[name])
        self.model = model.eval()
        self.kind = model.kind
        self._torch = torch
        if threads:
            torch.set_num_threads(threads)

    def raw(self, x: np.ndarray) -> np.ndarray:
        with self._torch.inference_mode():
            return self.model(self._torch.from_numpy(np.ascontiguousarray(x))).numpy()


class OnnxDetector(_NetworkDetector):
    def __init__(self, path: str | Path, threads: int = 1) -> None:
        import onnx
        import onnxruntime as ort

        from .model_files import read_metadata

        meta = read_metadata(onnx.load(str(path), load_external_data=False))
        name = meta.get("model", "network")
        super().__init__(name, int(meta.get("model_id", MODEL_IDS.get(name, 0))))
        self.kind = meta.get("kind", "regression")
        self.precision = meta.get("precision", "float")
        if self.precision == "int8":
            self.name = f"{name}-int8"
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        so.log_severity_level = 3
        self.session = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        self._input = self.session.get_inputs()[0].name

    def raw(self, x: np.ndarray) -> np.ndarray:
        return self.session.run(None, {self._input: np.ascontiguousarray(x, dtype=np.float32)})[0]


def load_detector(name: str, weights: str | Path | None = None, precision: str = "int8",
                  backend: str = "onnxruntime", threads: int | None = 1) -> _NetworkDetector:
    """A ready ``GateDetector`` for model ``name`` (``cnn`` = ``frontnet``); see the module doc."""
    try:
        name = canonical_name(name)
    except KeyError as err:
        raise ConfigError(f"detector error: {err.args[0]}") from None
    if precision not in PRECISIONS:
        raise ConfigError(f"detector error: precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if backend not in BACKENDS:
        raise ConfigError(f"detector error: backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    path = Path(weights) if weights else shipped_weights(name, precision, backend)
    if name == "dummy" and path.suffix != ".onnx":
        backend = "torch"
    elif path.suffix == ".onnx":
        backend = "onnxruntime"
    elif path.suffix == ".pt":
        if precision == "int8":
            raise ConfigError(f"detector error: {path.name} is float torch weights; int8 runs in onnxruntime "
                              f"(give an int8 .onnx, or precision float)")
        backend = "torch"
    if not path.exists():
        raise ConfigError(f"detector error: no weights at {path} (train with `gatenav train`, then "
                          f"`gatenav export` / `gatenav quantize`)")
    if backend == "onnxruntime":
        det = OnnxDetector(path, threads=threads or 1)
        if det.name.split("-")[0] != name:
            raise ConfigError(f"detector error: {path} holds a {det.name} model, not {name}")
        if weights is None and precision == "int8" and det.precision != "int8":
            raise ConfigError(f"detector error: {path} is not int8")
        return det
    from .model_files import load_torch_model

    try:
        model = load_torch_model(name, path)
    except (RuntimeError, KeyError) as err:
        raise ConfigError(f"detector error: {path} does not hold {name} weights ({str(err).splitlines()[0]})") from None
    return TorchDetector(model, name, threads=threads)


def int8_model_id(name: str) -> int:
    return MODEL_IDS[canonical_name(name)] + INT8_MODEL_ID_OFFSET
