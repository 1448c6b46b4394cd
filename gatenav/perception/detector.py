"""The runtime gate-detector interface: one frame in, four corners out.

Every detector (the SITL's oracle, the paper's CNN and FCNN, their int8
versions) implements :class:`GateDetector`, so the simulated GAP8 and the
tools run any of them. Corners are in network-input pixels (u right, v down,
integer = pixel centre) in the protocol's order ``CORNER_ORDER`` (TL, BL,
BR, TR as the camera sees the gate).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from gatenav.hal.camera_model import CORNER_ORDER  # noqa: F401 (re-exported)
from gatenav.hal.types import Frame



@dataclass(frozen=True)
class GateEstimate:
    corners_px: np.ndarray  # (4, 2) float, CORNER_ORDER
    visible: np.ndarray  # (4,) bool
    confidence: float  # gate present, 0..1

    @classmethod
    def none(cls) -> "GateEstimate":
        """No gate: every corner at the image origin, not visible, confidence 0."""
        return cls(np.zeros((4, 2)), np.zeros(4, dtype=bool), 0.0)

    @property
    def n_visible(self) -> int:
        return int(np.count_nonzero(self.visible))


class GateDetector(abc.ABC):
    """Finds the target gate's corners in one frame."""

    name: str = "detector"
    model_id: int = 0  # travels in every detection message, so a log says which model flew
    image_size: tuple[int, int] = (160, 160)  # (width, height) of the input it expects

    @abc.abstractmethod
    def detect(self, frame: Frame) -> GateEstimate: ...
