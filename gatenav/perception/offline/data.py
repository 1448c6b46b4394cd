"""Datasets in memory and batched torch augmentations for training the detectors.

``load_arrays(dirs)`` reads whole datasets (``DatasetReader``) into numpy:
12k images are ~300 MB as uint8, so the training loop indexes tensors
instead of streaming shards. Every shard it will read is checked against its
dataset's manifest (``DatasetReader.check``: size and sha256) before any is
loaded, so a damaged or rewritten shard stops training before the first epoch
with a ``DatasetError`` naming it. ``TorchAugmenter`` is the paper's augmentation
set applied to a whole batch at once (the per-sample numpy ``Augmenter`` costs
more than a Frontnet step on this CPU): horizontal flip with TL<->TR,
BL<->BR relabelling, one affine warp (rotation, scale-increase, shift; corners
leaving the image become not visible), random erasing (corners under it
become not visible), gamma/exposure, vignetting, blur and read/row noise
(the Himax look). Labels move exactly as the pixels.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .augment import FLIP_ORDER, vignette_gain
from .datasets.format import DatasetReader
from .datasets.spec import DatasetError

FIELDS = ("image", "corners", "visible", "gate_present")


def load_arrays(dirs, limit: int | None = None) -> dict[str, np.ndarray]:
    """Concatenate image, corners, visible, gate_present of one or more dataset directories.

    The shards that hold the first ``limit`` samples (all without one) are verified first."""
    if isinstance(dirs, (str, os.PathLike)):
        dirs = [dirs]
    plan: list[tuple[DatasetReader, list[int]]] = []  # (reader, its shards to read), by the manifests' counts
    n = 0
    for d in dirs:
        if limit is not None and n >= limit:
            break
        reader = DatasetReader(d)
        idx = []
        for i, sh in enumerate(reader.shards):
            if limit is not None and n >= limit:
                break
            idx.append(i)
            n += int(sh["n"])
        plan.append((reader, idx))
    for reader, idx in plan:
        reader.check(idx)
    parts = {k: [] for k in FIELDS}
    n = 0
    for reader, idx in plan:
        for i in idx:
            a = reader.load_shard(i)
            for k in FIELDS:
                parts[k].append(a[k])
            n += len(a["image"])
    if not n:
        raise DatasetError(f"dataset error: no samples in {', '.join(map(str, dirs))}")
    out = {k: np.concatenate(v) for k, v in parts.items()}
    if limit is not None:
        out = {k: v[:limit] for k, v in out.items()}
    out["corners"] = np.nan_to_num(out["corners"].astype(np.float32), nan=0.0)
    return out


def to_tensors(arrays: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    return {
        "image": torch.from_numpy(np.ascontiguousarray(arrays["image"], dtype=np.uint8)),
        "corners": torch.from_numpy(np.asarray(arrays["corners"], dtype=np.float32)),
        "visible": torch.from_numpy(np.asarray(arrays["visible"], dtype=bool)),
        "gate_present": torch.from_numpy(np.asarray(arrays["gate_present"], dtype=bool)),
    }


def images_to_input(images: torch.Tensor | np.ndarray) -> torch.Tensor:
    """uint8 (B, H, W) -> float32 (B, 1, H, W) in [0, 1], the networks' input."""
    t = torch.as_tensor(images)
    return t.to(torch.float32).unsqueeze(1) / 255.0


@dataclass(frozen=True)
class TorchAugmentConfig:
    p_flip: float = 0.5
    p_affine: float = 0.5
    max_rotate_deg: float = 10.0
    max_zoom: float = 1.25
    max_shift_px: float = 8.0
    p_erase: float = 0.15
    p_gamma: float = 0.6
    gamma: tuple[float, float] = (0.7, 1.4)
    exposure: tuple[float, float] = (0.7, 1.3)
    p_vignette: float = 0.5
    max_vignette: float = 0.4
    p_blur: float = 0.3
    p_noise: float = 0.7
    max_noise_dn: float = 6.0
    max_row_noise_dn: float = 2.0


class TorchAugmenter:
    """``aug(x, corners, visible, generator) -> (x, corners, visible)`` on a batch; x float (B, 1, H, W) in [0, 1]."""

    def __init__(self, config: TorchAugmentConfig = TorchAugmentConfig()) -> None:
        self.c = config
        self._vig = None

    def __call__(self, x: torch.Tensor, corners: torch.Tensor, visible: torch.Tensor, g: torch.Generator):
        c = self.c
        b, _, h, w = x.shape
        x, corners, visible = x.clone(), corners.clone(), visible.clone()

        def rand(*shape):
            return torch.rand(shape, generator=g)

        # flip
        f = rand(b) < c.p_flip
        if f.any():
            x[f] = x[f].flip(-1)
            cf = corners[f][:, FLIP_ORDER]
            cf[..., 0] = (w - 1) - cf[..., 0]
            corners[f] = cf
            visible[f] = visible[f][:, FLIP_ORDER]
        # affine: p_out = R p_in + t about the centre (pixel coordinates)
        a = rand(b) < c.p_affine
        if a.any():
            n = int(a.sum())
            ang = (rand(n) * 2 - 1) * math.radians(c.max_rotate_deg)
            s = 1 + rand(n) * (c.max_zoom - 1)
            shift = (rand(n, 2) * 2 - 1) * c.max_shift_px
            cos, sin = torch.cos(ang) * s, torch.sin(ang) * s
            R = torch.stack([torch.stack([cos, sin], -1), torch.stack([-sin, cos], -1)], -2)  # (n, 2, 2)
            ctr = torch.tensor([(w - 1) / 2, (h - 1) / 2])
            t = ctr - (R @ ctr) + shift
            Ri = torch.linalg.inv(R)
            half = torch.tensor([w / 2, h / 2])
            # normalised (align_corners=False): p = half * xn + ctr
            # p_in = Ri (p_out - t); xn_in = (p_in - ctr) / half with p_out = half * xn_out + ctr
            A = Ri * half[None, None, :] / half[None, :, None]
            bvec = ((Ri @ (ctr - t).unsqueeze(-1)).squeeze(-1) - ctr) / half
            theta = torch.cat([A, bvec.unsqueeze(-1)], dim=2)
            grid = F.affine_grid(theta, (n, 1, h, w), align_corners=False)
            x[a] = F.grid_sample(x[a], grid, mode="bilinear", padding_mode="border", align_corners=False)
            moved = corners[a] @ R.transpose(1, 2) + t[:, None, :]
            corners[a] = moved
            inside = (moved[..., 0] >= -0.5) & (moved[..., 0] < w - 0.5) & (moved[..., 1] >= -0.5) & (moved[..., 1] < h - 0.5)
            visible[a] = visible[a] & inside
        # erase
        e = torch.nonzero(rand(b) < c.p_erase).flatten().tolist()
        for i in e:
            area = (0.02 + 0.13 * float(rand(1))) * h * w
            aspect = math.exp(math.log(0.3) + float(rand(1)) * (math.log(3.3) - math.log(0.3)))
            bw = int(min(w, max(1, round(math.sqrt(area * aspect)))))
            bh = int(min(h, max(1, round(math.sqrt(area / aspect)))))
            u0 = int(float(rand(1)) * (w - bw + 1))
            v0 = int(float(rand(1)) * (h - bh + 1))
            x[i, :, v0:v0 + bh, u0:u0 + bw] = rand(1, bh, bw)
            iu, iv = corners[i, :, 0].round(), corners[i, :, 1].round()
            under = (iu >= u0) & (iu < u0 + bw) & (iv >= v0) & (iv < v0 + bh)
            visible[i] &= ~under
        # photometric
        gm = rand(b) < c.p_gamma
        if gm.any():
            n = int(gm.sum())
            gam = c.gamma[0] + rand(n) * (c.gamma[1] - c.gamma[0])
            exp = c.exposure[0] + rand(n) * (c.exposure[1] - c.exposure[0])
            x[gm] = (x[gm] * exp[:, None, None, None]).clamp(0, 1) ** gam[:, None, None, None]
        vg = rand(b) < c.p_vignette
        if vg.any():
            if self._vig is None or self._vig.shape != (h, w):
                self._vig = torch.from_numpy(1.0 - vignette_gain((h, w), 1.0))
            st = rand(int(vg.sum())) * c.max_vignette
            x[vg] = x[vg] * (1 - st[:, None, None, None] * self._vig)
        bl = rand(b) < c.p_blur
        if bl.any():
            sig = 0.4 + rand(1) * 0.8
            k1 = torch.exp(-0.5 * (torch.arange(-2, 3, dtype=torch.float32) / sig) ** 2)
            k1 = k1 / k1.sum()
            xb = F.conv2d(F.pad(x[bl], (2, 2, 0, 0), mode="replicate"), k1.view(1, 1, 1, 5))
            x[bl] = F.conv2d(F.pad(xb, (0, 0, 2, 2), mode="replicate"), k1.view(1, 1, 5, 1))
        nz = rand(b) < c.p_noise
        if nz.any():
            n = int(nz.sum())
            std = rand(n) * c.max_noise_dn / 255.0
            row = rand(n) * c.max_row_noise_dn / 255.0
            noise = torch.randn((n, 1, h, w), generator=g) * std[:, None, None, None]
            noise = noise + torch.randn((n, 1, h, 1), generator=g) * row[:, None, None, None]
            x[nz] = x[nz] + noise
        return x.clamp_(0, 1), corners, visible
