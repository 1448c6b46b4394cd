"""The arithmetic of the kalman filter's prediction and updates, compiled (numba), on the filter's own arrays.

Why: at 100 Hz the prediction, the flow update and (40 Hz) the ToF update were ~30 % of a SITL
tick's time, nearly all of it the per-call cost of ~40 small numpy operations each (a 9x9 product is
~2 us; building the Jacobian, the finalize rotation and the conditioning around it was ~80 us).
Here each step is one call into machine code that loops over the 9 states in place.

What it computes is :mod:`kalman`'s and :mod:`base`'s numpy code, term for term: the nonlinear
propagation and its Jacobian (``kalman_core.c`` kalmanCorePredict), P <- F P F^T + Q, the Joseph-form
update (filterpy's, which ``kalman_core.c`` kalmanCoreScalarUpdate also uses), the finalize step
(the attitude error into the quaternion, P rotated) and the conditioning (floor, symmetry, the
covariance bounds, the state bounds). The sums run in loop order rather than BLAS's, so results
agree with the numpy path to rounding (~1e-15 relative), not bit for bit: ``tests/test_kalman_kernel.py``
compares every function with filterpy / the numpy formulas on random filters. A flight is still
bit-for-bit repeatable (the same machine code, the same order).

Layout: ``x`` is (9, 1), ``P`` (9, 9), both float64 and C-contiguous, updated in place; the
quaternion is ``q`` = (x, y, z, w), a float64 array of 4, updated in place by the finalize step.
Return codes of :func:`measure` / :func:`condition`: ``HEALTHY``, ``OUT_OF_BOUNDS`` (the state left
``kalman_supervisor.c``'s box), ``NOT_FINITE`` (a NaN / inf, or an innovation covariance that cannot
be inverted: nothing is applied then).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from gatenav.hal.geometry import GRAVITY

HEALTHY, OUT_OF_BOUNDS, NOT_FINITE = 0, 1, 2
N = 9  # kalman_core.c's error states: x y z (world), px py pz (body), D0 D1 D2 (attitude error)


@njit(cache=True)
def _rowmajor(qx, qy, qz, qw, R):
    """gatenav.hal.geometry.rowmajor_from_quat into the 3x3 ``R``."""
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    R[0, 0] = 1.0 - 2.0 * (yy + zz)
    R[0, 1] = 2.0 * (xy - wz)
    R[0, 2] = 2.0 * (xz + wy)
    R[1, 0] = 2.0 * (xy + wz)
    R[1, 1] = 1.0 - 2.0 * (xx + zz)
    R[1, 2] = 2.0 * (yz - wx)
    R[2, 0] = 2.0 * (xz - wy)
    R[2, 1] = 2.0 * (yz + wx)
    R[2, 2] = 1.0 - 2.0 * (xx + yy)


@njit(cache=True)
def _small_rotation(x, y, z, A):
    """exp(-[v]x) to second order, I - [v]x + [v]x^2 / 2, into the 3x3 ``A`` (kalman_core.c's finalize)."""
    # [v]x = [[0, -z, y], [z, 0, -x], [-y, x, 0]]; [v]x^2 = v v^T - |v|^2 I
    n2 = x * x + y * y + z * z
    A[0, 0] = 1.0 + 0.5 * (x * x - n2)
    A[1, 1] = 1.0 + 0.5 * (y * y - n2)
    A[2, 2] = 1.0 + 0.5 * (z * z - n2)
    A[0, 1] = z + 0.5 * x * y
    A[1, 0] = -z + 0.5 * x * y
    A[0, 2] = -y + 0.5 * x * z
    A[2, 0] = y + 0.5 * x * z
    A[1, 2] = x + 0.5 * y * z
    A[2, 1] = -x + 0.5 * y * z


@njit(cache=True)
def propagate(x, P, F, qdiag, qx, qy, qz, qw, ax, ay, az, wx, wy, wz, dt, kd, fresh):
    """kalman.KalmanEstimator._propagate's numeric part: x and P over ``dt`` (``F`` is scratch, 9x9).

    ``(ax, ay, az)`` is the specific force the prediction uses (the caller zeroes x/y in flight),
    ``(wx, wy, wz)`` the mean gyro, ``qdiag`` the process noise's diagonal; ``fresh``: IMU samples
    came since the last prediction (the translation then uses the attitude at mid-interval)."""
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
    R = np.empty((3, 3))
    _rowmajor(qx, qy, qz, qw, R)
    X, Y, Z = x[0, 0], x[1, 0], x[2, 0]
    px, py, pz = x[3, 0], x[4, 0], x[5, 0]
    if kd != 0.0:
        ax = -kd * px
        ay = -kd * py
    g = GRAVITY
    dvx = ax - (wy * pz - wz * py) - g * R[2, 0]
    dvy = ay - (wz * px - wx * pz) - g * R[2, 1]
    dvz = az - (wx * py - wy * px) - g * R[2, 2]
    hdt = 0.5 * dt
    mx, my, mz = px + hdt * dvx, py + hdt * dvy, pz + hdt * dvz
    x[0, 0] = X + dt * (R[0, 0] * mx + R[0, 1] * my + R[0, 2] * mz)
    x[1, 0] = Y + dt * (R[1, 0] * mx + R[1, 1] * my + R[1, 2] * mz)
    x[2, 0] = Z + dt * (R[2, 0] * mx + R[2, 1] * my + R[2, 2] * mz)
    x[3, 0] = px + dt * dvx
    x[4, 0] = py + dt * dvy
    x[5, 0] = pz + dt * dvz
    x[6, 0] = 0.0
    x[7, 0] = 0.0
    x[8, 0] = 0.0

    # the Jacobian, as kalman.py documents it (attitude error R_true = R exp([D]x))
    for i in range(N):
        for j in range(N):
            F[i, j] = 1.0 if i == j else 0.0
    for i in range(3):
        # position from body velocity: R dt; from the attitude error: -R [v]x dt
        # ([v]x columns: (0, pz, -py), (-pz, 0, px), (py, -px, 0))
        r0, r1, r2 = R[i, 0], R[i, 1], R[i, 2]
        F[i, 3] = r0 * dt
        F[i, 4] = r1 * dt
        F[i, 5] = r2 * dt
        F[i, 6] = -(r1 * pz - r2 * py) * dt
        F[i, 7] = -(-r0 * pz + r2 * px) * dt
        F[i, 8] = -(r0 * py - r1 * px) * dt
    # body velocity from body velocity: I - [omega]x dt
    F[3, 4] = wz * dt
    F[3, 5] = -wy * dt
    F[4, 3] = -wz * dt
    F[4, 5] = wx * dt
    F[5, 3] = wy * dt
    F[5, 4] = -wx * dt
    if kd != 0.0:
        F[3, 3] -= kd * dt
        F[4, 4] -= kd * dt
    # body velocity from the attitude error: -g [R^T e_z]x dt
    gd = -g * dt
    e0, e1, e2 = R[2, 0], R[2, 1], R[2, 2]
    F[3, 7] = -e2 * gd
    F[3, 8] = e1 * gd
    F[4, 6] = e2 * gd
    F[4, 8] = -e0 * gd
    F[5, 6] = -e1 * gd
    F[5, 7] = e0 * gd
    # attitude error from attitude error: exp(-[omega dt]x)
    A = np.empty((3, 3))
    _small_rotation(wx * dt, wy * dt, wz * dt, A)
    for i in range(3):
        for j in range(3):
            F[6 + i, 6 + j] = A[i, j]

    # P <- F P F^T + Q
    _sandwich(F, P, P)
    for i in range(N):
        P[i, i] += qdiag[i]


@njit(cache=True)
def _sandwich(A, P, out):
    """out <- A P A^T (``out`` may be ``P``), skipping A's zeros (a Jacobian is mostly zeros)."""
    n = P.shape[0]
    T = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                f = A[i, k]
                if f != 0.0:
                    s += f * P[k, j]
            T[i, j] = s
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                f = A[j, k]
                if f != 0.0:
                    s += T[i, k] * f
            out[i, j] = s


@njit(cache=True)
def _invert(S, m, SI):
    """SI <- S^-1 for the m x m ``S`` (m <= 3) by Gauss-Jordan with partial pivoting; False if singular
    or not finite."""
    Aug = np.zeros((m, 2 * m))
    for i in range(m):
        for j in range(m):
            Aug[i, j] = S[i, j]
        Aug[i, m + i] = 1.0
    for c in range(m):
        p = c
        best = abs(Aug[c, c])
        for r in range(c + 1, m):
            v = abs(Aug[r, c])
            if v > best:
                best, p = v, r
        if not best > 0.0 or best - best != 0.0:
            return False
        if p != c:
            for j in range(2 * m):
                Aug[c, j], Aug[p, j] = Aug[p, j], Aug[c, j]
        piv = Aug[c, c]
        for j in range(2 * m):
            Aug[c, j] /= piv
        for r in range(m):
            if r != c:
                f = Aug[r, c]
                if f != 0.0:
                    for j in range(2 * m):
                        Aug[r, j] -= f * Aug[c, j]
    for i in range(m):
        for j in range(m):
            v = Aug[i, m + j]
            if v - v != 0.0:
                return False
            SI[i, j] = v
    return True


@njit(cache=True)
def update(x, P, H, hx, z, R):
    """The Joseph-form EKF update (filterpy's ``update``): K = P H^T S^-1, x += K (z - hx),
    P = (I - K H) P (I - K H)^T + K R K^T. ``H`` (m, n), ``hx``, ``z`` (m, 1), ``R`` (m, m). False
    (nothing changed) if S cannot be inverted."""
    m, n = H.shape
    PHT = np.empty((n, m))
    for i in range(n):
        for a in range(m):
            s = 0.0
            for k in range(n):
                h = H[a, k]
                if h != 0.0:
                    s += P[i, k] * h
            PHT[i, a] = s
    S = np.empty((m, m))
    for a in range(m):
        for b in range(m):
            s = R[a, b]
            for k in range(n):
                h = H[a, k]
                if h != 0.0:
                    s += h * PHT[k, b]
            S[a, b] = s
    SI = np.empty((m, m))
    if not _invert(S, m, SI):
        return False
    K = np.empty((n, m))
    for i in range(n):
        for b in range(m):
            s = 0.0
            for a in range(m):
                s += PHT[i, a] * SI[a, b]
            K[i, b] = s
    for i in range(n):
        s = 0.0
        for a in range(m):
            s += K[i, a] * (z[a, 0] - hx[a, 0])
        x[i, 0] += s
    IKH = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            s = 0.0
            for a in range(m):
                s += K[i, a] * H[a, j]
            IKH[i, j] = (1.0 if i == j else 0.0) - s
    KR = np.empty((n, m))
    for i in range(n):
        for b in range(m):
            s = 0.0
            for a in range(m):
                s += K[i, a] * R[a, b]
            KR[i, b] = s
    _sandwich(IKH, P, P)
    for i in range(n):
        for j in range(n):
            r = 0.0
            for b in range(m):
                r += KR[i, b] * K[j, b]
            P[i, j] += r
    return True


@njit(cache=True)
def finalize(x, P, q):
    """kalman_core.c kalmanCoreFinalize: the attitude error (x[6:9]) into the quaternion ``q``,
    the error zeroed, P rotated with the reference (A_DD = exp(-[D/2]x) to second order). True if
    the quaternion changed."""
    v0, v1, v2 = x[6, 0], x[7, 0], x[8, 0]
    if v0 == 0.0 and v1 == 0.0 and v2 == 0.0:
        return False
    angle = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    x[6, 0] = 0.0
    x[7, 0] = 0.0
    x[8, 0] = 0.0
    if not angle < 10.0:  # kalman_core.c: a diverged error is not applied
        return False
    ca = math.cos(0.5 * angle)
    sa = math.sin(0.5 * angle) / angle
    dx, dy, dz, dw = sa * v0, sa * v1, sa * v2, ca
    qx, qy, qz, qw = q[0], q[1], q[2], q[3]
    nw = qw * dw - qx * dx - qy * dy - qz * dz
    nx = qw * dx + qx * dw + qy * dz - qz * dy
    ny = qw * dy - qx * dz + qy * dw + qz * dx
    nz = qw * dz + qx * dy - qy * dx + qz * dw
    rn = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    q[0], q[1], q[2], q[3] = nx * rn, ny * rn, nz * rn, nw * rn
    A = np.empty((3, 3))
    _small_rotation(0.5 * v0, 0.5 * v1, 0.5 * v2, A)
    # P[:, 6:9] <- P[:, 6:9] A^T, then P[6:9, :] <- A P[6:9, :]
    for i in range(N):
        c0, c1, c2 = P[i, 6], P[i, 7], P[i, 8]
        for a in range(3):
            P[i, 6 + a] = c0 * A[a, 0] + c1 * A[a, 1] + c2 * A[a, 2]
    for j in range(N):
        r0, r1, r2 = P[6, j], P[7, j], P[8, j]
        for a in range(3):
            P[6 + a, j] = A[a, 0] * r0 + A[a, 1] * r1 + A[a, 2] * r2
    return True


@njit(cache=True)
def condition(x, P, q, min_cov, max_cov, max_pos, max_vel):
    """base.OnboardEstimator._condition for the kalman filter: no position below the floor (z = 0)
    and no body velocity into it, P symmetric, its diagonal within [min_cov, max_cov] (a row and
    column scaled down, a floor entry raised), and whether the state is within the bounds."""
    if x[2, 0] < 0.0:
        x[2, 0] = 0.0
        qx, qy, qz, qw = q[0], q[1], q[2], q[3]
        r20 = 2.0 * (qx * qz - qw * qy)
        r21 = 2.0 * (qy * qz + qw * qx)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        vz = r20 * x[3, 0] + r21 * x[4, 0] + r22 * x[5, 0]
        if vz < 0.0:
            x[3, 0] -= vz * r20
            x[4, 0] -= vz * r21
            x[5, 0] -= vz * r22
    n = P.shape[0]
    for i in range(n):
        v = x[i, 0]
        if v - v != 0.0:
            return NOT_FINITE
        for j in range(n):
            v = P[i, j]
            if v - v != 0.0:
                return NOT_FINITE
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = v
            P[j, i] = v
    scale = np.ones(n)
    low = np.zeros(n, dtype=np.bool_)
    bounded = False
    for i in range(n):
        d = P[i, i]
        if d > max_cov:
            scale[i] = math.sqrt(max_cov / d)
            bounded = True
        elif d < min_cov[i]:
            low[i] = True
            bounded = True
    if bounded:
        for i in range(n):
            for j in range(n):
                P[i, j] = P[i, j] * scale[i] * scale[j]
        for i in range(n):
            if low[i]:
                P[i, i] = min_cov[i]
    for i in range(3):
        if not abs(x[i, 0]) < max_pos:
            return OUT_OF_BOUNDS
    for i in range(3, 6):
        if not abs(x[i, 0]) < max_vel:
            return OUT_OF_BOUNDS
    return HEALTHY


@njit(cache=True)
def measure(x, P, H, hx, z, R, q, min_cov, max_cov, max_pos, max_vel):
    """One measurement: :func:`update`, :func:`finalize`, :func:`condition` (NOT_FINITE and nothing
    applied if the innovation covariance cannot be inverted)."""
    if not update(x, P, H, hx, z, R):
        return NOT_FINITE
    finalize(x, P, q)
    return condition(x, P, q, min_cov, max_cov, max_pos, max_vel)



@njit(cache=True)
def flow_measure(x, P, zm, R2, q, min_cov, max_cov, max_pos, max_vel, z, floored, c, g, wx, wy, r20, r21, H, hx):
    """The flow update (``mm_flow.c``'s model, both axes) in one call: :mod:`kalman`'s Jacobian and
    :mod:`base`'s predicted measurement written into the (2, 9) ``H`` and (2, 1) ``hx`` scratch arrays,
    then :func:`measure`. ``z``: the height over the surface, floored (``floored``) at mm_flow.c's
    0.1 m; ``c`` = dt npix / thetapix; ``g`` = c R22 / z; ``wx``, ``wy`` the mean gyro over the sample;
    ``r20``, ``r21`` the attitude's R[2, 0], R[2, 1]."""
    vbx, vby = x[3, 0], x[4, 0]
    for i in range(2):
        for j in range(N):
            H[i, j] = 0.0
    H[0, 3] = g
    H[1, 4] = g
    if not floored:
        H[0, 2] = -g * vbx / z
        H[1, 2] = -g * vby / z
    # d(R22)/dD0 = -R21, d(R22)/dD1 = R20
    cz = c / z
    H[0, 6] = -cz * vbx * r21
    H[0, 7] = cz * vbx * r20
    H[1, 6] = -cz * vby * r21
    H[1, 7] = cz * vby * r20
    hx[0, 0] = g * vbx - c * wy
    hx[1, 0] = g * vby + c * wx
    return measure(x, P, H, hx, zm, R2, q, min_cov, max_cov, max_pos, max_vel)


_warm = False


def warm_up() -> None:
    """Load (or compile) every kernel once, on throwaway arrays: the first call of a numba function costs
    ~0.1-0.5 s (reading the cache next to this file, or compiling it on a fresh checkout), which belongs in
    a simulation's set-up, not in its first simulated second."""
    global _warm
    if _warm:
        return
    x = np.zeros((N, 1))
    P = np.eye(N) * 1e-3
    F = np.empty((N, N))
    q = np.array([0.0, 0.0, 0.0, 1.0])
    propagate(x, P, F, np.full(N, 1e-6), 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, GRAVITY, 0.0, 0.0, 0.0, 0.01, 0.0, True)
    H = np.zeros((1, N))
    H[0, 2] = 1.0
    one = np.ones((1, 1))
    measure(x, P, H, one * 0.0, one, one * 1e-4, q, np.full(N, 1e-10), 100.0, 100.0, 10.0)
    H2 = np.zeros((2, N))
    H2[0, 3] = H2[1, 4] = 1.0
    measure(x, P, H2, np.zeros((2, 1)), np.zeros((2, 1)), np.eye(2), q, np.full(N, 1e-10), 100.0, 100.0, 10.0)
    H3 = np.zeros((3, N))
    H3[0, 3] = H3[1, 4] = H3[2, 5] = 1.0
    measure(x, P, H3, np.zeros((3, 1)), np.zeros((3, 1)), np.eye(3), q, np.full(N, 1e-10), 100.0, 100.0, 10.0)
    condition(x, P, q, np.full(N, 1e-10), 100.0, 100.0, 10.0)
    x[2, 0] = 0.5
    for floored in (False, True):
        flow_measure(x, P, np.zeros((2, 1)), np.eye(2), q, np.full(N, 1e-10), 100.0, 100.0, 10.0, x[2, 0], floored,
                     0.1, 0.2, 0.0, 0.0, 0.0, 0.0, np.zeros((2, N)), np.zeros((2, 1)))
    _warm = True
