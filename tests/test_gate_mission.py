"""The gate-to-gate mission end to end in the SITL (oracle detector), and its failsafes."""

from __future__ import annotations

import csv
import math

import pytest

from gatenav.config import load_config
from gatenav.mission.gate_mission import TRANSITIONS, GateMission
from gatenav.mission.runner import run_mission

FAST = {
    "mission.kind": "gates",
    "sitl.world": "two_gates",
    "sitl.sensors.camera.enabled": True,
    "sitl.sensors.camera.render": False,  # the oracle does not look at pixels
    "sitl.gap8.detector": "oracle",
}


def _run(**overrides):
    cfg = load_config(None, {**FAST, **overrides})
    return run_mission(cfg, out=None)


def test_oracle_mission_passes_at_least_three_gates_without_collision():
    s = _run(**{"mission.gates.duration_s": 40.0})
    assert s["outcome"] == "landed" and s["land_reason"] == "mission time"
    assert s["collisions"] == 0 and not s["crashed"]
    assert s["gates_passed"] >= 3, s["backend_report"]["judge"]
    passages = s["backend_report"]["judge"]["passages"]
    # through the middle of the openings, and both gates, not one gate back and forth
    assert all(abs(p["offset_m"][0]) < 0.3 and abs(p["offset_m"][1]) < 0.3 for p in passages)
    assert {p["gate"] for p in passages} == {"gate_a", "gate_b"}
    assert s["mission_success"] is True and s["detector"] == "oracle"
    assert {"navigate", "traverse", "turn"} <= set(s["phases"])


def test_battery_low_lands_the_mission():
    s = _run(**{"sitl.battery.hover_endurance_s": 15.0})
    assert s["outcome"] == "landed" and s["land_reason"] == "battery low"
    assert s["backend_report"]["battery"]["low"] is True
    assert s["sim_time_s"] < 30.0


def test_link_lost_lands():
    # no GAP8: not a byte on the UART, so the mission lands after link_lost_s once airborne
    s = _run(**{"sitl.gap8.enabled": False})
    assert s["outcome"] == "landed" and s["land_reason"] == "link lost"
    assert s["collisions"] == 0
    assert s["gates_passed"] == 0


def test_no_gate_in_view_holds_then_searches():
    # every detection says "no gate": the drone holds, then turns in place looking for one
    s = _run(**{"sitl.gap8.oracle.miss_rate": 1.0, "mission.gates.duration_s": 12.0})
    assert "hold" in s["phases"] and "search" in s["phases"]
    assert "traverse" not in s["phases"]
    assert s["collisions"] == 0 and s["outcome"] == "landed"


def test_the_state_table_names_only_real_states():
    states = {"preflight", "takeoff", "navigate", "hold", "search", "back_off", "traverse", "turn", "land", "landed"}
    for src, _why, dst in TRANSITIONS:
        assert src in states | {"*"} and dst in states
    import gatenav.mission.gate_mission as gm

    for _src, _why, dst in TRANSITIONS:
        assert dst in gm.__doc__  # the docstring's table and the code's table agree


def test_gate_mission_needs_a_reachable_desired_view():
    from gatenav.config import ConfigError

    with pytest.raises(ConfigError, match="desired_distance_m"):
        _run(**{"control.ibvs.desired_distance_m": 0.5})


def _heading_after_first_turn(log_path) -> float:
    rows = list(csv.DictReader(open(log_path)))
    for r0, r1 in zip(rows, rows[1:]):
        if r0["phase"] == "turn" and r1["phase"] == "navigate":
            return math.degrees(float(r1["true_yaw"]))
    raise AssertionError("no turn in the flight log")


def _from_angle(deg: float, distance: float = 2.0) -> dict:
    a = math.radians(deg)
    return {"sitl.start.position_m": [1.5 - distance * math.cos(a), -distance * math.sin(a)], "sitl.start.yaw_deg": deg}


def test_the_turn_is_aligned_with_the_gate_just_passed(tmp_path):
    """From 60 deg off axis the standoff leaves the drone yawed to the gate; with align_turn the
    turn adds the gate's yaw measured from its edges, and the drone faces back along the axis."""
    err = {}
    for align in (False, True):
        log = tmp_path / f"{align}.csv"
        cfg = load_config(None, {**FAST, **_from_angle(60.0), "seed": 101, "mission.gates.duration_s": 14.0,
                                 "mission.gates.align_turn": align})
        s = run_mission(cfg, out=None, log_csv=log)
        assert s["collisions"] == 0
        heading = _heading_after_first_turn(log)
        err[align] = abs((heading - 180.0 + 180.0) % 360.0 - 180.0)  # facing -x after gate_a
        assert (s["turn_corrections_deg"][0] != 0.0) is align
    assert err[True] < 2.0 and err[False] > 4.0, err


def test_shipped_cnn_from_45_deg_off_axis_laps_without_collision(tmp_path):
    """Table IV's hardest start (+45 deg, 2 m from gate_a, facing it) with the shipped int8 CNN on
    rendered frames. Before the range-blended IBVS (docs/ibvs.md) this seed passed gate_a, then slid
    into the -y wall on the way to gate_b; before align_turn it turned back 14 deg off the axis."""
    log = tmp_path / "flightlog.csv"
    cfg = load_config(None, {**FAST, **_from_angle(45.0), **{
        "seed": 101,
        "sitl.sensors.camera.render": True,
        "sitl.gap8.detector": "cnn",
        "mission.gates.duration_s": 25.0,
    }})
    s = run_mission(cfg, out=None, log_csv=log)
    passages = s["backend_report"]["judge"]["passages"]
    assert passages and passages[0]["gate"] == "gate_a" and passages[0]["direction"] == "forward"
    assert s["collisions"] == 0 and not s["crashed"], s["backend_report"]["judge"]
    assert any(p["gate"] == "gate_b" for p in passages), passages  # and on to the other gate
    # the aligned turn: 0.1-2.2 deg off the axis in 9 of 10 such runs, 8-14 deg in the rest (the CNN's
    # edges show less of the gate's yaw); the paper's fixed turn left this start 14 deg off. This seed
    # gave 2 deg, and 8 deg on the libraries a fresh install took on 2026-12-22 (other last bits)
    assert abs(abs(_heading_after_first_turn(log)) - 180.0) < 10.0
