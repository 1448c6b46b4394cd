"""Frontnet's backbone with a heatmap-plus-offset corner head (issue 13: "if the regression head keeps
memorising the room").

Why: Frontnet's corners come out of one linear layer over all 3,200 features, so a corner's position
is a function of the whole image; the FCNN's heatmaps are read where the corner is, and they generalise
to the unseen hall far better (median 5.1 px against Frontnet's 13.6 px when issue 13 was filed) but
their 20x20 argmax quantises a corner to 8 px. This head keeps the spatial read-out and adds a
sub-cell offset (CenterNet's idea, Zhou et al. 2019), on the Frontnet features, at the paper's cost.

Layers: Frontnet's stem and blocks 1-3 unchanged (so a Frontnet file initialises them, and its
visibility / gate-present head, ``aux``), then on a 10 x 10 grid (16 px cells)::

    concat(block2 (64 x 10 x 10), 2x nearest upsampling of block3 (128 x 5 x 5))   192 x 10 x 10
    conv 1x1 192 -> 32 + ReLU, conv 1x1 32 -> 12                                     12 x 10 x 10

12 maps: a logit per cell for each corner (4), and the corner's (du, dv) from the cell centre in
cells (8). Frontnet's linear layer (3200 -> 8, 25,608 parameters, 25.6k MAC) is gone; the head
is 6,572 parameters and 0.66 MMAC, so the network is 303,244 parameters (303,889 with ``aux``)
and 24.2 MMAC (the paper's Frontnet: 23.87).

Read-out (``forward``, inside the graph, so the ONNX file and its int8 version give the regression
layout of ``decode`` and every tool downstream is unchanged): each corner's argmax cell (j, i)
plus its offset, u = 16 (j + 0.5 + du), v = 16 (i + 0.5 + dv), normalised as Frontnet's. Training
(``forward_train``) gives the raw maps: cross-entropy over the 100 cells at the labelled corner's
cell and L1 on the offset there (``train.loss_fn`` kind ``heatmap_offset``), visible corners only;
which corners are visible and whether there is a gate at all stay ``aux``'s.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from .decode import CENTRE, SCALE
from .frontnet import Frontnet

HIDDEN = 32  # channels of the per-cell layer (our choice; the head stays under 1 MMAC)


class FrontnetHM(Frontnet):
    kind = "regression"  # what forward (and the exported graph) gives
    train_kind = "heatmap_offset"  # what forward_train gives, for train.loss_fn

    def __init__(self, c: int = 32, size: int = 160, aux_head: str = "pooled") -> None:
        super().__init__(c=c, size=size, aux_head=aux_head)
        del self.fc, self.dropout
        self.grid = size // 16  # block2's side
        self.cell_px = size / self.grid
        self.head = nn.Sequential(nn.Conv2d(2 * c + 4 * c, HIDDEN, 1), nn.ReLU(inplace=True), nn.Conv2d(HIDDEN, 12, 1))
        g = self.grid
        jj = torch.arange(g, dtype=torch.float32).repeat(g)  # cell k = i * g + j
        ii = torch.arange(g, dtype=torch.float32).repeat_interleave(g)
        self.register_buffer("cell_j", jj, persistent=False)
        self.register_buffer("cell_i", ii, persistent=False)

    def _maps(self, x: torch.Tensor):
        f2 = self.block2(self.block1(self.stem(x)))
        f3 = self.block3(f2)
        h = self.head(torch.cat([f2, F.interpolate(f3, scale_factor=2.0, mode="nearest")], dim=1))
        b = h.shape[0]
        logits = h[:, :4].reshape(b, 4, -1)
        offsets = h[:, 4:].reshape(b, 4, 2, -1)
        return logits, offsets, f3

    def forward_train(self, x: torch.Tensor):
        """(cell logits (B, 4, 100), offsets (B, 4, 2, 100) in cells, aux logits (B, 5))."""
        logits, offsets, f3 = self._maps(x)
        return logits, offsets, self.aux(f3)

    def forward_with_features(self, x: torch.Tensor):
        logits, offsets, f3 = self._maps(x)
        return torch.cat([self._read_out(logits, offsets), self.aux(f3)], dim=1), f3

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_with_features(x)[0]

    def _read_out(self, logits: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
        """(B, 8) normalised corners from the argmax cells and their offsets."""
        b = logits.shape[0]
        idx = logits.argmax(dim=-1)  # (B, 4)
        off = torch.gather(offsets, 3, idx[:, :, None, None].expand(b, 4, 2, 1))[..., 0]  # (B, 4, 2)
        j = self.cell_j[idx]
        i = self.cell_i[idx]
        u = (j + 0.5 + off[..., 0]) * self.cell_px
        v = (i + 0.5 + off[..., 1]) * self.cell_px
        return ((torch.stack([u, v], dim=-1) - CENTRE) / SCALE).reshape(b, 8)

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        """As Frontnet's; a Frontnet file (``fc.*``, no ``head.*``) initialises the backbone and ``aux`` and
        leaves the corner head as it is (fresh), every other weight required."""
        state = dict(state_dict)
        if "head.0.weight" in state or "fc.weight" not in state:
            return super().load_state_dict(state, strict=strict, assign=assign)
        for k in [k for k in state if k.startswith(("fc.", "dropout."))]:
            del state[k]
        result = super().load_state_dict(state, strict=False, assign=assign)
        missing = [k for k in result.missing_keys if not k.startswith("head.")]
        if strict and (missing or result.unexpected_keys):
            raise RuntimeError(f"Error(s) in loading state_dict for FrontnetHM: missing {missing}, "
                               f"unexpected {result.unexpected_keys}")
        return result
