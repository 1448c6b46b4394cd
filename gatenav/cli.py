"""The ``gatenav`` command line.

Exit codes: 0 success; 1 the flight failed (crash, abort, or the vehicle did not answer); 2 bad usage or
a bad config (one line on stderr naming the field; ``fly`` checks its output
paths, ``--out``, ``--json`` and ``--log``, before take-off); 3 an unexpected
internal error (rerun with ``--debug`` for the traceback), only ever our own
bug; 130 interrupted by SIGINT (Ctrl-C) and 143 by SIGTERM (128 + the signal's
number, as a shell reports them): ``fly`` stops the flight at the next tick
and still writes its run folder, with ``outcome: interrupted`` in
summary.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import yaml

from gatenav.config import DEFAULT_CONFIG, ConfigError, check_references, load_config, load_yaml, yaml_problem
from gatenav.sitl.config import gap8_detectors

EXIT_OK, EXIT_FLIGHT_FAILED, EXIT_USAGE, EXIT_INTERNAL = 0, 1, 2, 3
EXIT_SIGINT, EXIT_SIGTERM = 130, 143  # 128 + SIGINT (2) / SIGTERM (15)


def parse_set(items: list[str]) -> dict:
    """``--set KEY=VALUE`` items (VALUE read as YAML) as a config-override dict; ConfigError naming
    the item for a missing ``=``, an empty field name, a VALUE that is not YAML, or an item that
    sets a field inside one an earlier item set to a plain value (``a=1`` then ``a.b=2``)."""
    out: dict = {}
    given: dict[str, str] = {}  # key -> the item that set it
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. sitl.world=empty_room")
        k, v = item.split("=", 1)
        k = k.strip()
        if not k or not all(part.strip() for part in k.split(".")):
            raise ConfigError(f"--set {item!r}: empty field name in {k!r} (want KEY=VALUE, e.g. sitl.world=empty_room)")
        try:
            value = load_yaml(v)
        except yaml.YAMLError as err:
            raise ConfigError(f"--set {item!r}: the value is not valid YAML ({yaml_problem(err)})") from None
        parts = k.split(".")
        for i in range(1, len(parts)):
            prefix = ".".join(parts[:i])
            if prefix in out and not isinstance(out[prefix], dict):
                raise ConfigError(f"--set {item!r}: {prefix} is set to {out[prefix]!r} by --set {given[prefix]!r}, "
                                  "so it has no fields to set")
        out[k] = value
        given[k] = item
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
    cfg = load_config(args.config, overrides)
    if (hasattr(args, "gui") and cfg.backend == "sitl" and cfg.sitl.gui and sys.platform.startswith("linux")
            and not os.environ.get("DISPLAY")):
        # PyBullet's window needs X11; without it its C library ends the process (exit 1, "cannot
        # connect to X server"), which would look like a failed flight
        raise ConfigError(f"{'--gui' if args.gui else 'sitl.gui'}: no display to open the PyBullet window on "
                          "(DISPLAY is not set); fly without it")
    return cfg


def _check_no_overlap(json_path: str | None, log_path: str | None, run_dir: Path | None) -> None:
    """--json and --log must not name each other's file, nor a run-folder file other than their own
    (the summary may be summary.json, the log flightlog.csv): one would overwrite the other."""
    from gatenav.mission.runner.outputs import RUN_FILES

    own = {"--json": "summary.json", "--log": "flightlog.csv"}
    taken: dict[Path, str] = {}
    if run_dir is not None:
        taken = {(run_dir / name).resolve(): f"--out's {name}" for name in RUN_FILES}
    for option, path in (("--json", json_path), ("--log", log_path)):
        if path is None:
            continue
        p = Path(path).resolve()
        other = taken.get(p)
        if other is not None and other != f"--out's {own[option]}":
            raise ConfigError(f"{option} {path}: the same file as {other}")
        taken[p] = option


def cmd_fly(args) -> int:
    from gatenav.mission.runner import exit_code, run_mission, write_summary
    from gatenav.mission.runner.interrupt import StopSignals
    from gatenav.mission.runner.outputs import check_output_path

    cfg = _load(args)
    out = None if args.quiet else sys.stdout
    run_dir = None
    if not args.no_outputs:
        run_dir = Path(args.out) if args.out is not None else Path("runs") / time.strftime("%Y%m%d-%H%M%S")
    # every output path before anything is built: a flight must not end with nowhere to write
    if run_dir is not None:  # the raw text: Path("") would be the current folder
        check_output_path("--out", args.out if args.out is not None else run_dir, folder=True)
    for option, path in (("--json", args.json), ("--log", args.log)):
        if path is not None:
            check_output_path(option, path)
    _check_no_overlap(args.json, args.log, run_dir)
    # run_mission holds the stop signals while it flies and writes the run folder; these handlers
    # cover the rest (a signal after it is only told to wait), so --json is written all the same
    with StopSignals() as stop:
        summary = run_mission(cfg, out=out, log_csv=args.log, run_dir=run_dir)
        stop.stage = "finishing"
        if args.json is not None:
            try:
                write_summary(summary, args.json)
            except OSError as err:  # checked before take-off: the disk filled or the folder went since
                raise ConfigError(f"--json {args.json}: cannot write ({err.strerror or err})") from None
        keys = ("outcome", "interrupted_by", "sim_time_s", "wall_time_s", "real_time_factor", "crashed", "distance_m",
                "peak_speed_mps", "estimator_rms_error_m", "hover_height_rms_error_m", "gates_passed", "collisions",
                "mission_success", "time_per_gate_s", "detector", "land_reason", "run_dir")
        print("summary:")
        for k in keys:
            if k in summary:
                print(f"  {k}: {summary.get(k)}")
    if summary["outcome"] == "interrupted":
        return exit_code(summary["interrupted_by"])
    short = summary.get("log_write_errors") or {}
    for path, why in short.items():  # the flight went on without that file: its log is short
        print(f"gatenav: --log {path}: the flight log stopped being written in flight ({why})", file=sys.stderr)
    failed = summary["crashed"] or summary["outcome"] != "landed" or bool(short)
    return EXIT_FLIGHT_FAILED if failed else EXIT_OK


def cmd_experiment(args) -> int:
    from gatenav.experiment import builtin_names, load_experiment, run_experiment

    names = builtin_names() if args.experiment == "all" else [args.experiment]
    if args.ray_address is not None and args.executor != "ray":
        raise ConfigError("--ray-address: only with --executor ray")
    if args.experiment == "all" and args.out is not None:
        raise ConfigError("--out: not with 'all' (each built-in writes runs/experiments/<name>)")
    exps = [load_experiment(n) for n in names]  # every file checked before anything flies
    extra = parse_set(args.set or [])
    failed = 0
    for exp in exps:
        out = Path(args.out) if args.out is not None else Path("runs") / "experiments" / exp.name
        res = run_experiment(exp, out, workers=args.workers, executor=args.executor, ray_address=args.ray_address,
                             retry_failed=args.retry_failed, seeds=args.seeds, limit=args.limit, extra=extra,
                             progress=sys.stderr)
        bad = [r for r in res["records"] if r["status"] != "ok"]
        failed += len(bad)
        print(f"experiment {exp.name}: {res['flights']} flights ({res['flown']} flown, {res['skipped']} from an earlier "
              f"run, {len(bad)} failed); {out / 'table.md'}")
        if res["note"]:
            print(f"gatenav: {res['note']}", file=sys.stderr)
        print((out / "table.md").read_text(), end="")
    return EXIT_FLIGHT_FAILED if failed else EXIT_OK


def cmd_compare(args) -> int:
    from gatenav.mission.runner.experiment.compare import DEFAULT_FIELDS, compare, format_table

    cmp, rows = compare(args.a_source, args.b_source, axis=args.axis, a_value=args.a, b_value=args.b,
                        fields=args.field or DEFAULT_FIELDS)
    if args.json:
        print(json.dumps({"compared": cmp.label, "unpaired": list(cmp.unpaired), "failed": list(cmp.failed),
                          "rows": rows}, indent=1))
    else:
        print(format_table(cmp, rows), end="")
    return EXIT_OK


def cmd_config_check(args) -> int:
    cfg = _load(args)
    notes = check_references(cfg, args.config)  # the world, the weights, ... (ConfigError naming the field)
    print(f"{args.config}: ok (backend {cfg.backend}; {'; '.join(notes)})")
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
    from gatenav.hal.aideck.uart_tools import sniff, stop_on_sigterm

    try:
        with stop_on_sigterm():  # SIGTERM ends it as Ctrl-C does: the counters, exit 0
            stats = sniff(args.url, args.baud, sys.stdout, raw=args.raw, duration_s=args.duration, count=args.count,
                          announce=_uart_announce, reconnect=args.reconnect)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    lost = stats.pop("link_lost", None)
    _print_counters(stats)
    if lost is not None:  # the peer went away: one line, exit 1 (--reconnect connects again instead)
        print(f"gatenav: uart sniff: {args.url}: {lost} after {stats['messages']} messages", file=sys.stderr)
        return EXIT_FLIGHT_FAILED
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


class _Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors (exit 2): the usage is a ``--help`` away. Every
    subcommand's parser is one of these (add_parser makes its subparsers of the parent's class)."""

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _number(kind, low: float, strict: bool, what: str):
    """An argparse type: a finite ``kind`` (int or float) above ``low`` (``strict``) or at least it."""

    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not math.isfinite(v) or (v <= low if strict else v < low):
            raise argparse.ArgumentTypeError(f"must be {'>' if strict else '>='} {low:g}, got {text}")
        return v

    parse.__name__ = what  # argparse names the type in its messages
    return parse


_positive_int = _number(int, 0, True, "a whole number")
_non_negative_int = _number(int, 0, False, "a whole number")
_positive_float = _number(float, 0.0, True, "a number")
_non_negative_float = _number(float, 0.0, False, "a number")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="gatenav", description="Gate-to-gate navigation for nano-drones.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def common(p, with_seed=True):
        p.add_argument("--config", "-c", default=str(DEFAULT_CONFIG), help="YAML config (default: configs/sitl.yaml)")
        p.add_argument("--set", action="append", metavar="KEY=VALUE",
                       help="override a config field, e.g. --set sitl.world=empty_room (repeatable)")
        if with_seed:
            p.add_argument("--seed", type=_non_negative_int, help="random seed, >= 0 (overrides the config's)")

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

    ex = sub.add_parser("experiment", help="fly a grid of flights and tabulate them (docs/experiments.md)",
                        description="Fly an experiment (a YAML file, or a built-in: configs/experiments/NAME.yaml, "
                        "or 'all'): every flight's run folder, results.jsonl, table.md, table.json, plots/. "
                        "A rerun flies only what results.jsonl lacks. Exit 1 if a flight failed.")
    ex.add_argument("experiment", metavar="EXPERIMENT", help="an experiment file, a built-in's name, or all")
    ex.add_argument("--out", metavar="DIR", help="output folder (default: runs/experiments/<name>)")
    ex.add_argument("--workers", type=_non_negative_int, default=1, metavar="N",
                    help="flights at once, each in its own process (0: in this process; default 1)")
    ex.add_argument("--executor", choices=("local", "ray"), default="local", help="local process pool or Ray tasks")
    ex.add_argument("--ray-address", metavar="ADDR", help="with --executor ray: the cluster (default: a local one)")
    ex.add_argument("--retry-failed", action="store_true", help="fly failed and crashed flights again")
    ex.add_argument("--seeds", type=_positive_int, metavar="N", help="only the first N seeds of the grid")
    ex.add_argument("--limit", type=_positive_int, metavar="N", help="only the first N flights of the grid")
    ex.add_argument("--set", action="append", metavar="KEY=VALUE", help="a config override on every flight (repeatable)")
    ex.set_defaults(func=cmd_experiment)

    cp = sub.add_parser("compare", help="two configurations flown on the same seeds, flight by flight",
                        description="Pair the flights of two experiment folders (or of one folder's cells that differ "
                        "in --axis) by seed and the axes they share; per cell and field, the mean of B - A with a 95 %% "
                        "bootstrap interval, and how many pairs B is above, level with or below A "
                        "(gatenav/mission/runner/experiment/compare.py).")
    cp.add_argument("a_source", metavar="A", help="an experiment folder (results.jsonl) or the file")
    cp.add_argument("b_source", metavar="B", nargs="?", help="a second one (default: compare within A by --axis)")
    cp.add_argument("--axis", metavar="NAME", help="the axis compared (needed with one source)")
    cp.add_argument("--a", metavar="VALUE", help="with one source: the axis's value of side A (default: its first)")
    cp.add_argument("--b", metavar="VALUE", help="with one source: the axis's value of side B (default: its second)")
    cp.add_argument("--field", action="append", metavar="F",
                    help="a figure of each flight (repeatable; default gates_passed and collisions); a dotted path "
                    "reads the flight's summary.json, e.g. backend_report.gap8.in_flight_median_frame_rmse_px")
    cp.add_argument("--json", action="store_true", help="print the rows as JSON")
    cp.set_defaults(func=cmd_compare)

    cfg = sub.add_parser("config", help="check or show a config", description="Validate or print a config file.")
    cfg_sub = cfg.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    chk = cfg_sub.add_parser("check", help="validate a config file and load what it names",
                             description="Validate a config and load what it names, as a flight would before take-off: "
                             "the SITL's world (and whether the start position is free), the detector's weights, "
                             "the renderer, key files. Exit 2 with one line naming the bad field.")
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
        p.add_argument("--baud", type=_positive_int, default=576000, help="baud rate for device paths (default 576000, CPX)")

    sn = uart_sub.add_parser("sniff", help="decode a live link and print detections and counters",
                             description="Decode a live link; print every message, then the decoder's counters. "
                             "Exit 1 if the peer goes away (closed, reset, unplugged), unless --reconnect.")
    sn.add_argument("url")
    baud(sn)
    sn.add_argument("--raw", action="store_true", help="also print every chunk of bytes in hex")
    sn.add_argument("--duration", type=_positive_float, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    sn.add_argument("--count", type=_positive_int, metavar="N", help="stop after N messages")
    sn.add_argument("--reconnect", action="store_true",
                    help="when the peer goes away, say so and connect again (default: report it and exit 1)")
    sn.set_defaults(func=cmd_uart_sniff)
    rec = uart_sub.add_parser("record", help="capture a link to a file",
                              description="Capture a link to a JSON-lines file with the arrival time of every chunk.")
    rec.add_argument("url")
    rec.add_argument("file")
    baud(rec)
    rec.add_argument("--duration", type=_positive_float, metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    rec.set_defaults(func=cmd_uart_record)
    rep = uart_sub.add_parser("replay", help="play a capture back with its original timing",
                              description="Write a capture's bytes to URL with their original timing.")
    rep.add_argument("file")
    rep.add_argument("url")
    baud(rep)
    rep.add_argument("--speed", type=_positive_float, default=1.0, help="time scale (2 = twice as fast)")
    rep.add_argument("--wait", type=_non_negative_float, default=10.0, metavar="S",
                     help="with tcp-listen://, wait up to S seconds for a client before starting (default 10)")
    rep.set_defaults(func=cmd_uart_replay)

    from gatenav.perception.offline.datasets.cli import register as register_dataset

    register_dataset(sub, config_renderer=lambda: load_config(None).sitl.sensors.camera.renderer)
    __import__("gatenav.perception.offline.cli", fromlist=["register"]).register(sub)  # train, eval, thresholds, heads, quantize, export

    worlds = sub.add_parser("worlds", help="list the shipped SITL worlds", description="List the shipped SITL worlds.")
    worlds.set_defaults(func=cmd_worlds)
    return parser


# the output paths of the tools (argparse dest, the option as the user wrote it, a folder?), checked
# before the command starts, so a long run never ends with nowhere to write (fly checks its own)
_OUTPUT_PATHS = {
    "uart record": (("file", "FILE", False),),
    "dataset generate": (("out", "--out", True),),
    "dataset inspect": (("sheet", "--sheet", False),),
    "train": (("out", "--out", True),),
    "eval": (("json", "--json", False),),
    "export": (("out", "--out", False),),
    "thresholds": (("out", "--out", False),),
    "heads": (("out", "--out", False),),
    "quantize": (("out", "--out", False),),
}


def _check_output_paths(args) -> None:
    from gatenav.mission.runner.outputs import check_output_path

    name = " ".join(x for x in (args.command, getattr(args, f"{args.command}_command", None)) if x)
    for dest, option, folder in _OUTPUT_PATHS.get(name, ()):
        path = getattr(args, dest, None)
        if path is not None:
            check_output_path(option, path, folder=folder)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        _check_output_paths(args)
        return args.func(args)
    except ConfigError as err:
        print(f"gatenav: {err}", file=sys.stderr)
        return EXIT_USAGE
    except ConnectionError as err:  # the vehicle did not answer: nothing flew, the user checks the link
        print(f"gatenav: {err} (is the vehicle on and the link in the config right?)", file=sys.stderr)
        return EXIT_FLIGHT_FAILED
    except KeyboardInterrupt as err:  # Ctrl-C, or fly's stop signal before take-off (runner.Interrupted)
        print(f"gatenav: {err or 'interrupted'}", file=sys.stderr)
        return getattr(err, "exit_code", EXIT_SIGINT)
    except Exception as err:  # one line for users, the traceback with --debug
        if args.debug:
            raise
        print(f"gatenav: internal error: {type(err).__name__}: {err} (rerun with --debug for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
