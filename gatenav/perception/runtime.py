"""The runtime gate detectors: the trained networks behind the ``GateDetector`` interface.

``registry.build_detector(name, weights=None, precision="int8", runtime="onnxruntime")``
picks and builds one: a ``GateDetector`` (``detect(frame) -> GateEstimate``)
and, for tools, ``predict(images)`` on a uint8 batch. Runtimes:

* ``torch`` (``TorchDetector``): the float model from a ``.pt`` state dict
  (float only; int8 runs through onnxruntime, as the GAP8 toolchain's graph
  would);
* ``onnxruntime`` (``OnnxDetector``): a float or int8 (QDQ) ``.onnx`` file,
  one intra-op thread by default (the benchmark's setting). int8 is computed
  exactly, as the GAP8 computes it (:func:`session_options`); the layers that
  sum few products run as float32 sums of the same integers, bit for bit the
  same in ~30 % fewer instructions for Frontnet, 2-3x fewer for the FCNN and
  Crupi (``float_sums.py``; checked on probe images as the session is built).

This module holds the implementations only and knows no names: the registry
(``registry.shipped_weights``, model ids) tells them which file and which id.
``OnnxDetector`` reads its file once, verifies those bytes' SHA-256
(``model_files.verify``: the shipped ``SHA256SUMS``, or a ``.sha256`` sidecar)
and builds its onnxruntime session from the same bytes (the metadata read there too, not with the
``onnx`` package); a mismatch or a file that does not load is an ``IntegrityError`` (a
``ConfigError``, one line naming the file).

What a detection says: ``corners_px`` (4, 2) in network-input pixels, TL, BL,
BR, TR; ``visible`` a corner's probability >= ``visible_threshold`` *and* the
gate-present probability >= ``present_threshold`` (corners of a gate the model
says is not there are not visible); ``confidence`` the gate-present
probability (regression models: the gate-present head; heatmap models: the
largest map peak), re-centred so that 0.5 falls on ``present_threshold``
(``recentre``): the mission's "no gate below 0.5" and the UART's confidence
byte then mean the model's own cut. The thresholds come from the weight
file's metadata (picked on a validation split by ``gatenav train``,
``offline/thresholds.py``); a file without them uses 0.5, as before.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gatenav.hal.types import Frame

from .detector import GateDetector, GateEstimate
from .models.decode import VIS_THRESHOLD, decode, reported
from .model_files import META_PREFIX, WEIGHTS_DIR, read_verified, unreadable  # noqa: F401 (WEIGHTS_DIR re-exported)



def recentre(prob, threshold: float):
    """``prob`` moved on the logit scale so that ``threshold`` maps to 0.5 (the identity at 0.5)."""
    p = np.clip(np.asarray(prob, dtype=np.float64), 1e-12, 1 - 1e-12)
    t = min(max(float(threshold), 1e-12), 1 - 1e-12)
    shift = np.log(t / (1 - t))
    return 1.0 / (1.0 + np.exp(-(np.log(p / (1 - p)) - shift)))


def _threshold(meta: dict, key: str, path) -> float:
    v = meta.get(key, VIS_THRESHOLD)
    try:
        v = float(v)
    except (TypeError, ValueError):
        v = float("nan")
    if not 0.0 < v < 1.0:
        raise ValueError(f"{path}: {key} must be a probability in (0, 1), got {meta.get(key)!r}")
    return v


class _NetworkDetector(GateDetector):
    kind = "regression"

    def __init__(self, name: str, model_id: int, thresholds: dict | None = None, source="weights") -> None:
        self.name = name
        self.model_id = model_id
        self.image_size = (160, 160)
        t = thresholds or {}
        self.present_threshold = _threshold(t, "present", source)
        self.visible_threshold = _threshold(t, "visible", source)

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
        p = float(present[0])
        visible = reported(vis, present, self.present_threshold, self.visible_threshold)[1][0]
        conf = p if self.present_threshold == VIS_THRESHOLD else float(recentre(p, self.present_threshold))
        return GateEstimate(corners[0].astype(np.float64), visible, conf)


class TorchDetector(_NetworkDetector):
    def __init__(self, model, name: str, threads: int | None = None, model_id: int = 0,
                 thresholds: dict | None = None) -> None:
        import torch

        super().__init__(name, model_id, thresholds, name)
        self.model = model.eval()
        self.kind = model.kind
        self._torch = torch
        if threads:
            torch.set_num_threads(threads)

    def raw(self, x: np.ndarray) -> np.ndarray:
        with self._torch.inference_mode():
            return self.model(self._torch.from_numpy(np.ascontiguousarray(x))).numpy()


# onnxruntime's x86 int8 kernels multiply uint8 activations by int8 weights with VPMADDUBSW, which adds each
# pair of products into a *saturating* int16 on CPUs without VNNI (this VM's EPYC: AVX2 only): a bright pixel
# pair under two large weights clips. The GAP8 (and a VNNI CPU) sums int8 products in int32, exactly. This
# session option (onnxruntime/core/session/onnxruntime_session_options_config_keys.h, "x64quantprecision")
# runs such layers as uint8 x uint8 instead, whose 16-bit products cannot saturate: the sums are then the
# exact integer ones (tests/test_int8_exact.py checks the first layer against numpy's) on every x86 CPU, so
# an int8 flight is the same with or without VNNI. Without it 58 % of lab frames came out different, a
# corner by up to 2.7 px (docs/models.md, "int8 arithmetic"). No effect on float models.
X64_QUANT_PRECISION = "session.x64quantprecision"


def session_options(threads: int = 1, exact_int8: bool = True):
    """The onnxruntime session options every detector uses: ``threads`` intra-op threads, one inter-op,
    warnings off, int8 layers computed exactly (``X64_QUANT_PRECISION``; ``exact_int8=False``: onnxruntime's
    default kernels, the int8 results measured before 2026-12-25)."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.log_severity_level = 3
    if exact_int8:
        so.add_session_config_entry(X64_QUANT_PRECISION, "1")
    return so


def _probe_images(shape) -> list[np.ndarray]:
    """Fixed inputs on which a rewritten graph must give the original's bits: uniform pixels (bright
    neighbours under large weights), the same doubled (saturated input), black and white."""
    dims = [d if isinstance(d, int) and d > 0 else 1 for d in shape] if shape else [1, 1, 160, 160]
    rng = np.random.default_rng(0)
    u = rng.random(dims, dtype=np.float32)
    return [u, 2.0 * u, np.zeros(dims, np.float32), np.ones(dims, np.float32)]


def _float_sums_session(ort, data: bytes, original, options):
    """(session, layers moved) of ``data`` with its few-product int8 layers as float sums (``float_sums``),
    or (None, 0) where nothing moves or the rewritten graph's bits differ from ``original``'s on the probes."""
    from . import float_sums

    try:
        fast, moved = float_sums.rewrite(data)
        if not moved:
            return None, 0
        session = ort.InferenceSession(fast, options, providers=["CPUExecutionProvider"],
                                       disabled_optimizers=list(float_sums.DISABLED_OPTIMIZERS))
    except Exception:  # a graph the rewrite does not understand, an onnxruntime without the option: as it is
        return None, 0
    try:
        inputs = original.get_inputs()
        if len(inputs) != 1:
            return None, 0
        for x in _probe_images(inputs[0].shape):
            want = original.run(None, {inputs[0].name: x})
            got = session.run(None, {inputs[0].name: x})
            if len(want) != len(got) or not all(np.array_equal(a, b) for a, b in zip(want, got)):
                return None, 0
    except Exception:  # an input the probes do not fit: the file's graph as it is
        return None, 0
    return session, moved


class OnnxDetector(_NetworkDetector):
    def __init__(self, path: str | Path, threads: int = 1, fallback_model_id: int = 0, what: str = "detector",
                 exact_int8: bool = True, float_sums: bool = True) -> None:
        """``fallback_model_id``: for a file written before the id was in its metadata; ``what``
        starts the error message (``"<what> error: <path>: ..."``); ``exact_int8``: :func:`session_options`;
        ``float_sums``: with ``exact_int8``, run the int8 layers that sum few products as float32 sums
        (``float_sums.py``; the same bits, checked on probe images, else the file's graph as it is).
        ``float_sum_layers`` says how many layers moved."""
        import onnxruntime as ort

        # the verified bytes; the session is built from these, not re-read. Not parsed with the onnx
        # package: its import (ml_dtypes) is ~1.2 s of every AI-deck worker's start-up, and onnxruntime
        # reads the same file and its metadata (a file that does not parse fails in the session)
        data = read_verified(path, what)
        options = session_options(threads, exact_int8)
        try:
            self.session = ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])
        except Exception as err:  # not a protobuf, or a graph that parses as one but is no valid model
            raise unreadable(path, "ONNX", err, what) from None
        self.float_sum_layers = 0
        if exact_int8 and float_sums and b"DequantizeLinear" in data:  # a QDQ (int8) graph: float files skip the parse
            fast, self.float_sum_layers = _float_sums_session(ort, data, self.session, options)
            if fast is not None:
                self.session = fast
        meta = {k.removeprefix(META_PREFIX): v for k, v in self.session.get_modelmeta().custom_metadata_map.items()
                if k.startswith(META_PREFIX)}
        name = meta.get("model", "network")
        try:
            mid = int(meta.get("model_id", fallback_model_id))
        except ValueError as err:
            raise unreadable(path, "ONNX", err, what) from None
        try:
            super().__init__(name, mid, {k: meta[f"{k}_threshold"] for k in ("present", "visible")
                                         if f"{k}_threshold" in meta}, path)
        except ValueError as err:
            raise unreadable(path, "ONNX", err, what) from None
        self.kind = meta.get("kind", "regression")
        self.precision = meta.get("precision", "float")
        if self.precision == "int8":
            self.name = f"{name}-int8"
        self._input = self.session.get_inputs()[0].name

    def raw(self, x: np.ndarray) -> np.ndarray:
        return self.session.run(None, {self._input: np.ascontiguousarray(x, dtype=np.float32)})[0]
