"""The compiled PID cascade and vehicle model against the plain-float code they replaced, bit for bit.

The references below are that code (``pid.c``'s PID, ``controller_pid.c``'s attitude step, the
legacy mixer, ``Vehicle``'s motor lag / thrust / ground effect / drag), kept here as the truth the
kernels must reproduce exactly (same operations, same order): the SITL's flights did not change
when the kernels replaced it. Plus independent physics checks of the wrench (motor positions rotated
by R, not the kernel's shortcut) and the parameter path into the compiled loop.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from gatenav.config import FirmwareConfig, PidGains
from gatenav.sitl.config import VehicleConfig
from gatenav.sitl.firmware import pid_kernel as K
from gatenav.sitl.firmware.commander import ABS, DISABLE, VELOCITY, ControlSetpoint
from gatenav.sitl.firmware.controller import PidCascade
from gatenav.sitl.firmware.pid import Pid
from gatenav.sitl.vehicle import Vehicle
from gatenav.sitl import vehicle_kernel as VK


class RefPid:
    """The Python PID the kernel replaced (pid.c semantics)."""

    def __init__(self, kp, ki, kd, i_limit, dt, output_limit=0.0, wrap=False, kff=0.0):
        self.kp, self.ki, self.kd, self.kff, self.i_limit = kp, ki, kd, kff, i_limit
        self.output_limit, self.dt, self.wrap = output_limit, dt, wrap
        self.reset()

    def reset(self):
        self.integ = self.prev = 0.0
        self.primed = False

    def update(self, desired, measured):
        error = desired - measured
        if self.wrap:
            error = (error + 180.0) % 360.0 - 180.0
        out = self.kp * error
        if self.kd:
            if self.primed:
                delta = measured - self.prev
                if self.wrap:
                    delta = (delta + 180.0) % 360.0 - 180.0
                out -= self.kd * delta / self.dt
        self.prev = measured
        self.primed = True
        if self.ki:
            integ = self.integ + error * self.dt
            lim = self.i_limit
            if lim:
                integ = lim if integ > lim else (-lim if integ < -lim else integ)
            self.integ = integ
            out += self.ki * integ
        if self.kff:
            out += self.kff * desired
        lim = self.output_limit
        if lim:
            out = lim if out > lim else (-lim if out < -lim else out)
        return out


def _clamp(x, lo, hi):
    return lo if x < lo else (hi if x > hi else x)


def ref_mix(thrust, roll, pitch, yaw):
    r, q = roll / 2.0, pitch / 2.0
    ms = (thrust - r - q - yaw, thrust - r + q + yaw, thrust + r + q - yaw, thrust + r - q + yaw)
    return tuple(int(_clamp(m, 0.0, 65535.0)) for m in ms)


@pytest.mark.parametrize("wrap, ki, kd, kff, out_lim", [(False, 10.0, 0.5, 0.0, 3.0), (True, 0.0, 0.2, 0.0, 0.0),
                                                        (False, 2.0, 0.0, 0.7, 0.0), (True, 1.0, 1.0, 0.3, 50.0)])
def test_pid_kernel_matches_the_python_pid_bit_for_bit(wrap, ki, kd, kff, out_lim):
    rng = np.random.default_rng(3)
    ref = RefPid(1.3, ki, kd, 0.4, 0.002, out_lim, wrap, kff)
    pid = Pid(PidGains(kp=1.3, ki=ki, kd=kd, i_limit=0.4), dt=0.002, output_limit=out_lim, wrap_deg=wrap)
    pid.kff = kff
    scale = 400.0 if wrap else 3.0  # yaw errors past +-180 deg must wrap
    for k in range(2000):
        d, m = (float(x) for x in rng.normal(0.0, scale, 2))
        if k == 1000:
            ref.reset()
            pid.reset()
        assert pid.update(d, m) == ref.update(d, m)  # exact: the same operations in the same order
    assert pid.integ == ref.integ and pid.prev_measured == ref.prev


def test_a_gain_written_to_a_pid_view_reaches_the_compiled_attitude_loop():
    c = PidCascade(FirmwareConfig(), thrust_base=44000)
    c.thrust = 40000.0
    sp = ControlSetpoint(mode_xy=DISABLE, mode_z=ABS, mode_yaw=ABS, roll_deg=5.0)
    c.attitude_step(sp, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    before = c.output[0]
    kp = c.pid_roll_rate.kp
    c.pid_roll_rate.kp = 2.0 * kp  # what a cflib write of pid_rate.roll_kp does
    c.pid_roll.reset()
    c.pid_roll_rate.reset()
    c.attitude_step(sp, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    # the rate loop's P term doubled, its I term (ki * error * dt) did not change
    assert c.output[0] - before == pytest.approx(kp * c.rate_des[0], rel=1e-12)
    assert c.pid_roll_rate.out_p == pytest.approx(2.0 * kp * c.rate_des[0], rel=1e-12)
    assert c.pid_roll.desired == 5.0 and c.roll_des == 5.0


def _ref_attitude(ref, state, sp, rpy, rates, dt_att):
    """controller_pid.c's attitude step as the Python cascade wrote it; ``state`` thrust/roll/pitch/yaw des."""
    roll, pitch, yaw = (math.degrees(a) for a in rpy)
    if sp.mode_z == DISABLE or state["thrust"] == 0.0:
        for r in ref.values():
            r.reset()
        state.update(thrust=0.0, roll_des=0.0, pitch_des=0.0, yaw_des=yaw)
        return (0, 0, 0, 0)
    if sp.mode_yaw == ABS:
        state["yaw_des"] = (sp.yaw_deg + 180.0) % 360.0 - 180.0
    else:
        state["yaw_des"] = (state["yaw_des"] + sp.yaw_rate_dps * dt_att + 180.0) % 360.0 - 180.0
    if sp.mode_xy == DISABLE:
        state["roll_des"], state["pitch_des"] = sp.roll_deg, sp.pitch_deg
    rr = ref["roll"].update(state["roll_des"], roll)
    pr = ref["pitch"].update(state["pitch_des"], pitch)
    yr = ref["yaw"].update(state["yaw_des"], yaw)
    lim = 32767.0
    out_r = _clamp(ref["roll_rate"].update(rr, math.degrees(rates[0])), -lim, lim)
    out_p = _clamp(ref["pitch_rate"].update(pr, math.degrees(rates[1])), -lim, lim)
    out_y = _clamp(ref["yaw_rate"].update(yr, math.degrees(rates[2])), -lim, lim)
    return ref_mix(state["thrust"], out_r, out_p, out_y)


def test_attitude_kernel_matches_the_python_cascade_bit_for_bit():
    fw = FirmwareConfig()
    dt = 1.0 / fw.attitude_rate_hz
    c = PidCascade(fw, thrust_base=44000)
    g = {"roll": (fw.roll, False), "pitch": (fw.pitch, False), "yaw": (fw.yaw, True),
         "roll_rate": (fw.roll_rate, False), "pitch_rate": (fw.pitch_rate, False), "yaw_rate": (fw.yaw_rate, False)}
    ref = {k: RefPid(v.kp, v.ki, v.kd, v.i_limit, dt, 0.0, w) for k, (v, w) in g.items()}
    state = {"thrust": 0.0, "roll_des": 0.0, "pitch_des": 0.0, "yaw_des": 0.0}
    rng = np.random.default_rng(11)
    modes = [(VELOCITY, ABS, VELOCITY), (DISABLE, ABS, ABS), (VELOCITY, ABS, ABS), (VELOCITY, DISABLE, VELOCITY)]
    saturated = 0
    for k in range(3000):
        mxy, mz, myaw = modes[(k // 400) % len(modes)]
        thrust = 0.0 if k % 700 == 650 else float(rng.uniform(20000, 60000))
        c.thrust = state["thrust"] = thrust
        c.roll_des = state["roll_des"] = float(rng.normal(0, 10))
        c.pitch_des = state["pitch_des"] = float(rng.normal(0, 10))
        sp = ControlSetpoint(mode_xy=mxy, mode_z=mz, mode_yaw=myaw, roll_deg=float(rng.normal(0, 15)),
                             pitch_deg=float(rng.normal(0, 15)), yaw_deg=float(rng.uniform(-400, 400)),
                             yaw_rate_dps=float(rng.normal(0, 90)))
        rpy = tuple(float(x) for x in rng.normal(0, [0.3, 0.3, 3.0]))
        rates = tuple(float(x) for x in rng.normal(0, 4.0, 3))
        want = _ref_attitude(ref, state, sp, rpy, rates, dt)
        if k % 2:
            got = c.attitude_step(sp, rpy, rates)
        else:  # the simulation's path: the estimator's arrays
            views = np.array(rpy + rates)
            got = c.attitude_step_arrays(sp, views[0:3], views[3:6])
        assert got == want, k
        assert (c.thrust, c.roll_des, c.pitch_des, c.yaw_des) == tuple(state[n] for n in
                                                                       ("thrust", "roll_des", "pitch_des", "yaw_des"))
        saturated += any(m in (0, 65535) for m in want)
    assert 0 < saturated < 3000  # the clamps were exercised, and so was the linear range



def _ref_position(ref, fw, sp, pos, vel, yaw_rad, thrust_base):
    """position_controller_pid.c's position and velocity loops as the Python cascade wrote them: (thrust,
    roll_des, pitch_des, body), or None with the motors off."""
    if sp.mode_z == DISABLE:
        return None
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    bx = pos[0] * cy + pos[1] * sy
    by = -pos[0] * sy + pos[1] * cy
    if sp.mode_xy == ABS:
        vbx_sp = ref["x"].update(sp.x * cy + sp.y * sy, bx)
        vby_sp = ref["y"].update(-sp.x * sy + sp.y * cy, by)
    elif sp.velocity_body:
        vbx_sp, vby_sp = sp.vx, sp.vy
    else:
        vbx_sp = sp.vx * cy + sp.vy * sy
        vby_sp = -sp.vx * sy + sp.vy * cy
    vz_sp = ref["z"].update(sp.z, pos[2]) if sp.mode_z == ABS else sp.vz
    vbx = vel[0] * cy + vel[1] * sy
    vby = -vel[0] * sy + vel[1] * cy
    lim = fw.roll_pitch_limit_deg
    if sp.mode_xy != DISABLE:
        pitch = _clamp(ref["vx"].update(vbx_sp, vbx), -lim, lim)
        roll = _clamp(-ref["vy"].update(vby_sp, vby), -lim, lim)
    else:
        roll, pitch = sp.roll_deg, sp.pitch_deg
    thrust = ref["vz"].update(vz_sp, vel[2]) * fw.thrust_scale + thrust_base
    return _clamp(max(thrust, fw.thrust_min), 0.0, 65535.0), roll, pitch, (bx, by, vbx, vby)


def test_position_kernel_matches_the_python_position_loops_bit_for_bit():
    fw = FirmwareConfig()
    dt = 1.0 / fw.position_rate_hz
    c = PidCascade(fw, thrust_base=44000)
    rp = fw.roll_pitch_limit_deg
    ref = {}
    for k in ("x", "y", "z", "vx", "vy", "vz"):  # the cascade's own gains and limits
        pid = getattr(c, f"pid_{k}")
        ref[k] = RefPid(pid.kp, pid.ki, pid.kd, pid.i_limit, dt, pid.output_limit, kff=pid.kff)
        assert pid.dt == dt
    rng = np.random.default_rng(12)
    modes = [(ABS, ABS, True), (VELOCITY, VELOCITY, True), (VELOCITY, ABS, False), (DISABLE, VELOCITY, True),
             (ABS, DISABLE, True)]
    clamped = linear = 0
    for k in range(3000):
        mxy, mz, body = modes[(k // 300) % len(modes)]
        spread = 0.05 if k % 2 else 1.0  # small errors (the loops' linear range) and large ones (their clamps)
        sp = ControlSetpoint(mode_xy=mxy, mode_z=mz, velocity_body=body, x=float(rng.normal(0, spread)),
                             y=float(rng.normal(0, spread)), z=float(rng.normal(0.5, spread)),
                             vx=float(rng.normal(0, spread)), vy=float(rng.normal(0, spread)),
                             vz=float(rng.normal(0, spread)), roll_deg=float(rng.normal(0, 10)),
                             pitch_deg=float(rng.normal(0, 10)))
        pos = tuple(rng.normal([0.0, 0.0, 0.5], spread).tolist())
        vel = tuple(rng.normal(0, spread, 3).tolist())
        yaw = float(rng.uniform(-4, 4))
        want = _ref_position(ref, fw, sp, pos, vel, yaw, 44000)
        c.position_step(sp, pos, vel, yaw)
        if want is None:
            assert c.thrust == 0.0
            continue
        assert (c.thrust, c.roll_des, c.pitch_des, c.body) == want, k
        clamped += c.thrust in (0.0, 65535.0, fw.thrust_min) or abs(c.roll_des) == rp
        linear += fw.thrust_min < c.thrust < 65535.0 and abs(c.roll_des) < rp and abs(c.pitch_des) < rp
    assert clamped > 100 and linear > 100  # the clamps were exercised, and so was the linear range

def test_mixer_kernel_matches_the_python_mixer():
    rng = np.random.default_rng(5)
    for _ in range(2000):
        t, r, q, y = (float(x) for x in rng.normal([40000, 0, 0, 0], [20000, 20000, 20000, 10000]))
        assert K.mix_legacy(t, r, q, y) == ref_mix(t, r, q, y)


# ---------------------------------------------------------------------------------------- the vehicle
@pytest.fixture()
def world():
    c = p.connect(p.DIRECT)
    yield c
    p.disconnect(c)


def test_motor_and_thrust_kernels_match_the_python_model(world):
    cfg = VehicleConfig()
    v = Vehicle(cfg, world, 0.002)
    rng = np.random.default_rng(2)
    alpha = 1.0 - math.exp(-0.002 / cfg.motor_time_constant_s)
    rpm = [0.0] * 4
    arm = v.params.arm_xy
    for _ in range(300):
        pwm = tuple(int(x) for x in rng.integers(-10, 65536, 4))
        v.step_motors(pwm)
        for i in range(4):
            target = 0.0 if pwm[i] <= 0 else cfg.pwm2rpm_scale * pwm[i] + cfg.pwm2rpm_const
            rpm[i] += alpha * (target - rpm[i])
        assert v.rpm.tolist() == rpm
        R = tuple(p.getMatrixFromQuaternion(p.getQuaternionFromEuler(rng.normal(0, 0.5, 3).tolist())))
        z = float(rng.uniform(0.0, 0.5))
        f = [cfg.kf * r * r for r in rpm]
        if not R[8] < 0.5:
            for i, (mx, my) in enumerate(((1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0), (1.0, 1.0))):
                h = max(z + mx * (R[6] * arm) + my * (R[7] * arm), cfg.ground_effect_h_clip_m)
                f[i] *= 1.0 + cfg.ground_effect_coeff * (cfg.prop_radius_m / (4.0 * h)) ** 2
        assert v.thrusts(R, z) == f


def test_world_wrench_is_the_body_wrench_rotated_and_the_props_heights_are_the_rotated_arms(world):
    cfg = VehicleConfig()
    v = Vehicle(cfg, world, 0.002)
    for _ in range(200):
        v.step_motors((41000, 43000, 45000, 39000))
    rng = np.random.default_rng(4)
    arm = v.params.arm_xy
    for _ in range(50):
        R = tuple(p.getMatrixFromQuaternion(p.getQuaternionFromEuler(rng.normal(0, 0.4, 3).tolist())))
        Rm = np.array(R).reshape(3, 3)
        z = float(rng.uniform(0.02, 0.3))
        vb = tuple(float(x) for x in rng.normal(0, 1, 3))
        fb, tb = v.wrench_body(R, z, vb)
        fw_, tw = VK.wrench_world(v._prm, v.rpm, R, z, *vb)
        np.testing.assert_allclose(fw_, Rm @ fb, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(tw, Rm @ tb, rtol=1e-12, atol=1e-15)
        # independently: each prop's height is z plus the world-z of its arm vector R (x, y, 0)
        f = v.thrusts(R, z)
        if R[8] >= 0.5:
            for i, (mx, my) in enumerate(((1, -1), (-1, -1), (-1, 1), (1, 1))):
                h = max(z + (Rm @ np.array([mx * arm, my * arm, 0.0]))[2], cfg.ground_effect_h_clip_m)
                gain = 1.0 + cfg.ground_effect_coeff * (cfg.prop_radius_m / (4.0 * h)) ** 2
                assert f[i] == pytest.approx(cfg.kf * v.rpm[i] ** 2 * gain, rel=1e-12)


def test_one_actuate_call_is_the_motors_the_battery_step_and_the_world_wrench(world):
    """The physics tick's single compiled call (vehicle_kernel.actuate) against its three parts run one after
    the other: the motor lag, the battery's Python step (float ** 3) and the world wrench, bit for bit over a
    flight's worth of random ticks, with a battery and without one."""
    from gatenav.sitl.battery import BatteryModel
    from gatenav.sitl.config import BatteryConfig

    cfg = VehicleConfig()
    fused, parts = Vehicle(cfg, world, 0.002), Vehicle(cfg, world, 0.002)
    hover = fused.params.hover_rpm
    b_fused, b_parts = BatteryModel(BatteryConfig(), hover), BatteryModel(BatteryConfig(), hover)
    rng = np.random.default_rng(7)
    for k in range(400):
        pwm = tuple(int(x) for x in rng.integers(-10, 65536, 4))
        R = tuple(p.getMatrixFromQuaternion(p.getQuaternionFromEuler(rng.normal(0, 0.5, 3).tolist())))
        z = float(rng.uniform(0.0, 0.5))
        vb = tuple(float(x) for x in rng.normal(0, 1, 3))
        draw = b_fused.draw if k % 5 else np.zeros(0)  # every fifth tick without a battery
        got = VK.actuate(fused._prm, fused.rpm, *pwm, draw, 0.002, R, z, *vb)
        parts.step_motors(pwm)
        if k % 5:
            b_parts.step(0.0, 0.002, parts.rpm)
        want = VK.wrench_world(parts._prm, parts.rpm, R, z, *vb)
        assert fused.rpm.tolist() == parts.rpm.tolist()
        assert [list(v) for v in got] == [list(v) for v in want]
        assert b_fused.used == b_parts.used
    assert b_fused.used > 0.0


def test_the_tuple_calls_are_the_scalar_kernels_bit_for_bit(world):
    """What the physics tick calls with the tuples it holds: actuate_tuples is actuate with them unpacked,
    body_frame is hal.geometry.to_body of the velocity and of the angular velocity."""
    from gatenav.hal.geometry import to_body

    cfg = VehicleConfig()
    a, b = Vehicle(cfg, world, 0.002), Vehicle(cfg, world, 0.002)
    rng = np.random.default_rng(8)
    draw_a, draw_b = np.zeros(1), np.zeros(1)
    for _ in range(300):
        pwm = tuple(int(x) for x in rng.integers(0, 65536, 4))
        R = tuple(p.getMatrixFromQuaternion(p.getQuaternionFromEuler(rng.normal(0, 0.5, 3).tolist())))
        pos = tuple(rng.uniform(0.0, 0.5, 3).tolist())
        vb = tuple(rng.normal(0, 1, 3).tolist())
        got = VK.actuate_tuples(a._prm, a.rpm, pwm, draw_a, 0.002, R, pos, vb)
        want = VK.actuate(b._prm, b.rpm, *pwm, draw_b, 0.002, R, pos[2], *vb)
        assert got == want and a.rpm.tolist() == b.rpm.tolist() and draw_a[0] == draw_b[0]
        vel, omega = tuple(rng.normal(0, 2, 3).tolist()), tuple(rng.normal(0, 5, 3).tolist())
        assert VK.body_frame(R, vel, omega) == (to_body(R, vel), to_body(R, omega))
    assert draw_a[0] > 0.0
