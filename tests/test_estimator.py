"""The onboard estimator on a synthetic flight from independent analytic kinematics.

The flight: 2 s at rest on the floor (gyro calibration), a smooth take-off to
1 m, then a circle of 1 m radius at ~0.45 m/s with a gentle height wave and two
yaw turns. The attitude is the one a quadrotor must have to fly it (thrust axis
along a + g e_z), so the true specific force is along body z. Truth goes through
the sensor models (with noise) into the estimator.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gatenav.config import EstimatorConfig, FlowConfig, ImuConfig, ToFConfig
from gatenav.hal.geometry import GRAVITY
from gatenav.hal.types import FlowSample, ImuSample, RangeSample
from gatenav.sitl.estimator import MAX_COVARIANCE, KalmanEstimator, MahonyEstimator, OnboardEstimator
from gatenav.sitl.sensors import FlowModel, ImuModel, ToFModel

IMU_HZ = 500
PRED_EVERY = 5  # 100 Hz prediction and flow
T_REST = 2.0
T_END = T_REST + 60.0
YAW0 = 0.4
RADIUS = 1.0
OMEGA = 0.45  # rad/s along the circle


def _smooth(s):
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


def _smooth_int(s):
    """Integral of _smooth from 0 to s (s may exceed 1)."""
    c = np.clip(s, 0.0, 1.0)
    return 2.5 * c**4 - 3.0 * c**5 + c**6 + np.maximum(s - 1.0, 0.0)


def _position(t):
    phi = OMEGA * 3.0 * _smooth_int((t - 5.0) / 3.0)  # circle phase, rate ramps up over 5..8 s
    x = RADIUS * np.sin(phi)
    y = RADIUS * (1.0 - np.cos(phi))
    z = 1.0 * _smooth((t - T_REST) / 3.0) + 0.1 * np.sin(0.3 * (t - 5.0)) * _smooth((t - 5.0) / 3.0)
    return np.stack([x, y, z], axis=-1)


def _yaw(t):
    return YAW0 + 2.0 * math.pi * _smooth((t - 15.0) / 10.0) - math.pi * _smooth((t - 35.0) / 8.0)


def _rotation(t, h=1e-3):
    """R (body -> world) for a quadrotor flying _position with heading _yaw; also a and v."""
    p0, pp, pm = _position(t), _position(t + h), _position(t - h)
    v = (pp - pm) / (2 * h)
    a = (pp - 2 * p0 + pm) / (h * h)
    f = a + np.array([0.0, 0.0, GRAVITY])
    b3 = f / np.linalg.norm(f, axis=-1, keepdims=True)
    psi = _yaw(t)
    xc = np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], axis=-1)
    b2 = np.cross(b3, xc)
    b2 /= np.linalg.norm(b2, axis=-1, keepdims=True)
    b1 = np.cross(b2, b3)
    return np.stack([b1, b2, b3], axis=-1), v, a


def make_flight():
    t = np.arange(int(round(T_END * IMU_HZ)) + 1) / IMU_HZ
    # the vehicle sits on the floor until T_REST: exact zeros there
    R, v, a = _rotation(t)
    h = 1e-4
    Rp, _, _ = _rotation(t + h)
    Rm, _, _ = _rotation(t - h)
    W = np.einsum("nji,njk->nik", R, (Rp - Rm) / (2 * h))  # R^T Rdot = [omega]x
    omega = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=-1)
    f_world = a + np.array([0.0, 0.0, GRAVITY])
    f_body = np.einsum("nji,nj->ni", R, f_world)
    v_body = np.einsum("nji,nj->ni", R, v)
    pos = _position(t)
    rpy = np.stack(
        [np.arctan2(R[:, 2, 1], R[:, 2, 2]), -np.arcsin(np.clip(R[:, 2, 0], -1, 1)), np.arctan2(R[:, 1, 0], R[:, 0, 0])],
        axis=-1,
    )
    return dict(t=t, R=R, pos=pos, vel=v, omega=omega, f_body=f_body, v_body=v_body, rpy=rpy)


@pytest.fixture(scope="module")
def flight():
    return make_flight()


def fly(flight, seed=1, textured=True, gyro_bias_dps=None):
    rng = np.random.default_rng(seed)
    imu_cfg, tof_cfg, flow_cfg = ImuConfig(), ToFConfig(), FlowConfig()
    imu = ImuModel(imu_cfg, rng)
    if gyro_bias_dps is not None:
        imu.gyro_bias = tuple(math.radians(b) for b in gyro_bias_dps)
    tof = ToFModel(tof_cfg, rng)
    flow = FlowModel(flow_cfg, rng)
    est = OnboardEstimator(EstimatorConfig(), flow_cfg, IMU_HZ)
    est.reset((0.0, 0.0, 0.0), YAW0)

    t, R = flight["t"], flight["R"]
    omega = flight["omega"].tolist()
    f_body = flight["f_body"].tolist()
    v_body = flight["v_body"].tolist()
    z = flight["pos"][:, 2]
    r22 = R[:, 2, 2]
    rng_true = (z / r22).tolist()
    n = len(t)
    est_pos = np.full((n, 3), np.nan)
    est_rpy = np.full((n, 3), np.nan)
    tof_tick = -1
    diag_max = 0.0
    for k in range(n):
        tk = float(t[k])
        est.on_imu(imu.sample(tk, omega[k], f_body[k]))
        if k % PRED_EVERY == 0:
            est.predict(tk)
            est.on_flow(flow.sample(tk, PRED_EVERY / IMU_HZ, v_body[k], omega[k], rng_true[k], textured))
        tick = (k * 40) // IMU_HZ
        if tick != tof_tick:
            tof_tick = tick
            est.on_range(tof.sample(tk, rng_true[k]))
        if k % PRED_EVERY == 0:
            e = est.estimate()
            est_pos[k] = e.position
            est_rpy[k] = e.attitude
            diag_max = max(diag_max, float(np.max(np.diag(est.covariance))))
    sel = ~np.isnan(est_pos[:, 0])
    return est, sel, est_pos, est_rpy, diag_max


def _att_err_deg(rpy_a, rpy_b):
    """Angle of the rotation between two ZYX attitudes (vectorised)."""

    def rot(rpy):
        r, p, y = rpy[:, 0], rpy[:, 1], rpy[:, 2]
        cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
        return np.stack(
            [
                np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
                np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
                np.stack([-sp, cp * sr, cp * cr], -1),
            ],
            -2,
        )

    Ra, Rb = rot(rpy_a), rot(rpy_b)
    tr = np.einsum("nij,nij->n", Ra, Rb)
    return np.degrees(np.arccos(np.clip((tr - 1) / 2, -1, 1)))


def test_flight_is_consistent(flight):
    """The synthetic truth itself: at rest it reads +g, tilts stay small, yaw turns."""
    assert np.allclose(flight["f_body"][0], [0, 0, GRAVITY], atol=1e-6)
    assert np.allclose(flight["omega"][0], 0, atol=1e-9)
    tilt = np.degrees(np.arccos(flight["R"][:, 2, 2]))
    assert 0.5 < tilt.max() < 5.0
    speed = np.linalg.norm(flight["vel"], axis=1)
    assert 0.4 < speed.max() < 0.8
    assert np.abs(flight["omega"][:, 2]).max() > 0.5  # the yaw turn


def test_estimator_tracks_the_flight(flight):
    est, sel, pos, rpy, diag_max = fly(flight)
    assert est.calibrated
    assert est.estimate().valid
    assert sum(est.dropped.values()) == 0
    after = sel & (flight["t"] >= 1.0)
    err = pos[after] - flight["pos"][after]
    pos_rms = math.sqrt(np.mean(np.sum(err**2, axis=1)))
    z_rms = math.sqrt(np.mean(err[:, 2] ** 2))
    att = _att_err_deg(rpy[after], flight["rpy"][after])
    print(f"pos rms {pos_rms:.3f} m, z rms {z_rms:.4f} m, att max {att.max():.2f} deg, P max {diag_max:.3g}")
    assert pos_rms < 0.1
    assert z_rms < 0.02
    assert att.max() < 2.0
    assert np.all(np.isfinite(est.covariance))


def test_textureless_floor_does_not_blow_up(flight):
    est, sel, pos, rpy, diag_max = fly(flight, textured=False)
    assert est.rejected["flow"] > 5000 and est.updates["flow"] == 0
    assert np.all(np.isfinite(pos[sel]))
    P = est.covariance
    assert np.all(np.isfinite(P)) and diag_max <= MAX_COVARIANCE * (1 + 1e-9)
    assert np.all(np.linalg.eigvalsh(0.5 * (P + P.T)) > -1e-9)
    after = sel & (flight["t"] >= 1.0)
    z_rms = math.sqrt(np.mean((pos[after, 2] - flight["pos"][after, 2]) ** 2))
    assert z_rms < 0.03  # the ToF still holds the height
    att = _att_err_deg(rpy[after], flight["rpy"][after])
    assert att.max() < 2.0


def _rest_samples(n, bias_rad, seed=3):
    rng = np.random.default_rng(seed)
    g = rng.standard_normal((n, 3)) * math.radians(0.2)
    a = rng.standard_normal((n, 3)) * 0.03
    return [
        ImuSample(k / IMU_HZ, tuple((g[k] + bias_rad).tolist()), (a[k, 0], a[k, 1], GRAVITY + a[k, 2])) for k in range(n)
    ]


def test_gyro_calibration_removes_bias():
    bias = np.radians([0.5, -0.5, 0.5])
    n = 31 * IMU_HZ
    samples = _rest_samples(n, bias)
    est = OnboardEstimator(EstimatorConfig(), FlowConfig(), IMU_HZ)
    assert not est.calibrated
    for s in samples[:IMU_HZ]:
        est.on_imu(s)
    assert est.calibrated
    assert np.allclose(est.gyro_bias, bias, atol=math.radians(0.05))
    for s in samples[IMU_HZ:]:
        est.on_imu(s)
    roll, pitch, yaw = est.attitude_rpy()
    # uncorrected, 0.5 dps would have turned the yaw by 15 deg in 30 s
    assert abs(math.degrees(yaw)) < 0.5
    assert abs(math.degrees(roll)) < 0.5 and abs(math.degrees(pitch)) < 0.5
    rates = [est.rates()]
    assert np.all(np.abs(np.degrees(rates)) < 1.0)

    # with no calibration window the bias stays in and yaw drifts
    raw = OnboardEstimator(EstimatorConfig(gyro_calibration_s=0.0), FlowConfig(), IMU_HZ)
    assert raw.calibrated
    for s in samples[: 10 * IMU_HZ]:
        raw.on_imu(s)
    assert math.degrees(raw.attitude_rpy()[2]) > 4.0


def test_nan_measurements_are_dropped_and_counted():
    est = OnboardEstimator(EstimatorConfig(), FlowConfig(), IMU_HZ)
    est.reset((0.0, 0.0, 0.0), 0.0)
    nan, inf = float("nan"), float("inf")
    samples = _rest_samples(3 * IMU_HZ, np.zeros(3))
    for k, s in enumerate(samples):
        est.on_imu(s)
        if k == 700:
            est.on_imu(ImuSample(s.timestamp, (nan, 0.0, 0.0), (0.0, 0.0, GRAVITY)))
            est.on_imu(ImuSample(s.timestamp, (0.0, 0.0, 0.0), (0.0, inf, GRAVITY)))
        if k % 5 == 0:
            est.predict(s.timestamp)
            est.on_flow(FlowSample(s.timestamp, 0.01, 0.0, 0.0, 60, True))
            if k == 1000:
                est.on_flow(FlowSample(s.timestamp, 0.01, nan, 0.0, 60, True))
                est.on_flow(FlowSample(s.timestamp, inf, 1.0, 0.0, 60, True))
                est.predict(nan)
        if k % 12 == 0:
            est.on_range(RangeSample(s.timestamp, 0.0, True, 0.0025))
            if k == 1200:
                est.on_range(RangeSample(s.timestamp, nan, True, 0.0025))
                est.on_range(RangeSample(s.timestamp, 1.0, True, inf))
                est.on_range(RangeSample(s.timestamp, nan, False, 0.0))  # invalid: skipped, not a drop
    assert est.dropped == {"imu": 2, "predict": 1, "range": 2, "flow": 2}
    assert est.rejected["range"] == 1
    e = est.estimate()
    assert e.valid
    assert all(math.isfinite(v) for v in e.position + e.velocity + e.attitude)
    assert np.linalg.norm(e.position) < 0.05 and e.position[2] >= 0.0
    assert abs(e.height_m) < 0.01


def test_reset_and_outputs():
    est = OnboardEstimator(EstimatorConfig(gyro_calibration_s=0.0), FlowConfig(), IMU_HZ)
    est.reset((1.0, 2.0, 0.5), yaw=1.0)
    e = est.estimate()
    assert e.position == (1.0, 2.0, 0.5) and e.velocity == (0.0, 0.0, 0.0)
    assert e.attitude[2] == pytest.approx(1.0)
    assert math.isnan(e.height_m)
    r, p, y = est.attitude_rpy()
    assert isinstance(r, float) and y == pytest.approx(1.0)
    # one ToF reading sets height_m = range * R22
    est.on_range(RangeSample(0.0, 0.5, True, 0.0025))
    assert est.estimate().height_m == pytest.approx(0.5)


def test_pitch_sign_convention():
    """Positive pitch is nose down (types.py): a pitch-rate q > 0 must raise the pitch estimate."""
    est = OnboardEstimator(EstimatorConfig(gyro_calibration_s=0.0, mahony_kp=0.0, mahony_ki=0.0), FlowConfig(), IMU_HZ)
    for k in range(IMU_HZ):
        est.on_imu(ImuSample(k / IMU_HZ, (0.0, 0.1, 0.0), (0.0, 0.0, GRAVITY)))
    r, p, y = est.attitude_rpy()
    assert p == pytest.approx(0.1, abs=1e-3) and abs(r) < 1e-6
    est2 = OnboardEstimator(EstimatorConfig(gyro_calibration_s=0.0, mahony_kp=0.0, mahony_ki=0.0), FlowConfig(), IMU_HZ)
    for k in range(IMU_HZ):
        est2.on_imu(ImuSample(k / IMU_HZ, (0.1, 0.0, 0.0), (0.0, 0.0, GRAVITY)))
    assert est2.attitude_rpy()[0] == pytest.approx(0.1, abs=1e-3)


@pytest.mark.parametrize(("attitude", "cls", "n"), [("kalman", KalmanEstimator, 9), ("mahony", MahonyEstimator, 6)])
def test_attitude_picks_the_filter(attitude, cls, n):
    est = OnboardEstimator(EstimatorConfig(attitude=attitude), FlowConfig(), IMU_HZ)
    assert type(est) is cls and isinstance(est, OnboardEstimator) and est.mode == attitude
    assert est.covariance.shape == (n, n)
    with pytest.raises(ValueError, match="unknown filter"):
        OnboardEstimator(EstimatorConfig.model_construct(attitude="madgwick"), FlowConfig(), IMU_HZ)


@pytest.mark.parametrize("attitude", ["kalman", "mahony"])
def test_position_variance_is_the_position_block_of_p(attitude):
    """What the CRTP log's kalman.varPX/varPY/varPZ report: the x, y, z diagonal of P, as floats."""
    est = OnboardEstimator(EstimatorConfig(attitude=attitude, gyro_calibration_s=0.0), FlowConfig(), IMU_HZ)
    est.reset((0.0, 0.0, 0.5), 0.0)
    v0 = est.position_variance()
    assert v0 == pytest.approx((1e-4, 1e-4, 1e-4))  # INITIAL_POSITION_STD_M squared
    for k in range(2 * IMU_HZ):  # hovering still at 0.5 m, ToF but no flow: x, y drift, z is held
        t = k / IMU_HZ
        est.on_imu(ImuSample(t, (0.0, 0.0, 0.0), (0.0, 0.0, GRAVITY)))
        if k % PRED_EVERY == 0:
            est.predict(t)
        if k % 12 == 0:
            est.on_range(RangeSample(t, 0.5, True, 0.0025))
    var = est.position_variance()
    assert all(type(v) is float for v in var)
    assert var == tuple(np.diag(est.covariance)[:3].tolist())
    assert var[0] > 10 * v0[0] and var[1] > 10 * v0[1]
    assert var[2] < 0.0025**2 * 2
