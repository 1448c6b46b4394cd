"""The compiled IMU model and estimator front end against the plain-float code they replaced, bit for bit.

The references below are that code (``ImuModel.sample``, ``OnboardEstimator.on_imu`` and
``MahonyEstimator._gyro_feedback`` as they were in Python), kept here as the truth the kernels must
reproduce exactly: the SITL's flights did not change when the kernels replaced them. Plus the
estimator's Python path for a filter whose feedback the kernel does not know, which must fly the
same numbers as the kernel for the feedback it does know.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gatenav.config import EstimatorConfig, FlowConfig, ImuConfig
from gatenav.hal.geometry import GRAVITY
from gatenav.hal.types import FlowSample, ImuSample, RangeSample
from gatenav.sitl.estimator import MahonyEstimator, OnboardEstimator
from gatenav.sitl.estimator import front_kernel as FK
from gatenav.sitl.sensors import ImuModel
from gatenav.sitl.sensors.imu import NOISE_BLOCK

IMU_HZ = 500.0
_DEG = math.pi / 180.0


class RefImu:
    """ImuModel.sample as it was in Python."""

    def __init__(self, cfg: ImuConfig, rng):
        self.rng = rng
        self._gstd = cfg.gyro_noise_std_dps * _DEG
        self._astd = cfg.acc_noise_std_mps2
        self._walk = cfg.gyro_bias_walk_dps_sqrt_s * _DEG
        self._default_dt = 1.0 / cfg.rate_hz
        b = rng.standard_normal(6).tolist()
        gb, ab = cfg.gyro_bias_std_dps * _DEG, cfg.acc_bias_std_mps2
        self._bgx, self._bgy, self._bgz = b[0] * gb, b[1] * gb, b[2] * gb
        self._bax, self._bay, self._baz = b[3] * ab, b[4] * ab, b[5] * ab
        self._rows = rng.standard_normal((NOISE_BLOCK, 9)).tolist()
        self._i = 0
        self._t_last = None

    def sample(self, t, g, a):
        i = self._i
        if i >= NOISE_BLOCK:
            self._rows = self.rng.standard_normal((NOISE_BLOCK, 9)).tolist()
            i = 0
        n0, n1, n2, n3, n4, n5, n6, n7, n8 = self._rows[i]
        self._i = i + 1
        tl = self._t_last
        self._t_last = t
        dt = self._default_dt if tl is None else t - tl
        if dt > 0.0:
            if dt > 1.0:
                dt = 1.0
            w = self._walk * math.sqrt(dt)
            self._bgx += w * n6
            self._bgy += w * n7
            self._bgz += w * n8
        gs, as_ = self._gstd, self._astd
        return ((g[0] + self._bgx + gs * n0, g[1] + self._bgy + gs * n1, g[2] + self._bgz + gs * n2),
                (a[0] + self._bax + as_ * n3, a[1] + self._bay + as_ * n4, a[2] + self._baz + as_ * n5))


def test_imu_model_is_the_python_model_bit_for_bit_across_noise_blocks():
    cfg = ImuConfig(gyro_bias_walk_dps_sqrt_s=0.5)  # a walk large enough to show in every sample
    ref, imu = RefImu(cfg, np.random.default_rng(11)), ImuModel(cfg, np.random.default_rng(11))
    assert imu.gyro_bias == (ref._bgx, ref._bgy, ref._bgz)
    rng = np.random.default_rng(2)
    t = 0.0
    n = 2 * NOISE_BLOCK + 300  # two refills of the noise block
    for k in range(n):
        # irregular steps: the nominal one, none, backwards, longer than a second (capped at 1 s)
        t += (0.002, 0.0, -0.001, 1.7, 0.0137)[k % 5] if k % 97 < 5 else 0.002
        g = tuple(rng.standard_normal(3).tolist())
        a = tuple((rng.standard_normal(3) * 3.0 + [0.0, 0.0, GRAVITY]).tolist())
        s = imu.sample(t, g, a)
        assert (s.gyro, s.acc) == ref.sample(t, g, a), k
        assert s.timestamp == t
    assert imu.gyro_bias == (ref._bgx, ref._bgy, ref._bgz)
    # both drew the same blocks from their generators: the next draws agree
    assert imu.rng.standard_normal() == ref.rng.standard_normal()


def test_imu_sample_into_writes_what_sample_returns_and_biases_can_be_set():
    cfg = ImuConfig()
    a, b = ImuModel(cfg, np.random.default_rng(5)), ImuModel(cfg, np.random.default_rng(5))
    out = np.full(6, np.nan)
    for k in range(50):
        t = k / IMU_HZ
        s = a.sample(t, (0.1, -0.2, 0.3), (0.5, 0.0, GRAVITY))
        b.sample_into(t, 0.1, -0.2, 0.3, 0.5, 0.0, GRAVITY, out)
        assert out.tolist() == list(s.gyro + s.acc)
    a.gyro_bias, a.acc_bias = (0.01, 0.02, 0.03), (0.1, 0.2, 0.3)
    assert a.gyro_bias == (0.01, 0.02, 0.03) and a.acc_bias == (0.1, 0.2, 0.3)
    quiet = ImuModel(ImuConfig(gyro_noise_std_dps=0.0, acc_noise_std_mps2=0.0, gyro_bias_walk_dps_sqrt_s=0.0),
                     np.random.default_rng(0))
    quiet.gyro_bias, quiet.acc_bias = (0.01, 0.02, 0.03), (0.1, 0.2, 0.3)
    s = quiet.sample(0.0, (1.0, 2.0, 3.0), (0.0, 0.0, GRAVITY))
    assert s.gyro == (1.01, 2.02, 3.03) and s.acc == (0.1, 0.2, GRAVITY + 0.3)



def test_sample_motion_is_the_sample_of_the_specific_force_in_the_body_frame():
    """The simulation's path: the velocity change over the step plus gravity, turned into the body frame
    (hal.geometry.to_body), then the sample; the same floats as the two steps apart."""
    from gatenav.hal.geometry import rowmajor_from_quat, to_body

    cfg, dt = ImuConfig(), 1.0 / IMU_HZ
    a, b = ImuModel(cfg, np.random.default_rng(9)), ImuModel(cfg, np.random.default_rng(9))
    rng = np.random.default_rng(1)
    out_a, out_b = np.zeros(6), np.zeros(6)
    vp = (0.0, 0.0, 0.0)
    for k in range(NOISE_BLOCK + 50):
        q = rng.standard_normal(4)
        R = rowmajor_from_quat(*(q / np.linalg.norm(q)).tolist())
        vel = tuple(rng.normal(0.0, 1.0, 3).tolist())
        w = tuple(rng.normal(0.0, 2.0, 3).tolist())
        f = ((vel[0] - vp[0]) * (1.0 / dt), (vel[1] - vp[1]) * (1.0 / dt), (vel[2] - vp[2]) * (1.0 / dt) + GRAVITY)
        fb = to_body(R, f)
        a.sample_into(k * dt, *w, *fb, out_a)
        b.sample_motion(k * dt, w, vel, vp, 1.0 / dt, R, out_b)
        assert out_a.tolist() == out_b.tolist(), k
        vp = vel

class RefFrontEnd:
    """OnboardEstimator.on_imu after the calibration, as it was in Python (kalman: the gyro itself as the
    feedback; mahony: sensfusion6.c's), and attitude_rpy."""

    def __init__(self, q, bias, scale, dt, mahony=None):
        self.qx, self.qy, self.qz, self.qw = q
        self.bias, self.scale, self.dt = bias, scale, dt
        self.mahony = mahony  # (two_kp, two_ki) or None
        self.ifx = self.ify = self.ifz = 0.0
        self.acc_sum, self.pg_sum, self.fg_sum = [0.0] * 3, [0.0] * 3, [0.0] * 3
        self.acc_n = self.fg_n = 0
        self.rates = (0.0, 0.0, 0.0)

    def feedback(self, gx, gy, gz, ax, ay, az):
        if self.mahony is None:
            return gx, gy, gz
        two_kp, two_ki = self.mahony
        nrm2 = ax * ax + ay * ay + az * az
        if nrm2 > 0.0:
            qx, qy, qz, qw = self.qx, self.qy, self.qz, self.qw
            rn = 1.0 / math.sqrt(nrm2)
            ax *= rn
            ay *= rn
            az *= rn
            hvx = qx * qz - qw * qy
            hvy = qw * qx + qy * qz
            hvz = qw * qw - 0.5 + qz * qz
            ex = ay * hvz - az * hvy
            ey = az * hvx - ax * hvz
            ez = ax * hvy - ay * hvx
            if two_ki > 0.0:
                kd = two_ki * self.dt
                self.ifx += kd * ex
                self.ify += kd * ey
                self.ifz += kd * ez
                gx += self.ifx
                gy += self.ify
                gz += self.ifz
            else:
                self.ifx = self.ify = self.ifz = 0.0
            gx += two_kp * ex
            gy += two_kp * ey
            gz += two_kp * ez
        return gx, gy, gz

    def on_imu(self, gx, gy, gz, ax, ay, az):
        b = self.bias
        gx -= b[0]
        gy -= b[1]
        gz -= b[2]
        k = self.scale
        ax *= k
        ay *= k
        az *= k
        self.rates = (gx, gy, gz)
        for acc, v in ((self.acc_sum, (ax, ay, az)), (self.pg_sum, (gx, gy, gz)), (self.fg_sum, (gx, gy, gz))):
            acc[0] += v[0]
            acc[1] += v[1]
            acc[2] += v[2]
        self.acc_n += 1
        self.fg_n += 1
        gx, gy, gz = self.feedback(gx, gy, gz, ax, ay, az)
        qx, qy, qz, qw = self.qx, self.qy, self.qz, self.qw
        hd = 0.5 * self.dt
        gx *= hd
        gy *= hd
        gz *= hd
        nw = qw - qx * gx - qy * gy - qz * gz
        nx = qx + qw * gx + qy * gz - qz * gy
        ny = qy + qw * gy - qx * gz + qz * gx
        nz = qz + qw * gz + qx * gy - qy * gx
        rn = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        self.qx, self.qy, self.qz, self.qw = nx * rn, ny * rn, nz * rn, nw * rn

    def rpy(self):
        qx, qy, qz, qw = self.qx, self.qy, self.qz, self.qw
        gx = 2.0 * (qx * qz - qw * qy)
        gy = 2.0 * (qw * qx + qy * qz)
        gz = qw * qw - qx * qx - qy * qy + qz * qz
        gx = min(1.0, max(-1.0, gx))
        return (math.atan2(gy, gz), -math.asin(gx),
                math.atan2(2.0 * (qw * qz + qx * qy), qw * qw + qx * qx - qy * qy - qz * qz))


@pytest.mark.parametrize("mahony", [None, (2.0, 0.0), (0.8, 0.004)])
def test_front_kernel_is_the_python_front_end_bit_for_bit(mahony):
    rng = np.random.default_rng(3)
    q = rng.standard_normal(4)
    q = tuple((q / np.linalg.norm(q)).tolist())
    bias, scale, dt = (0.011, -0.007, 0.003), 1.0023, 1.0 / IMU_HZ
    ref = RefFrontEnd(q, bias, scale, dt, mahony)
    fe = np.zeros(FK.N_FE)
    fe[FK.QX:FK.QW + 1] = q
    fe[FK.BIAS:FK.BIAS + 3] = bias
    fe[FK.ACC_SCALE], fe[FK.IMU_DT] = scale, dt
    if mahony is not None:
        fe[FK.FEEDBACK] = FK.FEEDBACK_MAHONY
        fe[FK.TWO_KP], fe[FK.TWO_KI] = mahony
    for k in range(3000):
        g = (rng.standard_normal(3) * 2.0).tolist()
        a = (rng.standard_normal(3) * 4.0 + [0.0, 0.0, GRAVITY]).tolist()
        if k % 500 == 7:
            a = [0.0, 0.0, 0.0]  # free fall: no direction for mahony's feedback
        ref.on_imu(*g, *a)
        assert FK.on_imu(fe, k * dt, *g, *a) == FK.OK
        assert fe[FK.QX:FK.QW + 1].tolist() == [ref.qx, ref.qy, ref.qz, ref.qw], k
        assert fe[FK.ROLL:FK.YAW + 1].tolist() == list(ref.rpy()), k
        assert fe[FK.RATE_P:FK.RATE_R + 1].tolist() == list(ref.rates)
        assert fe[FK.INTEG:FK.INTEG + 3].tolist() == [ref.ifx, ref.ify, ref.ifz]
        if k % 5 == 4:  # a prediction and a flow update take their sums
            assert fe[FK.ACC_SUM:FK.ACC_SUM + 3].tolist() == ref.acc_sum
            assert fe[FK.PG_SUM:FK.PG_SUM + 3].tolist() == ref.pg_sum
            assert fe[FK.FG_SUM:FK.FG_SUM + 3].tolist() == ref.fg_sum
            assert fe[FK.ACC_N] == ref.acc_n == 5 and fe[FK.FG_N] == ref.fg_n == 5
            fe[FK.ACC_SUM:FK.FG_N + 1] = 0.0
            ref.acc_sum, ref.pg_sum, ref.fg_sum = [0.0] * 3, [0.0] * 3, [0.0] * 3
            ref.acc_n = ref.fg_n = 0
    before = fe.copy()
    assert FK.on_imu(fe, 99.0, float("nan"), 0.0, 0.0, 0.0, 0.0, GRAVITY) == FK.DROPPED
    assert FK.on_imu(fe, 99.0, 0.0, 0.0, 0.0, 0.0, float("inf"), GRAVITY) == FK.DROPPED
    assert np.array_equal(fe, before)


class PythonMahony(MahonyEstimator):
    """Mahony with its feedback in Python (the reference's), as a filter whose feedback the kernel does not
    know: the estimator runs it between the kernel's two halves."""

    mode = "mahony_python"
    _feedback_kind = None

    def _gyro_feedback(self, gx, gy, gz, ax, ay, az):
        fe = self._fe
        ref = RefFrontEnd(self._quat(), None, None, self._imu_dt, (float(fe[FK.TWO_KP]), float(fe[FK.TWO_KI])))
        ref.ifx, ref.ify, ref.ifz = fe[FK.INTEG:FK.INTEG + 3].tolist()
        out = ref.feedback(gx, gy, gz, ax, ay, az)
        fe[FK.INTEG:FK.INTEG + 3] = (ref.ifx, ref.ify, ref.ifz)
        return out


def _fly(est: OnboardEstimator, seed: int) -> list:
    """A calibration at rest, then a wobbling climb with predictions, ToF and flow: every output."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(int(3.0 * IMU_HZ)):
        t = k / IMU_HZ
        moving = t > 1.2
        g = (rng.standard_normal(3) * (0.5 if moving else 0.003)).tolist()
        a = (rng.standard_normal(3) * (1.0 if moving else 0.02) + [0.0, 0.0, GRAVITY + (0.8 if moving else 0.0)]).tolist()
        s = ImuSample(t, tuple(g), tuple(a))
        if k % 2:
            est.on_imu(s)
        else:
            est.on_imu_array(t, np.array(g + a))
        if k % 5 == 4:
            est.set_flying(moving)
            est.predict(t)
            est.on_flow(FlowSample(t, 0.01, float(rng.normal(0, 2)), float(rng.normal(0, 2)), 80, True))
        if k % 13 == 0:
            est.on_range(RangeSample(t, 0.3 + 0.1 * t, 0.003, True))
        e = est.estimate()
        out.append((e.position, e.velocity, e.attitude, est.rates(), est.quaternion()))
    return out


def test_estimator_python_path_flies_the_kernel_path_bit_for_bit():
    cfg = EstimatorConfig(attitude="mahony", gyro_calibration_s=1.0)
    kernel, python = MahonyEstimator(cfg, FlowConfig(), IMU_HZ), PythonMahony(cfg, FlowConfig(), IMU_HZ)
    a, b = _fly(kernel, 4), _fly(python, 4)
    assert kernel.calibrated and python.calibrated and kernel._fast and not python._fast
    assert a == b
    # and both moved: the check compares flights, not two constants
    assert a[-1][0] != a[0][0] and a[-1][2] != a[0][2]


def test_estimator_outputs_are_plain_floats_and_views_follow_the_state():
    est = OnboardEstimator(EstimatorConfig(gyro_calibration_s=0.1), FlowConfig(), IMU_HZ)
    for k in range(200):
        est.on_imu_array(k / IMU_HZ, np.array([0.01, 0.0, 0.02, 0.0, 0.0, GRAVITY]))
    e = est.estimate()
    for v in (*e.attitude, *est.rates(), *est.quaternion(), e.timestamp, *est.gyro_bias, est.acc_scale):
        assert type(v) is float
    assert tuple(est.rpy_view.tolist()) == est.attitude_rpy() and tuple(est.rates_view.tolist()) == est.rates()
    est.reset((0.0, 0.0, 0.5), 1.0)
    assert est.attitude_rpy()[2] == pytest.approx(1.0) and est.rpy_view[2] == est.attitude_rpy()[2]


@pytest.mark.parametrize("attitude", ["kalman", "mahony"])
def test_the_estimate_is_one_object_until_the_state_changes_and_always_the_current_one(attitude):
    est = OnboardEstimator(EstimatorConfig(attitude=attitude, gyro_calibration_s=0.2), FlowConfig(), IMU_HZ)
    rng = np.random.default_rng(8)
    changed = 0
    for k in range(1500):
        e = est.estimate()
        assert est.estimate() is e  # asked again, nothing changed: the same object
        assert e == est._make_estimate()  # and it is the state's
        t = k / IMU_HZ
        step = k % 7
        if step < 3:
            est.on_imu_array(t, np.array([*rng.normal(0, 0.2, 3), *rng.normal(0, 0.5, 2), GRAVITY]))
        elif step == 3:
            est.on_imu(ImuSample(t, tuple(rng.normal(0, 0.2, 3).tolist()), (0.1, -0.1, GRAVITY)))
        elif step == 4:
            est.set_flying(k > 600)
            est.predict(t)
        elif step == 5:
            est.on_range(RangeSample(t, float(rng.uniform(0.2, 1.0)), 0.003, True))
        else:
            est.on_flow(FlowSample(t, 0.01, float(rng.normal(0, 3)), float(rng.normal(0, 3)), 80, True))
        if k == 1000:
            est.reset((0.5, -0.5, 0.3), 0.7)
        changed += est.estimate() != e
    assert changed > 1000  # the mutations moved the estimate: the check above could fail


def test_the_compiled_world_velocity_is_hal_geometry_bit_for_bit():
    from gatenav.hal.geometry import rowmajor_from_quat, to_world

    rng = np.random.default_rng(6)
    fe = np.zeros(FK.N_FE)
    for _ in range(2000):
        q = rng.standard_normal(4)
        fe[FK.QX:FK.QW + 1] = q / np.linalg.norm(q)
        v = tuple(rng.normal(0.0, 2.0, 3).tolist())
        assert FK.to_world(fe, *v) == to_world(rowmajor_from_quat(*fe[FK.QX:FK.QW + 1].tolist()), v)


def test_the_sums_are_handed_over_once_and_cleared():
    fe = np.zeros(FK.N_FE)
    fe[FK.QW] = fe[FK.ACC_SCALE] = 1.0
    fe[FK.IMU_DT] = 1.0 / IMU_HZ
    samples = [(0.1, -0.2, 0.3, 0.5, 0.0, GRAVITY), (0.2, 0.1, -0.1, 0.0, 0.4, GRAVITY + 0.1)]
    for k, s in enumerate(samples):
        FK.on_imu(fe, k / IMU_HZ, *s)
    n, *sums = FK.take_prediction_sums(fe)
    assert n == 2.0
    assert sums == [samples[0][3] + samples[1][3], samples[0][4] + samples[1][4], samples[0][5] + samples[1][5],
                    samples[0][0] + samples[1][0], samples[0][1] + samples[1][1], samples[0][2] + samples[1][2]]
    assert FK.take_prediction_sums(fe) == (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # taken: cleared
    n, fx, fy, p, q = FK.take_flow_sums(fe)
    assert (n, fx, fy, p, q) == (2.0, 0.1 + 0.2, -0.2 + 0.1, 0.2, 0.1)
    # none since: the count says so and the latest rates stand in
    assert FK.take_flow_sums(fe) == (0.0, 0.0, 0.0, 0.2, 0.1)
