"""Fully convolutional corner detectors: the paper's FCNN and Crupi et al.'s original.

Seven blocks; each of blocks 1..6 is conv + BN + ReLU ("same" padding), blocks
2, 3 and 4 end with a 2x2 max-pool (160 -> 80 -> 40 -> 20), block 7 is the
1x1 output conv (with bias, no BN/ReLU) giving one 20x20 map per corner
(TL, BL, BR, TR). A map is read by argmax, rescaled to [0, 159]
(``decode.heatmap_argmax``).

``FCNN`` (ours; the paper's layers are not public, these meet its figures):

=====  ======  =======  ==========  ======  =====  ========  =====
block  kernel  in->out  out size    pool    jump   RF (px)   MMAC
=====  ======  =======  ==========  ======  =====  ========  =====
1      3x3     1->4     160         -       1      3         0.92
2      3x3     4->4     160 -> 80   2x2     1->2   5 -> 6    3.69
3      3x3     4->4     80 -> 40    2x2     2->4   10 -> 12  0.92
4      5x5     4->24    40 -> 20    2x2     4->8   28 -> 32  3.84
5      7x7     24->24   20          -       8      80        11.29
6      3x3     24->32   20          -       8      96        2.76
7      1x1     32->4    20          -       8      96        0.05
=====  ======  =======  ==========  ======  =====  ========  =====

38,176 parameters (BN included), 23.48 MMAC (conv), receptive field 96 px.
The receptive field grows as r += (k - 1) * j per conv and r += j, j *= 2
per 2x2/2 pool (j: the input-pixel step between neighbouring outputs).
Widening blocks 4 and 5 to 5x5 and 7x7 as the paper says takes the all-3x3
design (``Crupi``, RF 40) to 80 px here because block 4 runs at jump 4 in
this layout; block 6 is 3x3 rather than 1x1, which gives 96 px >= the paper's
88 px.

``Crupi`` (Crupi et al.'s original, all 3x3; 4 maps here instead of their 3):
channels 1->2->4->8->16->32, then 1x1 32->6 and 1x1 6->4; kernels 3,3,3,3,3,1,1;
6,494 parameters, 7.92 MMAC, receptive field exactly 40 px (3, 5->6, 10->12,
20->24, 40, 40, 40).
"""

from __future__ import annotations

import torch
from torch import nn


class HeatmapNet(nn.Module):
    kind = "heatmap"
    channels: tuple[int, ...] = ()
    kernels: tuple[int, ...] = ()
    pools = (False, True, True, True, False, False, False)

    def __init__(self, maps: int = 4) -> None:
        super().__init__()
        layers = []
        cin = 1
        for i, (cout, k) in enumerate(zip(self.channels + (maps,), self.kernels)):
            last = i == len(self.kernels) - 1
            layers.append(nn.Conv2d(cin, cout, k, 1, padding=k // 2, bias=last))
            if not last:
                layers += [nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]
            if self.pools[i]:
                layers.append(nn.MaxPool2d(2))
            cin = cout
        self.body = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)

    @classmethod
    def receptive_field(cls) -> int:
        r, j = 1, 1
        for k, pool in zip(cls.kernels, cls.pools):
            r += (k - 1) * j
            if pool:
                r += j
                j *= 2
        return r


class FCNN(HeatmapNet):
    channels = (4, 4, 4, 24, 24, 32)
    kernels = (3, 3, 3, 5, 7, 3, 1)
