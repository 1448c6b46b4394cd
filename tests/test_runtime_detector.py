"""The runtime detectors: ONNX export and int8 quantization run in onnxruntime, the shipped weights find the gate."""

import numpy as np
import pytest
import torch

from gatenav.config import ConfigError, Gap8Config
from gatenav.hal.types import Frame
from gatenav.perception.detector import GateDetector
from gatenav.perception.offline.export import export_onnx
from gatenav.perception.registry import build_detector, build_model
from gatenav.perception.offline.quantize import quantize_onnx
from gatenav.perception.runtime import WEIGHTS_DIR, OnnxDetector, TorchDetector


@pytest.fixture(scope="module")
def lab_frames(tmp_path_factory):
    """Lab frames rendered by the SITL camera in the two-gate world (the dataset generator drives it)."""
    from gatenav.perception.offline.data import load_arrays
    from gatenav.perception.offline.datasets.generate import generate_dataset
    from gatenav.perception.offline.datasets.spec import DatasetConfig

    d = tmp_path_factory.mktemp("lab")
    generate_dataset(DatasetConfig(domain="lab", n=24, shard_size=24, seed=7, visibility_mix=(1, 0, 0, 0, 0)), d)
    return load_arrays(d)


def _frame(img, seq=0):
    return Frame(image=img, timestamp=0.0, intrinsics=None, seq=seq)


@pytest.mark.parametrize("name", ["frontnet", "fcnn"])
def test_float_onnx_matches_torch_and_int8_stays_close(name, lab_frames, tmp_path):
    torch.manual_seed(0)
    m = build_model(name).eval()
    f = export_onnx(m, tmp_path / "f.onnx", name)
    det_t, det_f = TorchDetector(m, name), OnnxDetector(f)
    imgs = lab_frames["image"][:8]
    x = imgs.astype(np.float32)[:, None] / 255
    np.testing.assert_allclose(det_f.raw(x), det_t.raw(x), rtol=1e-3, atol=1e-4)
    q = quantize_onnx(f, tmp_path / "q.onnx", lab_frames["image"][8:])
    det_q = OnnxDetector(q)
    assert det_q.precision == "int8" and det_q.model_id == det_f.model_id + 0x100
    raw_f, raw_q = det_f.raw(x), det_q.raw(x)
    assert np.abs(raw_q - raw_f).max() <= 0.1 * np.abs(raw_f).max() + 1e-3  # close to float (untrained net)
    est = det_q.detect(_frame(imgs[0]))
    assert est.corners_px.shape == (4, 2) and est.visible.shape == (4,) and 0 <= est.confidence <= 1


SHIPPED = [("frontnet", "float", "torch", 4.0), ("frontnet", "int8", "onnxruntime", 4.0),
           ("fcnn", "int8", "onnxruntime", 10.0)]


@pytest.mark.parametrize("name,precision,runtime,tol", SHIPPED)
def test_shipped_weights_find_the_gate_on_rendered_lab_frames(name, precision, runtime, tol, lab_frames):
    det = build_detector(name, None, precision, runtime)
    assert isinstance(det, GateDetector)
    errs, found = [], 0
    for i, (img, c) in enumerate(zip(lab_frames["image"], lab_frames["corners"])):
        est = det.detect(_frame(img, i))
        found += est.n_visible == 4 and est.confidence > 0.5
        errs.append(np.sqrt(((est.corners_px - c) ** 2).sum(-1)).mean())
    assert np.median(errs) < tol, np.round(errs, 1)
    assert found >= 0.8 * len(errs)


def test_build_detector_errors_and_ids(tmp_path):
    assert build_detector("cnn", precision="int8").model_id == 0x101
    assert build_detector("fcnn", precision="float").model_id == 2
    assert build_detector("dummy").name == "dummy"
    with pytest.raises(ConfigError, match="int8 runs in onnxruntime"):
        build_detector("cnn", precision="int8", runtime="torch")
    with pytest.raises(ConfigError, match="no weights"):
        build_detector("fcnn", tmp_path / "missing.onnx")
    with pytest.raises(ConfigError):
        build_detector("resnet")
    assert (WEIGHTS_DIR / "frontnet.md").exists()
    assert all(p.stat().st_size < 2 * 2**20 for p in WEIGHTS_DIR.iterdir())


def test_gap8_config_selects_a_network():
    assert Gap8Config().detector == "oracle"
    g = Gap8Config(detector="cnn")
    assert (g.precision, g.runtime, g.weights) == ("int8", "onnxruntime", None)
    with pytest.raises(Exception):
        Gap8Config(detector="yolo")


def _activation_scales(path) -> dict[str, float]:
    """Each quantized activation's scale (the QuantizeLinear nodes' scale initializers), by tensor name."""
    import onnx
    from onnx import numpy_helper

    m = onnx.load(str(path))
    inits = {t.name: numpy_helper.to_array(t) for t in m.graph.initializer}
    return {n.input[0]: float(inits[n.input[1]]) for n in m.graph.node
            if n.op_type == "QuantizeLinear" and n.input[1] in inits and n.input[0] not in inits}


def test_flight_calibration_adds_augmented_images_and_only_widens_the_ranges(lab_frames, tmp_path):
    """``--calib-augment flight``: the clean images, then each once more through the flight augmentation
    (seeded); MinMax over a superset of images can only widen each activation's range, and the augmented
    half (clipping gain, blur, noise) does widen some."""
    from gatenav.perception.offline.quantize import calibration_images

    imgs, corners, vis = lab_frames["image"], lab_frames["corners"], lab_frames["visible"]
    plain = calibration_images(imgs, corners, vis, "none")
    assert plain.shape == imgs.shape and np.array_equal(plain, imgs)
    flight = calibration_images(imgs, corners, vis, "flight", seed=3)
    assert flight.shape == (2 * len(imgs), *imgs.shape[1:]) and flight.dtype == np.uint8
    assert np.array_equal(flight[:len(imgs)], imgs)
    assert np.mean(flight[len(imgs):] != imgs) > 0.2  # the second half is changed, not copied
    assert np.array_equal(flight, calibration_images(imgs, corners, vis, "flight", seed=3))
    assert not np.array_equal(flight, calibration_images(imgs, corners, vis, "flight", seed=4))
    with pytest.raises(ValueError, match="one of none, flight"):
        calibration_images(imgs, corners, vis, "fancy")

    torch.manual_seed(0)
    f = export_onnx(build_model("frontnet").eval(), tmp_path / "f.onnx", "frontnet")
    a = _activation_scales(quantize_onnx(f, tmp_path / "a.onnx", plain))
    q = quantize_onnx(f, tmp_path / "b.onnx", flight, "flight")
    b = _activation_scales(q)
    assert a.keys() == b.keys() and len(a) > 5
    assert all(b[k] >= a[k] * (1 - 1e-6) for k in a)
    assert sum(b[k] > a[k] * 1.01 for k in a) >= 1
    import onnx

    from gatenav.perception.offline.export import read_metadata
    assert read_metadata(onnx.load(str(q)))["calibration_augment"] == "flight"
