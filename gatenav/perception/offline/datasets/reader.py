"""A streaming ``torch.utils.data.IterableDataset`` over a gate dataset's shards.

Shards are read one at a time (a shard of 256 images is ~6.5 MB in memory);
with a ``DataLoader`` of several workers each worker takes every k-th shard,
so every sample is seen once per epoch. ``shuffle`` permutes the shard order
and the samples inside each shard from ``(seed, epoch)`` (call
``set_epoch``); ``transform(image, corners, visible, rng)`` (e.g.
``gatenav.perception.offline.augment.Augmenter()``) runs in the worker with an rng
seeded from ``(seed, epoch, worker)``.

Each item is a dict of tensors: ``image`` float32 (1, H, W) in [0, 1],
``corners`` float32 (4, 2), ``visible`` bool (4,), ``gate_present`` bool,
``distance`` float32, ``index`` int64. This is the only module of the package
that imports torch.

``verify`` (default on: it is what training reads) checks every listed shard
against the manifest's size and sha256 when the dataset is opened, so a
damaged or rewritten shard is a ``DatasetError`` naming it before the first
epoch, not a silently different sample.
"""

from __future__ import annotations

import os

import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from .format import DatasetReader


class GateShardDataset(IterableDataset):
    def __init__(self, directory: str | os.PathLike, shuffle: bool = False, seed: int = 0, transform=None,
                 verify: bool = True) -> None:
        super().__init__()
        self.reader = DatasetReader(directory, verify=verify)
        self.shuffle = shuffle
        self.seed = int(seed)
        self.transform = transform
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.reader)

    def __iter__(self):
        info = get_worker_info()
        wid, nw = (0, 1) if info is None else (info.id, info.num_workers)
        order = np.arange(len(self.reader.shards))
        if self.shuffle:
            order = np.random.default_rng([self.seed, self.epoch]).permutation(order)
        rng = np.random.default_rng([self.seed, self.epoch, wid, 1])
        for i in order[wid::nw]:
            a = self.reader.load_shard(int(i))
            idx = rng.permutation(len(a["image"])) if self.shuffle else range(len(a["image"]))
            for j in idx:
                img, corners, vis = a["image"][j], a["corners"][j].astype(np.float64), a["visible"][j]
                if self.transform is not None:
                    img, corners, vis = self.transform(img, corners, vis, rng)
                yield {
                    "image": torch.from_numpy(np.ascontiguousarray(img, dtype=np.float32)[None] / 255.0),
                    "corners": torch.from_numpy(np.asarray(corners, dtype=np.float32)),
                    "visible": torch.from_numpy(np.asarray(vis, dtype=bool)),
                    "gate_present": torch.tensor(bool(a["gate_present"][j])),
                    "distance": torch.tensor(float(a["distance"][j]), dtype=torch.float32),
                    "index": torch.tensor(int(a["index"][j]), dtype=torch.int64),
                }
