"""The on-disk format of a gate dataset: shards of images and labels, and a manifest.

A dataset is a directory::

    DIR/manifest.json          what the dataset is (below); rewritten atomically after every shard
    DIR/shard-00000.npz        samples 0 .. shard_size-1
    DIR/shard-00001.npz        ...

A shard is a zip of ``.npy`` arrays (``numpy.load`` opens it), one row per sample,
written with fixed member timestamps so that the same samples give the same bytes:

=================== ============= =====================================================================
array               dtype, shape  meaning
=================== ============= =====================================================================
image               u1 (N,H,W)    greyscale network input (160 x 160 centre crop of the sensor)
corners             f4 (N,4,2)    target gate's inner corners (u, v) in input pixels, order TL, BL, BR,
                                  TR as the viewer sees them; integer (u, v) are pixel centres; NaN
                                  where a corner is behind the camera
visible             ?  (N,4)      the corner is in the image and not hidden (state == 0)
corner_state        u1 (N,4)      0 visible, 1 behind the camera, 2 outside the image, 3 hidden (the line
                                  of sight hits another body, or the gate's own bar where the camera-side
                                  ray is blocked too), 4 not confirmed by the segmentation mask (no gate
                                  pixel within 1 px), 5 self-hidden: seen obliquely, only the gate's own
                                  bar covers the mid-plane corner (datasets made before 2026-12-24 have
                                  no 5: such corners are 3 there)
gate_present        ?  (N,)       at least ``GATE_PRESENT_MIN_PX`` pixels of the target gate in view
gate_pixels         i4 (N,)       target-gate pixels in the segmentation mask
distance            f4 (N,)       camera to gate centre, m
gate_in_cam         f4 (N,3)      gate centre in the camera frame (x right, y down, z forward), m
gate_normal_in_cam  f4 (N,3)      gate passage direction in the camera frame
from_front          ?  (N,)       the camera is on the gate's front side
cam_pos             f4 (N,3)      camera position, world frame, m
cam_R               f4 (N,3,3)    R_world_from_cam (camera axes as columns)
requested           i1 (N,)       visible-corner count the pose sampler was asked for
index               i8 (N,)       global sample index
scene               i4 (N,)       scene (room) id within the dataset
target              i1 (N,)       the labelled gate: its index in the world's gate list
shadows             ?  (N,)       rendered with shadows
=================== ============= =====================================================================

``manifest.json`` holds the format name and version, the generator config
(``DatasetConfig``, the seed in it), the camera intrinsics of the image and the
crop's place on the sensor, the label conventions, the domain's held-out notes,
counts, the visibility histogram achieved against the one requested, and per
shard: file name, sample range, byte size, sha256 and its own histogram.

Atomicity: a shard is written to ``shard-XXXXX.npz.tmp`` and renamed into place
only when complete; it counts as part of the dataset only once the manifest,
itself replaced atomically, lists it with its checksum. A run that stops
leaves at worst a ``.tmp`` file (removed on resume) or a shard the manifest does
not list (regenerated on resume: generation is deterministic).

Integrity: ``verify`` checks the listed shards' presence, size and sha256
(``model_files.sha256_file``, the package's one hashing routine) against the
manifest; ``dataset inspect`` reports its findings, and ``DatasetReader.check``
(which training calls on every shard it will read, before the first epoch)
raises ``DatasetError`` naming the first bad shard. A shard rewritten after
the manifest recorded it, even with valid arrays, fails it.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from gatenav.perception.model_files import sha256_file  # noqa: F401 (re-exported: generate, tests)

from .spec import DatasetError

FORMAT_NAME = "gatenav-gate-dataset"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
GATE_PRESENT_MIN_PX = 10  # fewer target-gate pixels than this: "no gate" (a 2 px sliver is not a detection)
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)  # the earliest zip timestamp: fixed, so equal arrays give equal bytes

# name -> (dtype, trailing shape; H, W filled in from the images)
FIELDS: dict[str, tuple[str, tuple]] = {
    "image": ("u1", ("H", "W")),
    "corners": ("f4", (4, 2)),
    "visible": ("?", (4,)),
    "corner_state": ("u1", (4,)),
    "gate_present": ("?", ()),
    "gate_pixels": ("i4", ()),
    "other_gate_pixels": ("i4", ()),
    "other_gate_distance": ("f4", ()),
    "distance": ("f4", ()),
    "gate_in_cam": ("f4", (3,)),
    "gate_normal_in_cam": ("f4", (3,)),
    "from_front": ("?", ()),
    "cam_pos": ("f4", (3,)),
    "cam_R": ("f4", (3, 3)),
    "requested": ("i1", ()),
    "index": ("i8", ()),
    "scene": ("i4", ()),
    "target": ("i1", ()),
    "shadows": ("?", ()),
}

STATE_VISIBLE, STATE_BEHIND, STATE_OUTSIDE, STATE_HIDDEN, STATE_UNCONFIRMED, STATE_SELF_HIDDEN = 0, 1, 2, 3, 4, 5
N_STATES = 6


def visible_or_self_hidden(visible: np.ndarray, corner_state: np.ndarray, min_visible: int = 0) -> np.ndarray:
    """``visible`` with the self-hidden corners (state 5) added: what a four-corner controller can use
    (``gatenav heads --self-hidden-visible``, ``gatenav eval``'s "self-hidden as seen"). ``min_visible``:
    only on views with at least that many visible corners (``gatenav train --self-hidden-min-visible``: a
    view of one bar and its self-hidden corner stays a view with no corner)."""
    visible = np.asarray(visible, dtype=bool)
    add = np.asarray(corner_state) == STATE_SELF_HIDDEN
    if min_visible:
        add &= (visible.sum(-1) >= min_visible)[..., None]
    return visible | add


def shard_name(index: int) -> str:
    return f"shard-{index:05d}.npz"


def _atomic_write_bytes(path: Path, data: bytes, suffix: str = ".tmp") -> None:
    tmp = path.with_name(path.name + suffix)
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def shard_bytes(arrays: dict[str, np.ndarray], compress: bool = True) -> bytes:
    """The shard file's bytes for ``arrays`` (checked against ``FIELDS``); deterministic."""
    n = len(arrays["image"])
    missing = set(FIELDS) - set(arrays)
    if missing:
        raise ValueError(f"shard is missing arrays {sorted(missing)}")
    buf = io.BytesIO()
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(buf, "w") as zf:
        for name, (dtype, _) in FIELDS.items():
            arr = np.ascontiguousarray(arrays[name], dtype=dtype)
            if len(arr) != n:
                raise ValueError(f"shard array {name} has {len(arr)} rows, image has {n}")
            member = io.BytesIO()
            np.lib.format.write_array(member, arr, allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_TIME)
            info.external_attr = 0o644 << 16
            # level 1: most of deflate's gain on rendered images at a fraction of its cost
            zf.writestr(info, member.getvalue(), compress_type=method, compresslevel=1 if compress else None)
    return buf.getvalue()


def write_shard(path: str | os.PathLike, arrays: dict[str, np.ndarray], compress: bool = True) -> tuple[str, int]:
    """Write a shard atomically (``.tmp`` then rename); returns (sha256, size in bytes)."""
    data = shard_bytes(arrays, compress)
    _atomic_write_bytes(Path(path), data)
    return hashlib.sha256(data).hexdigest(), len(data)


def read_shard(path: str | os.PathLike) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise DatasetError(f"dataset error: cannot read shard {path}: {err}") from None


def write_manifest(directory: str | os.PathLike, manifest: dict) -> None:
    """Replace DIR/manifest.json atomically (sorted keys: equal manifests give equal bytes)."""
    text = json.dumps(manifest, indent=1, sort_keys=True) + "\n"
    _atomic_write_bytes(Path(directory) / MANIFEST, text.encode())


def read_manifest(directory: str | os.PathLike) -> dict:
    path = Path(directory) / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise DatasetError(f"dataset error: {directory} has no {MANIFEST} (not a dataset directory)") from None
    except (OSError, ValueError) as err:
        raise DatasetError(f"dataset error: cannot read {path}: {err}") from None
    if manifest.get("format") != FORMAT_NAME:
        raise DatasetError(f"dataset error: {path} is not a {FORMAT_NAME} manifest")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise DatasetError(
            f"dataset error: {path} has format version {manifest.get('format_version')}, this reader knows {FORMAT_VERSION}"
        )
    return manifest


def verify(directory: str | os.PathLike, manifest: dict | None = None,
           shards: Iterable[dict] | None = None) -> list[str]:
    """Problems with the shards the manifest lists (missing, wrong size, wrong sha256); [] if none.

    ``shards``: only these entries of ``manifest["shards"]`` (default all). Each problem starts
    with the shard's file name."""
    d = Path(directory)
    manifest = read_manifest(d) if manifest is None else manifest
    problems = []
    for sh in manifest["shards"] if shards is None else shards:
        path = d / sh["file"]
        if not path.is_file():
            problems.append(f"{sh['file']}: missing")
        elif path.stat().st_size != sh["bytes"]:
            problems.append(f"{sh['file']}: {path.stat().st_size} bytes, the manifest says {sh['bytes']}")
        elif (got := sha256_file(path)) != sh["sha256"]:
            problems.append(f"{sh['file']}: sha256 mismatch (corrupted: the manifest says {sh['sha256'][:16]}..., "
                            f"the file hashes to {got[:16]}...)")
    return problems


def visibility_histogram(visible: np.ndarray) -> list[int]:
    """Counts of samples with 4, 3, 2, 1, 0 visible corners."""
    k = np.asarray(visible, dtype=bool).reshape(-1, 4).sum(axis=1)
    return [int((k == c).sum()) for c in (4, 3, 2, 1, 0)]


class DatasetReader:
    """A finished (or partly generated) dataset, read shard by shard with numpy.

    ``verify=True`` checks every listed shard's sha256 first (``check``) and
    raises ``DatasetError`` naming the first bad one.
    """

    def __init__(self, directory: str | os.PathLike, verify: bool = False) -> None:
        self.directory = Path(directory)
        self.manifest = read_manifest(self.directory)
        self.shards = sorted(self.manifest["shards"], key=lambda s: s["index"])
        if verify:
            self.check()

    def check(self, indices: Iterable[int] | None = None) -> None:
        """``verify`` the listed shards ``indices`` (default all); DatasetError naming the first bad one."""
        shards = self.shards if indices is None else [self.shards[i] for i in indices]
        problems = verify(self.directory, self.manifest, shards)
        if problems:
            raise DatasetError(f"dataset error: {self.directory}{os.sep}{problems[0]}" + (
                f" [+{len(problems) - 1} more bad shards]" if len(problems) > 1 else "")
                + "; rerun its `gatenav dataset generate` to rewrite it")

    def __len__(self) -> int:
        return sum(s["n"] for s in self.shards)

    @property
    def complete(self) -> bool:
        return bool(self.manifest.get("complete"))

    def load_shard(self, i: int, check: bool = False) -> dict[str, np.ndarray]:
        """Arrays of the i-th listed shard; ``check`` compares its sha256 with the manifest's."""
        if check:
            self.check([i])
        return read_shard(self.directory / self.shards[i]["file"])

    def iter_samples(self, shard_order=None) -> Iterator[dict[str, np.ndarray]]:
        """One dict per sample (views into the shard's arrays), shards in ``shard_order`` (default: in order)."""
        order = range(len(self.shards)) if shard_order is None else shard_order
        for i in order:
            arrays = self.load_shard(i)
            for j in range(len(arrays["image"])):
                yield {k: v[j] for k, v in arrays.items()}
