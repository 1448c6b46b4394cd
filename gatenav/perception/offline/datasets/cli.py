"""``gatenav dataset generate|inspect``: ``register(subparsers)`` adds them to the gatenav parser.

Errors raise ``DatasetError`` (a ``ConfigError``): gatenav's ``main`` prints them
as one line and exits 2, as for a bad config. ``main(argv)`` runs the same
commands standalone (``python -m gatenav.perception.offline.datasets.cli``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Callable

from gatenav.hal.config_base import ConfigError

from .spec import DOMAINS, DatasetError, parse_mix


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def _seed(text: str) -> int:
    """A random seed: numpy's SeedSequence wants >= 0, and np.random.seed (training) < 2**32."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 0 <= v < 2**32:
        raise argparse.ArgumentTypeError(f"must be in 0..{2**32 - 1}, got {v}")
    return v


def cmd_generate(args) -> int:
    from pydantic import ValidationError

    from gatenav.sitl.camera.registry import renderer_class
    from gatenav.sitl.sensors.config import CameraConfig

    from .generate import generate_dataset
    from .spec import DatasetConfig

    # the flight config's renderer when gatenav's parser gives one (this package may not import the
    # config: gatenav.config's folder imports this one), else the camera's default
    renderer = args.renderer or (args.config_renderer or (lambda: CameraConfig().renderer))()
    try:
        renderer_class(renderer)  # an unknown name is one line; a known one that cannot start falls back
    except ConfigError as err:
        raise DatasetError(f"dataset error: --{err}") from None
    fields = {"domain": args.domain, "n": args.n, "seed": args.seed, "shard_size": args.shard_size,
              "compress": not args.no_compress,
              "camera": CameraConfig(renderer=renderer, **({"read_noise": args.read_noise} if args.read_noise else {}))}
    if args.mix:
        fields["visibility_mix"] = parse_mix(args.mix)
    if args.no_gate is not None:
        fields["no_gate_share"] = args.no_gate
    if args.shadows:
        fields["shadows"] = args.shadows
    if args.pose_source:
        fields["pose_source"] = args.pose_source
    if args.distance:
        try:
            fields["distance_m"] = tuple(float(x) for x in args.distance.split(","))
        except ValueError:
            raise DatasetError(f"dataset error: --distance wants LO,HI in metres, got {args.distance!r}") from None
    if args.bearing is not None:
        fields["bearing_deg"] = args.bearing
    if args.back_view is not None:
        fields["back_view_p"] = args.back_view
    try:
        cfg = DatasetConfig(**fields)
    except ValidationError as err:
        e = err.errors()[0]
        raise DatasetError(f"dataset error: {'.'.join(map(str, e['loc']))}: {e['msg'].removeprefix('Value error, ')}") from None
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise DatasetError(f"dataset error: --out {out} exists and is not a directory")
    manifest = generate_dataset(cfg, out, workers=args.workers, progress=not args.quiet)
    h = manifest["visibility_histogram"]
    drawn = manifest["generator"]["config"]["camera"]["renderer"]
    print(f"{manifest['n_images']} images in {len(manifest['shards'])} shards written to {out} "
          f"(domain {cfg.domain}, seed {cfg.seed}, renderer {drawn}); visible corners 4/3/2/1/0: "
          f"{'/'.join(map(str, h['achieved_counts']))} (requested {'/'.join(map(str, h['requested_counts']))})")
    return 0


def cmd_inspect(args) -> int:
    from .inspect import contact_sheet, format_statistics, statistics

    d = Path(args.dir)
    if not d.is_dir():
        raise DatasetError(f"dataset error: {d} is not a directory")
    if args.sheet:
        from PIL import Image

        if Path(args.sheet).suffix.lower() not in Image.registered_extensions():  # PIL picks the format by it
            raise DatasetError(f"dataset error: --sheet {args.sheet}: not an image file name (e.g. sheet.png)")
    stats = statistics(d, check=not args.no_verify)
    if args.json:
        print(json.dumps(stats, indent=1))
    else:
        print(format_statistics(stats))
    if stats["n_images"]:
        png = contact_sheet(d, args.sheet or d / "contact_sheet.png", n=args.images, cols=args.cols)
        print(f"contact sheet: {png}")
    return 1 if stats.get("problems") else 0


def register(subparsers, config_renderer: Callable[[], str] | None = None) -> argparse.ArgumentParser:
    """Add ``dataset generate`` and ``dataset inspect`` to an argparse subparsers object.

    ``config_renderer``: called when ``--renderer`` is not given, for the flight config's renderer
    (``sitl.sensors.camera.renderer``); without it the camera's default."""
    ds = subparsers.add_parser("dataset", help="generate or inspect gate datasets",
                               description="Render gate datasets in the SITL worlds, or inspect one. See docs/datasets.md.")
    sub = ds.add_subparsers(dest="dataset_command", required=True, metavar="ACTION")
    gen = sub.add_parser("generate", help="render a labelled gate dataset",
                         description="Render N labelled images of the domain into DIR (shards + manifest.json). "
                         "Deterministic by seed whatever --workers; rerun the same command to resume.")
    gen.add_argument("--domain", choices=DOMAINS, required=True,
                     help="synthetic (random rooms, pretraining), synthetic_wide (random rooms randomized wider: "
                     "low and dim light, dark gates on bright walls, more textures, posters and gate-like frames), "
                     "lab (the two-gate SITL world), unseen (held-out hall)")
    gen.add_argument("--n", type=_positive_int, required=True, help="number of images")
    gen.add_argument("--out", required=True, metavar="DIR", help="output directory (under data/ or datasets/: never in git)")
    gen.add_argument("--workers", type=_positive_int, default=1, help="worker processes (default 1: in this process)")
    gen.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    gen.add_argument("--shard-size", type=_positive_int, default=256, help="images per shard (default 256)")
    gen.add_argument("--mix", metavar="P4,P3,P2,P1,P0",
                     help="share of images with 4,3,2,1,0 visible corners (default the paper's 83.75,2.6,11.88,1.72,0.05)")
    gen.add_argument("--no-gate", type=float, metavar="SHARE",
                     help="of the 0-visible samples, this share shows no gate at all, the rest only the gate's "
                          "bars (default: whatever the pose shows, the paper's set)")
    gen.add_argument("--shadows", choices=("domain", "on", "off"), help="override the domain's shadows")
    gen.add_argument("--pose-source", choices=("domain", "random", "grid", "mixed"),
                     help="camera poses: random spawns, the lab grid sweep, or both (default: the domain's)")
    gen.add_argument("--distance", metavar="LO,HI", help="random spawns' distance to the gate, m (default 0.5,4)")
    gen.add_argument("--bearing", type=float, metavar="DEG", help="random spawns within +-DEG of the gate's axis (60)")
    gen.add_argument("--back-view", type=float, metavar="P", help="share of random spawns behind the gate (0.25)")
    gen.add_argument("--renderer", metavar="NAME",
                     help="who draws the images (default: sitl.sensors.camera.renderer of configs/sitl.yaml, "
                     "tiny); a name in gatenav/sitl/camera/registry.py: tiny, gl (falls back to tiny without EGL)")
    gen.add_argument("--read-noise", choices=("table", "gaussian"),
                     help="how the read noise is drawn (default table; gaussian: the sets drawn before 2026-12-24, "
                     "bit for bit, e.g. the shipped models' training sets)")
    gen.add_argument("--no-compress", action="store_true", help="store shards uncompressed")
    gen.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    gen.set_defaults(func=cmd_generate, config_renderer=config_renderer)
    ins = sub.add_parser("inspect", help="print a dataset's statistics and write a contact sheet",
                         description="Print the statistics of the dataset in DIR, check its shards' sha256, and write "
                         "a contact sheet PNG with the labels drawn (TL red, BL green, BR blue, TR yellow; filled = visible).")
    ins.add_argument("dir", metavar="DIR")
    ins.add_argument("--sheet", metavar="PNG", help="contact sheet path (default DIR/contact_sheet.png)")
    ins.add_argument("--images", type=_positive_int, default=48, help="images on the sheet (default 48)")
    ins.add_argument("--cols", type=_positive_int, default=8, help="columns of the sheet (default 8)")
    ins.add_argument("--no-verify", action="store_true", help="skip the sha256 check")
    ins.add_argument("--json", action="store_true", help="print the statistics as JSON")
    ins.set_defaults(func=cmd_inspect)
    return ds


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="gatenav")
    register(parser.add_subparsers(dest="command", required=True, metavar="COMMAND"))
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as err:
        print(f"gatenav: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("gatenav: interrupted (rerun the same command to resume)", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
