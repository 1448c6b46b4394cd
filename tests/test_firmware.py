"""The simulated firmware: PID semantics, mixer signs, commander watchdog."""

import math

import pytest

from gatenav.config import FirmwareConfig, PidGains
from gatenav.hal.types import HoverSetpoint, StopSetpoint, VelocityWorldSetpoint
from gatenav.sitl.firmware.commander import ABS, DISABLE, VELOCITY, Commander
from gatenav.sitl.firmware.controller import PidCascade, mix_legacy
from gatenav.sitl.firmware.pid import Pid


def test_pid_integral_clamp_and_output_limit():
    pid = Pid(PidGains(kp=1.0, ki=10.0, kd=0.0, i_limit=0.5), dt=0.01, output_limit=3.0)
    for _ in range(1000):
        out = pid.update(1.0, 0.0)
    # integral clamped at 0.5 error-seconds -> ki * 0.5 = 5, plus kp = 6, then the output limit
    assert pid.integ == pytest.approx(0.5)
    assert out == pytest.approx(3.0)


def test_pid_derivative_on_measurement_does_not_kick_on_setpoint_step():
    pid = Pid(PidGains(kp=0.0, ki=0.0, kd=1.0), dt=0.01)
    pid.update(0.0, 0.0)
    assert pid.update(10.0, 0.0) == pytest.approx(0.0)  # setpoint step: no kick
    assert pid.update(10.0, 0.1) == pytest.approx(-10.0)  # measurement moving: damped


def test_pid_yaw_error_wraps():
    pid = Pid(PidGains(kp=1.0, ki=0.0), dt=0.01, wrap_deg=True)
    assert pid.update(179.0, -179.0) == pytest.approx(-2.0)


def _torques(pwm, arm=1.0):
    """Independent check of the mixer: torque signs from the motor geometry (FLU, X frame)."""
    f = pwm
    tx = arm * (-f[0] - f[1] + f[2] + f[3])  # M1, M2 on the right (y < 0)
    ty = arm * (-f[0] + f[1] + f[2] - f[3])  # M1, M4 in front (x > 0): thrust there pitches nose up
    tz = -f[0] + f[1] - f[2] + f[3]  # M1/M3 CCW props push the body clockwise
    return tx, ty, tz


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_mixer_produces_torque_about_the_commanded_axis_only(axis):
    cmd = [0.0, 0.0, 0.0]
    cmd[axis] = 1000.0
    pwm = mix_legacy(30000, *cmd)
    torques = _torques(pwm)
    assert torques[axis] > 0
    for other in {0, 1, 2} - {axis}:
        assert torques[other] == pytest.approx(0.0)
    assert sum(pwm) == pytest.approx(4 * 30000, abs=4)  # torque commands do not change total thrust


def test_mixer_saturates_to_uint16():
    assert mix_legacy(65000, 0, 0, 5000) == (60000, 65535, 60000, 65535)
    assert mix_legacy(100, 0, 0, 5000) == (0, 5100, 0, 5100)


def test_commander_watchdog_levels_then_shuts_down():
    cmd = Commander(level_s=0.5, shutdown_s=2.0)
    assert cmd.current(0.0).mode_z == DISABLE  # nothing received: motors off
    cmd.submit(HoverSetpoint(0.3, -0.2, 10.0, 1.0), now=1.0)
    sp = cmd.current(1.4)
    assert (sp.mode_xy, sp.mode_z, sp.vx, sp.z) == (VELOCITY, ABS, 0.3, 1.0)
    sp = cmd.current(1.6)
    assert cmd.state == "levelled"
    assert sp.mode_xy == DISABLE and sp.roll_deg == 0.0 and sp.pitch_deg == 0.0 and sp.yaw_rate_dps == 0.0
    assert sp.mode_z == ABS and sp.z == 1.0  # keeps height
    sp = cmd.current(3.01)
    assert cmd.state == "shutdown" and sp.mode_z == DISABLE


def test_commander_velocity_world_and_stop():
    cmd = Commander()
    cmd.submit(VelocityWorldSetpoint(0.1, 0.2, -0.3, 5.0), now=0.0)
    sp = cmd.current(0.1)
    assert sp.mode_z == VELOCITY and not sp.velocity_body and sp.vz == -0.3
    sp = cmd.current(0.6)  # stale velocity setpoint: level out, and no longer climb or sink
    assert sp.vz == 0.0
    cmd.submit(StopSetpoint(), now=1.0)
    assert cmd.current(1.0).mode_z == DISABLE


def test_cascade_signs_forward_left_up():
    fw = FirmwareConfig()
    c = PidCascade(fw, thrust_base=44000)
    cmd = Commander()
    cmd.submit(HoverSetpoint(0.5, 0.5, 0.0, 1.5), now=0.0)
    sp = cmd.current(0.0)
    c.position_step(sp, pos=(0, 0, 1.0), vel=(0, 0, 0), yaw_rad=0.0)
    assert c.pitch_des > 0  # forward: nose down (FLU positive pitch)
    assert c.roll_des < 0  # left: right side up
    assert c.thrust > 44000  # below the target height: more thrust
    # the same world-frame wish with the drone yawed 90 deg left: body-frame commands rotate
    cmd.submit(VelocityWorldSetpoint(0.5, 0.0, 0.0, 0.0), now=0.0)
    c2 = PidCascade(fw, thrust_base=44000)
    c2.position_step(cmd.current(0.0), pos=(0, 0, 1.0), vel=(0, 0, 0), yaw_rad=math.pi / 2)
    assert c2.roll_des > 0 and abs(c2.pitch_des) < 1e-9  # world +x is the body's right: roll right


def test_cascade_zero_thrust_resets_and_stops_motors():
    c = PidCascade(FirmwareConfig(), thrust_base=44000)
    cmd = Commander()
    cmd.submit(StopSetpoint(), now=0.0)
    sp = cmd.current(0.0)
    c.position_step(sp, (0, 0, 1), (0, 0, 0), 0.3)
    assert c.attitude_step(sp, (0.1, 0.0, 0.3), (0.0, 0.0, 0.0)) == (0, 0, 0, 0)
    assert c.yaw_des == pytest.approx(math.degrees(0.3))
