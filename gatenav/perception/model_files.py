"""Reading and writing the detectors' weight files, and proving their bytes are the ones written.

Onboard and offline code share these: the runtime detector loads what training saved and what
export / quantization wrote. ONNX metadata (``metadata_props``) carries ``gatenav.model`` (name),
``gatenav.kind`` (regression / heatmap), ``gatenav.model_id`` and ``gatenav.precision``.

Integrity (SHA-256; docs/models.md, "Integrity"). Every file is verified *before* it is parsed,
from the bytes that are then parsed (read once), against the first record that names it:

1. ``SHA256SUMS`` in the file's own directory (``sha256sum`` format: ``<hex>  <name>`` lines, so
   ``sha256sum -c SHA256SUMS`` checks it by hand). The shipped weights (``weights/``) carry one,
   written by ``scripts/model_cards.py``; a file there that it does not list is refused (an
   incomplete install), anywhere else such a manifest is optional;
2. ``<file>.sha256``, a sidecar in the same format: what ``save_torch`` (training's checkpoints
   and best weights) and ``gatenav export`` / ``quantize`` write next to their output;
3. neither: the file loads unverified (callers that must say so pass ``warn=True``).

A mismatch, and a file that does not parse, raises ``IntegrityError`` (a ``ConfigError``: one
line naming the file, exit 2 from the CLI). ``sha256_file`` is the one hashing routine of the
package (datasets' shard checksums use it too).
"""

from __future__ import annotations

import hashlib
import io
import os
import sys
from pathlib import Path

from gatenav.hal.config_base import ConfigError

INPUT_NAME, OUTPUT_NAME = "image", "output"
WEIGHTS_DIR = Path(__file__).parent / "weights"  # the shipped weights and their model cards
MANIFEST_NAME = "SHA256SUMS"  # a directory's checksums, coreutils' sha256sum format
SIDECAR_SUFFIX = ".sha256"  # <file>.sha256: one file's checksum, same format
SHIPPED_REMEDY = "the file is damaged; reinstall gatenav or retrain"
DAMAGED_REMEDY = "the file is damaged; restore it or write it again"
META_PREFIX = "gatenav."  # the ONNX metadata_props keys gatenav writes (set_metadata) and reads
_SHOWN_HEX = 16  # digits of a digest an error shows: enough to tell two apart, short enough for one line


class IntegrityError(ConfigError):
    """A file whose bytes are not the ones recorded for it, or that does not parse."""


def sha256_file(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def sidecar_path(path: str | os.PathLike) -> Path:
    p = Path(path)
    return p.with_name(p.name + SIDECAR_SUFFIX)


def _sums_line(digest: str, name: str) -> str:
    return f"{digest}  {name}\n"


def read_sums(path: str | os.PathLike) -> dict[str, str]:
    """``name -> hex digest`` of a ``sha256sum``-format file (``<hex>  <name>`` or ``<hex> *<name>``)."""
    out = {}
    for line in Path(path).read_text().splitlines():
        digest, _, name = line.strip().partition(" ")
        if len(digest) == 64 and all(c in "0123456789abcdef" for c in digest.lower()):
            out[name.strip().lstrip("*")] = digest.lower()
    return out


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_sums(path: str | os.PathLike, digests: dict[str, str]) -> Path:
    """Write a ``SHA256SUMS`` (names sorted: the same files give the same bytes), atomically."""
    path = Path(path)
    _atomic_write(path, "".join(_sums_line(d, n) for n, d in sorted(digests.items())).encode())
    return path


def write_sidecar(path: str | os.PathLike, digest: str | None = None) -> Path:
    """``<path>.sha256`` for ``path`` (hashed unless ``digest`` is given), written atomically."""
    path = Path(path)
    side = sidecar_path(path)
    _atomic_write(side, _sums_line(digest or sha256_file(path), path.name).encode())
    return side


def write_file(path: str | os.PathLike, data: bytes) -> str:
    """Write ``data`` and its sidecar so that no crash leaves a good file its checksum refuses.

    Both are written to ``.tmp`` files and fsynced, then renamed: the data first, the sidecar
    second. A crash between the renames leaves the new file, the old sidecar and the new
    ``.sha256.tmp``: ``verify`` accepts the file against that pending sidecar and completes the
    rename. Returns the digest."""
    path = Path(path)
    digest = hashlib.sha256(data).hexdigest()
    tmp = path.with_name(path.name + ".tmp")
    side = sidecar_path(path)
    side_tmp = side.with_name(side.name + ".tmp")
    for p, b in ((tmp, data), (side_tmp, _sums_line(digest, path.name).encode())):
        with open(p, "wb") as f:
            f.write(b)
            f.flush()
            os.fsync(f.fileno())
    os.replace(tmp, path)
    os.replace(side_tmp, side)
    return digest


def expected_sha256(path: str | os.PathLike) -> tuple[str | None, Path | None]:
    """(digest, the record holding it) for ``path``, or (None, None) where nothing records it."""
    path = Path(path)
    sums = path.parent / MANIFEST_NAME
    if sums.is_file():
        digest = read_sums(sums).get(path.name)
        if digest:
            return digest, sums
    side = sidecar_path(path)
    if side.is_file():
        digests = list(read_sums(side).values())
        if digests:
            return digests[0], side
    return None, None


def _is_shipped(path: Path) -> bool:
    try:
        return path.resolve().parent == WEIGHTS_DIR.resolve()
    except OSError:
        return False


def verify(path: str | os.PathLike, what: str = "weights", data: bytes | None = None,
           remedy: str | None = None, warn: bool = False) -> Path | None:
    """Check ``path`` (or ``data``, its bytes already read) against its record (module doc).

    Returns the record that vouched for it, or None where nothing records it (with a warning
    line on stderr when ``warn``). Raises ``IntegrityError`` ``"<what> error: <path>: checksum
    mismatch (...): <remedy>"``."""
    path = Path(path)
    expected, source = expected_sha256(path)
    shipped = _is_shipped(path)
    if expected is None:
        if shipped:
            raise IntegrityError(f"{what} error: {path}: not listed in {WEIGHTS_DIR / MANIFEST_NAME}: the install "
                                 f"is incomplete; reinstall gatenav")
        if warn:
            print(f"gatenav: warning: {path}: no checksum recorded (no {sidecar_path(path).name}: written before "
                  f"gatenav recorded them); loading it unverified", file=sys.stderr, flush=True)
        return None
    got = hashlib.sha256(data).hexdigest() if data is not None else sha256_file(path)
    if got == expected:
        return source
    if source is not None and source.name.endswith(SIDECAR_SUFFIX):
        pending = source.with_name(source.name + ".tmp")  # see write_file: a crash between its renames
        if pending.is_file() and got in read_sums(pending).values():
            os.replace(pending, source)
            return source
    remedy = remedy or (SHIPPED_REMEDY if shipped else DAMAGED_REMEDY)
    raise IntegrityError(f"{what} error: {path}: checksum mismatch (expected {expected[:_SHOWN_HEX]}... from "
                         f"{source.name}, got {got[:_SHOWN_HEX]}...): {remedy}")


def read_verified(path: str | os.PathLike, what: str = "weights", remedy: str | None = None,
                  warn: bool = False) -> bytes:
    """The bytes of ``path``, verified (``verify``); IntegrityError if they cannot be read."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise IntegrityError(f"{what} error: {path}: cannot read it ({err.strerror or err})") from None
    verify(path, what, data, remedy, warn)
    return data


def unreadable(path: str | os.PathLike, fmt: str, err: BaseException, what: str = "weights") -> IntegrityError:
    """The one-line error for a file that passed (or had no) checksum but does not parse."""
    detail = (str(err).strip().splitlines() or [""])[0][:160]
    return IntegrityError(f"{what} error: {path}: not a readable {fmt} file ({type(err).__name__}"
                          f"{': ' + detail if detail else ''}): it is truncated, damaged or of another format")


def load_torch(path: str | os.PathLike, what: str = "weights", remedy: str | None = None, warn: bool = False):
    """``torch.load`` of a verified ``.pt`` (CPU); IntegrityError naming the file if it does not parse."""
    import torch

    data = read_verified(path, what, remedy, warn)
    try:
        return torch.load(io.BytesIO(data), map_location="cpu", weights_only=False)
    except Exception as err:  # torch raises RuntimeError, UnpicklingError, EOFError, ... for bad bytes
        raise unreadable(path, "torch", err, what) from None


def save_torch(obj, path: str | os.PathLike) -> str:
    """``torch.save`` to ``path`` with its sidecar (``write_file``); returns the digest."""
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    return write_file(path, buf.getvalue())


def load_onnx(path: str | os.PathLike, what: str = "weights", warn: bool = False):
    """(ModelProto, bytes) of a verified ``.onnx``; IntegrityError naming the file if it does not parse."""
    import onnx

    data = read_verified(path, what, warn=warn)
    try:
        return onnx.load_from_string(data), data
    except Exception as err:  # protobuf's DecodeError and friends
        raise unreadable(path, "ONNX", err, what) from None


def load_weights(model, path: str | Path, what: str = "weights", warn: bool = False) -> dict:
    """Load a ``.pt`` file (a state dict, or a checkpoint with ``model``) into ``model``; returns the checkpoint.

    The file is verified first (module doc). A state dict that does not fit ``model`` raises the
    RuntimeError / KeyError of ``load_state_dict`` (callers name the model)."""
    ck = load_torch(path, what, warn=warn)
    state = ck["model"] if isinstance(ck, dict) and "model" in ck else ck
    if not isinstance(state, dict):
        raise IntegrityError(f"{what} error: {path}: holds a {type(state).__name__}, not a state dict")
    model.load_state_dict(state)
    return ck if isinstance(ck, dict) else {}


def save_weights(model, path: str | Path, meta: dict | None = None) -> str:
    """Weights and ``meta`` to ``path`` with its sidecar; returns the digest."""
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    return save_torch({"model": state, "meta": meta or {}}, path)


def set_metadata(onnx_model, **props) -> None:
    existing = {p.key: p for p in onnx_model.metadata_props}
    for k, v in props.items():
        key = f"{META_PREFIX}{k}"
        if key in existing:
            existing[key].value = str(v)
        else:
            p = onnx_model.metadata_props.add()
            p.key, p.value = key, str(v)


def read_metadata(onnx_model) -> dict:
    return {p.key.removeprefix(META_PREFIX): p.value for p in onnx_model.metadata_props if p.key.startswith(META_PREFIX)}
