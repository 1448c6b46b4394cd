"""The simulated firmware's high-level commander (crtp_commander_high_level.c, planner.c, pptraj.c):
the 7th-order no-jerk polynomial, takeoff / land / go_to plans, the packets, and the commander's
priorities between it and a low-level stream."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from gatenav.hal.types import HoverSetpoint, StateEstimate
from gatenav.sitl.firmware.commander import (
    ABS, DISABLE, PRIORITY_CRTP, PRIORITY_HIGHLEVEL, VELOCITY, Commander, ControlSetpoint,
)
from gatenav.sitl.firmware.config import HighLevelConfig
from gatenav.sitl.firmware.high_level import (
    EBUSY, ENOEXEC, FLYING, IDLE, LANDING, HighLevelCommander, poly7_nojerk,
)


def _np(c):
    return np.polynomial.Polynomial(c)


def test_poly7_nojerk_meets_position_velocity_acceleration_and_zero_jerk_at_both_ends():
    T, x0, v0, a0, x1, v1, a1 = 2.5, 0.1, 0.3, -0.2, 1.2, -0.1, 0.4
    p = _np(poly7_nojerk(T, x0, v0, a0, x1, v1, a1))
    d1, d2, d3 = p.deriv(1), p.deriv(2), p.deriv(3)
    assert [p(0), d1(0), d2(0), d3(0)] == pytest.approx([x0, v0, a0, 0.0], abs=1e-12)
    assert [p(T), d1(T), d2(T), d3(T)] == pytest.approx([x1, v1, a1, 0.0], abs=1e-9)
    assert poly7_nojerk(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0) == [4.0, 5.0, 3.0, 0, 0, 0, 0, 0]  # T <= 0: the goal


def test_a_rest_to_rest_move_is_the_smoothstep_polynomial():
    # from rest to rest over h: h (35 s^4 - 84 s^5 + 70 s^6 - 20 s^7), s = t / T (by hand)
    h, T = 0.8, 2.0
    c = poly7_nojerk(T, 0.0, 0.0, 0.0, h, 0.0, 0.0)
    assert c == pytest.approx([0, 0, 0, 0, 35 * h / T**4, -84 * h / T**5, 70 * h / T**6, -20 * h / T**7])
    p = _np(c)
    assert p(T / 2) == pytest.approx(h / 2)  # symmetric
    assert p.deriv()(T / 2) == pytest.approx(2.1875 * h / T)  # peak speed: 35/16 h / T


def _est(pos, yaw=0.0, vel=(0.0, 0.0, 0.0)) -> StateEstimate:
    return StateEstimate(0.0, tuple(pos), tuple(vel), (0.0, 0.0, yaw), pos[2], True)


def _hl(pos=(1.0, 2.0, 0.02), yaw=0.3) -> HighLevelCommander:
    hl = HighLevelCommander(HighLevelConfig())
    assert hl.setpoint(0.0, _est(pos, yaw)).mode_z == DISABLE  # idle: the null setpoint (motors off)
    return hl


def test_takeoff_rises_from_where_it_is_to_the_height_keeping_its_yaw_then_hovers():
    hl = _hl()
    assert hl.takeoff(10.0, 0.8, 2.0, yaw=None) == 0 and hl.state == FLYING
    mid = hl.setpoint(11.0, _est((5.0, 5.0, 5.0)))  # while flying the plan, the estimate is not used
    assert (mid.mode_xy, mid.mode_z, mid.mode_yaw) == (ABS, ABS, ABS)
    assert (mid.x, mid.y) == (1.0, 2.0) and mid.z == pytest.approx(0.02 + 0.78 / 2)
    assert mid.vz == pytest.approx(2.1875 * 0.78 / 2.0) and mid.yaw_deg == pytest.approx(math.degrees(0.3))
    end = hl.setpoint(13.0, _est((0, 0, 0)))
    assert end.z == pytest.approx(0.8) and end.vz == 0.0 and hl.state == FLYING  # hovers at the end
    assert hl.takeoff(13.0, 1.0, 1.0) == 1  # not idle: the planner refuses a second takeoff


def test_takeoff_with_a_yaw_turns_the_short_way():
    hl = _hl(yaw=math.radians(170.0))
    hl.takeoff(0.0, 1.0, 2.0, yaw=math.radians(-170.0))
    end = hl.setpoint(2.0, _est((0, 0, 0)))
    assert end.yaw_deg == pytest.approx(190.0)  # +20 deg, not -340 (the controller wraps it)


def test_land_descends_to_the_height_then_idles_with_the_motors_off():
    hl = _hl(pos=(0.5, -0.5, 0.02))
    hl.takeoff(0.0, 1.0, 2.0)
    hl.setpoint(2.5, _est((0, 0, 0)))
    assert hl.land(3.0, 0.0, 2.0) == 0 and hl.state == LANDING
    assert hl.land(3.1, 0.0, 2.0) == 1  # already landing
    assert hl.setpoint(4.0, _est((0, 0, 0))).z == pytest.approx(0.5)
    assert hl.setpoint(5.0, _est((0, 0, 0))).mode_z == DISABLE and hl.state == IDLE


def test_go_to_absolute_relative_and_linear():
    hl = _hl(pos=(0.0, 0.0, 0.02), yaw=0.0)
    hl.takeoff(0.0, 1.0, 1.0)
    hl.setpoint(1.5, _est((0, 0, 0)))
    assert hl.go_to(2.0, 1.0, -0.5, 1.2, math.radians(90.0), 2.0) == 0
    end = hl.setpoint(4.5, _est((0, 0, 0)))
    assert (end.x, end.y, end.z, end.yaw_deg) == pytest.approx((1.0, -0.5, 1.2, 90.0))
    hl.go_to(5.0, 0.5, 0.5, -0.2, 0.0, 1.0, relative=True)  # from the setpoint, yaw relative too
    end = hl.setpoint(6.5, _est((0, 0, 0)))
    assert (end.x, end.y, end.z, end.yaw_deg) == pytest.approx((1.5, 0.0, 1.0, 90.0))
    hl.go_to(7.0, 2.5, 0.0, 1.0, math.radians(90.0), 2.0, linear=True)
    quarter = hl.setpoint(7.5, _est((0, 0, 0)))
    assert quarter.x == pytest.approx(1.75) and quarter.vx == pytest.approx(0.5)  # constant speed
    idle = _hl(pos=(2.0, 1.0, 0.5), yaw=0.0)  # idle: a go_to starts from the estimate
    idle.go_to(0.0, 0.0, 0.0, 0.5, 0.0, 1.0, relative=True)
    assert idle.setpoint(0.0, _est((0, 0, 0))).x == pytest.approx(2.0)


def test_blocked_commands_are_refused_and_other_groups_ignored():
    hl = _hl()
    hl.block(True)
    assert hl.takeoff(0.0, 1.0, 1.0) == EBUSY and hl.go_to(0.0, 1, 1, 1, 0, 1) == EBUSY and hl.state == IDLE
    hl.block(False)
    hl.group_mask = 0b0010
    assert hl.takeoff(0.0, 1.0, 1.0, group_mask=0b0100) == 0 and hl.state == IDLE  # not ours
    assert hl.takeoff(0.0, 1.0, 1.0, group_mask=0b0110) == 0 and hl.state == FLYING
    hl.block(True)  # the supervisor says it cannot fly: the plan stops
    assert hl.state == IDLE


def test_packets_as_the_firmware_decodes_them():
    hl = _hl(pos=(0.0, 0.0, 0.02), yaw=0.0)
    # struct data_takeoff_2 {groupMask; height; yaw; useCurrentYaw; duration}
    pk = struct.pack("<BBff?f", 7, 0, 0.6, 0.0, True, 1.5)
    ans = hl.handle_packet(pk, 1.0)
    assert ans == pk[:3] + bytes([0]) and hl.state == FLYING  # the packet's first bytes, then the result
    assert hl.handle_packet(struct.pack("<BBff?f", 7, 0, 0.6, 0.0, True, 1.5), 1.0)[3] == 1  # not idle
    # struct data_go_to_2 {groupMask; relative; linear; x; y; z; yaw; duration}
    ans = hl.handle_packet(struct.pack("<BBBBfffff", 12, 0, 0, 0, 1.0, 0.0, 0.6, 0.0, 2.0), 3.0)
    assert ans[3] == 0 and hl.setpoint(5.0, _est((0, 0, 0))).x == pytest.approx(1.0)
    assert hl.handle_packet(struct.pack("<BB", 0, 3), 5.0)[3] == 0 and hl.group_mask == 3  # set group mask
    assert hl.handle_packet(struct.pack("<BB", 3, 0), 5.0)[3] == 0 and hl.state == IDLE  # stop
    # struct data_takeoff_with_velocity {groupMask; height; heightIsRelative; yaw; useCurrentYaw; velocity}
    hl.handle_packet(struct.pack("<BBf?f?f", 9, 0, 0.5, True, 0.0, True, 0.25), 6.0)
    assert hl.planner.trajectory.piece.duration == pytest.approx(2.0)  # 0.5 m at 0.25 m/s
    assert hl.handle_packet(bytes([7, 0, 0]), 6.0) is None  # too short for its struct: dropped
    assert hl.handle_packet(struct.pack("<BBff?f", 8, 0, float("nan"), 0.0, True, 1.0), 6.0) is None
    assert hl.handle_packet(bytes([13, 0, 0, 0, 0, 1]) + struct.pack("<f", 1.0), 6.0)[3] == ENOEXEC  # trajectories


def test_the_commander_priorities_between_a_stream_and_the_planner():
    cmd = Commander()
    hl = _hl()
    cmd.on_takeover = hl.stop
    hl.takeoff(0.0, 1.0, 2.0)
    cmd.submit_control(hl.setpoint(0.5, _est((0, 0, 0))), 0.5, PRIORITY_HIGHLEVEL)
    assert cmd.current(0.5).mode_z == ABS and hl.state == FLYING
    cmd.submit(HoverSetpoint(0.1, 0.0, 0.0, 0.7, 0.6), 0.6)  # a low-level stream takes over
    assert hl.state == IDLE and cmd.priority == PRIORITY_CRTP
    cmd.submit_control(ControlSetpoint(), 0.7, PRIORITY_HIGHLEVEL)  # ignored while the stream holds it
    assert cmd.current(0.7).mode_xy == VELOCITY and cmd.current(0.7).z == 0.7
    cmd.relax_priority()  # notify setpoint stop
    cmd.submit_control(ControlSetpoint(), 0.8, PRIORITY_HIGHLEVEL)
    assert cmd.current(0.8).mode_z == DISABLE and cmd.setpoint_age(0.9) == pytest.approx(0.1)


def test_params_carry_the_firmware_names():
    from gatenav.sitl.firmware.parameters import ParameterTable

    hl = HighLevelCommander(HighLevelConfig())
    table = ParameterTable(hl.parameters())
    assert {p.full_name for p in table} == {"hlCommander.vtoff", "hlCommander.vland", "hlCommander.groupmask",
                                           "commander.enHighLevel"}
    table.set("hlCommander.groupmask", 5)
    assert hl.group_mask == 5 and table.get("hlCommander.vtoff") == 0.5


def test_in_the_simulation_takeoff_go_to_and_land_end_on_the_floor_where_asked():
    from gatenav.config import load_config
    from gatenav.sitl.simulator import Simulation

    sim = Simulation(load_config(None, {"sitl.sensors.camera.enabled": False}))
    hl = sim.high_level
    try:
        sim.run_until(0.5)
        assert hl.takeoff(sim.t, 0.6, 1.5) == EBUSY  # calibrating: it cannot fly yet
        while not sim.supervisor.can_fly:
            sim.run_until(sim.t + 0.02)
        assert hl.takeoff(sim.t, 0.6, 1.5) == 0
        sim.run_until(sim.t + 2.5)
        assert abs(sim.truth().position[2] - 0.6) < 0.06
        assert hl.go_to(sim.t, 0.5, 0.3, 0.6, math.radians(45.0), 2.0) == 0
        sim.run_until(sim.t + 3.0)
        tr = sim.truth()
        assert np.hypot(tr.position[0] - 0.5, tr.position[1] - 0.3) < 0.1, tr.position
        assert abs(math.degrees(tr.attitude[2]) - 45.0) < 5.0
        assert sim.supervisor.info & 0x0300 == 0x0300  # HL active, its plan finished
        assert hl.land(sim.t, 0.0, 2.0) == 0
        sim.run_until(sim.t + 3.0)
        tr = sim.truth()
        assert tr.position[2] < 0.05 and sim.pwm == (0, 0, 0, 0) and hl.state == IDLE
        assert np.hypot(tr.position[0] - 0.5, tr.position[1] - 0.3) < 0.15
        assert not sim.crashed
    finally:
        sim.close()
