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
    # struct data_spiral {groupMask; sideways; clockwise; phi; r0; rf; dz; duration}: not served
    assert hl.handle_packet(struct.pack("<BBBBfffff", 11, 0, 0, 0, 1.0, 0.5, 0.5, 0.0, 2.0), 6.0)[3] == ENOEXEC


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


# ------------------------------------------------------------------------------------ uploaded trajectories
def _poly4d(duration, x=(), y=(), z=(), yaw=()) -> bytes:
    """One ``struct poly4d`` as cflib's ``Poly4D.pack`` writes it (coefficients c0.., zero-padded to 8)."""
    axes = [list(a) + [0.0] * (8 - len(a)) for a in (x, y, z, yaw)]
    return struct.pack("<33f", *axes[0], *axes[1], *axes[2], *axes[3], duration)


def test_a_poly4d_piece_evaluates_to_the_hand_computed_values():
    from gatenav.sitl.firmware.high_level import Piece

    # x = 1 + 2t + 3t^2, y = t^3, z = 0.5 - 0.25t, yaw = 0.1t, evaluated at t = 2 by hand
    piece = Piece.unpack(_poly4d(4.0, x=(1, 2, 3), y=(0, 0, 0, 1), z=(0.5, -0.25), yaw=(0, 0.1)))
    ev = piece.eval(2.0)
    assert ev.pos == pytest.approx((17.0, 8.0, 0.0)) and ev.vel == pytest.approx((14.0, 12.0, -0.25))
    assert ev.acc == pytest.approx((6.0, 12.0, 0.0)) and ev.yaw == pytest.approx(0.2)
    # the yaw rate as pptraj.c's omega.z: z_body.z * dyaw, z_body along the thrust (acc + g)
    assert ev.omega_z == pytest.approx(0.1 * 9.81 / math.sqrt(6**2 + 12**2 + 9.81**2), rel=1e-3)
    stretched = piece.stretched(2.0)  # twice as long: the same path at half the speed
    assert stretched.duration == 8.0 and stretched.eval(4.0).pos == pytest.approx(ev.pos)
    assert stretched.eval(4.0).vel == pytest.approx(tuple(v / 2 for v in ev.vel))


def _uploaded(pos=(1.0, 2.0, 0.5), yaw=0.0) -> HighLevelCommander:
    """Two pieces: 1 s along +x from (0, 0, 1) to (1, 0, 1) (x = t), then 2 s along +y to (1, 1, 1)
    (y = t/2), the yaw turning at 0.5 rad/s throughout; defined as trajectory 3 at offset 132."""
    hl = _hl(pos=pos, yaw=yaw)
    data = _poly4d(1.0, x=(0, 1), y=(0,), z=(1,), yaw=(0, 0.5)) + _poly4d(2.0, x=(1,), y=(0, 0.5), z=(1,), yaw=(0.5, 0.5))
    assert hl.trajectory_memory.write(132, data)
    # struct data_define_trajectory {trajectoryId; location (MEM); type (POLY4D); u32 offset; n_pieces}
    assert hl.handle_packet(struct.pack("<BBBBIB", 6, 3, 1, 0, 132, 2), 0.0) == bytes([6, 3, 1, 0])
    return hl


def _start(hl, now, *, rel=0, rel_yaw=0, rev=0, ts=1.0, tid=3) -> int:
    # struct data_start_trajectory_2 {groupMask; relativePosition; relativeYaw; reversed; trajectoryId; timescale}
    return hl.handle_packet(struct.pack("<BBBBBBf", 13, 0, rel, rel_yaw, rev, tid, ts), now)[3]


def test_a_started_trajectory_flies_its_pieces_then_holds_the_end_at_rest():
    hl = _uploaded()
    assert _start(hl, 10.0) == 0 and hl.state == FLYING  # from idle at once, as the firmware
    sp = hl.setpoint(10.5, _est((0, 0, 0)))
    assert (sp.x, sp.y, sp.z, sp.vx, sp.vy) == pytest.approx((0.5, 0.0, 1.0, 1.0, 0.0))
    assert sp.yaw_deg == pytest.approx(math.degrees(0.25)) and hl.info_bits(10.5) & 0x0200 == 0
    sp = hl.setpoint(12.0, _est((0, 0, 0)))  # 1 s into the second piece
    assert (sp.x, sp.y, sp.vx, sp.vy) == pytest.approx((1.0, 0.5, 0.0, 0.5))
    end = hl.setpoint(20.0, _est((0, 0, 0)))
    assert (end.x, end.y, end.z, end.vx, end.vy) == pytest.approx((1.0, 1.0, 1.0, 0.0, 0.0))
    assert end.yaw_deg == pytest.approx(math.degrees(1.5)) and hl.state == FLYING and hl.info_bits(20.0) & 0x0200
    assert hl.land(20.0, 0.0, 1.0) == 0  # a landing starts from where the trajectory ended
    assert hl.setpoint(20.0, _est((0, 0, 0))).y == pytest.approx(1.0)


def test_time_scale_relative_and_reversed_as_pptraj():
    hl = _uploaded()
    _start(hl, 0.0, ts=2.0)  # twice as long: the first piece takes 2 s
    sp = hl.setpoint(1.0, _est((0, 0, 0)))
    assert (sp.x, sp.vx) == pytest.approx((0.5, 0.5)) and not hl.planner.is_finished(5.9)
    assert hl.planner.is_finished(6.0)

    hl = _uploaded(pos=(2.0, -1.0, 0.3), yaw=0.0)  # relative: shifted to start at the estimate (idle)
    _start(hl, 0.0, rel=1)
    sp = hl.setpoint(2.0, _est((0, 0, 0)))
    assert (sp.x, sp.y, sp.z) == pytest.approx((3.0, -0.5, 0.3))

    hl = _uploaded(pos=(2.0, -1.0, 0.3), yaw=math.pi / 2)  # relative yaw: turned +90 deg about z, then shifted
    _start(hl, 0.0, rel=1, rel_yaw=1)
    sp = hl.setpoint(2.0, _est((0, 0, 0)))  # (1, 0.5, 1) rotated +90 deg is (-0.5, 1, 1); + shift (2, -1, -0.7)
    assert (sp.x, sp.y, sp.z) == pytest.approx((1.5, 0.0, 0.3))
    assert (sp.vx, sp.vy) == pytest.approx((-0.5, 0.0)) and sp.yaw_deg == pytest.approx(math.degrees(1.0 + math.pi / 2))

    hl = _uploaded()  # reversed: from the end back to the start, the velocities negated
    _start(hl, 0.0, rev=1)
    sp = hl.setpoint(0.0, _est((0, 0, 0)))
    assert (sp.x, sp.y, sp.vy) == pytest.approx((1.0, 1.0, -0.5))
    sp = hl.setpoint(2.5, _est((0, 0, 0)))  # half-way back along the first piece
    assert (sp.x, sp.y, sp.vx) == pytest.approx((0.5, 0.0, -1.0))
    end = hl.setpoint(4.0, _est((0, 0, 0)))
    assert (end.x, end.y, end.vx) == pytest.approx((0.0, 0.0, 0.0))


def test_trajectory_commands_answer_as_the_firmware():
    hl = _uploaded()
    assert _start(hl, 0.0, tid=7) == 0 and hl.state == IDLE  # undefined: answered 0, nothing happens
    assert hl.handle_packet(struct.pack("<BBBBIB", 6, 31, 1, 0, 0, 1), 0.0)[3] == ENOEXEC  # id past the 31
    assert hl.define_trajectory(4, 0, 1, type=1) == 0 and _start(hl, 0.0, tid=4) == ENOEXEC  # compressed
    assert hl.define_trajectory(5, 4000, 1) == 0 and _start(hl, 0.0, tid=5) == ENOEXEC  # past the memory's end
    assert hl.define_trajectory(6, 0, 0) == 0 and _start(hl, 0.0, tid=6) == ENOEXEC  # no pieces
    assert _start(hl, 0.0, ts=0.0) == ENOEXEC and hl.state == IDLE
    hl.trajectory_memory.write(0, _poly4d(float("nan")))
    assert hl.define_trajectory(8, 0, 1) == 0 and _start(hl, 0.0, tid=8) == ENOEXEC  # non-finite
    # struct data_start_trajectory (V1) {groupMask; relative; reversed; trajectoryId; timescale}
    assert hl.handle_packet(struct.pack("<BBBBBf", 5, 0, 0, 0, 3, 1.0), 0.0) == bytes([5, 0, 0, 0])
    assert hl.state == FLYING and hl.setpoint(0.5, _est((0, 0, 0))).x == pytest.approx(0.5)
    hl.block(True)
    assert _start(hl, 1.0) == EBUSY


def test_the_trajectory_memory_over_crtp_port_4():
    import socket

    from fake_vehicle import FakeVehicle

    from gatenav.sitl.links.config import SitlCrtpConfig
    from gatenav.sitl.links.crtp_server import CrtpServer

    veh = FakeVehicle()
    srv = CrtpServer(veh, SitlCrtpConfig(enabled=True, port=0))
    cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cli.settimeout(0.005)

    def ask(ch: int, payload: bytes, answer: bool = True) -> bytes | None:
        cli.sendto(bytes([0x4C | ch]) + payload, (srv.host, srv.port))
        for _ in range(100 if answer else 20):
            srv.poll()
            try:
                return cli.recv(64)
            except socket.timeout:
                pass
        assert not answer, "no answer"
        return None

    try:
        assert ask(0, bytes([1])) == bytes([0x4C, 1, 1])  # one memory
        # info: [02, id, type, u32 size, 8 serial bytes]: MEM_TYPE_TRAJ (0x12), 4096 bytes
        assert ask(0, bytes([2, 0])) == bytes([0x4C, 2, 0, 0x12]) + struct.pack("<I", 4096) + bytes(8)
        addr = struct.pack("<I", 4090)
        assert ask(2, bytes([0]) + addr + b"abcdef") == bytes([0x4E, 0]) + addr + bytes([0])  # written
        assert ask(1, bytes([0]) + addr + bytes([6])) == bytes([0x4D, 0]) + addr + bytes([0]) + b"abcdef"
        assert veh.high_level.trajectory_memory.data[4090:] == b"abcdef"
        assert ask(2, bytes([0]) + addr + b"abcdefg") == bytes([0x4E, 0]) + addr + bytes([5])  # past the end: EIO
        assert ask(1, bytes([0]) + addr + bytes([7])) == bytes([0x4D, 0]) + addr + bytes([5])
        assert ask(1, bytes([1]) + addr + bytes([6]), answer=False) is None  # no memory 1
        assert ask(1, bytes([0]) + addr + bytes([25]), answer=False) is None  # would not fit a packet
        assert srv.report()["dropped"] == {"mem_id": 1, "mem_read_len": 1}
    finally:
        cli.close()
        srv.close()
