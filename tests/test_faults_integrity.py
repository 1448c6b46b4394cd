"""Fault suite: damaged files are refused with one line naming them, never loaded silently.

Issue 16: int8 weights with 8 flipped bytes loaded and gave other corners, checkpoints with flipped
bytes resumed with changed tensors, training read a rewritten shard. Here every shipped weight file
is in ``weights/SHA256SUMS`` (and its model card) with the checksum of the file on disk; a damaged
copy, a damaged checkpoint, a rewritten shard each stop the tool with ``ConfigError`` / exit 2 and
one line naming the file, before anything is parsed, trained or flown.
"""

from __future__ import annotations

import fnmatch
import json
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest

from gatenav.cli import main
from gatenav.hal.config_base import ConfigError
from gatenav.perception import model_files
from gatenav.perception.model_files import (MANIFEST_NAME, WEIGHTS_DIR, read_sums, sha256_file, sidecar_path,
                                            verify, write_file, write_sidecar)
from gatenav.perception.registry import build_detector, detector_spec, shipped_detector_names, shipped_weights

ROOT = Path(__file__).resolve().parents[1]
INT8 = [n for n in shipped_detector_names() if "int8" in detector_spec(n).precisions]


def _flip(path: Path, offset: int, n: int = 8) -> None:
    """Invert ``n`` bytes of ``path`` from ``offset`` (all 8 bits each: a flip, never a no-op)."""
    b = bytearray(path.read_bytes())
    b[offset:offset + n] = bytes(x ^ 0xFF for x in b[offset:offset + n])
    path.write_bytes(bytes(b))


def _one_line(text: str) -> str:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    return lines[0]


def _frames(n: int = 4) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, size=(n, 160, 160), dtype=np.uint8)


# --- the manifest --------------------------------------------------------------------------------------


def test_the_manifest_lists_every_shipped_weight_file_with_its_checksum():
    """A retrain that replaces a weight file and forgets ``scripts/model_cards.py --checksums`` fails here."""
    sums = read_sums(WEIGHTS_DIR / MANIFEST_NAME)
    on_disk = {p.name for p in WEIGHTS_DIR.iterdir() if p.suffix in (".pt", ".onnx")}
    assert on_disk and set(sums) == on_disk
    for name, digest in sums.items():
        assert sha256_file(WEIGHTS_DIR / name) == digest, f"{name}: SHA256SUMS is stale (scripts/model_cards.py --checksums)"
    # every file the registry may hand out is covered
    for name in shipped_detector_names():
        for precision in detector_spec(name).precisions:
            for runtime in ("torch", "onnxruntime"):
                assert shipped_weights(name, precision, runtime).name in sums
    # the model cards carry the same checksums
    for name in shipped_detector_names():
        card = (WEIGHTS_DIR / f"{name}.md").read_text()
        for f in sums:
            if Path(f).stem in (name, f"{name}_int8"):
                assert f"`{f}`" in card and f"SHA-256 `{sums[f]}`" in card, (name, f)
    # and the wheel ships the manifest with the weights (pyproject's package-data)
    pkg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert any(fnmatch.fnmatch(f"weights/{MANIFEST_NAME}", g) for g in pkg["gatenav.perception"])
    assert not list(WEIGHTS_DIR.glob("*.sha256"))  # shipped files are checked against the manifest, not sidecars


def test_each_card_says_how_its_int8_file_was_calibrated():
    """The card's Files line states the calibration that the int8 file's metadata records (a re-quantized
    file shipped without ``scripts/model_cards.py --checksums`` fails here, even if the sums were fixed by hand)."""
    import onnx

    from gatenav.perception.model_files import read_metadata

    checked = 0
    for f in sorted(WEIGHTS_DIR.glob("*_int8.onnx")):
        meta = read_metadata(onnx.load(str(f), load_external_data=False))
        line = next(ln for ln in (WEIGHTS_DIR / f"{f.stem.removesuffix('_int8')}.md").read_text().splitlines()
                    if ln.startswith(f"- `{f.name}`"))
        n = meta["calibration_images"]
        assert f"BN folded, {n} " in line, (f.name, n, line)
        flight = meta.get("calibration_augment", "none") == "flight"
        assert ("flight augmentation" in line) == flight, (f.name, line)
        checked += 1
    assert checked >= 3  # frontnet, fcnn, crupi


def test_every_shipped_file_loads_verified():
    for name in shipped_detector_names():
        for precision in detector_spec(name).precisions:
            for runtime in ("torch", "onnxruntime"):
                path = shipped_weights(name, precision, runtime)
                assert verify(path) == WEIGHTS_DIR / MANIFEST_NAME
    assert build_detector("cnn").model_id == 0x101  # the shipped default still builds


# --- damaged weights -----------------------------------------------------------------------------------


@pytest.fixture()
def weights_copy(tmp_path, monkeypatch):
    """A copy of the shipped weights folder (SHA256SUMS included), treated as the shipped one."""
    d = tmp_path / "weights"
    shutil.copytree(WEIGHTS_DIR, d)
    monkeypatch.setattr(model_files, "WEIGHTS_DIR", d)
    return d


def _raw_data_offset(path: Path) -> int:
    """An offset inside the largest int8 weight tensor's bytes: flipping there still parses and runs."""
    import onnx

    m = onnx.load(str(path))
    init = max(m.graph.initializer, key=lambda t: len(t.raw_data))
    data = path.read_bytes()
    at = data.find(init.raw_data)
    assert at > 0 and len(init.raw_data) >= 64
    return at + len(init.raw_data) // 2


@pytest.mark.parametrize("name", INT8)
def test_flipped_bytes_in_shipped_int8_weights_are_refused(name, weights_copy):
    import onnxruntime as ort

    path = weights_copy / f"{name}_int8.onnx"
    good = path.read_bytes()
    size = len(good)
    frames = _frames()
    x = frames.astype(np.float32)[:, None] / np.float32(255.0)
    from gatenav.perception.runtime import session_options

    so = session_options(1)  # the detector's session (one thread, exact int8 sums): the same outputs bit for bit
    ref = ort.InferenceSession(good, so, providers=["CPUExecutionProvider"]).run(None, {"image": x})[0]
    offsets = [0, 16, size // 4, size // 2, 3 * size // 4, size - 8, _raw_data_offset(path)]
    still_parse = 0
    for off in offsets:
        path.write_bytes(good)
        _flip(path, off)
        # without the checksum some of these load and give other outputs: the danger the check removes
        try:
            out = ort.InferenceSession(path.read_bytes(), so, providers=["CPUExecutionProvider"]).run(None, {"image": x})[0]
            still_parse += not np.array_equal(out, ref)
        except Exception:
            pass
        with pytest.raises(ConfigError) as e:
            build_detector(name, path)
        msg = _one_line(str(e.value))
        assert str(path) in msg and "checksum mismatch" in msg and "reinstall gatenav or retrain" in msg, msg
    assert still_parse >= 1  # the offset inside a weight tensor parses, runs and changes the output
    path.write_bytes(good)
    det = build_detector(name, path)  # restored: loads, and gives the shipped outputs
    np.testing.assert_array_equal(det.raw(x), ref)


@pytest.mark.parametrize("name,precision", [("frontnet", "float"), ("dummy", "float")])
def test_flipped_bytes_in_shipped_torch_weights_are_refused(name, precision, weights_copy):
    path = weights_copy / f"{name}.pt"
    _flip(path, path.stat().st_size // 2)
    with pytest.raises(ConfigError, match="checksum mismatch") as e:
        build_detector(name, path, precision, "torch")
    assert str(path) in _one_line(str(e.value))


def test_a_truncated_file_is_one_line_not_a_decode_error(weights_copy, tmp_path):
    src = WEIGHTS_DIR / "frontnet_int8.onnx"
    # in a folder whose SHA256SUMS lists it: the checksum refuses it before onnx parses anything
    cut = weights_copy / "frontnet_int8.onnx"
    cut.write_bytes(src.read_bytes()[: src.stat().st_size // 3])
    with pytest.raises(ConfigError) as e:
        build_detector("cnn", cut)
    assert "checksum mismatch" in _one_line(str(e.value)) and str(cut) in str(e.value)
    # a user's file with no checksum: what fails to parse is still one line naming it
    user = tmp_path / "my.onnx"
    for data in (src.read_bytes()[:1000], b"", b"\x00garbage" * 50):
        user.write_bytes(data)
        with pytest.raises(ConfigError) as e:
            build_detector("cnn", user)
        msg = _one_line(str(e.value))
        assert str(user) in msg and "not a readable ONNX file" in msg, msg
    pt = tmp_path / "my.pt"
    for data in ((WEIGHTS_DIR / "frontnet.pt").read_bytes()[:5000], b"garbage" * 30):
        pt.write_bytes(data)
        with pytest.raises(ConfigError) as e:
            build_detector("frontnet", pt, "float", "torch")
        assert str(pt) in _one_line(str(e.value)) and "not a readable torch file" in str(e.value)


def test_user_weights_are_checked_against_their_sidecar(tmp_path):
    user = tmp_path / "my_int8.onnx"
    shutil.copy(WEIGHTS_DIR / "fcnn_int8.onnx", user)
    write_sidecar(user)
    assert build_detector("fcnn", user).name == "fcnn-int8"  # a good file with its sidecar loads
    _flip(user, _raw_data_offset(user))
    with pytest.raises(ConfigError) as e:
        build_detector("fcnn", user)
    msg = _one_line(str(e.value))
    assert str(user) in msg and "checksum mismatch" in msg and "my_int8.onnx.sha256" in msg


def test_fly_with_damaged_weights_exits_2_before_take_off(tmp_path, capsys):
    cut = tmp_path / "cut.onnx"  # no checksum recorded: it fails to parse
    cut.write_bytes((WEIGHTS_DIR / "frontnet_int8.onnx").read_bytes()[:20000])
    flipped = tmp_path / "flipped.onnx"  # parses, but its sidecar says otherwise
    shutil.copy(WEIGHTS_DIR / "frontnet_int8.onnx", flipped)
    write_sidecar(flipped)
    _flip(flipped, _raw_data_offset(flipped))
    for bad, what in ((cut, "not a readable ONNX file"), (flipped, "checksum mismatch")):
        capsys.readouterr()
        rc = main(["fly", "--detector", "cnn", "--set", f"sitl.gap8.weights={bad}", "--no-outputs", "-q"])
        err = _one_line(capsys.readouterr().err)
        assert rc == 2 and err.startswith("gatenav: detector error:") and str(bad) in err and what in err, err


# --- checkpoints ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_ds(tmp_path_factory):
    d = tmp_path_factory.mktemp("ds") / "lab"
    assert main(["dataset", "generate", "--domain", "lab", "--n", "40", "--out", str(d), "--seed", "3",
                 "--shard-size", "20", "-q"]) == 0
    return d


def _train(ds, out, *extra, epochs=1):
    return main(["train", "crupi", "--train", str(ds), "--out", str(out), "--epochs", str(epochs),
                 "--batch-size", "8", "--threads", "2", "--no-augment", *extra])


def test_a_damaged_checkpoint_refuses_to_resume(tiny_ds, tmp_path, capsys):
    run = tmp_path / "run"
    assert _train(tiny_ds, run) == 0
    ck, best = run / "checkpoint.pt", run / "best.pt"
    for f in (ck, best):  # every checkpoint has its sidecar, and it matches
        assert verify(f) == sidecar_path(f)
    good = ck.read_bytes()
    history = (run / "history.json").read_text()
    for off in (64, len(good) // 3, len(good) // 2, len(good) - 200):
        ck.write_bytes(good)
        _flip(ck, off, n=1)
        capsys.readouterr()
        assert _train(tiny_ds, run, epochs=2) == 2
        err = _one_line(capsys.readouterr().err)
        assert str(ck) in err and "checksum mismatch" in err and err.startswith("gatenav: train error:"), err
        assert (run / "history.json").read_text() == history  # nothing trained, nothing rewritten
    # damaged --init weights are refused the same way
    init = tmp_path / "init.pt"
    shutil.copy(best, init)
    shutil.copy(sidecar_path(best), sidecar_path(init))
    _flip(init, init.stat().st_size // 2, n=1)
    capsys.readouterr()
    assert _train(tiny_ds, tmp_path / "ft", "--init", str(init)) == 2
    err = _one_line(capsys.readouterr().err)
    assert str(init) in err and "checksum mismatch" in err
    # a checkpoint from before the sidecars: resumes, with one warning line
    ck.write_bytes(good)
    sidecar_path(ck).unlink()
    capsys.readouterr()
    assert _train(tiny_ds, run, epochs=2) == 0
    warn = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("gatenav: warning")]
    assert len(warn) == 1 and str(ck) in warn[0] and "unverified" in warn[0]
    assert [h["epoch"] for h in json.loads((run / "history.json").read_text())["history"]] == [1, 2]
    assert verify(ck) == sidecar_path(ck)  # and its next checkpoint has a sidecar again


def test_a_crash_between_the_renames_leaves_a_loadable_checkpoint(tmp_path):
    """``write_file`` renames the data, then the sidecar: a crash between them leaves the new file,
    the old sidecar and the pending ``.sha256.tmp``; the file is accepted against the pending one."""
    f = tmp_path / "checkpoint.pt"
    write_file(f, b"old checkpoint")
    old_side = sidecar_path(f).read_bytes()
    write_file(f, b"new checkpoint")
    pending = sidecar_path(f).with_name(sidecar_path(f).name + ".tmp")
    pending.write_bytes(sidecar_path(f).read_bytes())  # the state a crash between the renames leaves
    sidecar_path(f).write_bytes(old_side)
    assert verify(f) == sidecar_path(f) and not pending.exists()
    assert verify(f) == sidecar_path(f)  # the rename was completed
    f.write_bytes(b"new checkpoinT")
    with pytest.raises(ConfigError, match="checksum mismatch"):
        verify(f, "train")


def test_export_writes_a_sidecar_and_refuses_damaged_weights(tiny_ds, tmp_path, capsys):
    run = tmp_path / "run"
    assert _train(tiny_ds, run) == 0
    out = tmp_path / "crupi.onnx"
    assert main(["export", "crupi", "--weights", str(run / "best.pt"), "--out", str(out)]) == 0
    assert verify(out) == sidecar_path(out)
    _flip(run / "best.pt", 100, n=1)
    capsys.readouterr()
    assert main(["export", "crupi", "--weights", str(run / "best.pt"), "--out", str(tmp_path / "x.onnx")]) == 2
    err = _one_line(capsys.readouterr().err)
    assert "export error:" in err and str(run / "best.pt") in err and "checksum mismatch" in err
    _flip(out, out.stat().st_size // 2)
    assert main(["quantize", "crupi", "--weights", str(out), "--calib", str(tiny_ds), "--n-calib", "8",
                 "--out", str(tmp_path / "q.onnx")]) == 2
    assert "checksum mismatch" in _one_line(capsys.readouterr().err)


# --- shards --------------------------------------------------------------------------------------------


def test_a_rewritten_shard_stops_training_before_the_first_epoch(tiny_ds, tmp_path, capsys):
    from gatenav.perception.offline.data import load_arrays
    from gatenav.perception.offline.datasets import format as fmt
    from gatenav.perception.offline.datasets.reader import GateShardDataset
    from gatenav.perception.offline.datasets.spec import DatasetError

    ds = tmp_path / "lab"
    shutil.copytree(tiny_ds, ds)
    shard = ds / "shard-00001.npz"
    arrays = fmt.read_shard(shard)
    arrays["corners"] = arrays["corners"] + np.float32(40.0)  # valid arrays, wrong labels
    fmt.write_shard(shard, arrays)
    problems = fmt.verify(ds)  # what `dataset inspect` flags
    assert len(problems) == 1 and problems[0].startswith("shard-00001.npz:")
    run = tmp_path / "run"
    capsys.readouterr()
    assert _train(ds, run) == 2
    err = _one_line(capsys.readouterr().err)
    assert err.startswith("gatenav: dataset error:") and str(shard) in err and "dataset generate" in err, err
    assert not (run / "checkpoint.pt").exists() and not (run / "history.json").exists()  # no epoch ran
    # a flipped byte keeps the size: the sha256 finds it
    shutil.copy(tiny_ds / shard.name, shard)
    _flip(shard, shard.stat().st_size // 2, n=1)
    assert _train(ds, run) == 2
    err = _one_line(capsys.readouterr().err)
    assert str(shard) in err and "sha256 mismatch" in err, err
    # `dataset inspect` reports it (exit 1) and the statistics of the others, instead of a read error
    assert main(["dataset", "inspect", str(ds), "--sheet", str(tmp_path / "sheet.png")]) == 1
    out = capsys.readouterr().out
    assert "checksums: 1 bad" in out and "shard-00001.npz: sha256 mismatch" in out and "20 images in 2 shards" in out
    # as validation data too
    assert _train(tiny_ds, tmp_path / "run2", "--val", str(ds)) == 2
    assert str(shard) in _one_line(capsys.readouterr().err)
    # the streaming reader checks by default; a limit that reads only the intact shard is served
    with pytest.raises(DatasetError, match="shard-00001.npz"):
        GateShardDataset(ds)
    assert len(load_arrays(ds, limit=20)["image"]) == 20
    with pytest.raises(DatasetError, match="shard-00001.npz"):
        load_arrays(ds, limit=21)
    # a missing shard is named as well
    shard.unlink()
    assert _train(ds, run) == 2
    err = _one_line(capsys.readouterr().err)
    assert str(shard) in err and "missing" in err
