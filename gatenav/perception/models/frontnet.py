"""PULP-Frontnet (Palossi et al.) with 32 base channels, adapted to a 160x160 greyscale input.

Layers (convs have no bias, as in Frontnet)::

    conv 5x5/2 1->32 + BN + ReLU            160 -> 80
    maxpool 2x2                              80 -> 40
    block(32 -> 32):  conv3x3/2 + BN + ReLU + conv3x3/1 + BN + ReLU      40 -> 20
    block(32 -> 64):  ...                                                20 -> 10
    block(64 -> 128): ...                                                10 -> 5
    dropout 0.5, linear 3200 -> 8           the four corners (u, v), normalised

That is 322,280 parameters and 23.58 MMAC (conv + linear; 23.83 with BN),
the paper's 322k / 23.87 MMAC. Our addition, ``aux`` (global average pool of
the 128 x 5 x 5 features, linear 128 -> 5: four corner-visibility logits and
one gate-present logit, 645 parameters, 640 MAC), answers what the mission
needs beyond the corners; ``counting`` leaves ``aux`` out of the paper's
numbers unless asked.

Coordinates are normalised as (px - 79.5) / 80, so 0 is the image centre.
"""

from __future__ import annotations

import torch
from torch import nn


def conv_bn_relu(cin: int, cout: int, k: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, padding=k // 2, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


class Frontnet(nn.Module):
    kind = "regression"

    def __init__(self, c: int = 32, size: int = 160, outputs: int = 8, dropout: float = 0.5) -> None:
        super().__init__()
        self.stem = nn.Sequential(conv_bn_relu(1, c, 5, 2), nn.MaxPool2d(2))
        self.block1 = nn.Sequential(conv_bn_relu(c, c, 3, 2), conv_bn_relu(c, c, 3, 1))
        self.block2 = nn.Sequential(conv_bn_relu(c, 2 * c, 3, 2), conv_bn_relu(2 * c, 2 * c, 3, 1))
        self.block3 = nn.Sequential(conv_bn_relu(2 * c, 4 * c, 3, 2), conv_bn_relu(4 * c, 4 * c, 3, 1))
        side = size // 32
        self.dropout = nn.Dropout(dropout)
        self.fc = nn.Linear(4 * c * side * side, outputs)
        self.aux_pool = nn.AdaptiveAvgPool2d(1)
        self.aux = nn.Linear(4 * c, 5)  # 4 visibility logits + 1 gate-present logit

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f = self.block3(self.block2(self.block1(self.stem(x))))
        corners = self.fc(self.dropout(torch.flatten(f, 1)))
        extra = self.aux(torch.flatten(self.aux_pool(f), 1))
        return torch.cat([corners, extra], dim=1)
