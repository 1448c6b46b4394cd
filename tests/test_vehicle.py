"""Vehicle physics against independent truth: Newton-Euler by finite differences."""

import math

import numpy as np
import pybullet as p
import pytest

from gatenav.config import VehicleConfig
from gatenav.sitl.vehicle import GRAVITY, Vehicle, vehicle_params

DT = 0.002


@pytest.fixture
def world():
    c = p.connect(p.DIRECT)
    p.setGravity(0, 0, -GRAVITY, physicsClientId=c)
    p.setTimeStep(DT, physicsClientId=c)
    yield c
    p.disconnect(c)


def _spin_up(v: Vehicle, pwm, steps=2000):
    for _ in range(steps):
        v.step_motors(pwm)


def _state(v: Vehicle):
    pos, q = p.getBasePositionAndOrientation(v.body, physicsClientId=v.client)
    lin, ang = p.getBaseVelocity(v.body, physicsClientId=v.client)
    return np.array(pos), q, np.array(lin), np.array(ang), p.getMatrixFromQuaternion(q)


def test_mass_inertia_and_thrust_to_weight():
    vp = vehicle_params(VehicleConfig())
    assert vp.mass == pytest.approx(0.033)
    assert vp.max_thrust_n / (vp.mass * GRAVITY) == pytest.approx(1.83, abs=0.02)  # docs/reference.md: ~1.8
    assert vp.inertia[0] > 1.4e-5 and vp.inertia[2] > 2.17e-5  # the decks add to the bare frame


def test_motor_lag_is_first_order_with_the_configured_time_constant(world):
    cfg = VehicleConfig(motor_time_constant_s=0.02)
    v = Vehicle(cfg, world, DT)
    target = v.pwm_to_rpm(40000)
    for _ in range(10):  # 20 ms = one time constant
        v.step_motors((40000,) * 4)
    assert v.rpm[0] / target == pytest.approx(1 - math.exp(-1), rel=1e-6)


def test_hover_pwm_holds_altitude_out_of_ground_effect(world):
    v = Vehicle(VehicleConfig(), world, DT)
    p.resetBasePositionAndOrientation(v.body, [0, 0, 2.0], [0, 0, 0, 1], physicsClientId=world)
    hover = v.params.hover_pwm
    _spin_up(v, (hover,) * 4)
    for _ in range(250):
        pos, q, lin, ang, R = _state(v)
        v.step_motors((hover,) * 4)
        v.apply(tuple(pos), R, tuple(lin))
        p.stepSimulation(physicsClientId=world)
    pos, q, lin, ang, R = _state(v)
    assert abs(lin[2]) < 2e-3  # integer PWM rounding leaves < 1e-4 of g


@pytest.mark.parametrize("axis, cmd", [(0, (0, 0, 1, 1)), (1, (0, 1, 1, 0)), (2, (0, 1, 0, 1))])
def test_torque_gives_euler_angular_acceleration(world, axis, cmd):
    """A differential PWM yields dw/dt = I^-1 tau about the expected body axis (finite differences)."""
    v = Vehicle(VehicleConfig(ground_effect=False, drag=False), world, DT)
    p.resetBasePositionAndOrientation(v.body, [0, 0, 2.0], p.getQuaternionFromEuler([0.1, -0.2, 0.7]), physicsClientId=world)
    base = 40000
    pwm = tuple(base + 3000 * c for c in cmd)
    _spin_up(v, pwm)
    pos, q, lin, w0, R = _state(v)
    f, tau = v.wrench_body(R, pos[2], (0.0, 0.0, 0.0))
    v.apply(tuple(pos), R, (0.0, 0.0, 0.0))
    p.stepSimulation(physicsClientId=world)
    _, _, _, w1, _ = _state(v)
    Rm = np.array(R).reshape(3, 3)
    alpha_body = Rm.T @ (w1 - w0) / DT
    expected = np.array(tau) / np.array(v.params.inertia)
    assert np.sign(tau[axis]) == 1.0
    assert alpha_body[axis] == pytest.approx(expected[axis], rel=1e-3)
    others = [i for i in range(3) if i != axis]
    assert np.all(np.abs(alpha_body[others]) < 1e-3 * abs(expected[axis]) + 1e-6)


def test_ground_effect_adds_thrust_near_the_floor_only(world):
    v = Vehicle(VehicleConfig(), world, DT)
    _spin_up(v, (44000,) * 4)
    level = (1, 0, 0, 0, 1, 0, 0, 0, 1)
    near = sum(v.thrusts(level, 0.04))
    far = sum(v.thrusts(level, 1.0))
    kf_only = 4 * v.cfg.kf * v.rpm[0] ** 2
    assert far == pytest.approx(kf_only, rel=1e-3)
    assert near > 1.05 * far


def test_drag_opposes_velocity_in_the_body_frame(world):
    v = Vehicle(VehicleConfig(), world, DT)
    _spin_up(v, (44000,) * 4)
    level = (1, 0, 0, 0, 1, 0, 0, 0, 1)
    (fx, fy, fz), _ = v.wrench_body(level, 1.0, (1.0, -0.5, 0.0))
    w = sum(v.rpm) * 2 * math.pi / 60
    assert fx == pytest.approx(-9.1785e-7 * w * 1.0)
    assert fy == pytest.approx(+9.1785e-7 * w * 0.5)
