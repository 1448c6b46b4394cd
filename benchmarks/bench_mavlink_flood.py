"""How far the SITL falls behind the wall clock while its MAVLink port is flooded.

    python benchmarks/bench_mavlink_flood.py [--datagrams 100000] [--out runs/bench_mavlink_flood.json]

The simulation runs here, paced to the wall clock as ``python -m gatenav.sitl.serve`` paces it
(camera off); after 2 s a second process sends ``--datagrams`` hostile datagrams to the endpoint at
``--rate`` a second (paced: faster, the kernel drops most before the endpoint sees them) (random bytes, well-formed frames with unknown message ids, truncated frames,
valid HEARTBEATs from many systems, PARAM_REQUEST_LISTs and REQUEST_MESSAGEs that each ask
for replies), then the run goes on until the flood has stopped for 3 s.
The lag is wall time minus simulated time since the start, sampled every 10 ms of simulated time.

Two settings of the endpoint's receive budget are compared in the same run:

* ``unbudgeted``: up to 256 datagrams parsed per poll with no time limit and nothing dropped --
  what the endpoint did before its budget (``sitl.mavlink.rx_max_datagrams`` / ``rx_budget_ms``);
* ``budgeted``: the defaults (a quarter of the wall time passing, at most 1 ms and 64 datagrams a
  poll; after 3 polls in a row over budget the excess is read and dropped, counted in ``rx_dropped``).

Figures are wall-clock seconds on this machine; they are not asserted anywhere.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import textwrap
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gatenav.config import REPO_ROOT, load_config  # noqa: E402

FLOODER = textwrap.dedent("""
    import os, random, socket, struct, sys
    os.environ["MAVLINK20"] = "1"
    from pymavlink.dialects.v20 import common as m2
    import time
    host, port, n, rate = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
    t0 = time.perf_counter()
    class Buf:
        def write(self, b): pass
    mav = m2.MAVLink(Buf(), 200, 1)
    hb = [bytes(m2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(m2.MAVLink(Buf(), s, 1))) for s in range(2, 250)]
    plist = bytes(m2.MAVLink_param_request_list_message(1, 1).pack(mav))
    reqv = bytes(m2.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0).pack(mav))
    rnd = random.Random(0)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for k in range(n):
        kind = k % 6
        if kind == 0:
            d = rnd.randbytes(rnd.randint(1, 300))
        elif kind == 1:  # well-formed MAVLink 2 framing, a message id nobody has
            d = struct.pack("<BBBBBBBHB", 0xFD, 4, 0, 0, k & 255, 66, 1, (1000 + k) & 0xFFFF, 0) + bytes(6)
        elif kind == 2:
            d = b"\\xfd\\x20" + rnd.randbytes(10)  # cut short
        elif kind == 3:
            d = hb[k % len(hb)]
        elif kind == 4:  # valid requests that each ask for many replies
            d = plist
        else:
            d = reqv
        try:
            s.sendto(d, (host, port))
        except OSError:
            pass
        if k % 50 == 0:  # paced, so the kernel's receive buffer does not drop most of them before the vehicle sees them
            ahead = t0 + k / rate - time.perf_counter()
            if ahead > 0:
                time.sleep(ahead)
""")


def run(label: str, n: int, rate: float, budgeted: bool) -> dict:
    from gatenav.sitl.links.mavlink import endpoint as ep_mod
    from gatenav.sitl.session import SitlSession

    overrides = {"sitl.mavlink.port": 0, "sitl.uart.port": 0, "sitl.sensors.camera.enabled": False,
                 "sitl.realtime": True}
    if not budgeted:
        overrides.update({"sitl.mavlink.rx_max_datagrams": 256, "sitl.mavlink.rx_budget_ms": 1e6,
                          "sitl.mavlink.rx_cpu_share": 1.0})
    old_flood = ep_mod.FLOOD_POLLS
    ep_mod.FLOOD_POLLS = old_flood if budgeted else 10**12
    cfg = load_config(REPO_ROOT / "configs" / "mavlink_sitl.yaml", overrides)
    session = SitlSession(cfg)
    try:
        sim = session.sim
        ep = next(s for s in sim.link_servers if s.name == "mavlink")
        ep.peers[("127.0.0.1", 9)] = 0.0  # a listener (discard port), so telemetry is sent as with a client
        wall0 = time.perf_counter()
        flood = None
        flood_end = None
        lags = []
        while True:
            sim.run_until(sim.t + 0.01)
            ep.peers[("127.0.0.1", 9)] = sim.t
            session.uart.flight_side.read(65536)
            lag = (time.perf_counter() - wall0) - sim.t
            lags.append((round(sim.t, 2), lag))
            if flood is None and sim.t >= 2.0:
                flood = subprocess.Popen([sys.executable, "-c", FLOODER, ep.host, str(ep.port), str(n), str(rate)])
                flood_t0 = time.perf_counter()
            if flood is not None and flood_end is None and flood.poll() is not None:
                flood_end = sim.t
                flood_wall_s = time.perf_counter() - flood_t0
            if flood_end is not None and sim.t >= flood_end + 3.0:
                break
        base = max(v for t, v in lags if t < 2.0)
        during = [v for t, v in lags if 2.0 <= t]
        rep = ep.report()
        return {
            "label": label,
            "datagrams_sent": n,
            "rate_per_s": rate,
            "flood_wall_s": round(flood_wall_s, 2),
            "lag_before_flood_s": round(base, 4),
            "max_lag_s": round(max(during), 4),
            "lag_growth_s": round(max(during) - base, 4),
            "final_lag_s": round(during[-1], 4),
            "counters": {k: rep[k] for k in ("rx_datagrams", "rx_dropped", "rx_messages", "malformed", "errors")},
            "by_type_keys": len(rep["by_type"]),
            "peers": len(ep.peers),
        }
    finally:
        ep_mod.FLOOD_POLLS = old_flood
        session.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--datagrams", type=int, default=100_000)
    ap.add_argument("--rate", type=float, default=20_000.0, help="datagrams a second the flooder aims at")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    results = [run("unbudgeted", args.datagrams, args.rate, False), run("budgeted", args.datagrams, args.rate, True)]
    text = json.dumps(results, indent=2)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
