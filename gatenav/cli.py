"""The ``gatenav`` command line.

Exit codes: 0 success; 1 the flight failed (crash or abort); 2 bad usage or
a bad config (one line on stderr naming the field); 3 an unexpected
internal error (rerun with ``--debug`` for the traceback).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import yaml

from gatenav.config import DEFAULT_CONFIG, ConfigError, load_config

EXIT_OK, EXIT_FLIGHT_FAILED, EXIT_USAGE, EXIT_INTERNAL = 0, 1, 2, 3


def _parse_set(items: list[str]) -> dict:
    out = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. sitl.world=empty_room")
        k, v = item.split("=", 1)
        out[k.strip()] = yaml.safe_load(v)
    return out


def _load(args) -> "GatenavConfig":  # noqa: F821
    overrides = _parse_set(args.set or [])
    if getattr(args, "seed", None) is not None:
        overrides["seed"] = args.seed
    if getattr(args, "gui", False):
        overrides["sitl.gui"] = True
        overrides["sitl.realtime"] = True
    return load_config(args.config, overrides)


def cmd_fly(args) -> int:
    from gatenav.mission.runner import run_mission, write_summary

    cfg = _load(args)
    out = None if args.quiet else sys.stdout
    summary = run_mission(cfg, out=out, log_csv=args.log)
    if args.json:
        write_summary(summary, args.json)
    keys = ("outcome", "sim_time_s", "wall_time_s", "real_time_factor", "crashed", "distance_m", "peak_speed_mps",
            "estimator_rms_error_m", "hover_height_rms_error_m")
    print("summary:")
    for k in keys:
        print(f"  {k}: {summary.get(k)}")
    return EXIT_FLIGHT_FAILED if summary["crashed"] or summary["outcome"] != "landed" else EXIT_OK


def cmd_config_check(args) -> int:
    cfg = _load(args)
    print(f"{args.config}: ok (backend {cfg.backend})")
    return EXIT_OK


def cmd_config_show(args) -> int:
    cfg = _load(args)
    print(yaml.safe_dump(json.loads(cfg.model_dump_json()), sort_keys=False), end="")
    return EXIT_OK


def cmd_worlds(args) -> int:
    from gatenav.sitl.world import load_world

    for path in sorted((Path(__file__).parent / "sitl" / "worlds").glob("*.yaml")):
        spec = load_world(path.stem)
        gates = len(getattr(spec, "gates", []) or [])
        print(f"{path.stem:<16} gates={gates}  {path}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gatenav", description="Gate-to-gate navigation for nano-drones.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def common(p, with_seed=True):
        p.add_argument("--config", "-c", default=str(DEFAULT_CONFIG), help="YAML config (default: configs/sitl.yaml)")
        p.add_argument("--set", action="append", metavar="KEY=VALUE",
                       help="override a config field, e.g. --set sitl.world=empty_room (repeatable)")
        if with_seed:
            p.add_argument("--seed", type=int, help="random seed (overrides the config's)")

    fly = sub.add_parser("fly", help="fly the configured mission (default: headless SITL)",
                         description="Fly the configured mission and print a summary. Exit 0 if it landed without a crash.")
    common(fly)
    fly.add_argument("--json", metavar="PATH", help="write the summary as JSON")
    fly.add_argument("--log", metavar="CSV", help="write the per-tick flight log as CSV")
    fly.add_argument("--gui", action="store_true", help="open the PyBullet window and run in real time")
    fly.add_argument("--quiet", "-q", action="store_true", help="print only the summary")
    fly.set_defaults(func=cmd_fly)

    cfg = sub.add_parser("config", help="check or show a config", description="Validate or print a config file.")
    cfg_sub = cfg.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    chk = cfg_sub.add_parser("check", help="validate a config file", description="Validate a config; exit 2 naming the bad field.")
    common(chk, with_seed=False)
    chk.set_defaults(func=cmd_config_check)
    show = cfg_sub.add_parser("show", help="print the config with every default filled in",
                              description="Print the full config, defaults included.")
    common(show, with_seed=False)
    show.set_defaults(func=cmd_config_show)

    worlds = sub.add_parser("worlds", help="list the shipped SITL worlds", description="List the shipped SITL worlds.")
    worlds.set_defaults(func=cmd_worlds)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as err:
        print(f"gatenav: {err}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("gatenav: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # one line for users, the traceback with --debug
        if args.debug:
            raise
        print(f"gatenav: internal error: {type(err).__name__}: {err} (rerun with --debug for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
