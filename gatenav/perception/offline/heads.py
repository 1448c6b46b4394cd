"""Refit a regression network's aux heads (corner visibility, gate present) on its frozen backbone.

``gatenav heads frontnet --weights PT --train DIR.. --val DIR.. --out PT`` keeps every weight of the
backbone and of the corner regressor as they are, puts a fresh aux head of the asked shape
(``models.frontnet.AUX_HEADS``) in place, and trains only that head with the training's loss on it
(binary cross-entropy of the four visibility logits and the gate-present logit), then picks its
thresholds on the validation split (``train.pick_best_thresholds``) into the output file.

Why a separate step: the heads are ~8k of the network's 330k parameters and read the backbone's
(B, 128, 5, 5) features. With the backbone frozen those are computed once per image (and once more
per ``augment_passes``, through the flight augmentation), and the head trains on them in seconds per
epoch on a CPU, where fine-tuning the whole network for the same data costs an hour. The corners are
untouched: float outputs 0..7 are the input file's, bit for bit, and so are the int8 ones when the
file is quantized with the same calibration (the backbone's activation ranges do not change).

Training standardises each feature channel (mean / std over the training features) and folds that
affine into the head's first layer at the end, so the saved head is a plain head of its shape.
Deterministic for a seed on the CPU.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from gatenav.hal.config_base import ConfigError
from gatenav.perception.model_files import load_weights, save_weights

from .data import TorchAugmenter, images_to_input, load_arrays, to_tensors


@dataclass(frozen=True)
class HeadsConfig:
    train: tuple[str, ...]
    val: tuple[str, ...]
    aux_head: str = "pooled"  # the shipped shape; "spatial" classifies better in the lab, worse in the hall (models/frontnet.py)
    epochs: int = 40
    lr: float = 1e-3
    weight_decay: float = 1e-3  # AdamW; our choice, 1e-4..1e-2 measured alike on frozen features
    batch_size: int = 512
    augment_passes: int = 0  # extra passes of the training images through the flight augmentation
    seed: int = 0
    # None: the head learns the label's visibility. A number: it learns "usable": visible *and* the frozen
    # regressor's corner within this many px (Euclidean) of the truth on that very input, so that a corner the
    # network cannot place is reported unseen (docs/models.md, the heads refit: the mission relies on that)
    usable_px: float | None = None
    # True: self-hidden corners (corner_state 5, datasets/labels.py) count as visible in the target, train and
    # validation alike: at 35-65 deg off a gate's axis the label hides one or two corners behind the gate's own
    # bar; a head taught that reports two corners there and the mission backs off (docs/models.md)
    self_hidden_visible: bool = False
    # ... only on views with at least this many visible corners (0: every view; as `gatenav train`'s)
    self_hidden_min_visible: int = 0


@torch.no_grad()
def backbone_features(model, data: dict, augment: TorchAugmenter | None = None, g: torch.Generator | None = None,
                      batch_size: int = 512) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(features (N, C, S, S), visible (N, 4), corner error (N, 4) px) of ``data`` (``to_tensors``) through
    ``model.features``; the error is the Euclidean distance of the frozen regressor's corner from the label's
    (meaningful for visible corners). With ``augment``, each batch first goes through it (its corners and
    visibility follow the warp)."""
    from gatenav.perception.models.decode import CENTRE, SCALE

    model.eval()
    feats, vis, errs = [], [], []
    for i in range(0, len(data["image"]), batch_size):
        x = images_to_input(data["image"][i:i + batch_size])
        c = data["corners"][i:i + batch_size]
        v = data["visible"][i:i + batch_size]
        if augment is not None:
            x, c, v = augment(x, c, v, g)
            x = x.clamp(0.0, 1.0)
        out, f = model.forward_with_features(x)
        pred = out[:, :8].reshape(-1, 4, 2) * SCALE + CENTRE
        errs.append((pred - torch.nan_to_num(c)).norm(dim=-1))
        feats.append(f)
        vis.append(v)
    return torch.cat(feats), torch.cat(vis), torch.cat(errs)


def _target_visible(vis: torch.Tensor, err: torch.Tensor, usable_px: float | None) -> torch.Tensor:
    return vis if usable_px is None else vis & (err < usable_px)


def _first_layer(model) -> torch.nn.Module:
    """The head's layer that reads the feature channels (a 1x1 conv, or the linear after the pool)."""
    return model.aux[0] if model.aux_head == "spatial" else model.aux[2]


@torch.no_grad()
def _fold_standardisation(layer: torch.nn.Module, mu: torch.Tensor, sd: torch.Tensor) -> None:
    """layer((x - mu) / sd) == layer'(x), per channel: W' = W / sd, b' = b - W' mu."""
    w = layer.weight.view(layer.weight.shape[0], -1)  # (out, C) for a 1x1 conv and a Linear alike
    w /= sd[None, :]
    layer.bias -= w @ mu


def _loss(model, f: torch.Tensor, vis: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
    target = torch.cat([vis.to(f.dtype), present.to(f.dtype)[:, None]], dim=1)
    return F.binary_cross_entropy_with_logits(model.aux(f), target)


def fit_heads(model, cfg: HeadsConfig, log=None) -> dict:
    """Train a fresh ``cfg.aux_head`` on ``model``'s frozen features (module doc); returns the history and
    ``val``: the validation set (``to_tensors``) with ``visible`` the target the head was taught."""
    def say(msg: str) -> None:
        if log is not None:
            print(msg, file=log, flush=True)

    torch.manual_seed(cfg.seed)
    g = torch.Generator().manual_seed(cfg.seed)
    if cfg.self_hidden_min_visible and not cfg.self_hidden_visible:
        raise ConfigError("heads error: self_hidden_min_visible needs self_hidden_visible")
    shv = {"self_hidden_visible": cfg.self_hidden_visible, "self_hidden_min_visible": cfg.self_hidden_min_visible}
    tr = to_tensors(load_arrays(list(cfg.train), **shv))
    va = to_tensors(load_arrays(list(cfg.val), **shv))
    f, v, e = backbone_features(model, tr)
    fs, vs, n_visible = [f], [_target_visible(v, e, cfg.usable_px)], int(v.sum())
    aug = TorchAugmenter()
    for _ in range(cfg.augment_passes):
        f, v, e = backbone_features(model, tr, aug, g)
        fs.append(f)
        vs.append(_target_visible(v, e, cfg.usable_px))
        n_visible += int(v.sum())
    f_tr, v_tr = torch.cat(fs), torch.cat(vs)
    p_tr = tr["gate_present"].repeat(1 + cfg.augment_passes)
    f_va, v_va, e_va = backbone_features(model, va)
    v_va = _target_visible(v_va, e_va, cfg.usable_px)
    say(f"[heads] features of {len(tr['image'])} training images x {1 + cfg.augment_passes} passes, "
        f"{len(va['image'])} validation images" + ("" if cfg.usable_px is None else
        f"; target: visible and placed within {cfg.usable_px:g} px ({int(v_tr.sum()) / max(1, n_visible):.1%} "
        f"of the visible corners)"))

    mu = f_tr.mean(dim=(0, 2, 3))
    sd = f_tr.std(dim=(0, 2, 3)) + 1e-3
    f_tr = (f_tr - mu[None, :, None, None]) / sd[None, :, None, None]
    f_va = (f_va - mu[None, :, None, None]) / sd[None, :, None, None]

    model.set_aux_head(cfg.aux_head)
    for p in model.parameters():
        p.requires_grad_(False)
    params = list(model.aux.parameters())
    for p in params:
        p.requires_grad_(True)
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    n = len(f_tr)
    history, best, best_state = [], math.inf, None
    for epoch in range(cfg.epochs):
        model.aux.train()
        perm = torch.randperm(n, generator=g)
        total = 0.0
        for i in range(0, n, cfg.batch_size):
            idx = perm[i:i + cfg.batch_size]
            loss = _loss(model, f_tr[idx], v_tr[idx], p_tr[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        model.aux.eval()
        with torch.no_grad():
            val = float(_loss(model, f_va, v_va, va["gate_present"]))
        history.append({"epoch": epoch, "train_loss": total / n, "val_loss": val})
        if val < best:
            best, best_state = val, {k: v.clone() for k, v in model.aux.state_dict().items()}
    model.aux.load_state_dict(best_state)
    _fold_standardisation(_first_layer(model), mu, sd)
    for p in model.parameters():
        p.requires_grad_(True)
    model.eval()
    best_epoch = min(history, key=lambda h: h["val_loss"])["epoch"]
    say(f"[heads] {cfg.aux_head} head, {cfg.epochs} epochs, best validation loss {best:.4f} at epoch {best_epoch}")
    return {"history": history, "best_val_loss": best, "best_epoch": best_epoch, "val": {**va, "visible": v_va}}


def refit_heads(name: str, weights: str | Path, cfg: HeadsConfig, out: str | Path, log=None) -> dict:
    """``fit_heads`` on the network ``name`` of ``weights``, saved to ``out`` with the thresholds picked
    on ``cfg.val`` and ``meta["heads"]`` saying how the head was made; returns {thresholds, fit}."""
    from gatenav.perception.registry import build_model

    from .train import pick_best_thresholds

    model = build_model(name)
    if not callable(getattr(model, "set_aux_head", None)):
        raise ValueError(f"{name} has no aux head to refit (a regression network with ``features`` and "
                         f"``set_aux_head``, as frontnet)")
    ck = load_weights(model, weights, "heads")
    fit = fit_heads(model, cfg, log)
    va = fit.pop("val")  # the cut is picked for what the head was taught
    meta = dict(ck.get("meta") or {})
    meta["heads"] = {**asdict(cfg), "from": Path(weights).name, "best_val_loss": fit["best_val_loss"],
                     "best_epoch": fit["best_epoch"]}
    meta.pop("thresholds", None)  # the old head's cuts mean nothing for the new one
    save_weights(model, out, meta)
    t = pick_best_thresholds(model, Path(out), va, "cpu")
    return {"thresholds": t, "fit": fit}
