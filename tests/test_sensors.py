"""Sensor models: IMU noise and bias, ToF noise law and range limit, flow formula, sign and accumulator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gatenav.config import FlowConfig, ImuConfig, ToFConfig
from gatenav.hal.types import FlowSample, ImuSample, RangeSample
from gatenav.sitl.sensors import FlowModel, ImuModel, ToFModel, tof_std_m
from gatenav.sitl.sensors.tof import TOF_EXP_K

G = 9.81


def _firmware_tof_std(d):
    k = math.log(0.2 / 0.0025) / 1.5
    return 0.0025 * (1.0 + math.exp(k * (d - 2.5)))


# --------------------------------------------------------------------------- IMU


def test_imu_at_rest_reads_gravity_with_configured_noise():
    cfg = ImuConfig()
    imu = ImuModel(cfg, np.random.default_rng(42))
    n = 20000
    s = [imu.sample(k / cfg.rate_hz, (0.0, 0.0, 0.0), (0.0, 0.0, G)) for k in range(n)]
    assert isinstance(s[0], ImuSample)
    acc = np.array([x.acc for x in s])
    gyro = np.array([x.gyro for x in s])
    # mean: gravity plus the turn-on bias (std 0.03 m/s^2, so within ~4 sigma of it)
    assert np.allclose(acc.mean(axis=0), [0.0, 0.0, G], atol=4 * cfg.acc_bias_std_mps2)
    assert np.allclose(acc.mean(axis=0), np.array(imu.acc_bias) + [0, 0, G], atol=0.002)
    # white noise std (the bias is constant; the gyro's walks slowly, so detrend by differencing)
    assert np.allclose(acc.std(axis=0), cfg.acc_noise_std_mps2, rtol=0.05)
    gyro_std = np.diff(gyro, axis=0).std(axis=0) / math.sqrt(2.0)
    assert np.allclose(gyro_std, math.radians(cfg.gyro_noise_std_dps), rtol=0.05)
    # the turn-on gyro bias is present and of the configured size (per-axis, loosely)
    b = np.array(imu.gyro_bias)
    assert np.all(np.abs(b) < math.radians(5 * cfg.gyro_bias_std_dps))
    assert np.allclose(gyro.mean(axis=0), b, atol=math.radians(0.05))


def test_imu_turn_on_bias_statistics():
    cfg = ImuConfig()
    rng = np.random.default_rng(7)
    biases = np.array([ImuModel(cfg, rng).gyro_bias for _ in range(400)])
    assert biases.std() == pytest.approx(math.radians(cfg.gyro_bias_std_dps), rel=0.1)
    acc_b = np.array([ImuModel(cfg, rng).acc_bias for _ in range(400)])
    assert acc_b.std() == pytest.approx(cfg.acc_bias_std_mps2, rel=0.1)


def test_imu_gyro_bias_random_walk():
    cfg = ImuConfig(gyro_noise_std_dps=0.0, gyro_bias_std_dps=0.0, gyro_bias_walk_dps_sqrt_s=1.0)
    rng = np.random.default_rng(3)
    finals = []
    for _ in range(200):
        imu = ImuModel(cfg, rng)
        for k in range(1, 501):  # 1 s at 500 Hz
            s = imu.sample(k / 500.0, (0.0, 0.0, 0.0), (0.0, 0.0, G))
        finals.append(s.gyro)
    # after 1 s the walk has a std of 1 dps
    assert np.degrees(np.array(finals)).std() == pytest.approx(1.0, rel=0.15)


def test_imu_deterministic():
    cfg = ImuConfig()
    a = ImuModel(cfg, np.random.default_rng(5))
    b = ImuModel(cfg, np.random.default_rng(5))
    for k in range(5000):  # crosses a noise block boundary
        sa = a.sample(k * 0.002, (0.1, 0.2, 0.3), (0.0, 0.0, G))
        sb = b.sample(k * 0.002, (0.1, 0.2, 0.3), (0.0, 0.0, G))
        assert sa == sb
    c = ImuModel(cfg, np.random.default_rng(6))
    assert c.sample(0.0, (0, 0, 0), (0, 0, G)) != ImuModel(cfg, np.random.default_rng(5)).sample(0.0, (0, 0, 0), (0, 0, G))


# --------------------------------------------------------------------------- ToF


def test_tof_formula_constant():
    assert TOF_EXP_K == pytest.approx(math.log(0.2 / 0.0025) / 1.5)
    cfg = ToFConfig()
    for d in (0.0, 1.0, 2.5, 3.0, 4.0):
        assert tof_std_m(cfg, d) == pytest.approx(_firmware_tof_std(d))
    assert tof_std_m(cfg, 4.0) == pytest.approx(0.0025 + 0.2)


@pytest.mark.parametrize("d", [1.0, 3.0])
def test_tof_noise_matches_firmware_law(d):
    cfg = ToFConfig()
    tof = ToFModel(cfg, np.random.default_rng(11))
    s = [tof.sample(k / 40.0, d) for k in range(8000)]
    assert all(x.valid for x in s)
    r = np.array([x.range_m for x in s])
    expected = _firmware_tof_std(d)
    assert r.std() == pytest.approx(expected, rel=0.15)
    assert r.mean() == pytest.approx(d, abs=4 * expected / math.sqrt(len(r)) + 0.0005)
    # the reported std is the firmware's (unscaled) value at the measured distance
    assert np.median([x.std_m for x in s]) == pytest.approx(expected, rel=0.15)


def test_tof_noise_scale_scales_noise_not_reported_std():
    cfg = ToFConfig(noise_scale=2.0)
    tof = ToFModel(cfg, np.random.default_rng(12))
    s = [tof.sample(0.0, 3.0) for _ in range(8000)]
    r = np.array([x.range_m for x in s])
    assert r.std() == pytest.approx(2.0 * _firmware_tof_std(3.0), rel=0.15)
    assert np.median([x.std_m for x in s]) == pytest.approx(_firmware_tof_std(3.0), rel=0.15)


def test_tof_invalid_beyond_max_range_or_no_hit():
    tof = ToFModel(ToFConfig(), np.random.default_rng(0))
    for d in (4.01, 5.0, 10.0, None, float("inf"), float("nan")):
        s = tof.sample(0.0, d)
        assert isinstance(s, RangeSample)
        assert not s.valid and math.isnan(s.range_m)
    s = tof.sample(0.0, 2.0)
    assert s.valid and abs(s.range_m - 2.0) < 0.05
    # at rest on the floor: ~0, never negative
    low = [tof.sample(0.0, 0.0) for _ in range(200)]
    assert all(x.valid and 0.0 <= x.range_m < 0.02 for x in low)


def test_tof_deterministic():
    a = ToFModel(ToFConfig(), np.random.default_rng(9))
    b = ToFModel(ToFConfig(), np.random.default_rng(9))
    for k in range(5000):
        d = 0.5 + (k % 50) * 0.1
        sa, sb = a.sample(k, d), b.sample(k, d)
        assert (sa.valid, repr(sa.range_m), sa.std_m) == (sb.valid, repr(sb.range_m), sb.std_m)


# --------------------------------------------------------------------------- flow


def _firmware_px(cfg, dt, v_body, omega, z, r22=1.0):
    """mm_flow.c predictedNX/NY (pixels), with z/R22 the distance along the beam."""
    z = max(z, cfg.min_height_m)
    c = dt * cfg.npix / cfg.thetapix
    return (c * (v_body[0] * r22 / z - omega[1]), c * (v_body[1] * r22 / z + omega[0]))


def test_flow_forward_motion_matches_formula_and_sign():
    cfg = FlowConfig(count_noise_std=0.0)
    flow = FlowModel(cfg, np.random.default_rng(0))
    dt, v, h = 0.01, (1.0, 0.0, 0.0), 1.0
    px, py = _firmware_px(cfg, dt, v, (0, 0, 0), h)
    assert px > 0  # forward flight gives positive dpixel_x
    s = [flow.sample(k * dt, dt, v, (0.0, 0.0, 0.0), h, True) for k in range(100)]
    assert isinstance(s[0], FlowSample)
    assert all(x.valid and x.squal == cfg.squal_textured for x in s)
    counts = np.array([x.dpixel_x for x in s])
    assert np.all(counts == np.round(counts))  # integer counts
    assert np.all(np.abs(counts - 10 * px) <= 1.0)  # within quantisation
    assert counts.mean() == pytest.approx(10 * px, abs=0.02)
    assert all(x.dpixel_y == 0.0 for x in s)
    # flying left gives positive dpixel_y
    s = flow.sample(0.0, dt, (0.0, 1.0, 0.0), (0.0, 0.0, 0.0), h, True)
    assert s.dpixel_y > 0 and abs(s.dpixel_y - 10 * _firmware_px(cfg, dt, (0, 1, 0), (0, 0, 0), h)[1]) <= 1.0
    # the estimator's model cancels rotation: pitching forward while moving so the floor
    # point below stays put gives no flow
    q = 0.5
    s = FlowModel(cfg, np.random.default_rng(0)).sample(0.0, dt, (q * h, 0.0, 0.0), (0.0, q, 0.0), h, True)
    assert s.dpixel_x == 0.0
    # hovering and pitching (q > 0, nose down) gives the counter-term: negative dpixel_x
    s = FlowModel(cfg, np.random.default_rng(0)).sample(0.0, dt, (0.0, 0.0, 0.0), (0.0, q, 0.0), h, True)
    assert s.dpixel_x == pytest.approx(round(-10 * dt * cfg.npix / cfg.thetapix * q), abs=0.0)
    # and rolling (p > 0) gives positive dpixel_y
    s = FlowModel(cfg, np.random.default_rng(0)).sample(0.0, dt, (0.0, 0.0, 0.0), (q, 0.0, 0.0), h, True)
    assert s.dpixel_y > 0


def test_flow_uses_range_along_beam_and_floors_it():
    cfg = FlowConfig(count_noise_std=0.0)
    f = FlowModel(cfg, np.random.default_rng(0))
    assert f.true_counts(0.01, (1.0, 0.0, 0.0), (0, 0, 0), 2.0)[0] == pytest.approx(
        10 * _firmware_px(cfg, 0.01, (1.0, 0, 0), (0, 0, 0), 2.0)[0]
    )
    # range below min_height is floored
    assert f.true_counts(0.01, (0.1, 0.0, 0.0), (0, 0, 0), 0.01) == f.true_counts(0.01, (0.1, 0.0, 0.0), (0, 0, 0), 0.1)
    # tilted: range = z / R22 reproduces the firmware's vx * R22 / z
    z, r22 = 1.0, math.cos(math.radians(10))
    assert f.true_counts(0.01, (0.5, 0.2, 0.0), (0.1, -0.2, 0.0), z / r22) == pytest.approx(
        tuple(10 * p for p in _firmware_px(cfg, 0.01, (0.5, 0.2, 0), (0.1, -0.2, 0), z, r22))
    )


def test_flow_accumulator_does_not_drift():
    cfg = FlowConfig(count_noise_std=0.0)
    flow = FlowModel(cfg, np.random.default_rng(0))
    dt, v, w, h = 0.01, (0.137, -0.071, 0.0), (0.013, 0.021, 0.0), 0.83
    tx, ty = flow.true_counts(dt, v, w, h)
    assert abs(tx - round(tx)) > 0.1 and abs(ty - round(ty)) > 0.1  # sub-count motion per sample
    s = [flow.sample(k * dt, dt, v, w, h, True) for k in range(1000)]
    assert abs(sum(x.dpixel_x for x in s) - 1000 * tx) <= 1.0
    assert abs(sum(x.dpixel_y for x in s) - 1000 * ty) <= 1.0


def test_flow_accumulator_with_noise():
    cfg = FlowConfig()  # count_noise_std = 0.25
    flow = FlowModel(cfg, np.random.default_rng(1))
    dt, v, h = 0.01, (0.3, 0.1, 0.0), 1.2
    tx, ty = flow.true_counts(dt, v, (0, 0, 0), h)
    s = [flow.sample(k * dt, dt, v, (0.0, 0.0, 0.0), h, True) for k in range(1000)]
    bound = 1.0 + 4.0 * cfg.count_noise_std * math.sqrt(1000)  # quantisation + 4 sigma of the white noise
    assert abs(sum(x.dpixel_x for x in s) - 1000 * tx) <= bound
    assert abs(sum(x.dpixel_y for x in s) - 1000 * ty) <= bound
    # per-sample error: quantisation plus the white noise
    err = np.array([x.dpixel_x for x in s]) - tx
    assert 0.2 < err.std() < 0.6


def test_flow_no_texture_or_no_range_is_invalid():
    flow = FlowModel(FlowConfig(), np.random.default_rng(0))
    for rng_m, textured in ((1.0, False), (None, True), (None, False)):
        s = flow.sample(0.0, 0.01, (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), rng_m, textured)
        assert not s.valid and s.squal == 0 and s.dpixel_x == 0.0 and s.dpixel_y == 0.0
    s = flow.sample(0.0, 0.01, (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0, True)
    assert s.valid and s.squal == FlowConfig().squal_textured


def test_flow_outliers_are_invalid():
    cfg = FlowConfig(count_noise_std=0.0)
    flow = FlowModel(cfg, np.random.default_rng(0))
    # 0.1 m up at 3 m/s: ~146 counts per 10 ms
    s = flow.sample(0.0, 0.01, (3.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.1, True)
    assert abs(s.dpixel_x) >= cfg.outlier_limit_counts and not s.valid
    s = flow.sample(0.0, 0.01, (0.5, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0, True)
    assert s.valid


def test_flow_deterministic():
    cfg = FlowConfig()
    a = FlowModel(cfg, np.random.default_rng(4))
    b = FlowModel(cfg, np.random.default_rng(4))
    for k in range(5000):
        args = (k * 0.01, 0.01, (0.3, -0.2, 0.0), (0.05, 0.02, 0.1), 1.0 + 0.001 * k, k % 7 != 0)
        assert a.sample(*args) == b.sample(*args)
