"""Training the detectors with the paper's recipe, resumable, on CUDA when present.

Recipe (paper, Sec. III): Adam, lr 1e-3; up to 100 epochs with early stopping
(patience 10) when pretraining on synthetic data, up to 20 epochs (patience 5)
when fine-tuning on the lab domain (``--init`` the pretrained weights). Losses:

* regression (Frontnet): L1 in pixels on the coordinates of the *visible*
  corners only, plus binary cross-entropy on the 4 visibility logits and the
  gate-present logit (our heads; weight ``aux_weight``, default 1);
* heatmap (FCNN, Crupi): MSE against Gaussian maps (sigma 1 cell, peak 1) at
  each visible corner, all-zero maps for the others (so the peak is the
  visibility score);
* dummy: no training, ``fit`` on the training labels.

Augmentation (``data.TorchAugmenter``) runs on the device after the batch is moved there, drawing from
a generator on that device; ``augment_preset`` "flight" (default) adds the camera's flight effects,
"basic" is the set of the runs before them. The batch order comes from a CPU generator, so it is the
same on every device and on resume.

Every epoch writes ``OUT/checkpoint.pt`` (model, optimizer, epoch, history,
best state, patience counter); a run started again with the same ``OUT``
resumes from it. ``OUT/best.pt`` holds the best weights by validation loss,
``OUT/history.json`` the curves and ``OUT/loss.png`` the plot. ``time_budget_s``
stops a run at the end of the epoch that crosses it (the budgets of this
machine are far below 100 epochs); the history says why a run stopped. A run
stopped by its time budget or epoch cap continues when resumed with a larger
one; an early-stopped run stays stopped.

Integrity: ``checkpoint.pt`` and ``best.pt`` are written with a ``.sha256``
sidecar (``model_files.save_torch``: file and sidecar each written to a
``.tmp`` and renamed, the file first), and verified before they are read: a
resumed checkpoint and the ``--init`` weights are checked before any dataset
is loaded, and every shard the run reads is checked against its dataset's
manifest (``data.load_arrays``) before the first epoch. A mismatch is an
``IntegrityError`` naming the file (exit 2 from ``gatenav train``); a
checkpoint written before the sidecars existed loads with a warning line.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from .data import PRESETS, TorchAugmentConfig, TorchAugmenter, images_to_input, load_arrays, to_tensors
from .datasets.format import GATE_PRESENT_MIN_PX, DatasetReader
from .datasets.spec import DatasetError
from gatenav.perception.models.decode import IMAGE as IMAGE_PX, SCALE, CENTRE, gaussian_heatmaps
from gatenav.hal.config_base import ConfigError
from gatenav.perception.model_files import load_torch, load_weights, save_torch, save_weights  # noqa: F401 (re-exported)
from gatenav.perception.registry import build_model, canonical_name


@dataclass
class TrainConfig:
    model: str = "frontnet"
    train: list[str] = field(default_factory=list)
    val: list[str] = field(default_factory=list)  # empty: the last val_fraction of train
    val_fraction: float = 0.05
    out: str = "runs/train"
    init: str | None = None  # weights to start from (fine-tuning)
    epochs: int = 100
    patience: int = 10
    lr: float = 1e-3
    lr_schedule: str = "constant"  # constant (paper) | cosine (to 0 over ``epochs``: short CPU budgets)
    batch_size: int = 64
    aux_weight: float = 1.0
    augment: bool = True
    # "flight": with the camera's flight effects (motion blur, gain drift, sensor noise; issue 13);
    # "basic": the augmentation of the runs before them
    augment_preset: str = "flight"
    seed: int = 0
    time_budget_s: float | None = None
    threads: int | None = None
    device: str | None = None  # None: cuda if available
    limit: int | None = None  # use at most this many training images
    # self-hidden corners (corner_state 5: seen obliquely, only the gate's own bar over them) as visible in
    # the corner loss, the visibility target and the validation RMSE, as `gatenav heads --self-hidden-visible`
    self_hidden_visible: bool = False
    # ... only on views with at least this many visible corners (0: on every view)
    self_hidden_min_visible: int = 0
    # views with another gate in view too (>= GATE_PRESENT_MIN_PX of its pixels, ``other_gate_pixels``) come
    # this many times per epoch: 6 % of the lab's views and a third of its squared error (docs/models.md)
    two_gate_repeat: int = 1
    # ... and those whose other gate is nearer than the labelled one (the target seen past or through a near gate
    # whose corners are out of the image; ``other_gate_distance``): 1.5 % of the lab's views, its worst kind
    nearer_gate_repeat: int = 1


# what to do about a damaged checkpoint of a run (the run's other files are rewritten from it)
# heatmap_offset (frontnet_hm): corner loss = cross-entropy of the cell + this x L1 of the offset in px (our
# choice: the cross-entropy settles near 0.3-1, the L1 near 1-2 px, so both matter)
OFFSET_L1_WEIGHT = 0.5
CHECKPOINT_REMEDY = "the file is damaged; restore it, or delete it and its .sha256 to start the run over"


def pick_device(name: str | None = None) -> torch.device:
    if name:
        return torch.device(name)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def loss_fn(model_kind: str, out: torch.Tensor, corners: torch.Tensor, visible: torch.Tensor,
            present: torch.Tensor, aux_weight: float = 1.0, targets: torch.Tensor | None = None):
    """(total loss, corner-loss part) for one batch."""
    if model_kind == "regression":
        pred = out[:, :8].view(-1, 4, 2) * SCALE + CENTRE
        vis = visible.to(out.dtype)
        n = vis.sum().clamp_min(1.0)
        l1 = ((pred - corners).abs().sum(-1) * vis).sum() / (2 * n)
        bce = F.binary_cross_entropy_with_logits(out[:, 8:12], vis) + \
            F.binary_cross_entropy_with_logits(out[:, 12], present.to(out.dtype))
        return l1 + aux_weight * bce, l1
    if model_kind == "heatmap_offset":  # models/frontnet_hm.py: (cell logits, offsets, aux, regressed corners)
        logits, offsets, aux, reg = out
        b, k, cells = logits.shape
        side = int(round(math.sqrt(cells)))
        cell_px = IMAGE_PX / side
        vis = visible.to(logits.dtype)
        n = vis.sum().clamp_min(1.0)
        cu = torch.nan_to_num(corners) / cell_px  # (B, 4, 2) in cells
        j = cu[..., 0].floor().clamp(0, side - 1)
        i = cu[..., 1].floor().clamp(0, side - 1)
        idx = (i * side + j).long()
        ce = F.cross_entropy(logits.reshape(b * k, cells), idx.reshape(-1), reduction="none").view(b, k)
        ce = (ce * vis).sum() / n
        off = torch.gather(offsets, 3, idx[:, :, None, None].expand(b, k, 2, 1))[..., 0]
        target = cu - torch.stack([j, i], dim=-1) - 0.5
        l1 = ((off - target).abs().sum(-1) * cell_px * vis).sum() / (2 * n)  # px, as the regression's
        pred = reg.view(-1, 4, 2) * SCALE + CENTRE  # the regression that picks the heatmap's window
        l1_reg = ((pred - torch.nan_to_num(corners)).abs().sum(-1) * vis).sum() / (2 * n)
        corner = ce + OFFSET_L1_WEIGHT * l1 + l1_reg
        bce = F.binary_cross_entropy_with_logits(aux[:, :4], vis) + \
            F.binary_cross_entropy_with_logits(aux[:, 4], present.to(logits.dtype))
        return corner + aux_weight * bce, corner
    if model_kind == "heatmap":
        if targets is None:
            targets = torch.from_numpy(gaussian_heatmaps(corners.cpu().numpy(), visible.cpu().numpy(),
                                                         size=out.shape[-1])).to(out.device)
        mse = F.mse_loss(out, targets)
        return mse, mse
    raise ValueError(model_kind)


def epoch_views(train_np: dict, two_gate_repeat: int = 1, nearer_gate_repeat: int = 1) -> torch.Tensor:
    """The indices one epoch draws (before its shuffle): every view once, those with another gate in view
    (``other_gate_pixels`` >= GATE_PRESENT_MIN_PX) ``two_gate_repeat`` times, and those whose other gate is
    nearer than the labelled one (``other_gate_distance`` < ``distance``) at least ``nearer_gate_repeat`` times."""
    n = len(train_np["image"])
    if two_gate_repeat == 1 and nearer_gate_repeat == 1:
        return torch.arange(n)
    two = train_np["other_gate_pixels"] >= GATE_PRESENT_MIN_PX
    times = np.where(two, two_gate_repeat, 1)
    if nearer_gate_repeat > 1:
        nearer = two & (train_np["other_gate_distance"] < train_np["distance"])
        times = np.where(nearer, np.maximum(times, nearer_gate_repeat), times)
    return torch.from_numpy(np.repeat(np.arange(n), times))


def _split(cfg: TrainConfig):
    shv = {"self_hidden_visible": cfg.self_hidden_visible, "self_hidden_min_visible": cfg.self_hidden_min_visible}
    # the labels the epoch's repeats are drawn by, checked per set first: an older set is refused by name
    needs = {"two_gate_repeat": ("other_gate_pixels",) if cfg.two_gate_repeat > 1 else (),
             "nearer_gate_repeat": ("other_gate_pixels", "other_gate_distance") if cfg.nearer_gate_repeat > 1 else ()}
    for what, keys in needs.items():
        for key in keys:
            lacking = [str(d) for d in cfg.train if key not in DatasetReader(d).manifest.get("labels", {})]
            if lacking:
                raise DatasetError(f"dataset error: {what} needs the {key} label, which {', '.join(lacking)} was "
                                   "made without (an older set); run the command that made it again (same seed, "
                                   "same images) to add it")
    keys = tuple(dict.fromkeys(k for ks in needs.values() for k in ks))
    if needs["nearer_gate_repeat"]:
        keys += ("distance",)
    train = load_arrays(cfg.train, cfg.limit, extra=keys, **shv)
    if cfg.val:
        val = load_arrays(cfg.val, **shv)
    else:
        n = len(train["image"])
        k = max(1, int(round(n * cfg.val_fraction)))
        val = {key: v[n - k:] for key, v in train.items()}
        train = {key: v[: n - k] for key, v in train.items()}
    return train, val


@torch.no_grad()
def evaluate_loss(model, kind, data: dict, device, batch_size: int = 256, aux_weight: float = 1.0) -> dict:
    """Validation loss and RMSE (px over visible corners) of a torch model on in-memory tensors."""
    from gatenav.perception.models.decode import decode

    model.eval()
    tot = part = 0.0
    n = len(data["image"])
    se = cnt = 0.0
    for i in range(0, n, batch_size):
        x = images_to_input(data["image"][i:i + batch_size]).to(device)
        c, v, p = (data[k][i:i + batch_size].to(device) for k in ("corners", "visible", "gate_present"))
        out = model(x)
        train_kind = getattr(model, "train_kind", kind)
        lt, lp = loss_fn(train_kind, out if train_kind == kind else model.forward_train(x), c, v, p, aux_weight)
        tot += float(lt) * len(x)
        part += float(lp) * len(x)
        pc, _, _ = decode(out.cpu().numpy(), kind)
        vv = v.cpu().numpy()
        d2 = ((pc - c.cpu().numpy()) ** 2).sum(-1)
        se += float((d2 * vv).sum())
        cnt += float(vv.sum())
    return {"loss": tot / n, "corner_loss": part / n, "rmse_px": math.sqrt(se / (2 * cnt)) if cnt else float("nan")}


def plot_history(history: list[dict], path: str | Path, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [h["epoch"] for h in history]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
    ax[0].plot(ep, [h["train_loss"] for h in history], label="train")
    ax[0].plot(ep, [h["val_loss"] for h in history], label="val")
    ax[0].set_xlabel("epoch"), ax[0].set_ylabel("loss"), ax[0].set_yscale("log"), ax[0].legend()
    ax[1].plot(ep, [h["val_rmse_px"] for h in history], "g")
    ax[1].set_xlabel("epoch"), ax[1].set_ylabel("val RMSE (px)"), ax[1].set_yscale("log")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


_STDOUT = object()  # the default log: sys.stdout as it is at the call (not at import: tests swap it)


def train(cfg: TrainConfig, log=_STDOUT) -> dict:
    """Train (or resume) per ``cfg``; returns the final history and paths. ``log=None``: silent."""
    if log is _STDOUT:
        log = sys.stdout
    name = canonical_name(cfg.model)
    if cfg.self_hidden_min_visible and not cfg.self_hidden_visible:
        raise ConfigError("train error: self_hidden_min_visible needs self_hidden_visible")
    if not 0 <= cfg.self_hidden_min_visible <= 3:
        raise ConfigError(f"train error: self_hidden_min_visible must be 0..3, got {cfg.self_hidden_min_visible}")
    for key in ("two_gate_repeat", "nearer_gate_repeat"):
        if not isinstance(getattr(cfg, key), int) or getattr(cfg, key) < 1:
            raise ConfigError(f"train error: {key} must be a whole number >= 1, got {getattr(cfg, key)!r}")
    if cfg.augment_preset not in PRESETS:
        raise ConfigError(f"train error: augment_preset must be one of {', '.join(PRESETS)}, "
                          f"got {cfg.augment_preset!r}")
    out = Path(cfg.out)  # made once the data has loaded: a refused dataset leaves no empty run behind
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = pick_device(cfg.device)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    model = build_model(name)
    kind = model.kind
    train_kind = getattr(model, "train_kind", kind)  # what forward_train gives, when it differs (frontnet_hm)
    ck_path = out / "checkpoint.pt"
    ck = None
    if name != "dummy":  # the files this run starts from, verified before any dataset is read
        if cfg.init:
            try:
                load_weights(model, cfg.init, "train", warn=True)
            except (RuntimeError, KeyError) as err:
                raise ConfigError(f"train error: {cfg.init} does not hold {name} weights "
                                  f"({str(err).splitlines()[0]})") from None
        if ck_path.exists():
            ck = load_torch(ck_path, "train", CHECKPOINT_REMEDY, warn=True)
            if not isinstance(ck, dict) or ck.get("model_name") != name:
                got = ck.get("model_name") if isinstance(ck, dict) else type(ck).__name__
                raise ConfigError(f"train error: {ck_path} is a {got} checkpoint, not {name} "
                                  f"(another --out, or delete it to start over)")
    t_load = time.time()
    train_np, val_np = _split(cfg)
    out.mkdir(parents=True, exist_ok=True)
    print(f"[train] {name} on {device}: {len(train_np['image'])} train / {len(val_np['image'])} val images "
          f"(loaded in {time.time() - t_load:.1f} s)", file=log, flush=True)
    if name == "dummy":
        model.fit(train_np["corners"], train_np["visible"], train_np["gate_present"])
        val = evaluate_loss(model, kind, to_tensors(val_np), device)
        save_weights(model, out / "best.pt", {"model": name, "config": asdict(cfg), "val": val})
        hist = [{"epoch": 1, "train_loss": val["loss"], "val_loss": val["loss"], "val_rmse_px": val["rmse_px"],
                 "time_s": 0.0}]
        (out / "history.json").write_text(json.dumps({"config": asdict(cfg), "history": hist, "stopped": "fitted"},
                                                     indent=1))
        print(f"[train] dummy fitted: val RMSE {val['rmse_px']:.2f} px", file=log, flush=True)
        return {"history": hist, "best": str(out / "best.pt"), "stopped": "fitted"}
    model.to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    tr, va = to_tensors(train_np), to_tensors(val_np)
    history: list[dict] = []
    best_loss, bad, start_epoch, elapsed0 = float("inf"), 0, 0, 0.0
    if ck is not None:
        try:
            model.load_state_dict(ck["model"])
            opt.load_state_dict(ck["optimizer"])
            history, best_loss, bad, start_epoch = ck["history"], ck["best_loss"], ck["bad_epochs"], ck["epoch"]
            elapsed0 = ck.get("elapsed_s", 0.0)
            torch.set_rng_state(ck["torch_rng"])
        except (RuntimeError, KeyError, ValueError, TypeError) as err:  # an unverified (old) file gone wrong
            raise ConfigError(f"train error: {ck_path}: not a usable checkpoint ({type(err).__name__}: "
                              f"{(str(err).splitlines() or [''])[0][:120]}): {CHECKPOINT_REMEDY}") from None
        print(f"[train] resumed from {ck_path} at epoch {start_epoch} (best val loss {best_loss:.4g})", file=log,
              flush=True)
    aug = TorchAugmenter(TorchAugmentConfig.preset(cfg.augment_preset)) if cfg.augment else None
    order = epoch_views(train_np, cfg.two_gate_repeat, cfg.nearer_gate_repeat)
    if len(order) > len(tr["image"]):
        print(f"[train] two-gate views x{cfg.two_gate_repeat}, other gate nearer x{cfg.nearer_gate_repeat}: "
              f"{len(order)} views per epoch ({len(tr['image'])} distinct)", file=log, flush=True)
    n = len(order)
    stopped = "max epochs"
    t0 = time.time() - elapsed0
    if history and history[-1].get("stop", "").startswith("early stopping"):
        stopped = history[-1]["stop"]
        start_epoch = cfg.epochs
    for epoch in range(start_epoch, cfg.epochs):
        if cfg.time_budget_s is not None and time.time() - t0 >= cfg.time_budget_s:
            stopped = f"time budget {cfg.time_budget_s:.0f} s"
            break
        if cfg.lr_schedule == "cosine":
            for group in opt.param_groups:
                group["lr"] = cfg.lr * 0.5 * (1 + math.cos(math.pi * epoch / cfg.epochs))
        elif cfg.lr_schedule != "constant":
            raise ValueError(f"lr_schedule must be constant or cosine, got {cfg.lr_schedule!r}")
        model.train()
        g = torch.Generator().manual_seed(cfg.seed * 100003 + epoch)
        perm = order[torch.randperm(n, generator=g)]  # on the CPU: the same order on every device, and on resume
        # the augmentation's draws on the device, where it runs (a GPU is not left waiting on the CPU);
        # seeded apart from the permutation's stream
        g_aug = torch.Generator(device=device).manual_seed(cfg.seed * 100003 + epoch + (1 << 40))
        run_loss, seen, te = 0.0, 0, time.time()
        nb = math.ceil(n / cfg.batch_size)
        for bi in range(nb):
            idx = perm[bi * cfg.batch_size:(bi + 1) * cfg.batch_size]
            x = images_to_input(tr["image"][idx].to(device))
            c, v, p = (tr[k][idx].to(device) for k in ("corners", "visible", "gate_present"))
            if aug is not None:
                x, c, v = aug(x, c, v, g_aug)
            loss, _ = loss_fn(train_kind, model(x) if train_kind == kind else model.forward_train(x), c, v, p,
                              cfg.aux_weight)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            run_loss += loss.item() * len(idx)
            seen += len(idx)
            if log is not None and (bi + 1) % max(1, nb // 10) == 0:
                print(f"\r[train] epoch {epoch + 1}/{cfg.epochs} {100 * (bi + 1) // nb:3d}% "
                      f"loss {run_loss / seen:.4g}  {seen / (time.time() - te):.0f} img/s", end="", file=log,
                      flush=True)
        val = evaluate_loss(model, kind, va, device, aux_weight=cfg.aux_weight)
        rec = {"epoch": epoch + 1, "train_loss": run_loss / seen, "val_loss": val["loss"],
               "val_corner_loss": val["corner_loss"], "val_rmse_px": val["rmse_px"],
               "views": seen, "images_per_s": seen / (time.time() - te), "time_s": time.time() - t0,
               "lr": opt.param_groups[0]["lr"]}
        improved = val["loss"] < best_loss
        if improved:
            best_loss, bad = val["loss"], 0
            save_weights(model, out / "best.pt", {"model": name, "epoch": epoch + 1, "val": val,
                                                   "config": asdict(cfg)})
        else:
            bad += 1
        if bad >= cfg.patience:
            rec["stop"] = f"early stopping (patience {cfg.patience})"
        elif cfg.time_budget_s is not None and rec["time_s"] >= cfg.time_budget_s:
            rec["stop"] = f"time budget {cfg.time_budget_s:.0f} s"
        history.append(rec)
        print(f"\r[train] epoch {epoch + 1}/{cfg.epochs}: train {rec['train_loss']:.4g} val {val['loss']:.4g} "
              f"val RMSE {val['rmse_px']:.2f} px{' *' if improved else ''}  ({rec['images_per_s']:.0f} img/s, "
              f"{rec['time_s']:.0f} s)", file=log, flush=True)
        save_torch({"model_name": name, "model": model.state_dict(), "optimizer": opt.state_dict(),
                    "history": history, "best_loss": best_loss, "bad_epochs": bad, "epoch": epoch + 1,
                    "elapsed_s": time.time() - t0, "torch_rng": torch.get_rng_state(), "config": asdict(cfg)},
                   ck_path)
        (out / "history.json").write_text(json.dumps({"config": asdict(cfg), "history": history}, indent=1))
        plot_history(history, out / "loss.png", f"{name}: {', '.join(map(str, cfg.train))}")
        if "stop" in rec:
            stopped = rec["stop"]
            break
    thresholds = None
    if (out / "best.pt").exists():
        thresholds = pick_best_thresholds(model, out / "best.pt", va, device)
        print(f"[train] thresholds on the validation split: gate present {thresholds['present']:.3f}, "
              f"corner visible {thresholds['visible']:.3f}", file=log, flush=True)
    (out / "history.json").write_text(json.dumps({"config": asdict(cfg), "history": history, "stopped": stopped,
                                                  "thresholds": thresholds}, indent=1))
    return {"history": history, "best": str(out / "best.pt"), "stopped": stopped, "thresholds": thresholds}


def pick_best_thresholds(model, best_path: Path, data: dict, device, batch_size: int = 256,
                         out: Path | None = None) -> dict:
    """Load ``best_path`` into ``model``, pick the heads' thresholds on ``data`` (``thresholds``) and
    write them into the file's metadata (``meta["thresholds"]``, read by the runtime and ``export``),
    or into a copy at ``out``."""
    ck = load_weights(model, best_path, "train")
    t = thresholds_on(model, data, device, batch_size)
    meta = dict(ck.get("meta") or {})
    meta["thresholds"] = t
    save_weights(model, best_path if out is None else out, meta)
    return t


@torch.no_grad()
def thresholds_on(model, data: dict, device, batch_size: int = 256) -> dict:
    """The heads' thresholds (``thresholds.pick_thresholds``) of the loaded ``model`` on ``data``."""
    from gatenav.perception.models.decode import decode

    from .thresholds import pick_thresholds

    model.to(device).eval()
    vis, pres = [], []
    for i in range(0, len(data["image"]), batch_size):
        _, v, p = decode(model(images_to_input(data["image"][i:i + batch_size]).to(device)).cpu().numpy(),
                         model.kind)
        vis.append(v)
        pres.append(p)
    return pick_thresholds(np.concatenate(vis), np.concatenate(pres), data["visible"].numpy(),
                           data["gate_present"].numpy())
