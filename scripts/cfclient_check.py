"""cfclient against the SITL, headless: does every tab survive the connect?

Starts ``python -m gatenav.sitl.serve`` (CRTP on a free UDP port, no camera), runs the real cfclient
main window with ``QT_QPA_PLATFORM=offscreen`` in a throw-away home folder (so no cached TOC or saved
config of the user's is read), connects it to the SITL's ``udp://`` URI and lets every tab's connect
handler run. Exceptions are caught wherever they surface -- ``sys.excepthook`` (Qt slots),
``threading.excepthook``, and the ``logger.exception`` lines cflib writes when a callback raises --
and charged to the tab whose file raised. Every log block cfclient adds (its own and the 17 default
blocks of its ``configs/log`` folder) is recorded: refused by cflib against the TOC, or started
on the SITL and answered with data.

    python scripts/cfclient_check.py [--config configs/crazyflie_sitl.yaml] [--wait-s 4]

Prints one line per tab and per log block, then a summary; exit code 0 only when no tab raised and
no log block was refused.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(REPO / "configs" / "crazyflie_sitl.yaml"))
    ap.add_argument("--wait-s", type=float, default=4.0, help="how long to run after the parameters arrived")
    ap.add_argument("--timeout-s", type=float, default=60.0)
    args = ap.parse_args()

    home = tempfile.mkdtemp(prefix="cfclient-check-")
    os.environ.update(HOME=home, XDG_CONFIG_HOME=os.path.join(home, ".config"), QT_QPA_PLATFORM="offscreen")
    sys.path.insert(0, str(REPO))
    from gatenav.sitl.serve import ServeProcess

    with ServeProcess(args.config, {"sitl.crtp.port": 0, "sitl.uart.port": 0,
                                    "sitl.sensors.camera.enabled": False}) as sitl:
        uri = sitl.ready["crtp"]
        result = _run_cfclient(uri, args.wait_s, args.timeout_s)
        report = sitl.stop()
    crtp = report.get("crtp", {})
    print(f"SITL: {crtp.get('params')} params, {crtp.get('log_variables')} log variables, "
          f"rx {crtp.get('rx')} tx {crtp.get('tx')}, dropped {crtp.get('dropped')}, "
          f"params written {crtp.get('params_written')} refused {crtp.get('params_refused')}")
    return result


def _run_cfclient(uri: str, wait_s: float, timeout_s: float) -> int:
    import cfclient
    import cfclient.ui.tabs
    from cflib.crazyflie.log import Log
    from PyQt6.QtCore import QTimer
    from PyQt6.QtWidgets import QApplication

    tab_files = {Path(sys.modules[c.__module__].__file__).resolve(): c.__name__ for c in cfclient.ui.tabs.available}
    ui_dir = Path(cfclient.__file__).resolve().parent
    errors: list[tuple[str, str]] = []  # (owner, one-line error)

    def owner_of(tb) -> str:
        owner = "cflib/other"
        for frame in traceback.extract_tb(tb):
            f = Path(frame.filename).resolve()
            if f in tab_files:
                owner = tab_files[f]
            elif owner == "cflib/other" and ui_dir in f.parents:
                owner = f"cfclient/{f.relative_to(ui_dir)}"
        return owner

    def record(exc_type, exc, tb) -> None:
        errors.append((owner_of(tb), f"{exc_type.__name__}: {exc}"))

    sys.excepthook = record
    threading.excepthook = lambda a: record(a.exc_type, a.exc_value, a.exc_traceback)

    class Catch(logging.Handler):
        def emit(self, rec: logging.LogRecord) -> None:
            if rec.exc_info and rec.exc_info[0] is not None:
                record(*rec.exc_info)

    logging.getLogger().addHandler(Catch(level=logging.ERROR))

    blocks: dict[str, dict] = {}
    add_config = Log.add_config

    def add_config_recorded(self, lc):
        stack = [Path(f.filename).resolve() for f in traceback.extract_stack()]
        who = next((tab_files[f] for f in reversed(stack) if f in tab_files), "cfclient")
        entry = blocks.setdefault(lc.name, {"status": "added", "data": 0, "lc": lc, "who": who})
        try:
            add_config(self, lc)
        except (KeyError, AttributeError) as err:
            entry["status"] = f"refused by cflib: {err}"
            raise
        lc.data_received_cb.add_callback(lambda *_a, e=entry: e.__setitem__("data", e["data"] + 1))
        lc.error_cb.add_callback(lambda _lc, msg, e=entry: e.__setitem__("status", f"refused by the SITL: {msg}"))

    Log.add_config = add_config_recorded

    from cfclient.ui.main import MainUI

    app = QApplication([sys.argv[0], "-platform", "offscreen"])
    window = MainUI()
    cf = window.cf
    state = {"t0": time.monotonic(), "params_at": None, "started": False, "failed": None}
    cf.connection_failed.add_callback(lambda _u, msg: state.__setitem__("failed", msg))

    def tick() -> None:
        now = time.monotonic()
        if state["failed"] or now - state["t0"] > timeout_s:
            app.quit()
            return
        if state["params_at"] is None and cf.is_connected() and cf.param.is_updated:
            state["params_at"] = now
        if state["params_at"] is None or now - state["params_at"] < 1.0:
            return
        if not state["started"]:  # the blocks nobody started: does the SITL serve them too?
            state["started"] = True
            state["queue"] = [e for e in blocks.values() if e["status"] == "added" and e["lc"].valid
                              and not e["lc"].started]
            state["batch"], state["batch_at"] = [], now
        if state["batch"] and now - state["batch_at"] > 0.6:
            for e in state["batch"]:  # the firmware has 16 blocks (log.c LOG_MAX_BLOCKS): free them again
                e["lc"].stop()
                e["lc"].delete()
            state["batch"] = []
        if not state["batch"] and state["queue"]:
            state["batch"], state["queue"] = state["queue"][:6], state["queue"][6:]
            state["batch_at"] = now
            for e in state["batch"]:
                e["started_here"] = True
                e["lc"].start()
        if not state["batch"] and not state["queue"] and now - state["params_at"] > wait_s:
            app.quit()

    timer = QTimer()
    timer.timeout.connect(tick)
    timer.start(50)
    cf.open_link(uri)
    app.exec()
    connected = state["params_at"] is not None
    n_params = sum(len(g) for g in cf.param.toc.toc.values())
    n_logs = sum(len(g) for g in cf.log.toc.toc.values())
    cf.close_link()

    print(f"cfclient {getattr(cfclient, 'VERSION', '?')} -> {uri}: "
          f"{'connected, parameters read' if connected else 'NOT connected: ' + str(state['failed'] or 'timeout')}")
    print(f"TOC: {n_params} params, {n_logs} log variables")
    print("\ntabs:")
    raised = set()
    for name in sorted(set(tab_files.values())):
        mine = [msg for who, msg in errors if who == name]
        raised |= {name} if mine else set()
        print(f"  {name:24s} {'RAISED ' + '; '.join(sorted(set(mine))) if mine else 'ok'}")
    others = [(who, msg) for who, msg in errors if who not in tab_files.values()]
    for who, msg in others:
        print(f"  {who:24s} RAISED {msg}")
    print("\nlog blocks:")
    refused = []
    for name, e in sorted(blocks.items()):
        status = e["status"]
        if status == "added":
            how = "started by this check" if e.get("started_here") else "started by cfclient" if e["data"] else "not started"
            status = f"accepted, {e['data']} packets ({how})" if e["data"] else f"accepted, no data ({how})"
        if status.startswith("refused") or not e["data"]:
            refused.append(name)
        print(f"  {name:28s} [{e['who']}] {status}")
    print(f"\nsummary: {len(tab_files)} tabs, {len(raised)} raised{' (' + ', '.join(sorted(raised)) + ')' if raised else ''}; "
          f"{len(others)} other exceptions; {len(blocks)} log blocks, {len(refused)} refused or silent"
          f"{' (' + ', '.join(refused) + ')' if refused else ''}")
    ok = connected and not raised and not others and not refused
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
