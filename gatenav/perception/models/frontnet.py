"""PULP-Frontnet (Palossi et al.) with 32 base channels, adapted to a 160x160 greyscale input.

Layers (convs have no bias, as in Frontnet)::

    conv 5x5/2 1->32 + BN + ReLU            160 -> 80
    maxpool 2x2                              80 -> 40
    block(32 -> 32):  conv3x3/2 + BN + ReLU + conv3x3/1 + BN + ReLU      40 -> 20
    block(32 -> 64):  ...                                                20 -> 10
    block(64 -> 128): ...                                                10 -> 5
    dropout 0.5, linear 3200 -> 8           the four corners (u, v), normalised

That is 322,280 parameters and 23.58 MMAC (conv + linear; 23.83 with BN),
the paper's 322k / 23.87 MMAC. Our addition, ``aux`` (four corner-visibility
logits and one gate-present logit), answers what the mission needs beyond the
corners; ``counting`` leaves ``aux`` out of the paper's numbers unless asked.
It comes in two shapes (``AUX_HEADS``):

* ``"pooled"`` (the default, and every shipped file's): global average pool of
  the features, linear 128 -> 5 (645 parameters, 640 MAC);
* ``"spatial"``: conv 1x1 128 -> 8 + ReLU on the 128 x 5 x 5 features, linear
  200 -> 32 + ReLU, linear 32 -> 5; 7,629 parameters, 32k MAC (0.14 % of the
  network). It sees *where* the features are, which a corner's visibility is
  about, and it is the better visibility classifier (invisible corners 0.84 /
  0.84 recall / precision against 0.74 / 0.72 for a pooled head refit on the
  same data) on the test sets. Taught the label's visibility it failed the
  45-deg approaches (it learnt to drop the corners the gate's own bar hides,
  and the mission backs off from a gate it sees cut); taught those as
  visible it flies them, but its phantom corners in the unseen hall are twice
  the pooled head's (docs/models.md, "Issue 13: self-hidden corners"). Not
  shipped.

Loading weights picks the shape the file holds (``load_state_dict``), so
every earlier file loads as it was.

Coordinates are normalised as (px - 79.5) / 80, so 0 is the image centre.
"""

from __future__ import annotations

import torch
from torch import nn


def conv_bn_relu(cin: int, cout: int, k: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, padding=k // 2, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


AUX_HEADS = ("pooled", "spatial")
AUX_REDUCED = 8  # channels of the spatial head's 1x1 conv (our choice: 8 and 16 measured alike, 8 is smaller)
AUX_HIDDEN = 32


class SpatialAux(nn.Sequential):
    """The visibility / gate-present head that keeps the features' layout (module doc)."""

    def __init__(self, channels: int, side: int) -> None:
        super().__init__(nn.Conv2d(channels, AUX_REDUCED, 1), nn.ReLU(inplace=True), nn.Flatten(1),
                         nn.Linear(AUX_REDUCED * side * side, AUX_HIDDEN), nn.ReLU(inplace=True),
                         nn.Linear(AUX_HIDDEN, 5))


class Frontnet(nn.Module):
    kind = "regression"

    def __init__(self, c: int = 32, size: int = 160, outputs: int = 8, dropout: float = 0.5,
                 aux_head: str = "pooled") -> None:
        super().__init__()
        self.stem = nn.Sequential(conv_bn_relu(1, c, 5, 2), nn.MaxPool2d(2))
        self.block1 = nn.Sequential(conv_bn_relu(c, c, 3, 2), conv_bn_relu(c, c, 3, 1))
        self.block2 = nn.Sequential(conv_bn_relu(c, 2 * c, 3, 2), conv_bn_relu(2 * c, 2 * c, 3, 1))
        self.block3 = nn.Sequential(conv_bn_relu(2 * c, 4 * c, 3, 2), conv_bn_relu(4 * c, 4 * c, 3, 1))
        side = size // 32
        self.dropout = nn.Dropout(dropout)
        self.fc = nn.Linear(4 * c * side * side, outputs)
        self._channels, self._side = 4 * c, side
        self.set_aux_head(aux_head)

    def set_aux_head(self, kind: str) -> None:
        """A fresh (untrained) aux head of ``kind`` (``AUX_HEADS``) in place of the present one."""
        if kind not in AUX_HEADS:
            raise ValueError(f"aux head must be one of {', '.join(AUX_HEADS)}, got {kind!r}")
        self.aux_head = kind
        if kind == "pooled":
            self.aux = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Flatten(1), nn.Linear(self._channels, 5))
        else:
            self.aux = SpatialAux(self._channels, self._side)
        self.aux.to(self.stem[0][0].weight.device)  # where the rest of the network is (a head rebuilt on loading)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """The backbone's (B, 128, 5, 5) features, which both heads read."""
        return self.block3(self.block2(self.block1(self.stem(x))))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_with_features(x)[0]

    def forward_with_features(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(the (B, 13) output, the (B, 128, 5, 5) features the aux head read): one pass for both."""
        f = self.features(x)
        corners = self.fc(self.dropout(torch.flatten(f, 1)))
        return torch.cat([corners, self.aux(f)], dim=1), f

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        """As nn.Module's, the aux head first rebuilt in the shape the weights hold: ``aux.weight``
        (files before 2026-12-24, ``aux = Linear(128, 5)`` after a pool) is the pooled head,
        renamed to its place in the Sequential; ``aux.0.weight`` of a 4-D conv is the spatial one."""
        state = dict(state_dict)
        if "aux.weight" in state:  # the pooled head as it was saved: a bare Linear
            state["aux.2.weight"], state["aux.2.bias"] = state.pop("aux.weight"), state.pop("aux.bias")
        w0 = state.get("aux.0.weight")
        kind = "spatial" if w0 is not None and w0.dim() == 4 else "pooled" if "aux.2.weight" in state else None
        if kind is not None and kind != self.aux_head:
            self.set_aux_head(kind)
        return super().load_state_dict(state, strict=strict, assign=assign)
