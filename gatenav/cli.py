"""The ``gatenav`` command line.

Exit codes: 0 success; 1 the flight failed (crash or abort); 2 bad usage or
a bad config (one line on stderr naming the field); 3 an unexpected
internal error (rerun with ``--debug`` for the traceback).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import yaml

from gatenav.config import DEFAULT_CONFIG, ConfigError, load_config
from gatenav.sitl.config import gap8_detectors

EXIT_OK, EXIT_FLIGHT_FAILED, EXIT_USAGE, EXIT_INTERNAL = 0, 1, 2, 3


def parse_set(items: list[str]) -> dict:
    """``--set KEY=VALUE`` items (VALUE read as YAML) as a config-override dict."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. sitl.world=empty_room")
        k, v = item.split("=", 1)
        out[k.strip()] = yaml.safe_load(v)
    return out


def _load(args) -> "GatenavConfig":  # noqa: F821
    overrides = parse_set(args.set or [])
    if getattr(args, "seed", None) is not None:
        overrides["seed"] = args.seed
    if getattr(args, "gui", False):
        overrides["sitl.gui"] = True
        overrides["sitl.realtime"] = True
    if getattr(args, "duration", None) is not None:
        overrides["mission.gates.duration_s"] = args.duration
    if getattr(args, "world", None) is not None:
        overrides["sitl.world"] = args.world
    if getattr(args, "detector", None) is not None:
        overrides["sitl.gap8.detector"] = args.detector
    return load_config(args.config, overrides)


def cmd_fly(args) -> int:
    from gatenav.mission.runner import run_mission, write_summary

    cfg = _load(args)
    out = None if args.quiet else sys.stdout
    run_dir = None
    if not args.no_outputs:
        run_dir = Path(args.out) if args.out else Path("runs") / time.strftime("%Y%m%d-%H%M%S")
    summary = run_mission(cfg, out=out, log_csv=args.log, run_dir=run_dir)
    if args.json:
        write_summary(summary, args.json)
    keys = ("outcome", "sim_time_s", "wall_time_s", "real_time_factor", "crashed", "distance_m", "peak_speed_mps",
            "estimator_rms_error_m", "hover_height_rms_error_m", "gates_passed", "collisions", "mission_success",
            "time_per_gate_s", "detector", "land_reason", "run_dir")
    print("summary:")
    for k in keys:
        if k in summary:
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


def _uart_announce(msg: str) -> None:
    print(f"gatenav: {msg}", file=sys.stderr, flush=True)


def _print_counters(stats: dict) -> None:
    print("counters: " + "  ".join(f"{k}={v}" for k, v in stats.items()), file=sys.stderr)


def cmd_uart_sniff(args) -> int:
    from gatenav.hal.aideck.uart_tools import sniff

    try:
        stats = sniff(args.url, args.baud, sys.stdout, raw=args.raw, duration_s=args.duration, count=args.count,
                      announce=_uart_announce)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    _print_counters(stats)
    return EXIT_OK


def cmd_uart_record(args) -> int:
    from gatenav.hal.aideck.uart_tools import record

    try:
        stats = record(args.url, args.file, args.baud, duration_s=args.duration, announce=_uart_announce)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    print(f"recorded {stats['bytes']} bytes in {stats['chunks']} chunks ({stats['messages']} messages) to {args.file}")
    _print_counters(stats)
    return EXIT_OK


def cmd_uart_replay(args) -> int:
    from gatenav.hal.aideck.uart_tools import replay

    try:
        stats = replay(args.file, args.url, args.baud, speed=args.speed, announce=_uart_announce,
                       wait_for_peer_s=args.wait)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    print(f"replayed {stats['bytes']} bytes in {stats['chunks']} chunks over {stats['duration_s']:.2f} s to {args.url}")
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
    fly.add_argument("--out", metavar="DIR", help="run folder for summary.json, flightlog.csv, trajectory.png, "
                     "onboard.gif (default: runs/<date-time>)")
    fly.add_argument("--no-outputs", action="store_true", help="write no run folder")
    fly.add_argument("--duration", type=float, metavar="S", help="gate mission: land after S seconds airborne")
    fly.add_argument("--world", metavar="NAME", help="SITL world (a name in gatenav/sitl/worlds/ or a path)")
    # the config checks the name (one line naming sitl.gap8.detector), so a registered one is offered here too
    fly.add_argument("--detector", metavar="NAME",
                     help=f"the simulated GAP8's detector: {', '.join(gap8_detectors())} (default: the config's)")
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

    uart = sub.add_parser("uart", help="sniff, record or replay an AI-deck UART link",
                          description="Tools for the GAP8 -> STM32 detection link. URL: a device path "
                          "(/dev/ttyUSB0), socket://host:port, loop://, 'pty' (make a pty and print its path) "
                          "or tcp-listen://host:port (serve the peer).")
    uart_sub = uart.add_subparsers(dest="uart_command", required=True, metavar="ACTION")

    def baud(p):
        p.add_argument("--baud", type=int, default=576000, help="baud rate for device paths (default 576000, CPX)")

    sn = uart_sub.add_parser("sniff", help="decode a live link and print detections and counters",
                             description="Decode a live link; print every message, then the decoder's counters.")
    sn.add_argument("url")
    baud(sn)
    sn.add_argument("--raw", action="store_true", help="also print every chunk of bytes in hex")
    sn.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    sn.add_argument("--count", type=int, metavar="N", help="stop after N messages")
    sn.set_defaults(func=cmd_uart_sniff)
    rec = uart_sub.add_parser("record", help="capture a link to a file",
                              description="Capture a link to a JSON-lines file with the arrival time of every chunk.")
    rec.add_argument("url")
    rec.add_argument("file")
    baud(rec)
    rec.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    rec.set_defaults(func=cmd_uart_record)
    rep = uart_sub.add_parser("replay", help="play a capture back with its original timing",
                              description="Write a capture's bytes to URL with their original timing.")
    rep.add_argument("file")
    rep.add_argument("url")
    baud(rep)
    rep.add_argument("--speed", type=float, default=1.0, help="time scale (2 = twice as fast)")
    rep.add_argument("--wait", type=float, default=10.0, metavar="S",
                     help="with tcp-listen://, wait up to S seconds for a client before starting (default 10)")
    rep.set_defaults(func=cmd_uart_replay)

    from gatenav.perception.offline.datasets.cli import register as register_dataset

    register_dataset(sub)
    __import__("gatenav.perception.offline.cli", fromlist=["register"]).register(sub)  # train, eval, quantize, export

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
