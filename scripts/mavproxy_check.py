"""Fly the SITL from MAVProxy, as a new user would, and say what MAVProxy made of it.

    python scripts/mavproxy_check.py [--transcript runs/mavproxy_transcript.txt]

Starts ``python -m gatenav.sitl.serve --config configs/mavlink_sitl.yaml`` (camera off, free ports),
then ``mavproxy.py --master udpout:... --no-state`` with its console on a pipe (no GUI, no map)
and types, with pauses: ``mode`` (the mode list), ``param fetch``, ``param show`` for the link-loss
and gain parameters, ``arm throttle``, ``takeoff 1.0``, a 6 s hover, ``mode LAND``, and waits for the
disarm. Prints a summary (the modes MAVProxy named, the parameters it showed, the ACKs, fence
messages, the vehicle's own texts) and exits 1 if an expected step is missing.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gatenav.config import REPO_ROOT  # noqa: E402
from gatenav.sitl.serve import ServeProcess  # noqa: E402

STEPS = [  # (command, seconds to wait after it)
    ("", 4.0),  # connect, first heartbeats, MAVProxy's own parameter download
    ("mode", 1.0),
    ("param fetch", 4.0),
    ("param show COM_OF_LOSS_T", 0.5),
    ("param show COM_DL_LOSS_T", 0.5),
    ("param show NAV_DLL_ACT", 0.5),
    ("param show COM_OBL_RC_ACT", 0.5),
    ("param show MPC_Z_P", 0.5),
    ("param show MC_ROLLRATE_P", 0.5),
    ("param set NAV_DLL_ACT 2", 1.0),
    ("param show NAV_DLL_ACT", 0.5),
    ("param set NAV_DLL_ACT 3", 1.0),
    ("arm throttle", 2.0),
    ("takeoff 1.0", 6.0),
    ("mode LOITER", 1.0),  # MAVProxy 1.8.75 + pymavlink 2.4.50 pass px4_map's tuple on: "not a float" (their bug)
    ("long DO_SET_MODE 1 4 3", 2.0),  # so the same as DO_SET_MODE by hand: custom, AUTO, LOITER
    ("long DO_SET_MODE 1 4 6", 8.0),  # AUTO, LAND
]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--transcript", default=None, help="also write MAVProxy's whole console output here")
    args = ap.parse_args()
    exe = shutil.which("mavproxy.py")
    if exe is None:
        print("mavproxy_check: mavproxy.py not found (pip install MAVProxy)", file=sys.stderr)
        return 2
    cfg = REPO_ROOT / "configs" / "mavlink_sitl.yaml"
    lines: list[str] = []
    with ServeProcess(cfg, {"sitl.mavlink.port": 0, "sitl.uart.port": 0, "sitl.sensors.camera.enabled": False}) as sitl:
        env = dict(os.environ, MAVLINK20="1", DISPLAY="")  # no GUI
        mp = subprocess.Popen([exe, "--master", sitl.ready["mavlink"], "--no-state", "--mav20",
                               "--source-system", "255", "--default-modules", "param,mode,cmdlong,arm,fence,misc,log"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
                              cwd=str(REPO_ROOT))

        def reader() -> None:
            for raw in mp.stdout:
                lines.append(raw.decode(errors="replace").rstrip())

        th = threading.Thread(target=reader, daemon=True)
        th.start()
        try:
            for cmd, wait_s in STEPS:
                if cmd:
                    lines.append(f">>> {cmd}")
                    mp.stdin.write((cmd + "\n").encode())
                    mp.stdin.flush()
                time.sleep(wait_s)
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline and not any("DISARMED" in ln for ln in lines):
                time.sleep(0.2)
        finally:
            mp.terminate()
            try:
                mp.wait(5)
            except subprocess.TimeoutExpired:
                mp.kill()
                mp.wait(5)
            th.join(2)
        report = sitl.stop()
    text = "\n".join(lines)
    if args.transcript:
        Path(args.transcript).parent.mkdir(parents=True, exist_ok=True)
        Path(args.transcript).write_text(text + "\n")
    ansi = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
    clean = [ansi.sub("", ln) for ln in lines]
    unprompted = [re.sub(r"^(\w+> )+", "", ln) for ln in clean]
    modes_seen = sorted({m for ln in clean for m in re.findall(r"\b(POSCTL|LOITER|TAKEOFF|LAND|OFFBOARD|RTL|"
                                                            r"STABILIZE|GUIDED|ALT_HOLD|AUTO|MANUAL)>", ln)})
    params = [ln.strip() for ln in unprompted if re.match(r"^\s*(COM_|NAV_|MPC_|MC_)\w+\s+-?[\d.]", ln.strip())]
    summary = {
        "mavproxy_exit": mp.returncode,  # it ignores SIGTERM at its prompt: killed
        "mode_changes": [ln.split("Mode ", 1)[1] for ln in clean if re.search(r"> Mode \w+$", ln)],
        "prompt_modes": modes_seen,
        "mode_list": next((ln for ln in clean if "Available modes" in ln or "POSCTL" in ln and "LOITER" in ln), None),
        "params_shown": params,
        "param_count_line": next((ln for ln in clean if re.search(r"Received \d+ parameters", ln)), None),
        "acks": [ln for ln in clean if "COMMAND_ACK" in ln or "Got COMMAND_ACK" in ln][:12],
        "armed": any("ARMED" in ln and "DISARMED" not in ln for ln in clean),
        "disarmed": any("DISARMED" in ln for ln in clean),
        "fence_lines": [ln for ln in clean if "fence" in ln.lower()],
        "vehicle_texts": [e["text"] for e in report.get("mavlink", {}).get("events", [])],
        "vehicle_counts": {k: report.get("mavlink", {}).get(k) for k in
                           ("rx_messages", "malformed", "commands", "commands_unsupported", "param_sets",
                            "param_refused", "errors")},
        "vehicle_by_type": report.get("mavlink", {}).get("by_type"),
    }
    print(json.dumps(summary, indent=2))
    ok = (summary["armed"] and summary["disarmed"] and {"POSCTL", "TAKEOFF", "LOITER", "LAND"} <= set(modes_seen)
          and len(params) >= 5 and not summary["fence_lines"])
    print("mavproxy_check:", "OK" if ok else "INCOMPLETE")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
