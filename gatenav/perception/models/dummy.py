"""The dummy baseline: always the mean training label (the paper's "dummy" row of Table II).

Its output has the regression layout (B, 13): the mean visible position of
each corner (normalised), and as logits the training frequency of each
corner being visible and of a gate being present. ``fit`` sets them from
label arrays.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


class DummyDetectorNet(nn.Module):
    kind = "regression"

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("value", torch.zeros(13))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.value.expand(x.shape[0], 13) + 0.0 * x.mean()

    def fit(self, corners: np.ndarray, visible: np.ndarray, present: np.ndarray) -> "DummyDetectorNet":
        corners = np.asarray(corners, dtype=np.float64)
        visible = np.asarray(visible, dtype=bool)
        mean = np.zeros((4, 2))
        for k in range(4):
            sel = visible[:, k]
            mean[k] = np.nanmean(corners[sel, k], axis=0) if sel.any() else 79.5
        def logit(p):
            p = float(np.clip(p, 1e-4, 1 - 1e-4))
            return np.log(p / (1 - p))
        v = np.concatenate([((mean - 79.5) / 80.0).ravel(), [logit(visible[:, k].mean()) for k in range(4)],
                            [logit(np.mean(present))]])
        self.value.copy_(torch.tensor(v, dtype=torch.float32))
        return self
