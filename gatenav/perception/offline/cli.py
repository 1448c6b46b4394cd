"""``gatenav train | eval | quantize | export``: ``register(subparsers)`` adds them to the gatenav parser.

The models they offer are the detector registry's (``perception/registry.py``).
Usage errors raise ``ConfigError`` (gatenav's ``main`` prints one line and
exits 2). Every weight file they read is verified first (its ``SHA256SUMS``
entry or ``.sha256`` sidecar, ``model_files.verify``), every shard against its
dataset's manifest; ``export`` and ``quantize`` write a ``.sha256`` sidecar
next to their output. See docs/models.md ("Integrity").
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gatenav.hal.config_base import ConfigError
from gatenav.perception.registry import canonical_name, detector_choices, shipped_detector_names

from .datasets.cli import _positive_int, _seed


def _dataset_dir(d: str) -> str:
    p = Path(d)
    if not (p / "manifest.json").is_file():
        raise ConfigError(f"dataset error: {d} is not a gate dataset (no manifest.json)")
    return d


def _file(path: str, what: str) -> Path:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{what} error: no such file {path}")
    return p


def cmd_train(args) -> int:
    from .train import TrainConfig, train

    cfg = TrainConfig(model=args.model, train=[_dataset_dir(d) for d in args.train],
                      val=[_dataset_dir(d) for d in (args.val or [])], out=args.out,
                      init=str(_file(args.init, "weights")) if args.init else None, epochs=args.epochs,
                      patience=args.patience, lr=args.lr, lr_schedule=args.lr_schedule, batch_size=args.batch_size, augment=not args.no_augment,
                      augment_preset=args.augment,
                      seed=args.seed, time_budget_s=args.time_budget, threads=args.threads, device=args.device,
                      limit=args.limit, self_hidden_visible=args.self_hidden_visible,
                      self_hidden_min_visible=args.self_hidden_min_visible, two_gate_repeat=args.two_gate_repeat,
                      nearer_gate_repeat=args.nearer_gate_repeat, aux_weight=args.aux_weight)
    if args.device:  # before any data is read: a device this machine lacks is the user's to fix
        import torch

        try:
            torch.empty(0, device=args.device)
        except Exception as err:  # noqa: BLE001 - RuntimeError for a bad name, AssertionError for no CUDA
            why = str(err).splitlines()[0] if str(err) else type(err).__name__
            if why.startswith("Expected one of"):  # torch lists every device type it knows
                why = "not a torch device (e.g. cpu, cuda, cuda:0)"
            raise ConfigError(f"train error: --device {args.device!r}: {why}") from None
    r = train(cfg, log=sys.stdout)
    h = r["history"][-1] if r["history"] else {}
    print(f"stopped: {r['stopped']}; best weights {r['best']}; last val RMSE {h.get('val_rmse_px', float('nan')):.2f} px")
    return 0


def cmd_eval(args) -> int:
    from .evaluate import build_table, table_markdown, write_json

    splits = {"lab": [_dataset_dir(d) for d in args.lab_test]}
    if args.unseen:
        splits["unseen"] = [_dataset_dir(d) for d in args.unseen]
    if args.no_gate:
        splits["no_gate"] = [_dataset_dir(d) for d in args.no_gate]
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    if not models:
        raise ConfigError(f"eval error: --models {args.models!r} names no model (choose from {', '.join(detector_choices())})")
    try:
        models = [canonical_name(m) for m in models]
    except KeyError as err:
        raise ConfigError(f"eval error: {err.args[0]}") from None
    table = build_table(splits, models, args.weights_dir, args.limit, log=sys.stderr, robustness=args.robustness,
                        seed=args.seed, robustness_limit=args.robustness_limit)
    print(table_markdown(table))
    if args.json:
        write_json(table, args.json)
        print(f"written {args.json}", file=sys.stderr)
    return 0


def cmd_thresholds(args) -> int:
    from .data import load_arrays, to_tensors
    from .train import pick_best_thresholds, pick_device

    from gatenav.perception.registry import build_model

    w = _file(args.weights, "weights")
    if w.suffix != ".pt":
        raise ConfigError(f"thresholds error: --weights must be float torch weights (.pt), got {w.name}")
    data = to_tensors(load_arrays([_dataset_dir(d) for d in args.val], self_hidden_visible=args.self_hidden_visible))
    model = build_model(args.model)
    try:
        t = pick_best_thresholds(model, w, data, pick_device(None), out=Path(args.out))
    except (RuntimeError, KeyError) as err:
        raise ConfigError(f"thresholds error: {w} does not hold {args.model} weights ({str(err).splitlines()[0]})") from None
    if args.present_val:
        t = _present_on(model, Path(args.out), args, t)
    print(f"gate present >= {t['present']:.3f} (balanced accuracy {t['score']['present_balanced_accuracy'] or float('nan'):.3f}), "
          f"corner visible >= {t['visible']:.3f} (F1 of unseen corners {t['score']['invisible_f1'] or float('nan'):.3f}), "
          f"picked on {t['n']['frames']} frames ({t['n']['gate_free']} gate-free); written to {args.out} "
          f"(then `gatenav export` / `gatenav quantize` carry them)")
    return 0


def _present_on(model, out: Path, args, t: dict) -> dict:
    """``t`` (picked on --val) with the gate-present threshold picked again on --present-val, written into ``out``
    (``model`` holds the weights already)."""
    from gatenav.perception.model_files import load_torch, save_weights

    from .data import load_arrays, to_tensors
    from .train import pick_device, thresholds_on

    data = to_tensors(load_arrays([_dataset_dir(d) for d in args.present_val],
                                  self_hidden_visible=args.self_hidden_visible))
    tp = thresholds_on(model, data, pick_device(None))
    merged = dict(t, present=tp["present"],
                  score=dict(t["score"], present_balanced_accuracy=tp["score"]["present_balanced_accuracy"]),
                  n=dict(t["n"], present_frames=tp["n"]["frames"], present_gate_free=tp["n"]["gate_free"]),
                  rule=(f"present: max balanced accuracy on {' + '.join(args.present_val)}; visible: max F1 of "
                        f"invisible corners on {' + '.join(args.val)} (perception/offline/thresholds.py)"))
    meta = dict(load_torch(out).get("meta") or {})
    meta["thresholds"] = merged
    save_weights(model, out, meta)
    return merged


def cmd_heads(args) -> int:
    from .heads import HeadsConfig, refit_heads

    w = _file(args.weights, "weights")
    if w.suffix != ".pt":
        raise ConfigError(f"heads error: --weights must be float torch weights (.pt), got {w.name}")
    cfg = HeadsConfig(train=tuple(str(_dataset_dir(d)) for d in args.train),
                      val=tuple(str(_dataset_dir(d)) for d in args.val), aux_head=args.head, epochs=args.epochs,
                      augment_passes=args.augment_passes, seed=args.seed, usable_px=args.usable_px,
                      self_hidden_visible=args.self_hidden_visible,
                      self_hidden_min_visible=args.self_hidden_min_visible)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    try:
        r = refit_heads(args.model, w, cfg, Path(args.out), log=sys.stdout)
    except ValueError as err:
        raise ConfigError(f"heads error: {err}") from None
    except (RuntimeError, KeyError) as err:
        raise ConfigError(f"heads error: {w} does not hold {args.model} weights ({str(err).splitlines()[0]})") from None
    t = r["thresholds"]
    print(f"{args.head} head written to {args.out}: gate present >= {t['present']:.3f}, corner visible >= "
          f"{t['visible']:.3f} (picked on {t['n']['frames']} validation frames); corners unchanged "
          f"(then `gatenav export` / `gatenav quantize`)")
    return 0


def cmd_export(args) -> int:
    from .export import export_onnx, load_torch_model

    from gatenav.perception.model_files import write_sidecar

    from gatenav.perception.model_files import load_torch

    w = _file(args.weights, "weights")
    try:
        m = load_torch_model(args.model, w, "export")
    except (RuntimeError, KeyError) as err:
        raise ConfigError(f"export error: {w} does not hold {args.model} weights ({str(err).splitlines()[0]})") from None
    ck = load_torch(w, "export")
    meta = ck.get("meta") if isinstance(ck, dict) and isinstance(ck.get("meta"), dict) else {}
    p = export_onnx(m, args.out, args.model, thresholds=meta.get("thresholds"))
    write_sidecar(p)
    print(f"float ONNX written to {p} ({p.stat().st_size / 1024:.0f} KiB; checksum in {p.name}.sha256)")
    return 0


def cmd_quantize(args) -> int:
    import tempfile

    from .data import load_arrays
    from .export import export_onnx, load_torch_model
    from .quantize import calibration_images, quantize_onnx

    from gatenav.perception.model_files import load_onnx, write_sidecar

    w = _file(args.weights, "weights")
    if w.suffix not in (".pt", ".onnx"):
        raise ConfigError(f"quantize error: --weights must be a .pt or a float .onnx, got {w.name}")
    arrays = load_arrays(_dataset_dir(args.calib), args.n_calib)
    calib = calibration_images(arrays["image"], arrays["corners"], arrays["visible"], args.calib_augment,
                               seed=args.calib_seed)
    with tempfile.TemporaryDirectory() as td:
        if w.suffix == ".pt":
            try:
                m = load_torch_model(args.model, w, "quantize")
            except (RuntimeError, KeyError) as err:
                raise ConfigError(f"quantize error: {w} does not hold {args.model} weights") from None
            src = export_onnx(m, Path(td) / "float.onnx", args.model)
        else:  # quantized from the verified bytes (a copy), not from a file that could change meanwhile
            _, data = load_onnx(w, "quantize")
            src = Path(td) / "float.onnx"
            src.write_bytes(data)
        p = quantize_onnx(src, args.out, calib, args.calib_augment)
    write_sidecar(p)
    how = "" if args.calib_augment == "none" else f", half of them through the {args.calib_augment} augmentation"
    print(f"int8 ONNX (QDQ, per-tensor, calibrated on {len(calib)} images of {args.calib}{how}) written to {p} "
          f"({p.stat().st_size / 1024:.0f} KiB; checksum in {p.name}.sha256)")
    return 0


def _pos_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0 < v < float("inf"):  # NaN fails both
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {v}")
    return v


def register(subparsers) -> None:
    tr = subparsers.add_parser("train", help="train a gate-detection model (paper recipe, resumable)",
                               description="Train frontnet / fcnn / crupi (Adam, early stopping; L1 or heatmap "
                                           "MSE) or fit the dummy. Rerun with the same --out to resume.")
    tr.add_argument("model", choices=detector_choices())
    tr.add_argument("--train", nargs="+", required=True, metavar="DIR", help="training dataset directories")
    tr.add_argument("--val", nargs="+", metavar="DIR", help="validation datasets (default: last 5%% of --train)")
    tr.add_argument("--out", required=True, help="run directory (checkpoint.pt, best.pt, history.json, loss.png)")
    tr.add_argument("--init", metavar="PT", help="start from these weights (fine-tuning)")
    tr.add_argument("--epochs", type=_positive_int, default=100, help="max epochs (100; fine-tuning: 20)")
    tr.add_argument("--patience", type=_positive_int, default=10, help="early-stopping patience (10; fine-tuning: 5)")
    tr.add_argument("--lr", type=_pos_float, default=1e-3)
    tr.add_argument("--lr-schedule", choices=("constant", "cosine"), default="constant",
                    help="constant (the paper's) or cosine decay to 0 over --epochs")
    tr.add_argument("--batch-size", type=_positive_int, default=64)
    tr.add_argument("--aux-weight", type=_pos_float, default=1.0, metavar="W",
                    help="weight of the visibility and gate-present cross-entropy against the corner loss (1)")
    tr.add_argument("--time-budget", type=_pos_float, metavar="S", help="stop after the epoch that passes S seconds")
    tr.add_argument("--seed", type=_seed, default=0)
    tr.add_argument("--threads", type=_positive_int, help="torch CPU threads")
    tr.add_argument("--device", help="torch device (default: cuda if available, else cpu)")
    tr.add_argument("--limit", type=_positive_int, help="use at most N training images")
    tr.add_argument("--no-augment", action="store_true")
    tr.add_argument("--augment", choices=("flight", "basic"), default="flight",
                    help="flight: with the camera's motion blur, gain drift and sensor noise (default); "
                         "basic: the augmentation of the runs before them")
    tr.add_argument("--self-hidden-visible", action="store_true",
                    help="self-hidden corners (corner_state 5: seen obliquely, only the gate's own bar over them) "
                         "count as visible: in the corner loss, the visibility target and the validation RMSE")
    tr.add_argument("--self-hidden-min-visible", type=int, choices=(0, 1, 2, 3), default=0, metavar="N",
                    help="with --self-hidden-visible: only on views with at least N visible corners (0: every "
                         "view; 2: a view of one bar and its self-hidden corner stays a view with no corner)")
    tr.add_argument("--two-gate-repeat", type=_positive_int, default=1, metavar="K",
                    help="views with another gate in view too (the other_gate_pixels label, >= 10 px) come K "
                         "times per epoch (default 1: once, like every view)")
    tr.add_argument("--nearer-gate-repeat", type=_positive_int, default=1, metavar="K",
                    help="views whose other gate is nearer than the labelled one (seen past or through it; the "
                         "other_gate_distance label) come at least K times per epoch")
    tr.set_defaults(func=cmd_train)

    ev = subparsers.add_parser("eval", help="Table II: params, MMAC, memory, RMSE float32/int8, with intervals",
                               description="Evaluate the models on the lab test sets (and the unseen room, and "
                                           "frames without visible corners): RMSE with 95 %% bootstrap intervals, "
                                           "median and p99 by visible corners, per set and pooled; false-present "
                                           "and phantom-corner rates; visibility precision / recall; optionally "
                                           "a robustness table. Print Markdown, write JSON.")
    ev.add_argument("--lab-test", required=True, nargs="+", metavar="DIR",
                    help="lab test sets (several seeds: pooled, and each set's RMSE listed)")
    ev.add_argument("--unseen", nargs="+", metavar="DIR", help="unseen-room test sets")
    ev.add_argument("--no-gate", nargs="+", metavar="DIR",
                    help="sets of frames with no visible corner (gate-free and bars-only): negatives only")
    ev.add_argument("--robustness", action="store_true",
                    help="also RMSE under fixed perturbations of the lab images (blur, exposure, noise, Himax look, "
                         "occlusion)")
    ev.add_argument("--robustness-limit", type=_positive_int, metavar="N",
                    help="robustness on at most N lab images, evenly spaced over the sets (default all; each "
                         "perturbation costs a clean evaluation of them)")
    ev.add_argument("--seed", type=_seed, default=0, help="seed of the bootstrap and the perturbations (0)")
    ev.add_argument("--models", default=",".join(shipped_detector_names()), help="comma-separated (default the shipped ones: %(default)s)")
    ev.add_argument("--weights-dir", metavar="DIR", help="where NAME.pt / NAME_int8.onnx are (default shipped)")
    ev.add_argument("--json", metavar="FILE", help="write the table as JSON")
    ev.add_argument("--limit", type=_positive_int, help="at most N images per set")
    ev.set_defaults(func=cmd_eval)

    qz = subparsers.add_parser("quantize", help="int8 ONNX (QDQ, per-tensor) calibrated on lab images",
                               description="Post-training static int8 quantization with onnxruntime, the GAP8 "
                                           "toolchain's scheme: per-tensor int8 weights, uint8 activations, BN folded.")
    qz.add_argument("model", choices=detector_choices("int8"))
    qz.add_argument("--weights", required=True, metavar="PT|ONNX", help="float .pt or float .onnx")
    qz.add_argument("--calib", required=True, metavar="DIR", help="calibration dataset (lab training split)")
    qz.add_argument("--n-calib", type=_positive_int, default=256, help="calibration images (256)")
    qz.add_argument("--calib-augment", choices=("none", "flight"), default="none",
                    help="flight: calibrate on each image and on it once more through the training's flight "
                         "augmentation (clipping gain, motion blur, noise), so int8 keeps its ranges (none)")
    qz.add_argument("--calib-seed", type=int, default=0, help="seed of the calibration augmentation (0)")
    qz.add_argument("--out", required=True, metavar="ONNX")
    qz.set_defaults(func=cmd_quantize)

    th = subparsers.add_parser("thresholds", help="pick the heads' thresholds on a validation set",
                               description="Run float weights on validation datasets, pick the gate-present and "
                                           "corner-visible thresholds (docs/models.md) and write a copy of the "
                                           "weights that carries them. `gatenav train` does this at its end.")
    th.add_argument("model", choices=detector_choices())
    th.add_argument("--weights", required=True, metavar="PT", help="float torch weights")
    th.add_argument("--val", nargs="+", required=True, metavar="DIR",
                    help="validation datasets (with gate-free frames: `dataset generate --no-gate`)")
    th.add_argument("--out", required=True, metavar="PT", help="the weights with the thresholds")
    th.add_argument("--present-val", nargs="+", metavar="DIR",
                    help="pick the gate-present threshold on these datasets instead (the visible one stays "
                         "--val's): e.g. the lab's and a widened-rooms set, so that \"no gate\" holds in rooms "
                         "the lab does not show (docs/models.md)")
    th.add_argument("--self-hidden-visible", action="store_true",
                    help="self-hidden corners (corner_state 5) count as visible: for a head taught so "
                         "(`gatenav heads --self-hidden-visible`)")
    th.set_defaults(func=cmd_thresholds)

    hd = subparsers.add_parser("heads", help="refit the visibility / gate-present head on the frozen backbone",
                               description="Keep the backbone and the corner regressor, train a fresh aux head "
                                           "(pooled: linear after a global pool, as shipped; spatial: 1x1 conv + "
                                           "MLP on the 5x5 features) on its features, pick its thresholds on "
                                           "--val, write a copy of the weights. Minutes on a CPU.")
    hd.add_argument("model", choices=("frontnet", "cnn", "frontnet_hm"))  # the networks with an aux head to refit
    hd.add_argument("--weights", required=True, metavar="PT", help="float torch weights")
    hd.add_argument("--train", nargs="+", required=True, metavar="DIR",
                    help="training datasets (with gate-free and bars-only frames: `dataset generate --no-gate`)")
    hd.add_argument("--val", nargs="+", required=True, metavar="DIR", help="validation datasets (thresholds)")
    hd.add_argument("--out", required=True, metavar="PT", help="the weights with the new head")
    hd.add_argument("--head", choices=("pooled", "spatial"), default="pooled",
                    help="head shape: pooled (the shipped one) or spatial (better at visibility in the lab, more phantom corners in the unseen hall; pooled)")
    hd.add_argument("--epochs", type=_positive_int, default=40, help="epochs over the features (40)")
    hd.add_argument("--augment-passes", type=int, default=0, metavar="K",
                    help="K more passes of the training images through the flight augmentation (0)")
    hd.add_argument("--usable-px", type=_pos_float, metavar="PX",
                    help="teach 'visible and placed by the regressor within PX of the truth' in place of 'visible' "
                         "(a corner the network cannot place is then reported unseen)")
    hd.add_argument("--self-hidden-min-visible", type=int, choices=(0, 1, 2, 3), default=0, metavar="N",
                    help="with --self-hidden-visible: only on views with at least N visible corners (0: every view)")
    hd.add_argument("--self-hidden-visible", action="store_true",
                    help="teach self-hidden corners (corner_state 5: seen obliquely, only the gate's own bar over "
                         "the mid-plane corner) as visible: what a four-corner controller can use "
                         "(datasets made since 2026-12-24)")
    hd.add_argument("--seed", type=_seed, default=0)
    hd.add_argument("--threads", type=_positive_int, help="torch CPU threads")
    hd.set_defaults(func=cmd_heads)

    ex = subparsers.add_parser("export", help="float ONNX export (BN folded)",
                               description="Export trained torch weights to a float ONNX file that onnxruntime runs.")
    ex.add_argument("model", choices=detector_choices())
    ex.add_argument("--weights", required=True, metavar="PT")
    ex.add_argument("--out", required=True, metavar="ONNX")
    ex.set_defaults(func=cmd_export)
