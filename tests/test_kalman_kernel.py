"""The compiled kalman arithmetic (gatenav/sitl/estimator/kalman_kernel.py) against independent numpy
references: filterpy's EKF update and predict, and the numpy formulas the filter used before the kernel
(propagation with its Jacobian, the finalize step, the conditioning). Agreement to rounding, not bits:
the kernel sums in loop order, BLAS in its own."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

from gatenav.hal.geometry import GRAVITY, rowmajor_from_quat, skew
from gatenav.sitl.estimator import kalman_kernel as kk
from gatenav.sitl.estimator.base import MAX_COVARIANCE, MAX_POSITION_M, MAX_VELOCITY_MPS

N = 9
RTOL = 1e-11


def _spd(rng, n=N, scale=1.0):
    A = rng.normal(size=(n, n))
    return A @ A.T * scale + np.eye(n) * 1e-6


def _quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _close(a, b, rtol=RTOL):
    a, b = np.asarray(a), np.asarray(b)
    scale = max(1.0, float(np.abs(b).max()))
    assert np.abs(a - b).max() <= rtol * scale, np.abs(a - b).max()


# -------------------------------------------------------------------------- update


@pytest.mark.parametrize("m", [1, 2, 3])
def test_update_matches_filterpys_joseph_update(m):
    for seed in range(100):
        rng = np.random.default_rng(seed)
        ref = ExtendedKalmanFilter(dim_x=N, dim_z=m)
        ref.P = _spd(rng, scale=rng.uniform(1e-4, 1.0))
        ref.x = rng.normal(size=(N, 1))
        H = rng.normal(size=(m, N))
        H[:, rng.random(N) < 0.5] = 0.0  # sparse, as the ToF and flow Jacobians are
        hx = rng.normal(size=(m, 1))
        z = hx + rng.normal(scale=0.1, size=(m, 1))
        R = _spd(rng, m, 1e-3) if m > 1 else np.array([[rng.uniform(1e-6, 1e-1)]])
        x, P = ref.x.copy(), ref.P.copy()
        ref.update(z, lambda _x: H, lambda _x: hx, R=R)
        assert kk.update(x, P, H, hx, z, R)
        _close(x, ref.x)
        _close(P, ref.P)


def test_a_singular_or_nan_innovation_changes_nothing_and_says_so():
    rng = np.random.default_rng(0)
    x, P = rng.normal(size=(N, 1)), _spd(rng)
    x0, P0 = x.copy(), P.copy()
    q = np.array([0.0, 0.0, 0.0, 1.0])
    mc = np.full(N, 1e-10)
    args = (q, mc, MAX_COVARIANCE, MAX_POSITION_M, MAX_VELOCITY_MPS)
    # S = 0 (a measurement of nothing, with no noise) and a singular 2x2
    assert kk.measure(x, P, np.zeros((1, N)), np.zeros((1, 1)), np.ones((1, 1)), np.zeros((1, 1)), *args) == kk.NOT_FINITE
    assert kk.measure(x, P, np.zeros((2, N)), np.zeros((2, 1)), np.ones((2, 1)), np.zeros((2, 2)), *args) == kk.NOT_FINITE
    H = np.zeros((1, N))
    H[0, 2] = 1.0
    assert kk.measure(x, P, H, np.zeros((1, 1)), np.ones((1, 1)), np.full((1, 1), np.nan), *args) == kk.NOT_FINITE
    assert x.tobytes() == x0.tobytes() and P.tobytes() == P0.tobytes()


# -------------------------------------------------------------------------- prediction


def _propagate_numpy(x, P, q, acc, gyro, dt, kd, fresh, qdiag):
    """The filter's prediction as it was written in numpy before the kernel (kalman.py at b8718f7)."""
    qx, qy, qz, qw = q
    ax, ay, az = acc
    wx, wy, wz = gyro
    if fresh:
        h = -0.25 * dt
        hx, hy, hz = wx * h, wy * h, wz * h
        mw = qw - qx * hx - qy * hy - qz * hz
        mx = qx + qw * hx + qy * hz - qz * hy
        my = qy + qw * hy - qx * hz + qz * hx
        mz = qz + qw * hz + qx * hy - qy * hx
        rn = 1.0 / math.sqrt(mw * mw + mx * mx + my * my + mz * mz)
        qx, qy, qz, qw = mx * rn, my * rn, mz * rn, mw * rn
    else:
        wx = wy = wz = 0.0
    R = rowmajor_from_quat(qx, qy, qz, qw)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    X, Y, Z, px, py, pz = x[0:6, 0].tolist()
    if kd:
        ax, ay = -kd * px, -kd * py
    g = GRAVITY
    dvx = ax - (wy * pz - wz * py) - g * r20
    dvy = ay - (wz * px - wx * pz) - g * r21
    dvz = az - (wx * py - wy * px) - g * r22
    hdt = 0.5 * dt
    mx, my, mz = px + hdt * dvx, py + hdt * dvy, pz + hdt * dvz
    xn = np.zeros((9, 1))
    xn[:6, 0] = (
        X + dt * (r00 * mx + r01 * my + r02 * mz),
        Y + dt * (r10 * mx + r11 * my + r12 * mz),
        Z + dt * (r20 * mx + r21 * my + r22 * mz),
        px + dt * dvx,
        py + dt * dvy,
        pz + dt * dvz,
    )
    I3 = np.eye(3)
    F = np.eye(9)
    Rm = np.array(R).reshape(3, 3)
    F[0:3, 3:6] = Rm * dt
    F[0:3, 6:9] = (Rm @ skew((px, py, pz))) * -dt
    F[3:6, 3:6] = I3 - skew((wx, wy, wz)) * dt
    if kd:
        F[3, 3] -= kd * dt
        F[4, 4] -= kd * dt
    F[3:6, 6:9] = skew((r20, r21, r22)) * (-g * dt)
    S = skew((wx * dt, wy * dt, wz * dt))
    F[6:9, 6:9] = I3 - S + 0.5 * (S @ S)
    return xn, F @ P @ F.T + np.diag(qdiag), F


@pytest.mark.parametrize("fresh, kd", [(True, 0.0), (False, 0.0), (True, 0.19)])
def test_propagate_matches_the_numpy_prediction(fresh, kd):
    for seed in range(100):
        rng = np.random.default_rng(seed)
        x = rng.normal(size=(N, 1))
        x[6:9] = 0.0
        P = _spd(rng, scale=1e-3)
        q = _quat(rng)
        acc = tuple(rng.normal(size=3) + (0.0, 0.0, GRAVITY))
        gyro = tuple(rng.normal(scale=2.0, size=3))
        dt = rng.uniform(0.002, 0.02)
        qdiag = rng.uniform(1e-10, 1e-4, N)
        xr, Pr, Fr = _propagate_numpy(x, P, q, acc, gyro, dt, kd, fresh, qdiag)
        F = np.empty((N, N))
        kk.propagate(x, P, F, qdiag, *q, *acc, *gyro, dt, kd, fresh)
        _close(F, Fr)
        _close(x, xr)
        _close(P, Pr)


def test_the_jacobian_is_the_propagations_derivative():
    """F against central finite differences of the state propagation, the attitude error included
    (a perturbation D of the error state is the attitude R exp([D]x)); the attitude rows are the
    finalize step's, tested above."""
    rng = np.random.default_rng(7)
    q = _quat(rng)
    acc, gyro, dt = (0.3, -0.2, GRAVITY + 0.5), (0.4, -0.7, 1.1), 0.002
    x0 = np.zeros((N, 1))
    x0[:6, 0] = rng.normal(size=6)

    def step(dx):
        x = x0 + dx.reshape(N, 1)
        D = x[6:9, 0].copy()
        x[6:9] = 0.0
        # the attitude R exp([D]x): q (x) (D/2, 1) to first order, normalised
        qx, qy, qz, qw = q
        hx, hy, hz = 0.5 * D
        qq = np.array([
            qx + qw * hx + qy * hz - qz * hy,
            qy + qw * hy - qx * hz + qz * hx,
            qz + qw * hz + qx * hy - qy * hx,
            qw - qx * hx - qy * hy - qz * hz,
        ])
        qq /= np.linalg.norm(qq)
        x2, P2, F = x.copy(), np.eye(N), np.empty((N, N))
        kk.propagate(x2, P2, F, np.zeros(N), *qq, *acc, *gyro, dt, 0.0, True)
        return x2[:6, 0], F

    _, F = step(np.zeros(N))
    eps = 1e-6
    for j in range(N):
        e = np.zeros(N)
        e[j] = eps
        col = (step(e)[0] - step(-e)[0]) / (2 * eps)
        # F is the first-order Jacobian (kalman_core.c's): it leaves out the O(dt^2) terms (the
        # half-step velocity in the position, the mid-interval attitude); a wrong O(dt) term is 1e-2
        assert np.allclose(F[:6, j], col, rtol=0.0, atol=10 * dt * dt), (j, F[:6, j], col)


# -------------------------------------------------------------------------- finalize and conditioning


def _finalize_numpy(x, P, q):
    v = x[6:9, 0].copy()
    angle = float(np.linalg.norm(v))
    qx, qy, qz, qw = q
    ca, sa = math.cos(0.5 * angle), math.sin(0.5 * angle) / angle
    dx, dy, dz, dw = sa * v[0], sa * v[1], sa * v[2], ca
    nq = np.array([
        qw * dx + qx * dw + qy * dz - qz * dy,
        qw * dy - qx * dz + qy * dw + qz * dx,
        qw * dz + qx * dy - qy * dx + qz * dw,
        qw * dw - qx * dx - qy * dy - qz * dz,
    ])
    S = skew(tuple(0.5 * v))
    A = np.eye(3) - S + 0.5 * (S @ S)
    P = P.copy()
    P[:, 6:9] = P[:, 6:9] @ A.T
    P[6:9, :] = A @ P[6:9, :]
    xn = x.copy()
    xn[6:9] = 0.0
    return xn, P, nq / np.linalg.norm(nq)


def test_finalize_matches_the_numpy_formula():
    for seed in range(100):
        rng = np.random.default_rng(seed)
        x = rng.normal(size=(N, 1))
        x[6:9, 0] = rng.normal(scale=0.05, size=3)
        P = _spd(rng)
        q = _quat(rng)
        xr, Pr, qr = _finalize_numpy(x, P, q)
        assert kk.finalize(x, P, q)
        _close(x, xr)
        _close(P, Pr)
        _close(q, qr)


def test_a_diverged_attitude_error_is_dropped_not_applied():
    x = np.zeros((N, 1))
    x[6, 0] = 20.0
    P, q = np.eye(N), np.array([0.0, 0.0, 0.0, 1.0])
    assert not kk.finalize(x, P, q)
    assert not x.any() and q.tolist() == [0.0, 0.0, 0.0, 1.0] and (P == np.eye(N)).all()


def test_condition_bounds_the_covariance_and_the_floor():
    rng = np.random.default_rng(3)
    mc = np.array([1e-6] * 6 + [1e-10] * 3)
    q = np.array([0.0, 0.0, 0.0, 1.0])  # level: the body z is the world z
    P = _spd(rng, scale=1e-2)
    P[0, 1] += 1e-3  # asymmetric
    P[2, 2] = 400.0  # above the cap: its row and column are scaled by sqrt(100 / 400)
    P[7, 7] = 1e-12  # below the floor: raised
    x = np.zeros((N, 1))
    x[2, 0], x[5, 0], x[3, 0] = -0.01, -0.5, 0.2  # below the floor, falling
    P0 = 0.5 * (P + P.T)
    assert kk.condition(x, P, q, mc, MAX_COVARIANCE, MAX_POSITION_M, MAX_VELOCITY_MPS) == kk.HEALTHY
    assert (P == P.T).all()
    assert P[2, 2] == pytest.approx(100.0)
    assert P[2, 0] == pytest.approx(P0[2, 0] * 0.5)
    assert P[7, 7] == 1e-10
    assert x[2, 0] == 0.0 and x[5, 0] == 0.0 and x[3, 0] == 0.2  # no velocity into the floor, the rest kept
    x[4, 0] = 11.0
    assert kk.condition(x, P, q, mc, MAX_COVARIANCE, MAX_POSITION_M, MAX_VELOCITY_MPS) == kk.OUT_OF_BOUNDS
    P[1, 1] = np.inf
    assert kk.condition(x, P, q, mc, MAX_COVARIANCE, MAX_POSITION_M, MAX_VELOCITY_MPS) == kk.NOT_FINITE


# -------------------------------------------------------------------------- the flow update in one call


@pytest.mark.parametrize("floored", [False, True])
def test_flow_measure_is_the_jacobian_hook_and_measure_bit_for_bit(floored):
    """kalman_kernel.flow_measure builds KalmanEstimator._flow_jacobian's H and base's predicted flow and
    measures them: the same numbers as the Python hook followed by measure, bit for bit."""
    from gatenav.config import EstimatorConfig, FlowConfig
    from gatenav.sitl.estimator import KalmanEstimator

    est = KalmanEstimator(EstimatorConfig(), FlowConfig(), 500.0)
    rng = np.random.default_rng(21 + floored)
    H_s, hx_s = np.full((2, N), np.nan), np.full((2, 1), np.nan)  # scratch: every entry must be written
    for _ in range(200):
        x = rng.normal(0.0, 0.5, size=(N, 1))
        x[6:9, 0] *= 0.01
        P = _spd(rng, scale=1e-3)
        q = _quat(rng)
        R = rowmajor_from_quat(*q.tolist())
        z = 0.1 if floored else float(rng.uniform(0.2, 2.0))
        c, wx, wy = float(rng.uniform(0.01, 0.05)), float(rng.normal()), float(rng.normal())
        g = c * R[8] / z
        zm = rng.normal(0.0, 0.2, size=(2, 1))
        R2 = np.eye(2) * 0.01
        args = (np.full(N, 1e-10), MAX_COVARIANCE, MAX_POSITION_M, MAX_VELOCITY_MPS)
        H, vbx, vby = est._flow_jacobian(x, R, z, floored, c, g)
        hx = np.array([[g * vbx - c * wy], [g * vby + c * wx]])
        xa, Pa, qa = x.copy(), P.copy(), q.copy()
        want = kk.measure(xa, Pa, np.ascontiguousarray(H), hx, zm, R2, qa, *args)
        xb, Pb, qb = x.copy(), P.copy(), q.copy()
        got = kk.flow_measure(xb, Pb, zm, R2, qb, *args, z, floored, c, g, wx, wy, R[6], R[7], H_s, hx_s)
        assert got == want
        assert np.array_equal(H_s, H) and np.array_equal(hx_s, hx)
        assert np.array_equal(xa, xb) and np.array_equal(Pa, Pb) and np.array_equal(qa, qb)
        assert not np.array_equal(xb, x)  # the update moved the state
