"""Faults in flight (``sitl.faults``): each injected fault, the flight's outcome, and that nothing is lost.

Every flight is a short SITL gate mission with the oracle detector on blank frames (its detections
do not need pixels). Each asserts how the flight ended (the phase it went to and when, the land
reason), that it hit nothing, and that the run folder holds the summary and the flight log up to
the landing. The estimator's own judgement (``gatenav/sitl/estimator/base.py``) is also checked
without a flight, on readings that are valid one by one but wrong together.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
from pathlib import Path

import pytest

from gatenav.config import ConfigError, EstimatorConfig, FlowConfig, REPO_ROOT, load_config
from gatenav.hal.geometry import GRAVITY
from gatenav.hal.types import FlowSample, ImuSample, RangeSample
from gatenav.mission.runner import run_mission
from gatenav.sitl.estimator import OnboardEstimator
from gatenav.sitl.estimator.base import FLOW_LOST_S, TOF_LOST_S

FAST = {
    "mission.kind": "gates",
    "sitl.world": "two_gates",
    "sitl.sensors.camera.enabled": True,
    "sitl.sensors.camera.render": False,  # the oracle does not look at pixels
    "sitl.gap8.detector": "oracle",
}
# with these defaults the drone takes off at 1.0 s, is at 1 m by ~4 s in the open at x = 0, navigates
# towards gate_a from ~5.0 s and starts its first traverse at ~7 s (seed 0)
NAVIGATING_S = 5.5


def _fly(tmp_path: Path, faults: list[dict], **overrides) -> tuple[dict, list[dict]]:
    run = tmp_path / "run"
    cfg = load_config(None, {**FAST, "sitl.faults.inject": faults, **overrides})
    s = run_mission(cfg, out=None, run_dir=run)
    # nothing lost: the run folder has the summary and the whole flight log
    assert json.loads((run / "summary.json").read_text())["outcome"] == s["outcome"]
    rows = list(csv.DictReader(open(run / "flightlog.csv")))
    assert rows and float(rows[-1]["t"]) >= s["sim_time_s"] - 0.5, (rows[-1]["t"], s["sim_time_s"])
    log = s["backend_report"]["faults"]["log"]
    assert [e["t"] for e in log if e["event"] == "starts"] == pytest.approx([f["at_s"] for f in faults], abs=0.003)
    return s, rows


def _entered(rows: list[dict], phase: str, after: float = 0.0) -> float:
    """When the flight log first shows ``phase`` after ``after`` (inf: never)."""
    return next((float(r["t"]) for r in rows if r["phase"] == phase and float(r["t"]) > after), math.inf)


def _landed_in_one_piece(s: dict, rows: list[dict]) -> None:
    assert s["outcome"] == "landed" and not s["crashed"] and s["collisions"] == 0, s["backend_report"]["collisions"]
    assert float(rows[-1]["true_z"]) < 0.1  # on the floor at the end


def test_flow_blind_in_flight_invalidates_the_estimate_and_lands(tmp_path):
    t0 = 4.0  # at 1 m over the lab floor, in the open
    s, rows = _fly(tmp_path, [{"at_s": t0, "kind": "flow_blind"}])
    t_land = _entered(rows, "land")
    assert t0 + FLOW_LOST_S - 0.05 <= t_land <= t0 + 2.0, t_land  # not before the timeout, then at once
    assert s["land_reason"].startswith("estimate lost: flow lost"), s["land_reason"]
    assert "squal 0" in s["land_reason"]
    _landed_in_one_piece(s, rows)
    # it came down where it lost the flow, not after drifting across the room
    x, y = float(rows[-1]["true_x"]), float(rows[-1]["true_y"])
    assert math.hypot(x, y) < 0.5, (x, y)


def test_a_fault_after_takeoff_counts_from_the_first_rise_and_waits_on_a_grounded_vehicle(tmp_path):
    """``after: takeoff``: at_s counts from the first tick the vehicle is TAKEOFF_RISE_M above its start
    (a client in another process takes off when it is ready, so only this clock says "mid-flight"); on a
    vehicle that never rises the fault never starts."""
    from gatenav.sitl.faults import TAKEOFF_RISE_M
    from gatenav.sitl.session import SitlSession

    run = tmp_path / "run"
    fault = {"at_s": 2.0, "kind": "flow_blind", "after": "takeoff"}
    s = run_mission(load_config(None, {**FAST, "sitl.faults.inject": [fault]}), out=None, run_dir=run)
    rep = s["backend_report"]["faults"]
    rows = list(csv.DictReader(open(run / "flightlog.csv")))
    z0 = float(rows[0]["true_z"])
    risen = next(float(r["t"]) for r in rows if float(r["true_z"]) - z0 >= TAKEOFF_RISE_M)
    assert 1.0 < rep["takeoff_t"] <= risen + 1e-6 and risen - rep["takeoff_t"] < 0.05, (rep["takeoff_t"], risen)
    starts = [e["t"] for e in rep["log"] if e["event"] == "starts"]
    assert starts == pytest.approx([rep["takeoff_t"] + 2.0], abs=0.003)
    assert s["land_reason"].startswith("estimate lost: flow lost"), s["land_reason"]

    session = SitlSession(load_config(None, {"sitl.faults.inject": [{**fault, "at_s": 0.5}]}))
    try:
        session.sim.run_until(3.0)  # nobody flies it: it stays on the floor
        rep = session.sim.faults.report()
        assert rep["takeoff_t"] is None and rep["log"] == [] and not session.sim.faults.flow_blind
    finally:
        session.close()


def test_a_textureless_floor_is_seen_once_airborne_and_the_drone_lands(tmp_path):
    """No fault injected: the world's floor has no texture. On the ground the flow is not asked for
    (the PMW3901 cannot focus at 1.5 cm), so the drone takes off; in the air it lands within ~1 s."""
    world = Path(REPO_ROOT / "gatenav" / "sitl" / "worlds" / "empty_room.yaml").read_text()
    bare = tmp_path / "bare_floor.yaml"
    bare.write_text(world.replace("texture: checker", "texture: none"))
    cfg = load_config(None, {"mission.kind": "scripted", "sitl.world": str(bare), "sitl.sensors.camera.enabled": False})
    s = run_mission(cfg, out=None, log_csv=tmp_path / "log.csv")
    rows = list(csv.DictReader(open(tmp_path / "log.csv")))
    t_takeoff, t_land = _entered(rows, "takeoff"), _entered(rows, "land")
    assert t_takeoff < t_land <= t_takeoff + 2.0, (t_takeoff, t_land)
    assert s["land_reason"].startswith("estimate lost: flow lost"), s.get("land_reason")
    assert "hover" not in s["phases"]  # the script was cut short in the take-off
    _landed_in_one_piece(s, rows)


def test_tof_capped_below_the_flight_height_lands_without_reaching_the_ceiling(tmp_path):
    t0 = 4.0
    s, rows = _fly(tmp_path, [{"at_s": t0, "kind": "tof_cap", "max_range_m": 0.5}])
    t_land = _entered(rows, "land")
    assert t0 + TOF_LOST_S - 0.05 <= t_land <= t0 + 1.0, t_land  # timed from the last good reading
    assert s["land_reason"].startswith("estimate lost: height lost"), s["land_reason"]
    assert "out of range" in s["land_reason"]
    _landed_in_one_piece(s, rows)
    assert max(float(r["true_z"]) for r in rows) < 1.2  # never climbed on a dead-reckoned height


def test_gap8_killed_in_flight_the_link_is_lost_and_the_drone_lands(tmp_path):
    s, rows = _fly(tmp_path, [{"at_s": NAVIGATING_S, "kind": "gap8_kill"}])
    link_lost_s = load_config(None, FAST).mission.gates.link_lost_s
    t_land = _entered(rows, "land")
    assert t_land == pytest.approx(NAVIGATING_S + link_lost_s, abs=0.1)
    assert s["land_reason"] == "link lost"
    gap8 = s["backend_report"]["gap8"]
    assert gap8["status_sent"] <= math.ceil(NAVIGATING_S) + 1  # nothing sent after the kill (1 Hz heartbeat)
    _landed_in_one_piece(s, rows)


def test_uart_dropped_for_1s_hovers_then_flies_on(tmp_path):
    s, rows = _fly(tmp_path, [{"at_s": NAVIGATING_S, "kind": "uart_drop", "for_s": 1.0}],
                   **{"mission.gates.duration_s": 12.0})
    stale = load_config(None, FAST).mission.gates.detection_stale_s
    t_hold = _entered(rows, "hold", NAVIGATING_S)
    assert t_hold <= NAVIGATING_S + stale + 0.05
    assert NAVIGATING_S + 1.0 <= _entered(rows, "navigate", t_hold) <= NAVIGATING_S + 1.2  # once bytes come back
    assert s["land_reason"] == "mission time" and s["gates_passed"] >= 1  # the mission went on
    assert s["backend_report"]["faults"]["uart"]["bytes_dropped"] > 0
    _landed_in_one_piece(s, rows)


def test_uart_delayed_detections_are_stale_and_not_flown_on(tmp_path):
    """Bytes 1 s late for 4 s: the detections keep coming, but aged from their capture they are
    1 s old, so the mission holds and searches instead of servoing on where the gate was."""
    delay, dur = 1.0, 4.0
    s, rows = _fly(tmp_path, [{"at_s": NAVIGATING_S, "kind": "uart_delay", "delay_s": delay, "for_s": dur}],
                   **{"mission.gates.duration_s": 14.0})
    late = [r for r in rows if NAVIGATING_S + delay + 0.2 < float(r["t"]) < NAVIGATING_S + dur]
    assert late and {r["phase"] for r in late} <= {"hold", "search"}, {r["phase"] for r in late}
    assert all(float(r["det_age_s"]) >= delay for r in late)  # they arrived, aged from the capture
    assert all(math.isnan(float(r["ibvs_error_px"])) for r in late)  # and no IBVS command came of them
    assert _entered(rows, "navigate", NAVIGATING_S + dur) < math.inf  # flown on once they are fresh
    assert s["backend_report"]["faults"]["uart"]["bytes_delayed"] > 0
    _landed_in_one_piece(s, rows)


def test_search_without_a_gate_lands_after_the_timeout(tmp_path):
    timeout = load_config(None, FAST).mission.gates.search_timeout_s
    run = tmp_path / "run"
    s = run_mission(load_config(None, {**FAST, "sitl.world": "empty_room"}), out=None, run_dir=run)
    rows = list(csv.DictReader(open(run / "flightlog.csv")))
    t_search, t_land = _entered(rows, "search"), _entered(rows, "land")
    assert t_land == pytest.approx(t_search + timeout, abs=0.05)
    assert s["land_reason"] == "no gate found"
    # it turned round the whole time it searched: at least one full turn at search_yaw_rate_dps
    yaw_rate = load_config(None, FAST).mission.gates.search_yaw_rate_dps
    assert timeout * yaw_rate >= 360.0
    _landed_in_one_piece(s, rows)


def test_link_stop_on_the_crtp_server_lands_the_hardware_side():
    """The CRTP server stops answering for 1 s in the middle of a hover: the crazyflie backend sees
    the link go quiet, its estimate invalid, and the mission lands; the link back, the landing
    reaches the vehicle (whose watchdog held its height meanwhile) and it lands in one piece."""
    from gatenav.sitl.serve import ServeProcess

    config = REPO_ROOT / "configs" / "crazyflie_sitl.yaml"
    # 4 s after the take-off (in the hover, whenever cflib got the vehicle up): the SITL's own clock would race
    # the client's connect on a busy machine
    fault = {"sitl.faults.inject": [{"at_s": 4.0, "kind": "link_stop", "link": "crtp", "for_s": 1.0,
                                     "after": "takeoff"}]}
    with ServeProcess(config, {"sitl.crtp.port": 0, "sitl.uart.port": 0, "sitl.sensors.camera.enabled": False,
                               **fault}) as sitl:
        cfg = load_config(config, {"crazyflie.uri": sitl.ready["crtp"], "crazyflie.aideck_uart_url": None,
                                   "mission.kind": "scripted",
                                   "mission.script": [{"name": "hover", "duration_s": 30.0}]})
        s = run_mission(cfg, out=None)
        report = sitl.stop()
    assert s["backend"] == "crazyflie"
    assert "hover" in s["phases"] and s["phases"][-2:] == ["land", "landed"], s["phases"]
    assert s["land_reason"].startswith("estimate"), s.get("land_reason")  # cut short: the estimate was lost
    assert s["backend_report"]["link_losses"] >= 1
    assert report["crtp"]["dropped"].get("silenced", 0) > 0
    assert [e["event"] for e in report["faults"]["log"]] == ["starts", "ends"]
    assert not report["crashed"] and report["n_collisions"] == 0


# --------------------------------------------------------------------------- the estimator's own evidence


def _hovering_estimator(attitude: str = "kalman"):
    """A filter calibrated at rest, then told it flies at 1 m; returns it and a feed(t, tof, flow) step."""
    est = OnboardEstimator(EstimatorConfig(attitude=attitude), FlowConfig(), 500.0)
    est.reset((0.0, 0.0, 1.0), 0.0)
    still = (0.0, 0.0, 0.0)

    def feed(t_end: float, t: float, tof=lambda t: RangeSample(t, 1.0, True, 0.0025),
             flow=lambda t: FlowSample(t, 0.01, 0.0, 0.0, 60, True)) -> float:
        k = int(round(t * 500))
        while k < int(round(t_end * 500)):
            tk = k / 500.0
            est.on_imu(ImuSample(tk, still, (0.0, 0.0, GRAVITY)))
            if k % 5 == 0:
                est.predict(tk)
                est.on_flow(flow(tk))
            if k % 12 == 0:  # ~40 Hz
                est.on_range(tof(tk))
            k += 1
        return t_end

    t = feed(1.2, 0.0)  # gyro calibration (1 s) at rest
    est.set_flying(True)
    t = feed(3.0, t)
    assert est.estimate().valid and est.estimate().invalid_reason == ""
    return est, feed, t


@pytest.mark.parametrize("attitude", ["kalman", "mahony"])
def test_the_estimator_says_when_the_flow_or_the_tof_is_gone(attitude):
    est, feed, t = _hovering_estimator(attitude)
    feed(t + FLOW_LOST_S - 0.05, t, flow=lambda t: FlowSample(t, 0.01, 0.0, 0.0, 0, False))
    assert est.estimate().valid  # not before the timeout
    feed(t + FLOW_LOST_S + 0.05, t + FLOW_LOST_S - 0.05, flow=lambda t: FlowSample(t, 0.01, 0.0, 0.0, 0, False))
    e = est.estimate()
    assert not e.valid and e.invalid_reason.startswith("flow lost") and "squal 0 < 10" in e.invalid_reason
    assert math.isfinite(e.height_m)  # the height is still measured

    est, feed, t = _hovering_estimator(attitude)
    nan = float("nan")
    feed(t + TOF_LOST_S + 0.05, t, tof=lambda t: RangeSample(t, nan, False, 0.0))
    e = est.estimate()
    assert not e.valid and e.invalid_reason.startswith("height lost") and "out of range" in e.invalid_reason
    assert math.isnan(e.height_m)
    est.set_flying(False)  # on the ground nothing is asked of the sensors
    feed(t + TOF_LOST_S + 0.1, t + TOF_LOST_S + 0.05, tof=lambda t: RangeSample(t, nan, False, 0.0))
    assert est.estimate().valid


def test_the_estimator_says_when_the_tof_readings_are_erratic_or_carry_no_information():
    # readings 0.4 m off among good ones: each alone is a valid reading, but the gate refuses them
    # for ever (a floor step is refused 10 times, then followed: the next test), so with two in three
    # off the height is not known
    def every(n_good: int, n: int):
        k = itertools.count()
        return lambda t: RangeSample(t, 1.0 if next(k) % n < n_good else 1.4, True, 0.0025)

    est, feed, t = _hovering_estimator("kalman")
    feed(t + 1.5, t, tof=every(2, 3))
    assert est.estimate().valid  # one in three refused: noisy, still a height
    feed(t + 3.0, t + 1.5, tof=every(1, 3))
    e = est.estimate()
    assert not e.valid and "refused" in e.invalid_reason, e.invalid_reason
    # readings that come in but say a std of metres: the filter's own height std grows past its limit
    est, feed, t = _hovering_estimator("kalman")
    feed(t + 8.0, t, tof=lambda t: RangeSample(t, 1.0, True, 5.0))
    e = est.estimate()
    assert not e.valid and e.invalid_reason.startswith("height std"), e.invalid_reason


def test_a_step_of_the_surface_under_the_drone_moves_the_surface_not_the_estimate():
    est, feed, t = _hovering_estimator("kalman")
    used = est.updates["range"]
    t = feed(t + 2.0, t, tof=lambda t: RangeSample(t, 0.5, True, 0.0025))  # over a 0.5 m box, not moving
    e = est.estimate()
    # the IMU saw no drop: the drone is still at 1 m, over a surface 0.5 m up (before: the estimate fell
    # to 0.5 m in one update after the gate's 10 refusals, and the height loop climbed the step)
    assert e.valid and e.position[2] == pytest.approx(1.0, abs=0.02) and e.height_m == pytest.approx(0.5, abs=0.01)
    assert est.updates["surface_step"] == 1
    assert est.updates["range"] - used > 60  # the box's readings are used, relative to the box
    # the drone sinks 0.1 m over the box at 0.1 m/s: the ToF, read against the box, says so
    t0 = t
    t = feed(t + 1.0, t, tof=lambda t: RangeSample(t, 0.5 - 0.1 * (t - t0), True, 0.0025))
    t = feed(t + 0.5, t, tof=lambda t: RangeSample(t, 0.4, True, 0.0025))
    assert est.estimate().position[2] == pytest.approx(0.9, abs=0.02)
    # off the box: the first reading that fits the take-off floor brings the surface back, no second step
    refused = est.rejected["range_gate"]
    feed(t + 1.0, t, tof=lambda t: RangeSample(t, 0.9, True, 0.0025))
    e = est.estimate()
    assert e.valid and e.position[2] == pytest.approx(0.9, abs=0.02) and e.height_m == pytest.approx(0.9, abs=0.01)
    assert est.updates["surface_step"] == 1 and est.rejected["range_gate"] == refused


# --------------------------------------------------------------------------- the config section


def test_faults_are_checked_when_the_config_is_loaded():
    ok = load_config(None, {"sitl.faults.inject": [{"at_s": 3, "kind": "uart_delay", "delay_s": 0.5, "for_s": 2}]})
    assert ok.sitl.faults.inject[0].delay_s == 0.5
    assert load_config(None).sitl.faults.inject == ()  # none by default
    bad = [
        ({"at_s": 3, "kind": "uart_delay"}, r"sitl\.faults\.inject\.0: uart_delay needs delay_s"),
        ({"at_s": 3, "kind": "flow_blind", "max_range_m": 1}, r"flow_blind takes no max_range_m"),
        ({"at_s": 3, "kind": "tof_cap", "max_range_m": 0.5, "link": "crtp"}, r"tof_cap takes no link"),
        ({"at_s": float("nan"), "kind": "flow_blind"}, r"sitl\.faults\.inject\.0\.at_s: Input should be a finite"),
        ({"at_s": 1, "kind": "flow_blind", "for_s": 0}, r"inject\.0\.for_s: Input should be greater than 0"),
        ({"at_s": 1, "kind": "flow_blnd"}, r"inject\.0\.kind: Input should be 'uart_drop'"),
        ({"at_s": 1, "kind": "flow_blind", "when": 2}, r"inject\.0\.when: unknown key \(allowed: after, at_s, delay_s"),
        ({"at_s": 1, "kind": "flow_blind", "after": "launch"}, r"inject\.0\.after: Input should be 'start', 'takeoff' or "),
        ({"at_s": 1, "kind": "flow_blind", "after": "connect"}, r"inject\[0\] \(after: connect\) needs a link"),
        ({"at_s": 1, "kind": "link_stop"}, r"sitl\.faults: inject\[0\] \(link_stop\) needs sitl\.crtp\.enabled or "
                                           r"sitl\.mavlink\.enabled"),
    ]
    for fault, msg in bad:
        with pytest.raises(ConfigError, match=msg):
            load_config(None, {"sitl.faults.inject": [fault]})
    with pytest.raises(ConfigError, match=r"inject\[0\] \(gap8_kill\) needs the GAP8"):
        load_config(None, {"sitl.faults.inject": [{"at_s": 1, "kind": "gap8_kill"}],
                           "sitl.sensors.camera.enabled": False})


def test_no_faults_no_fault_device_on_the_schedule():
    from gatenav.hal.backends.registry import build_hal

    with build_hal(load_config(None, {**FAST, "sitl.world": "empty_room"})) as hal:
        assert "faults" not in [e.name for e in hal.sim.schedule.entries()]
    with build_hal(load_config(None, {**FAST, "sitl.world": "empty_room",
                                      "sitl.faults.inject": [{"at_s": 1, "kind": "flow_blind"}]})) as hal:
        names = [e.name for e in hal.sim.schedule.entries()]
        assert names[:2] == ["faults", "imu"]  # first in the tick: a fault at T acts on the tick at T
