"""The paper's gate-detection networks and their baselines, by name.

==========  ==========  ============================================================  ==========
name        kind        what                                                          model_id
==========  ==========  ============================================================  ==========
frontnet    regression  PULP-Frontnet c=32 at 160x160 -> 8 corner coordinates (+ aux)  1
fcnn        heatmap     the paper's FCNN, 7 blocks, 5x5/7x7 in blocks 4/5, 4 maps 20x20  2
crupi       heatmap     Crupi et al.'s original all-3x3 FCNN (the weaker baseline)      3
dummy       regression  always the mean training label                                4
==========  ==========  ============================================================  ==========

Every model maps a (B, 1, 160, 160) float image in [0, 1] to one tensor:
``regression`` models give (B, 13) = 8 normalised corner coordinates, 4
visibility logits and 1 gate-present logit (``decode.REG_*``); ``heatmap``
models give (B, 4, 20, 20) corner maps. ``decode`` turns either into pixels,
visibility and confidence, in numpy, the same for the torch and onnxruntime
backends. int8 versions add ``INT8_MODEL_ID_OFFSET`` to the id.
"""

from __future__ import annotations

from .crupi import Crupi
from .dummy import DummyDetectorNet
from .fcnn import FCNN
from .frontnet import Frontnet

MODELS = {"frontnet": Frontnet, "fcnn": FCNN, "crupi": Crupi, "dummy": DummyDetectorNet}
MODEL_IDS = {"frontnet": 1, "fcnn": 2, "crupi": 3, "dummy": 4}
INT8_MODEL_ID_OFFSET = 0x100
ALIASES = {"cnn": "frontnet"}  # the paper calls Frontnet "the CNN"


def canonical_name(name: str) -> str:
    n = ALIASES.get(name, name)
    if n not in MODELS:
        raise KeyError(f"unknown model {name!r}; choose from {', '.join(sorted(MODELS) + sorted(ALIASES))}")
    return n


def build_model(name: str, **kwargs):
    return MODELS[canonical_name(name)](**kwargs)


def model_kind(name_or_model) -> str:
    cls = name_or_model if not isinstance(name_or_model, str) else MODELS[canonical_name(name_or_model)]
    return cls.kind


__all__ = ["MODELS", "MODEL_IDS", "INT8_MODEL_ID_OFFSET", "build_model", "canonical_name", "model_kind",
           "Frontnet", "FCNN", "Crupi", "DummyDetectorNet"]
