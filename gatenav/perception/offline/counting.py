"""Parameters, MACs and memory counted the way the paper's Table II does.

* ``params``: trainable parameters (BN weight and bias included, running
  statistics not), the paper's layers only unless ``include_aux``
  (modules whose name starts with ``aux``: our visibility / gate-present head).
* ``macs``: multiply-accumulates of the convolutions and linear layers at
  batch 1 (``macs_with_bn`` adds one per BN output element, as torchinfo does).
* ``memory_mib``: torchinfo's "estimated total size" read in MiB: input bytes +
  parameter bytes + 2 x (output bytes of every leaf layer that has
  parameters; x2 for the gradients), float32. For Frontnet this gives 5.14,
  the paper's figure.
"""

from __future__ import annotations

import torch
from torch import nn


def count(model: nn.Module, input_size=(1, 1, 160, 160), include_aux: bool = False) -> dict:
    def skip(name: str) -> bool:
        return not include_aux and name.split(".")[0].startswith("aux")

    stats = {"macs": 0, "bn_macs": 0, "out_elems": 0}
    hooks = []

    def hook(name):
        def fn(mod, inp, out):
            n_out = out.numel() // out.shape[0]
            if isinstance(mod, nn.Conv2d):
                stats["macs"] += n_out * (mod.in_channels // mod.groups) * mod.kernel_size[0] * mod.kernel_size[1]
            elif isinstance(mod, nn.Linear):
                stats["macs"] += mod.in_features * mod.out_features
            elif isinstance(mod, nn.BatchNorm2d):
                stats["bn_macs"] += n_out
            if any(True for _ in mod.parameters(recurse=False)):
                stats["out_elems"] += n_out
        return fn

    for name, mod in model.named_modules():
        if name and not list(mod.children()) and not skip(name):
            hooks.append(mod.register_forward_hook(hook(name)))
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            model(torch.zeros(input_size))
    finally:
        for h in hooks:
            h.remove()
        model.train(was_training)
    params = sum(p.numel() for n, p in model.named_parameters() if p.requires_grad and not skip(n))
    in_bytes = 4 * int(torch.tensor(input_size[1:]).prod())
    mem = in_bytes + 4 * params + 2 * 4 * stats["out_elems"]
    return {
        "params": int(params),
        "macs": int(stats["macs"]),
        "macs_with_bn": int(stats["macs"] + stats["bn_macs"]),
        "memory_mib": mem / 2**20,
    }


def receptive_field(model: nn.Module) -> int | None:
    rf = getattr(type(model), "receptive_field", None)
    return int(rf()) if callable(rf) else None
