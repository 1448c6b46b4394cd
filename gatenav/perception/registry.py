"""The gate detectors by name: the one table of the networks a config, a CLI or a tool may name.

==========  ==========  ========  ===========  ============================================================
name        kind        model_id  precisions   what
==========  ==========  ========  ===========  ============================================================
frontnet    regression  1         float, int8  PULP-Frontnet c=32 at 160x160 -> 8 corner coordinates (+ aux)
fcnn        heatmap     2         float, int8  the paper's FCNN, 7 blocks, 5x5/7x7 in blocks 4/5, 4 maps 20x20
crupi       heatmap     3         float, int8  Crupi et al.'s original all-3x3 FCNN (the weaker baseline)
dummy       regression  4         float        always the mean training label
frontnet_hm regression  5         float, int8  Frontnet's backbone, heatmap-plus-offset corners (issue 13)
==========  ==========  ========  ===========  ============================================================

Every network here ships weights (``shipped``; its model card beside them). ``frontnet_hm`` ships beside
Frontnet, not in its place: finer corners, int8 within 0.1 px of its float, but more phantom corners in an
unseen hall and 1-2 fewer moving-gate passes (its card); the main job flies ``frontnet``. A spec with
``shipped=False`` is a network to train yourself and give by path; ``gatenav eval`` runs the shipped ones by
default.

``cnn`` is an alias of ``frontnet`` (the paper calls Frontnet "the CNN"). The model id travels in
every detection message, so a log says which model flew; an int8 version adds
``INT8_MODEL_ID_OFFSET``, and 0 is the SITL's oracle (``gatenav/sitl/oracle.py``: no network, so
not in this table; ``sitl.gap8.detector`` adds it to these names). A network's kind (what its
output tensor holds, ``models/decode.py``) is its class's own ``kind``.

Precisions: a network with int8 ships ``NAME.pt`` (float torch), ``NAME.onnx`` (float ONNX) and
``NAME_int8.onnx`` in ``perception/weights/``; one in float only (the dummy: a constant, nothing to
quantize) ships ``NAME.pt`` alone and runs in torch whatever precision is asked.

The table names each network class ``"module:Class"`` and imports it only when a model is built,
so validating a config loads no torch. :func:`build_detector` is the factory of a ready
``GateDetector`` (the simulated GAP8's, the tools').

Integrity: every weight file is verified before it is parsed (``model_files.verify``): a shipped
one against ``weights/SHA256SUMS`` (written by ``scripts/model_cards.py``), a user's against its
``<file>.sha256`` sidecar when it has one. A mismatch, or a file that does not parse, is a
``ConfigError`` naming the file (``gatenav fly`` exits 2 before take-off).

Adding a detector: its network in ``perception/models/`` (a ``kind`` and the contract of
``models/__init__``), and its ``DetectorSpec`` line below (or :func:`register_detector` at run
time); the config, the CLIs, training, export, quantization and evaluation take it from here.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from gatenav.hal.config_base import ConfigError

from .model_files import WEIGHTS_DIR

if TYPE_CHECKING:
    from .runtime import _NetworkDetector

INT8_MODEL_ID_OFFSET = 0x100
PRECISIONS = ("float", "int8")
RUNTIMES = ("torch", "onnxruntime")


@dataclass(frozen=True)
class DetectorSpec:
    name: str
    model_id: int  # 1..0xFF (0 is the oracle; int8 versions add INT8_MODEL_ID_OFFSET)
    network: str  # "package.module:Class" of the torch network
    precisions: tuple[str, ...] = PRECISIONS  # what its shipped weights come in (see the module doc)
    aliases: tuple[str, ...] = ()
    shipped: bool = True  # weights in perception/weights/ (False: train your own, give them by path)

    def network_class(self) -> type:
        module_name, attr = self.network.split(":")
        return getattr(importlib.import_module(module_name), attr)

    @property
    def kind(self) -> str:
        """``regression`` or ``heatmap``: the network class's (imports it, and so torch)."""
        return self.network_class().kind


_DETECTORS: dict[str, DetectorSpec] = {}  # name -> spec, registration order
_ALIASES: dict[str, str] = {}  # alias -> name


def register_detector(spec: DetectorSpec) -> DetectorSpec:
    """Add ``spec``; its name, aliases and model id must be new."""
    taken = set(_DETECTORS) | set(_ALIASES)
    for n in (spec.name, *spec.aliases):
        if n in taken:
            raise ValueError(f"detector name {n!r} is taken (registered: {', '.join(sorted(taken))})")
    if not 0 < spec.model_id < INT8_MODEL_ID_OFFSET or spec.model_id in {s.model_id for s in _DETECTORS.values()}:
        raise ValueError(f"detector {spec.name!r}: model_id {spec.model_id} must be new and in 1..{INT8_MODEL_ID_OFFSET - 1}")
    if "float" not in spec.precisions or not set(spec.precisions) <= set(PRECISIONS):
        raise ValueError(f"detector {spec.name!r}: precisions {spec.precisions} must include float, within {PRECISIONS}")
    _DETECTORS[spec.name] = spec
    _ALIASES.update({a: spec.name for a in spec.aliases})
    return spec


for _spec in (
    DetectorSpec("frontnet", 1, "gatenav.perception.models.frontnet:Frontnet", aliases=("cnn",)),
    DetectorSpec("fcnn", 2, "gatenav.perception.models.fcnn:FCNN"),
    DetectorSpec("crupi", 3, "gatenav.perception.models.crupi:Crupi"),
    DetectorSpec("dummy", 4, "gatenav.perception.models.dummy:DummyDetectorNet", precisions=("float",)),
    DetectorSpec("frontnet_hm", 5, "gatenav.perception.models.frontnet_hm:FrontnetHM"),
):
    register_detector(_spec)


def detector_names() -> tuple[str, ...]:
    """Every registered network by its own name, in registration order (no aliases)."""
    return tuple(_DETECTORS)


def shipped_detector_names() -> tuple[str, ...]:
    """The registered networks whose weights ship in ``perception/weights/`` (what eval runs by default)."""
    return tuple(n for n, s in _DETECTORS.items() if s.shipped)


def detector_choices(precision: str | None = None) -> tuple[str, ...]:
    """The names a user may give (each name, then its aliases), optionally only of the networks
    that ship ``precision``."""
    return tuple(n for s in _DETECTORS.values() if precision is None or precision in s.precisions
                 for n in (s.name, *s.aliases))


def detector_spec(name: str) -> DetectorSpec:
    """The spec of ``name`` or an alias of it; KeyError naming the choices otherwise."""
    spec = _DETECTORS.get(_ALIASES.get(name, name))
    if spec is None:
        raise KeyError(f"unknown model {name!r}; choose from {', '.join(detector_choices())}")
    return spec


def canonical_name(name: str) -> str:
    """``name``'s own name (``cnn`` -> ``frontnet``); KeyError for an unknown one."""
    return detector_spec(name).name


def model_id(name: str, precision: str = "float") -> int:
    """The id its detections carry (the int8 version's with ``precision="int8"``)."""
    return detector_spec(name).model_id + (INT8_MODEL_ID_OFFSET if precision == "int8" else 0)


def shipped_weights(name: str, precision: str = "int8", runtime: str = "onnxruntime") -> Path:
    spec = detector_spec(name)
    if runtime == "torch" or "int8" not in spec.precisions:  # float-only networks ship NAME.pt alone
        return WEIGHTS_DIR / f"{spec.name}.pt"
    return WEIGHTS_DIR / (f"{spec.name}_int8.onnx" if precision == "int8" else f"{spec.name}.onnx")


def load_torch_model(name: str, weights: str | Path, what: str = "weights"):
    """The torch network ``name`` with the weights of a ``.pt`` file (verified first), in eval mode.

    ``IntegrityError`` (``"<what> error: ..."``) for a damaged file; the RuntimeError / KeyError of
    ``load_state_dict`` for weights of another network."""
    from .model_files import load_weights

    m = build_model(name)
    load_weights(m, weights, what)
    return m.eval()


def build_model(name: str, **kwargs):
    """A fresh (untrained) torch network of ``name``."""
    return detector_spec(name).network_class()(**kwargs)


def build_detector(name: str, weights: str | Path | None = None, precision: str = "int8",
                   runtime: str = "onnxruntime", threads: int | None = 1, *,
                   exact_int8: bool = True) -> _NetworkDetector:
    """A ready ``GateDetector`` for network ``name`` (an alias too), ConfigError naming what is wrong.

    ``weights=None``: the shipped file of the precision and runtime (see the module doc); a ``.onnx``
    runs in onnxruntime and a ``.pt`` in torch whatever ``runtime`` says. int8 runs in onnxruntime
    only, as the GAP8 toolchain's graph would. ``threads``: intra-op threads (None: torch's default);
    ``exact_int8``: int8 sums computed exactly, as the GAP8 does (``runtime.session_options``)."""
    from .runtime import OnnxDetector, TorchDetector

    try:
        spec = detector_spec(name)
    except KeyError as err:
        raise ConfigError(f"detector error: {err.args[0]}") from None
    name = spec.name
    if precision not in PRECISIONS:
        raise ConfigError(f"detector error: precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if runtime not in RUNTIMES:
        raise ConfigError(f"detector error: runtime must be one of {', '.join(RUNTIMES)}, got {runtime!r}")
    path = Path(weights) if weights else shipped_weights(name, precision, runtime)
    if "int8" not in spec.precisions and path.suffix != ".onnx":
        runtime = "torch"
    elif path.suffix == ".onnx":
        runtime = "onnxruntime"
    elif path.suffix == ".pt":
        if precision == "int8":
            raise ConfigError(f"detector error: {path.name} is float torch weights; int8 runs in onnxruntime "
                              f"(give an int8 .onnx, or precision float)")
        runtime = "torch"
    if not path.exists():
        raise ConfigError(f"detector error: no weights at {path} (train with `gatenav train`, then "
                          f"`gatenav export` / `gatenav quantize`)")
    if runtime == "onnxruntime":
        det = OnnxDetector(path, threads=threads or 1, fallback_model_id=model_id(name), exact_int8=exact_int8)
        if det.name.split("-")[0] != name:
            raise ConfigError(f"detector error: {path} holds a {det.name} model, not {name}")
        if weights is None and precision == "int8" and det.precision != "int8":
            raise ConfigError(f"detector error: {path} is not int8")
        return det
    from .model_files import load_weights

    model = build_model(name)
    try:
        ck = load_weights(model, path, "detector")
    except (RuntimeError, KeyError, TypeError, AttributeError) as err:  # a state dict of another shape
        raise ConfigError(f"detector error: {path} does not hold {name} weights ({str(err).splitlines()[0]})") from None
    meta = ck.get("meta") if isinstance(ck.get("meta"), dict) else {}
    try:
        return TorchDetector(model.eval(), name, threads=threads, model_id=model_id(name),
                             thresholds=meta.get("thresholds"))
    except ValueError as err:
        raise ConfigError(f"detector error: {err}") from None
