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
cells (8). Frontnet's linear layer (3200 -> 8) stays: it proposes each corner, and the heatmap picks
the best cell within ``window`` cells of it (``WINDOW``), so a wrong peak elsewhere in the image (the
other gate, a distractor) cannot be picked. The head is 6,572 parameters and 0.66 MMAC: the network is
328,852 parameters (329,497 with ``aux``) and 24.23 MMAC (the paper's Frontnet: 23.87).

Read-out (``forward``, inside the graph, so the ONNX file and its int8 version give the regression
layout of ``decode`` and every tool downstream is unchanged): each corner's chosen cell (j, i) plus
its offset, u = 16 (j + 0.5 + du), v = 16 (i + 0.5 + dv), normalised as Frontnet's. Training
(``forward_train``) gives the raw maps and the regression: cross-entropy over the 100 cells at the
labelled corner's cell, L1 on the offset there and Frontnet's L1 on the regression
(``train.loss_fn`` kind ``heatmap_offset``), visible corners only; which corners are visible and
whether there is a gate at all stay ``aux``'s.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from .decode import CENTRE, SCALE
from .frontnet import Frontnet

HIDDEN = 32  # channels of the per-cell layer (our choice; the head stays under 1 MMAC)
# The read-out picks the best cell within this many cells (16 px each) of the regressed corner; -1 lets the
# heatmap pick anywhere. Heatmap alone (the first run, docs/models.md): median error 0.87 px in the lab and
# 1.88 px in the unseen hall (the regression: 1.37 / 5.61), but a wrong peak elsewhere in the image (the
# other gate, a distractor) gives the tail that makes its RMSE worse (2.60 / 14.1 against 2.54 / 12.2).
WINDOW = 1


class FrontnetHM(Frontnet):
    kind = "regression"  # what forward (and the exported graph) gives
    train_kind = "heatmap_offset"  # what forward_train gives, for train.loss_fn

    def __init__(self, c: int = 32, size: int = 160, aux_head: str = "pooled", window: int = WINDOW) -> None:
        super().__init__(c=c, size=size, aux_head=aux_head)
        self.window = int(window)  # read-out: cells around the regressed corner the heatmap may pick from (-1: all)
        self.grid = size // 16  # block2's side
        self.cell_px = size / self.grid
        self.head = nn.Sequential(nn.Conv2d(2 * c + 4 * c, HIDDEN, 1), nn.ReLU(inplace=True))
        # two output convs, not one of 12 channels: int8 gives each tensor one scale, and the logits' range
        # (~+-20) would leave the offsets (+-0.5 cell) a step of 2.5 px (measured: lab int8 3.24 px, float 2.16)
        self.cell_logits = nn.Conv2d(HIDDEN, 4, 1)
        self.cell_offsets = nn.Conv2d(HIDDEN, 8, 1)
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
        logits = self.cell_logits(h).reshape(b, 4, -1)
        offsets = self.cell_offsets(h).reshape(b, 4, 2, -1)
        return logits, offsets, f3

    def _regress(self, f3: torch.Tensor) -> torch.Tensor:
        return self.fc(self.dropout(torch.flatten(f3, 1)))

    def forward_train(self, x: torch.Tensor):
        """(cell logits (B, 4, 100), offsets (B, 4, 2, 100) in cells, aux logits (B, 5), regressed corners
        (B, 8) normalised)."""
        logits, offsets, f3 = self._maps(x)
        return logits, offsets, self.aux(f3), self._regress(f3)

    def forward_with_features(self, x: torch.Tensor):
        logits, offsets, f3 = self._maps(x)
        return torch.cat([self._read_out(logits, offsets, self._regress(f3)), self.aux(f3)], dim=1), f3

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_with_features(x)[0]

    def _read_out(self, logits: torch.Tensor, offsets: torch.Tensor, reg: torch.Tensor | None = None) -> torch.Tensor:
        """(B, 8) normalised corners: the best cell (within ``window`` cells of the regressed corner ``reg``,
        or anywhere) plus its offset. The window is gathered, not masked, so int8 keeps the logits' scale."""
        b = logits.shape[0]
        g = self.grid
        if self.window < 0 or reg is None:
            idx = logits.argmax(dim=-1)  # (B, 4)
        else:
            r = (reg.reshape(b, 4, 2) * SCALE + CENTRE) / self.cell_px
            jr = torch.clamp(torch.floor(r[..., 0]), 0, g - 1)
            ir = torch.clamp(torch.floor(r[..., 1]), 0, g - 1)
            d = torch.arange(-self.window, self.window + 1, dtype=logits.dtype, device=logits.device)
            jj = torch.clamp(jr[..., None, None] + d[None, None, None, :], 0, g - 1)  # (B, 4, 1, W)
            ii = torch.clamp(ir[..., None, None] + d[None, None, :, None], 0, g - 1)  # (B, 4, W, 1)
            cand = (ii * g + jj).reshape(b, 4, -1).long()  # (B, 4, W * W)
            k = torch.gather(logits, 2, cand).argmax(dim=-1, keepdim=True)
            idx = torch.gather(cand, 2, k)[..., 0]
        off = torch.gather(offsets, 3, idx[:, :, None, None].expand(b, 4, 2, 1))[..., 0]  # (B, 4, 2)
        j = self.cell_j[idx]
        i = self.cell_i[idx]
        u = (j + 0.5 + off[..., 0]) * self.cell_px
        v = (i + 0.5 + off[..., 1]) * self.cell_px
        return ((torch.stack([u, v], dim=-1) - CENTRE) / SCALE).reshape(b, 8)

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        """As Frontnet's; a Frontnet file (no ``head.*``) initialises everything but the heatmap head, which
        stays as it is (fresh); every other weight is required."""
        state = dict(state_dict)
        if "head.0.weight" in state:
            return super().load_state_dict(state, strict=strict, assign=assign)
        result = super().load_state_dict(state, strict=False, assign=assign)
        missing = [k for k in result.missing_keys if not k.startswith(("head.", "cell_logits.", "cell_offsets."))]
        if strict and (missing or result.unexpected_keys):
            raise RuntimeError(f"Error(s) in loading state_dict for FrontnetHM: missing {missing}, "
                               f"unexpected {result.unexpected_keys}")
        return result
