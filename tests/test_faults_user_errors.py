"""User mistakes (issue 16, "Errors that are the user's to fix"): every one exits 2 with one line
naming what to fix, none is accepted, none is an internal error (exit 3); valid edge values pass.

Each case is a command line run through ``gatenav.cli.main`` in this process (a few through a real
``python -m gatenav.cli`` process, to see the whole stderr), with the text the one line must hold:
the field (``mission.gates.turn_deg:``), the option (``argument --seed:``) or the ``--set`` item.
No case flies: ``config check`` and argument errors only, and the ``fly`` cases fail before take-off.

``python tests/test_faults_user_errors.py`` prints the table (case, exit code, the first line).
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from gatenav.cli import main
from gatenav.config import DEFAULT_CONFIG, REPO_ROOT
from gatenav.perception.model_files import WEIGHTS_DIR
from gatenav.sitl.world import WORLDS_DIR

CONFIGS = REPO_ROOT / "configs"
SCRIPTED = str(CONFIGS / "scripted.yaml")
CRAZYFLIE = str(CONFIGS / "crazyflie_sitl.yaml")
MAVLINK = str(CONFIGS / "mavlink_sitl.yaml")


def make_files(d: Path) -> dict[str, str]:
    """The bad (and a few good) inputs the cases name as ``{key}``."""
    d.mkdir(parents=True, exist_ok=True)
    (d / "file.txt").write_text("not a config, a capture or a dataset\n")
    (d / "dir").mkdir(exist_ok=True)
    (d / "list.yaml").write_text("- sitl\n- mission\n")
    (d / "scalar.yaml").write_text("5\n")
    (d / "badyaml.yaml").write_text("sitl: [unclosed\n")
    (d / "latin1.yaml").write_bytes(b"seed: 1  # caf\xe9\n")
    (d / "dup.yaml").write_text("mission:\n  kind: gates\nseed: 1\nseed: 2\n")
    (d / "scalar_section.yaml").write_text("sitl: 5\n")
    (d / "seed3.yaml").write_text("seed: 3\n")
    (d / "empty.yaml").write_text("# every default\n")
    world = yaml.safe_load((WORLDS_DIR / "two_gates.yaml").read_text())
    world["gates"][0]["position_m"] = [50.0, 0.0]
    (d / "world_outside.yaml").write_text(yaml.safe_dump(world))
    world["gates"][0]["position_m"] = [1.5, 0.0]
    world["gates"][0]["yaw_deg"] = float("nan")
    (d / "world_nan.yaml").write_text(yaml.safe_dump(world))
    (d / "trunc.onnx").write_bytes((WEIGHTS_DIR / "frontnet_int8.onnx").read_bytes()[:5000])
    (d / "trunc.pt").write_bytes((WEIGHTS_DIR / "frontnet.pt").read_bytes()[:5000])
    (d / "bad.key").write_text("not 32 bytes\n")
    (d / "good.key").write_text("ab" * 32 + "\n")
    (d / "ds").mkdir(exist_ok=True)  # passes the CLIs' "is it a dataset" check, which comes first
    (d / "ds" / "manifest.json").write_text("{}\n")
    return {"tmp": str(d), "file": str(d / "file.txt"), "dir": str(d / "dir"), "ds": str(d / "ds"),
            "frontnet_pt": str(WEIGHTS_DIR / "frontnet.pt"), **{p.stem.replace(".", "_"): str(p) for p in d.iterdir()},
            "trunc_onnx": str(d / "trunc.onnx"), "trunc_pt": str(d / "trunc.pt")}


def check(*sets: str, config: str | None = None) -> list[str]:
    """``gatenav config check [-c CONFIG] --set S ...``"""
    return ["config", "check", *(["--config", config] if config else []), *(a for s in sets for a in ("--set", s))]


# (case, argv, what the one line must contain)
ERRORS: list[tuple[str, list[str], str]] = [
    # --- numbers that must be finite (the issue's silent accepts and exit 3s)
    ("turn_deg nan", check("mission.gates.turn_deg=nan"), "mission.gates.turn_deg: Input should be a finite number"),
    ("start yaw nan", check("sitl.start.yaw_deg=.nan"), "sitl.start.yaw_deg: Input should be a finite number"),
    ("ibvs gain inf", check("control.ibvs.gain=.inf"), "control.ibvs.gain: Input should be a finite number"),
    ("pwm2rpm_scale nan", check("sitl.vehicle.pwm2rpm_scale=nan"), "sitl.vehicle.pwm2rpm_scale:"),
    ("start position nan", check("sitl.start.position_m=[0, .nan]"), "sitl.start.position_m.1:"),
    ("camera mount inf", check("sitl.sensors.camera.mount_position_m=[.inf, 0, 0]"),
     "sitl.sensors.camera.mount_position_m.0:"),
    ("crazyflie param nan", check("crazyflie.params={stabilizer.estimator: .nan}", config=CRAZYFLIE),
     "crazyflie.params.stabilizer.estimator:"),
    ("script vx inf", check("mission.script=[{name: x, duration_s: 1, vx: .inf}]", config=SCRIPTED),
     "mission.script.0.vx:"),
    ("firmware gain nan", check("sitl.firmware.pos_z.kp=nan"), "sitl.firmware.pos_z.kp:"),
    ("search timeout nan", check("mission.gates.search_timeout_s=.nan"), "mission.gates.search_timeout_s:"),
    ("fault time nan", check("sitl.faults.inject=[{at_s: .nan, kind: uart_drop}]"), "sitl.faults.inject.0.at_s:"),
    # --- cross-field checks
    ("min height above max", check("mission.gates.min_height_m=2.0"), "mission.gates.min_height_m: 2.0 m is above"),
    ("takeoff outside band", check("mission.takeoff_height_m=1.9"), "mission.takeoff_height_m: 1.9 m is outside"),
    ("takeoff into ceiling", check("mission.takeoff_height_m=3.5", config=SCRIPTED), "mission.takeoff_height_m:"),
    ("script into floor", check("mission.script=[{name: down, duration_s: 1, climb_m: -2}]", config=SCRIPTED),
     "mission.script.0.climb_m:"),
    ("script into ceiling", check("mission.script=[{name: up, duration_s: 2, climb_m: 2.5}]", config=SCRIPTED),
     "mission.script.0.climb_m:"),
    ("crop 0x0", check("sitl.sensors.camera.crop_size=[0,0]"), "sitl.sensors.camera.crop_size: width and height"),
    ("crop beyond sensor", check("sitl.sensors.camera.crop_size=[400,100]"),
     "sitl.sensors.camera.crop_size: [400, 100] does not fit"),
    ("sensor 0 wide", check("sitl.sensors.camera.sensor_size=[0,244]"), "sitl.sensors.camera.sensor_size:"),
    ("flight camera 0 high", check("control.camera.image_size=[160,0]"), "control.camera.image_size:"),
    ("flight camera is not the SITL's", check("sitl.sensors.camera.output=full", "sitl.gap8.detector=oracle"),
     "control.camera.image_size: [160, 160] is not the SITL camera's [324, 244]"),
    ("network on a full frame", check("sitl.sensors.camera.output=full", "control.camera.image_size=[324, 244]"),
     "sitl.sensors.camera.output: gap8.detector 'cnn' takes 160x160 frames"),
    ("rate off the physics grid", check("sitl.firmware.position_rate_hz=77"),
     "sitl.firmware.position_rate_hz: 77 Hz must divide sitl.physics.rate_hz"),
    ("imu rate off the grid", check("sitl.sensors.imu.rate_hz=300"), "sitl.sensors.imu.rate_hz:"),
    ("watchdog order", check("sitl.firmware.watchdog_shutdown_s=0.1"), "sitl.firmware.watchdog_shutdown_s:"),
    ("negative pid gain", check("sitl.firmware.roll_rate.kp=-1"), "sitl.firmware.roll_rate.kp:"),
    ("thrust beyond uint16", check("sitl.firmware.thrust_min=70000"), "sitl.firmware.thrust_min:"),
    ("battery flag off the curve", check("sitl.battery.low_voltage=5"), "sitl.battery.low_voltage:"),
    ("vehicle cannot hover", check("sitl.vehicle.bare_mass_kg=1.0"), "sitl.vehicle: cannot hover"),
    ("zero collision box", check("sitl.vehicle.collision_box_m=[0.1, 0, 0.03]"), "sitl.vehicle.collision_box_m:"),
    ("ibvs band inverted", check("control.ibvs.lateral_none_beyond_m=1"), "control.ibvs.lateral_none_beyond_m:"),
    ("ibvs corners off image", check("control.ibvs.desired_distance_m=0.2"), "control.ibvs: the desired corners"),
    ("gate opening negative", check("control.ibvs.gate_opening_m=[0.8, -1]"), "control.ibvs.gate_opening_m:"),
    ("turn over a circle", check("mission.gates.turn_deg=720"), "mission.gates.turn_deg:"),
    ("flow floor 0", check("sitl.sensors.flow.min_height_m=0"), "sitl.sensors.flow.min_height_m:"),
    ("int8 in torch", check("sitl.gap8.runtime=torch"), "sitl.gap8.runtime: torch runs float weights only"),
    ("weights for the oracle", check("sitl.gap8.detector=oracle", f"sitl.gap8.weights={WEIGHTS_DIR}/frontnet.onnx"),
     "sitl.gap8.weights:"),
    ("network on blank frames", check("sitl.sensors.camera.render=false"), "sitl.gap8.detector: 'cnn' looks at pixels"),
    ("seed -1 in the config", check("seed=-1"), "seed: Input should be greater than or equal to 0"),
    # --- what the config names, loaded by config check
    ("unknown world", check("sitl.world=nope"), "sitl.world: cannot read"),
    ("world with a gate outside", check("sitl.world={world_outside}"), "sitl.world: world error in world_outside.yaml: gates.0"),
    ("world with a nan", check("sitl.world={world_nan}"), "gates.0.yaw_deg: Input should be a finite number"),
    ("world is a folder", check("sitl.world={dir}/"), "sitl.world: cannot read"),
    ("start outside the room", check("sitl.start.position_m=[9, 9]"), "sitl.start.position_m: [9.0, 9.0] is outside the room"),
    ("start on an object", check("sitl.start.position_m=[-0.5, 2.0]"), "sitl.start.position_m: [-0.5, 2.0] is on object 'cabinet'"),
    ("start under a gate", check("sitl.start.position_m=[1.5, 0]"), "is under gate 'gate_a'"),
    ("start too few values", check("sitl.start.position_m=[1]"), "sitl.start.position_m: too few values"),
    ("truncated int8 weights", check("sitl.gap8.weights={trunc_onnx}"), "sitl.gap8.weights: "),
    ("truncated torch weights", check("sitl.gap8.weights={trunc_pt}", "sitl.gap8.precision=float"), "sitl.gap8.weights: "),
    ("missing weights", check("sitl.gap8.weights={tmp}/nope.onnx"), "sitl.gap8.weights: no weights at"),
    ("weights of another model", check("sitl.gap8.detector=fcnn", f"sitl.gap8.weights={WEIGHTS_DIR}/frontnet_int8.onnx"),
     "sitl.gap8.weights: "),
    ("unknown detector", check("sitl.gap8.detector=yolo"), "sitl.gap8.detector: unknown detector 'yolo'"),
    ("unknown renderer", check("sitl.sensors.camera.renderer=nope"), "sitl.sensors.camera.renderer: unknown renderer"),
    ("mavlink output not host:port", check("sitl.mavlink.outputs=[nope]"), "sitl.mavlink.outputs:"),
    ("missing signing key", check("sitl.mavlink.signing_key_file={tmp}/nope.key", config=MAVLINK),
     "sitl.mavlink.signing_key_file: cannot read"),
    ("bad signing key", check("mavlink.signing_key_file={bad}", config=MAVLINK), "mavlink.signing_key_file: "),
    ("tlog in a file", check("sitl.mavlink.tlog={file}/x.tlog", config=MAVLINK), "sitl.mavlink.tlog "),
    ("bad mavlink connection", check("mavlink.connection=nope://", config=MAVLINK), "mavlink.connection:"),
    ("bad cflib uri", check("crazyflie.uri=nope", config=CRAZYFLIE), "crazyflie.uri: 'nope' is not a cflib link URI"),
    ("bad uart protocol", check("crazyflie.aideck_uart_url=nope://x", config=CRAZYFLIE), "crazyflie.aideck_uart_url:"),
    ("gates without the uart", check("crazyflie.aideck_uart_url=null", config=CRAZYFLIE), "crazyflie.aideck_uart_url:"),
    ("unknown backend", check("backend=gazebo"), "backend: unknown backend 'gazebo'"),
    ("unknown mission kind", check("mission.kind=nope"), "mission.kind: unknown mission kind"),
    ("unknown key", check("sitl.sensorz.x=1"), "sitl.sensorz: unknown key (allowed:"),
    ("not a number", check("sitl.physics.rate_hz=fast"), "sitl.physics.rate_hz: Input should be a valid number"),
    ("zero rate", check("sitl.estimator.rate_hz=0"), "sitl.estimator.rate_hz: Input should be greater than 0"),
    ("port beyond 65535", check("sitl.uart.port=70000"), "sitl.uart.port:"),
    ("negative fault time", check("sitl.crtp.silence_after_s=-1"), "sitl.crtp.silence_after_s:"),
    # --- the config file itself
    ("missing config", ["config", "check", "--config", "{tmp}/nope.yaml"], "cannot read"),
    ("config is a folder", ["config", "check", "--config", "{dir}"], "cannot read"),
    ("config not YAML", ["config", "check", "--config", "{badyaml}"], "not valid YAML (line 2"),
    ("config not UTF-8", ["config", "check", "--config", "{latin1}"], "is not a text (UTF-8) file"),
    ("duplicate key", ["config", "check", "--config", "{dup}"], "duplicate key 'seed'"),
    ("list config", ["config", "check", "--config", "{list}"], "must hold a mapping of sections, got list"),
    ("list config with --set", check("seed=1", config="{list}"), "must hold a mapping of sections, got list"),
    ("scalar config", ["config", "show", "--config", "{scalar}"], "must hold a mapping of sections, got int"),
    ("--set into a scalar section", check("sitl.world=empty_room", config="{scalar_section}"),
     "sitl: is 5 in the file, not a section"),
    ("--set into a scalar field", check("seed.x=1", config="{seed3}"), "seed: is 3 in the file, not a section"),
    # --- --set items
    ("--set YAML syntax error", check("sitl.world=["), "--set 'sitl.world=[': the value is not valid YAML"),
    ("--set YAML error, show", ["config", "show", "--set", "a={b"], "--set 'a={b': the value is not valid YAML"),
    ("--set no =", check("sitl.world"), "--set 'sitl.world': expected KEY=VALUE"),
    ("--set empty key", check("=1"), "--set '=1': empty field name"),
    ("--set empty part", check("sitl..world=x"), "--set 'sitl..world=x': empty field name"),
    ("--set trailing dot", check("sitl.=x"), "--set 'sitl.=x': empty field name"),
    ("--set into a set scalar", check("sitl.physics=1", "sitl.physics.rate_hz=2"),
     "--set 'sitl.physics.rate_hz=2': sitl.physics is set to 1 by --set 'sitl.physics=1'"),
    ("--set duplicate key in value", check("sitl.start={yaw_deg: 1, yaw_deg: 2}"), "duplicate key 'yaw_deg'"),
    ("--set non-mapping section", check("sitl.physics=5"), "sitl.physics: Input should be a valid dictionary"),
    # --- arguments of the other subcommands
    ("uart --count -1", ["uart", "sniff", "loop://", "--count", "-1"], "argument --count: must be > 0"),
    ("uart --duration -1", ["uart", "sniff", "loop://", "--duration", "-1"], "argument --duration: must be > 0"),
    ("uart --duration nan", ["uart", "sniff", "loop://", "--duration", "nan"], "argument --duration:"),
    ("uart --baud 0", ["uart", "sniff", "loop://", "--baud", "0"], "argument --baud: must be > 0"),
    ("uart --count word", ["uart", "sniff", "loop://", "--count", "many"], "argument --count: expected a whole number"),
    ("uart bad url", ["uart", "sniff", "nope://x", "--duration", "0.1"], "cannot open UART 'nope://x'"),
    ("uart listen port > 65535", ["uart", "sniff", "tcp-listen://127.0.0.1:99999", "--duration", "0.1"],
     "bad endpoint 'tcp-listen://127.0.0.1:99999'"),
    ("uart record to a folder", ["uart", "record", "loop://", "{dir}", "--duration", "0.1"], "FILE {dir}: is a folder"),
    ("uart record under a file", ["uart", "record", "loop://", "{file}/x.jsonl"], "FILE {file}/x.jsonl: "),
    ("uart replay missing", ["uart", "replay", "{tmp}/nope.jsonl", "loop://"], "cannot read capture"),
    ("uart replay not a capture", ["uart", "replay", "{file}", "loop://"], "not a gatenav-uart-capture file"),
    ("uart replay --speed 0", ["uart", "replay", "{file}", "loop://", "--speed", "0"], "argument --speed: must be > 0"),
    ("uart replay --wait -1", ["uart", "replay", "{file}", "loop://", "--wait", "-1"], "argument --wait: must be >= 0"),
    ("dataset --n -1", ["dataset", "generate", "--domain", "lab", "--n", "-1", "--out", "{tmp}/d"], "argument --n:"),
    ("dataset --seed -1", ["dataset", "generate", "--domain", "lab", "--n", "1", "--out", "{tmp}/d", "--seed", "-1"],
     "argument --seed: must be in 0.."),
    ("dataset --out under a file", ["dataset", "generate", "--domain", "lab", "--n", "1", "--out", "{file}/d"],
     "--out {file}/d: "),
    ("dataset --out a file", ["dataset", "generate", "--domain", "lab", "--n", "1", "--out", "{file}"],
     "--out {file}: exists and is not a folder"),
    ("dataset --mix short", ["dataset", "generate", "--domain", "lab", "--n", "1", "--out", "{tmp}/d", "--mix", "1,2"],
     "--mix '1,2'"),
    ("dataset --distance inverted", ["dataset", "generate", "--domain", "lab", "--n", "1", "--out", "{tmp}/d",
                                     "--distance", "4,1"], "distance_m"),
    ("inspect missing", ["dataset", "inspect", "{tmp}/nope"], "is not a directory"),
    ("inspect --sheet a folder", ["dataset", "inspect", "{ds}", "--sheet", "{dir}"], "--sheet {dir}: is a folder"),
    ("inspect --sheet not an image", ["dataset", "inspect", "{ds}", "--sheet", "{tmp}/sheet.txt"],
     "--sheet {tmp}/sheet.txt: not an image file name"),
    ("train not a dataset", ["train", "cnn", "--train", "{dir}", "--out", "{tmp}/t"], "is not a gate dataset"),
    ("train --out a file", ["train", "cnn", "--train", "{ds}", "--out", "{file}"], "--out {file}: exists and is not a folder"),
    ("train --seed -1", ["train", "cnn", "--train", "{ds}", "--out", "{tmp}/t", "--seed", "-1"], "argument --seed:"),
    ("train --lr inf", ["train", "cnn", "--train", "{ds}", "--out", "{tmp}/t", "--lr", "inf"], "argument --lr:"),
    ("train --epochs 0", ["train", "cnn", "--train", "{ds}", "--out", "{tmp}/t", "--epochs", "0"], "argument --epochs:"),
    ("train --device nope", ["train", "cnn", "--train", "{ds}", "--out", "{tmp}/t", "--device", "nope"],
     "--device 'nope': not a torch device"),
    ("train unknown model", ["train", "yolo", "--train", "{ds}", "--out", "{tmp}/t"], "argument model: invalid choice"),
    ("train --init truncated", ["train", "cnn", "--train", "{ds}", "--out", "{tmp}/t", "--init", "{trunc_pt}"],
     "trunc.pt"),
    ("eval --models empty", ["eval", "--lab-test", "{ds}", "--models", ","], "--models ',' names no model"),
    ("eval unknown model", ["eval", "--lab-test", "{ds}", "--models", "yolo"], "unknown model 'yolo'"),
    ("eval --json under a file", ["eval", "--lab-test", "{ds}", "--json", "{file}/t.json"], "--json {file}/t.json: "),
    ("export missing weights", ["export", "cnn", "--weights", "{tmp}/nope.pt", "--out", "{tmp}/x.onnx"], "no such file"),
    ("export truncated weights", ["export", "cnn", "--weights", "{trunc_pt}", "--out", "{tmp}/x.onnx"], "trunc.pt"),
    ("export --out a folder", ["export", "cnn", "--weights", "{frontnet_pt}", "--out", "{dir}"], "--out {dir}: is a folder"),
    ("quantize not weights", ["quantize", "cnn", "--weights", "{file}", "--calib", "{ds}", "--out", "{tmp}/q.onnx"],
     "--weights must be a .pt or a float .onnx"),
    ("quantize --n-calib 0", ["quantize", "cnn", "--weights", "{frontnet_pt}", "--calib", "{ds}", "--out", "{tmp}/q.onnx",
                              "--n-calib", "0"], "argument --n-calib:"),
    ("worlds extra argument", ["worlds", "extra"], "unrecognized arguments: extra"),
    ("unknown command", ["nope"], "argument COMMAND: invalid choice"),
    ("config without action", ["config"], "the following arguments are required: ACTION"),
    ("fly --seed -1", ["fly", "--seed", "-1", "--no-outputs"], "argument --seed: must be >= 0"),
    ("fly --duration word", ["fly", "--duration", "long", "--no-outputs"], "argument --duration:"),
    ("fly --detector yolo", ["fly", "--detector", "yolo", "--no-outputs"], "sitl.gap8.detector: unknown detector"),
    ("fly --duration nan", ["fly", "--duration", "nan", "--no-outputs"], "mission.gates.duration_s:"),
    ("fly missing config", ["fly", "--config", "{tmp}/nope.yaml", "--no-outputs"], "cannot read"),
    ("fly uart port in use", ["fly", "--no-outputs", "--set", "sitl.uart.transport=socket", "--set", "sitl.uart.port={busy_tcp}"],
     "sitl.uart: cannot listen on 127.0.0.1:{busy_tcp}"),
]

# the same mistakes through a real process: the whole of stderr is one line, no traceback
SUBPROCESS: list[tuple[str, list[str], str]] = [
    ("fly unknown world", ["fly", "--world", "nope", "--no-outputs"], "sitl.world: cannot read"),
    ("fly --out under a file", ["fly", "--out", "{file}/run"], "--out {file}/run: "),
    ("fly --json in /proc", ["fly", "--no-outputs", "--json", "/proc/gatenav/summary.json"], "--json /proc/gatenav/summary.json: "),
    ("fly crop 0x0", ["fly", "--no-outputs", "--set", "sitl.sensors.camera.crop_size=[0,0]"], "sitl.sensors.camera.crop_size:"),
    ("fly pwm2rpm nan", ["fly", "--no-outputs", "--set", "sitl.vehicle.pwm2rpm_scale=nan"], "sitl.vehicle.pwm2rpm_scale:"),
    ("fly crtp port in use", ["fly", "--no-outputs", "--detector", "oracle", "--set", "sitl.sensors.camera.render=false",
                              "--set", "sitl.crtp.enabled=true", "--set", "sitl.crtp.port={busy_udp}"],
     "sitl.crtp: cannot bind UDP 127.0.0.1:{busy_udp}"),
    ("fly --gui without a display", ["fly", "--no-outputs", "--gui"], "--gui: no display"),
    ("check --set YAML error", check("a=["), "--set 'a=['"),
    ("check list config with --set", check("seed=1", config="{list}"), "got list"),
    ("check --seed -1 equivalent", check("seed=-1"), "seed:"),
]

# valid edge values: config check accepts them (exit 0)
ACCEPTED: list[tuple[str, list[str]]] = [
    ("default config", ["config", "check"]),
    ("scripted", ["config", "check", "--config", SCRIPTED]),
    ("crazyflie over the SITL", ["config", "check", "--config", CRAZYFLIE]),
    ("mavlink over the SITL", ["config", "check", "--config", MAVLINK]),
    ("an empty file: every default", ["config", "check", "--config", "{empty}"]),
    ("no mission time limit (.inf)", check("mission.gates.duration_s=.inf")),
    ("oracle without range limit (.inf)", check("sitl.gap8.detector=oracle", "sitl.gap8.oracle.max_range_m=.inf")),
    ("no ibvs outliers (.inf)", check("control.ibvs.max_jump_px=.inf")),
    ("search until the battery ends (.inf)", check("mission.gates.search_timeout_s=.inf")),
    ("height band of zero width", check("mission.gates.min_height_m=1.0", "mission.gates.max_height_m=1.0",
                                        "mission.takeoff_height_m=1.0")),
    ("takeoff at the band's top", check("mission.takeoff_height_m=1.8")),
    ("crop = the whole sensor", check("sitl.sensors.camera.crop_size=[324, 244]", "control.camera.image_size=[324, 244]",
                                      "sitl.gap8.detector=oracle")),
    ("a full-sensor camera", check("sitl.sensors.camera.output=full", "sitl.gap8.detector=oracle",
                                   "control.camera.image_size=[324, 244]", "control.camera.principal_point_px=[161.5, 121.5]")),
    ("turn -360", check("mission.gates.turn_deg=-360")),
    ("turn 360", check("mission.gates.turn_deg=360")),
    ("seed 0", check("seed=0")),
    ("a huge seed", check(f"seed={2**40}")),
    ("physics at 1000 Hz", check("sitl.physics.rate_hz=1000")),
    ("position loop at the physics rate", check("sitl.firmware.position_rate_hz=500")),
    ("watchdog level = shutdown", check("sitl.firmware.watchdog_level_s=2.0")),
    ("thrust_min 0 and thrust_base 65535", check("sitl.firmware.thrust_min=0", "sitl.firmware.thrust_base=65535")),
    ("one gain of a PID, zero", check("sitl.firmware.pos_z.ki=0")),
    ("start 0.1 m from a wall", check("sitl.start.position_m=[3.9, 0.0]")),
    ("a world by path", check(f"sitl.world={WORLDS_DIR / 'empty_room.yaml'}")),
    ("the float network in torch", check("sitl.gap8.precision=float", "sitl.gap8.runtime=torch")),
    ("the dummy in torch at int8", check("sitl.gap8.detector=dummy", "sitl.gap8.runtime=torch")),
    ("weights given", check(f"sitl.gap8.weights={WEIGHTS_DIR / 'frontnet_int8.onnx'}")),
    ("a good signing key", check("mavlink.signing_key_file={good}", config=MAVLINK)),
    ("mavlink over a serial device", check("mavlink.connection=/dev/ttyACM0", config=MAVLINK)),
    ("mavlink over the tunnel", check("mavlink.aideck_uart_url=tunnel", config=MAVLINK)),
    ("mavlink output host:port", check("sitl.mavlink.outputs=['127.0.0.1:14550']")),
    ("--set merges into the file's section", check("sitl.start.yaw_deg=90")),
    ("--set a section then a field of it", check("sitl.physics={rate_hz: 1000}", "sitl.physics.rate_hz=500")),
    ("a quoted string value", check("sitl.world='two_gates'")),
    ("a climb that stays in the room", check("mission.script=[{name: up, duration_s: 2, climb_m: 1.5}]", config=SCRIPTED)),
    ("uart sniff, bounded", ["uart", "sniff", "loop://", "--duration", "0.05", "--count", "1"]),
]


def _sub(text: str, files: dict[str, str]) -> str:
    """``{key}`` -> the file's path (str.format would trip on the YAML braces of --set values)."""
    for key, path in files.items():
        text = text.replace("{" + key + "}", path)
    return text


def _fill(argv: list[str], files: dict[str, str]) -> list[str]:
    return [_sub(a, files) for a in argv]


def run_in_process(argv: list[str], capsys) -> tuple[int, str, str]:
    try:
        rc = main(argv)
    except SystemExit as ex:  # argparse's usage errors
        rc = ex.code
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def run_process(argv: list[str], cwd: str) -> tuple[int, str, str]:
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    env.pop("DISPLAY", None)  # headless, as CI: --gui has no window to open
    r = subprocess.run([sys.executable, "-m", "gatenav.cli", *argv], capture_output=True, text=True, timeout=120,
                       cwd=cwd, env=env)
    return r.returncode, r.stdout, r.stderr


def one_line(err: str) -> list[str]:
    """The lines of stderr that are gatenav's error: PyBullet's import banner (printed by its C
    library) and gatenav's own warnings (an unverified weight file) are not part of it."""
    return [line for line in err.splitlines()
            if line.strip() and not line.startswith(("pybullet build time:", "gatenav: warning:"))]


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, str]:
    with busy_ports() as ports:
        yield {**make_files(tmp_path_factory.mktemp("user_errors")), **ports}


@contextlib.contextmanager
def busy_ports():
    """A TCP and a UDP port of 127.0.0.1 held by someone else (this process)."""
    tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tcp.bind(("127.0.0.1", 0))
        tcp.listen(1)
        udp.bind(("127.0.0.1", 0))
        yield {"busy_tcp": str(tcp.getsockname()[1]), "busy_udp": str(udp.getsockname()[1])}
    finally:
        tcp.close()
        udp.close()


def test_the_table_is_the_issues_size():
    assert len(ERRORS) + len(SUBPROCESS) >= 62
    assert len({c for c, *_ in ERRORS + SUBPROCESS}) == len(ERRORS) + len(SUBPROCESS)  # ids are unique


@pytest.mark.parametrize("case, argv, needle", ERRORS, ids=[c for c, *_ in ERRORS])
def test_a_user_mistake_is_one_line_naming_it_and_exit_2(case, argv, needle, files, capsys):
    rc, out, err = run_in_process(_fill(argv, files), capsys)
    lines = one_line(err)
    assert rc == 2, (rc, out, err)
    assert len(lines) == 1, err
    assert "Traceback" not in err and "internal error" not in err
    assert _sub(needle, files) in lines[0], lines[0]


@pytest.mark.parametrize("case, argv, needle", SUBPROCESS, ids=[c for c, *_ in SUBPROCESS])
def test_a_user_mistake_in_a_real_process(case, argv, needle, files, tmp_path):
    rc, out, err = run_process(_fill(argv, files), str(tmp_path))
    assert rc == 2, (rc, out, err)
    assert len(one_line(err)) == 1, err  # pybullet's banner goes to stdout
    assert "Traceback" not in err and "internal error" not in err
    assert _sub(needle, files) in err, err
    assert not any(tmp_path.iterdir()), list(tmp_path.iterdir())  # it failed before writing anything


@pytest.mark.parametrize("case, argv", ACCEPTED, ids=[c for c, _ in ACCEPTED])
def test_a_valid_edge_value_is_accepted(case, argv, files, capsys):
    rc, out, err = run_in_process(_fill(argv, files), capsys)
    assert rc == 0, err
    if argv[:2] == ["config", "check"]:
        assert ": ok (backend " in out and "world " in out, out


def test_config_check_says_what_it_loaded(capsys):
    """config check loads the world and the network it names, and says so."""
    assert main(["config", "check"]) == 0
    out = capsys.readouterr().out
    assert "world two_gates: 2 gates" in out and "detector frontnet-int8" in out


def test_config_show_still_prints_every_default_and_infinity_round_trips(tmp_path, capsys):
    assert main(["config", "show", "--set", "mission.gates.duration_s=.inf"]) == 0
    shown = capsys.readouterr().out
    path = tmp_path / "shown.yaml"
    path.write_text(shown)
    from gatenav.config import load_config

    assert load_config(path).mission.gates.duration_s == float("inf")
    assert load_config(path).model_dump() == load_config(DEFAULT_CONFIG, {"mission.gates.duration_s": float("inf")}).model_dump()


def _table() -> str:  # pragma: no cover - the report's table, `python tests/test_faults_user_errors.py`
    import io
    import tempfile

    rows = []
    with tempfile.TemporaryDirectory() as td, busy_ports() as ports:
        files = {**make_files(Path(td)), **ports}

        for case, argv, _ in ERRORS:
            out, err = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                try:
                    rc = main(_fill(argv, files))
                except SystemExit as ex:
                    rc = ex.code
            lines = one_line(err.getvalue()) or one_line(out.getvalue())
            rows.append((case, rc, lines[0] if lines else ""))
        for case, argv, _ in SUBPROCESS:
            with tempfile.TemporaryDirectory() as cwd:
                rc, out, err = run_process(_fill(argv, files), cwd)
            lines = one_line(err) or one_line(out)
            rows.append((case + " (process)", rc, lines[0] if lines else ""))
        for case, argv in ACCEPTED:
            out, err = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                try:
                    rc = main(_fill(argv, files))
                except SystemExit as ex:
                    rc = ex.code
            lines = one_line(err.getvalue()) or one_line(out.getvalue())
            rows.append((case + " (accepted)", rc, lines[0] if lines else ""))
        text = "\n".join(f"| {c} | {rc} | `{first.replace(td, '$TMP')[:160]}` |" for c, rc, first in rows)
    return "| case | exit | first line |\n| --- | --- | --- |\n" + text


if __name__ == "__main__":  # pragma: no cover
    print(_table())


def test_python_dash_m_gatenav_is_the_command(tmp_path):
    """``python -m gatenav``, for an environment whose scripts are not on PATH: the same CLI and exit codes."""
    ok = subprocess.run([sys.executable, "-m", "gatenav", "fly", "--help"], capture_output=True, text=True,
                        cwd=tmp_path, timeout=120)
    assert ok.returncode == 0 and "--duration" in ok.stdout
    bad = subprocess.run([sys.executable, "-m", "gatenav", "fly", "--world", "no_such_world"], capture_output=True,
                         text=True, cwd=tmp_path, timeout=120)
    assert bad.returncode == 2 and "no_such_world" in bad.stderr and "Traceback" not in bad.stderr
