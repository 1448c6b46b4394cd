"""Crupi et al.'s original fully convolutional network (all 3x3): see ``fcnn`` for the layer table."""

from __future__ import annotations

from .fcnn import HeatmapNet


class Crupi(HeatmapNet):
    channels = (2, 4, 8, 16, 32, 6)
    kernels = (3, 3, 3, 3, 3, 1, 1)
