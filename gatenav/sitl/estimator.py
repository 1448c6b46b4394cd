"""What the simulated STM32 estimates: attitude (Mahony) and position/velocity (EKF).

Control in the SITL uses only this module's output, never the physics truth.

* Gyro calibration: the first ``gyro_calibration_s`` of IMU samples (vehicle at
  rest on the floor) are averaged to find the gyro bias, as the firmware's
  ``sensors_bmi088`` does before it lets the drone arm. The same window gives
  the accelerometer scale (``accScale``: |acc| at rest reads g) and the initial
  roll and pitch.
* Attitude: the firmware's Mahony filter (``sensfusion6.c``, twoKp = 2 kp,
  twoKi = 2 ki) at the IMU rate, quaternion body -> world (x, y, z, w).
* Translation: a filterpy :class:`ExtendedKalmanFilter` with state
  [x, y, z, vx, vy, vz] in the world frame. Prediction uses the mean body
  specific force since the previous prediction, rotated to the world with the
  current attitude, minus gravity. Updates: ToF (``mm_tof.c``: h = z / R22) and
  optical flow (``mm_flow.c``, both axes in one update), with analytic Jacobians.

Per-sample math is plain Python floats; numpy only inside the EKF. A NaN or inf
in any input is ignored and counted in :attr:`OnboardEstimator.dropped`.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from gatenav.config import EstimatorConfig, FlowConfig
from gatenav.hal.types import FlowSample, ImuSample, RangeSample, StateEstimate, Vec3

GRAVITY = 9.81  # m/s^2
FLOW_RESOLUTION = 0.1  # mm_flow.c: px per raw count
FLOW_MIN_Z_M = 0.1  # mm_flow.c floors z at 0.1 m
MIN_R22 = 0.1  # mm_tof.c: no ToF update when the drone is tilted past ~84 deg
# kalman_core.c bounds: covariance entries capped at 100 (here: a diagonal entry, scaling its row and
# column so P stays positive semi-definite), state within +-100 m and +-10 m/s to count as healthy.
MAX_COVARIANCE = 100.0
MIN_COVARIANCE = 1e-6
MAX_POSITION_M = 100.0
MAX_VELOCITY_MPS = 10.0
MAX_PREDICT_DT_S = 0.1  # a gap longer than this (a stalled caller) is integrated as this
# initial standard deviations after reset (our choice; the firmware uses 100 m for x/y, 1 m for z, 0.01 m/s)
INITIAL_POSITION_STD_M = (0.01, 0.01, 0.01)
INITIAL_VELOCITY_STD_MPS = 0.01
# the flow update uses the mean gyro over the flow sample (the firmware takes the latest sample)

_NAN = float("nan")


def _quat_from_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


class OnboardEstimator:
    """The SITL's onboard state estimator (attitude + translational EKF)."""

    def __init__(self, cfg: EstimatorConfig, flow_cfg: FlowConfig, imu_rate_hz: float):
        self.cfg = cfg
        self.flow_cfg = flow_cfg
        self.imu_rate_hz = float(imu_rate_hz)
        self._imu_dt = 1.0 / self.imu_rate_hz
        self._two_kp = 2.0 * cfg.mahony_kp
        self._two_ki = 2.0 * cfg.mahony_ki
        self._flow_k = flow_cfg.npix / flow_cfg.thetapix
        self._flow_r = (cfg.flow_std_counts * FLOW_RESOLUTION) ** 2
        self._tof_scale = cfg.tof_std_scale
        self._sigma_a2 = cfg.acc_process_std_mps2**2
        self._nominal_dt = 1.0 / cfg.rate_hz
        self._n_cal = int(round(cfg.gyro_calibration_s * self.imu_rate_hz))

        self.dropped: dict[str, int] = {"imu": 0, "predict": 0, "range": 0, "flow": 0}
        self.rejected: dict[str, int] = {"range": 0, "flow": 0}  # invalid or too tilted, not counted as drops
        self.updates: dict[str, int] = {"predict": 0, "range": 0, "flow": 0}

        # gyro calibration
        self.calibrated = False
        self.gyro_bias: Vec3 = (0.0, 0.0, 0.0)
        self.acc_scale = 1.0
        self._cal_n = 0
        self._cal = [0.0] * 6  # gyro sums, acc sums
        self._cal_acc_norm = 0.0

        self._ekf = ExtendedKalmanFilter(dim_x=6, dim_z=2, dim_u=3)
        self._dt = -1.0  # the dt F, B and Q were built for
        self._u = np.zeros((3, 1))
        self._z1 = np.zeros((1, 1))
        self._z2 = np.zeros((2, 1))
        self._R1 = np.zeros((1, 1))
        self._R2 = np.eye(2) * self._flow_r
        self._H = None
        self._hx = None
        self._get_H = lambda _x: self._H
        self._get_hx = lambda _x: self._hx

        self.reset((0.0, 0.0, cfg.initial_height_m), 0.0)
        if self._n_cal <= 0:
            self._finish_calibration()

    # ------------------------------------------------------------------ state

    def reset(self, position: Vec3 = (0.0, 0.0, 0.0), yaw: float = 0.0) -> None:
        """Position (m, world) and yaw (rad); zero velocity; level attitude (or roll/pitch from the
        calibration window, if calibrated). Keeps the gyro calibration."""
        self._yaw0 = float(yaw)
        roll = pitch = 0.0
        if self.calibrated:
            roll, pitch, _ = self.attitude_rpy()
        self._set_attitude(roll, pitch, float(yaw))
        self._ifx = self._ify = self._ifz = 0.0  # Mahony integral feedback
        ekf = self._ekf
        ekf.x = np.array([[float(position[0])], [float(position[1])], [float(position[2])], [0.0], [0.0], [0.0]])
        ekf.P = np.diag(
            [s * s for s in INITIAL_POSITION_STD_M] + [INITIAL_VELOCITY_STD_MPS**2] * 3
        ).astype(float)
        self._healthy = True
        self._t_predict: float | None = None
        self._t = 0.0
        self._acc_sum = [0.0, 0.0, 0.0]
        self._acc_n = 0
        self._acc_last = (0.0, 0.0, GRAVITY)
        self._fg_sum = [0.0, 0.0, 0.0]  # gyro sums for the flow update
        self._fg_n = 0
        self._p = self._q_rate = self._r = 0.0
        self._height = _NAN

    def _set_attitude(self, roll: float, pitch: float, yaw: float) -> None:
        self._qx, self._qy, self._qz, self._qw = _quat_from_rpy(roll, pitch, yaw)
        self._rpy = None

    def _finish_calibration(self) -> None:
        n = self._cal_n
        if n > 0:
            s = self._cal
            self.gyro_bias = (s[0] / n, s[1] / n, s[2] / n)
            ax, ay, az = s[3] / n, s[4] / n, s[5] / n
            norm = self._cal_acc_norm / n
            if norm > 1e-3:
                self.acc_scale = GRAVITY / norm
            # roll and pitch from the mean gravity direction (our convention: pitch positive nose down)
            roll = math.atan2(ay, az)
            pitch = math.atan2(-ax, math.sqrt(ay * ay + az * az))
            self._set_attitude(roll, pitch, self._yaw0)
        self.calibrated = True

    # ------------------------------------------------------------------ IMU

    def on_imu(self, s: ImuSample) -> None:
        gx, gy, gz = s.gyro
        ax, ay, az = s.acc
        chk = gx + gy + gz + ax + ay + az
        if chk - chk != 0.0:  # NaN or inf somewhere
            self.dropped["imu"] += 1
            return
        self._t = s.timestamp

        if not self.calibrated:
            c = self._cal
            c[0] += gx
            c[1] += gy
            c[2] += gz
            c[3] += ax
            c[4] += ay
            c[5] += az
            self._cal_acc_norm += math.sqrt(ax * ax + ay * ay + az * az)
            self._cal_n += 1
            self._p, self._q_rate, self._r = gx, gy, gz
            if self._cal_n >= self._n_cal:
                self._finish_calibration()
            return

        b = self.gyro_bias
        gx -= b[0]
        gy -= b[1]
        gz -= b[2]
        k = self.acc_scale
        ax *= k
        ay *= k
        az *= k
        self._p, self._q_rate, self._r = gx, gy, gz

        # accumulate for the EKF prediction and the flow update
        a = self._acc_sum
        a[0] += ax
        a[1] += ay
        a[2] += az
        self._acc_n += 1
        f = self._fg_sum
        f[0] += gx
        f[1] += gy
        f[2] += gz
        self._fg_n += 1

        # --- sensfusion6.c sensfusion6UpdateQImpl (Mahony), gyro already in rad/s
        dt = self._imu_dt
        qx, qy, qz, qw = self._qx, self._qy, self._qz, self._qw
        nrm2 = ax * ax + ay * ay + az * az
        if nrm2 > 0.0:
            rn = 1.0 / math.sqrt(nrm2)
            ax *= rn
            ay *= rn
            az *= rn
            # half the estimated gravity direction in the body frame
            hvx = qx * qz - qw * qy
            hvy = qw * qx + qy * qz
            hvz = qw * qw - 0.5 + qz * qz
            ex = ay * hvz - az * hvy
            ey = az * hvx - ax * hvz
            ez = ax * hvy - ay * hvx
            tki = self._two_ki
            if tki > 0.0:
                kd = tki * dt
                self._ifx += kd * ex
                self._ify += kd * ey
                self._ifz += kd * ez
                gx += self._ifx
                gy += self._ify
                gz += self._ifz
            else:
                self._ifx = self._ify = self._ifz = 0.0
            tkp = self._two_kp
            gx += tkp * ex
            gy += tkp * ey
            gz += tkp * ez
        hd = 0.5 * dt
        gx *= hd
        gy *= hd
        gz *= hd
        nw = qw - qx * gx - qy * gy - qz * gz
        nx = qx + qw * gx + qy * gz - qz * gy
        ny = qy + qw * gy - qx * gz + qz * gx
        nz = qz + qw * gz + qx * gy - qy * gx
        rn = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        self._qx, self._qy, self._qz, self._qw = nx * rn, ny * rn, nz * rn, nw * rn
        self._rpy = None

    # ------------------------------------------------------------------ EKF

    def _build_model(self, dt: float) -> None:
        ekf = self._ekf
        F = np.eye(6)
        F[0, 3] = F[1, 4] = F[2, 5] = dt
        B = np.zeros((6, 3))
        h2 = 0.5 * dt * dt
        B[0, 0] = B[1, 1] = B[2, 2] = h2
        B[3, 0] = B[4, 1] = B[5, 2] = dt
        ekf.F = F
        ekf.B = B
        ekf.Q = (B @ B.T) * self._sigma_a2
        self._dt = dt

    def predict(self, t: float) -> None:
        """Propagate the EKF to time ``t`` (call at ``cfg.rate_hz``)."""
        if t - t != 0.0:
            self.dropped["predict"] += 1
            return
        tl = self._t_predict
        dt = self._nominal_dt if tl is None else t - tl
        if tl is not None and dt <= 0.0:
            return
        self._t_predict = t
        n = self._acc_n
        if n > 0:
            a = self._acc_sum
            inv = 1.0 / n
            self._acc_last = (a[0] * inv, a[1] * inv, a[2] * inv)
            a[0] = a[1] = a[2] = 0.0
            self._acc_n = 0
        if not self.calibrated:
            return
        if dt > MAX_PREDICT_DT_S:
            dt = MAX_PREDICT_DT_S
        if abs(dt - self._dt) > 1e-9:
            self._build_model(dt)

        bx, by, bz = self._acc_last
        qx, qy, qz, qw = self._qx, self._qy, self._qz, self._qw
        xx, yy, zz = qx * qx, qy * qy, qz * qz
        xy, xz, yz = qx * qy, qx * qz, qy * qz
        wx, wy, wz = qw * qx, qw * qy, qw * qz
        u = self._u
        u[0, 0] = (1.0 - 2.0 * (yy + zz)) * bx + 2.0 * (xy - wz) * by + 2.0 * (xz + wy) * bz
        u[1, 0] = 2.0 * (xy + wz) * bx + (1.0 - 2.0 * (xx + zz)) * by + 2.0 * (yz - wx) * bz
        u[2, 0] = 2.0 * (xz - wy) * bx + 2.0 * (yz + wx) * by + (1.0 - 2.0 * (xx + yy)) * bz - GRAVITY
        ekf = self._ekf
        ekf.predict(u)
        self._condition()
        self.updates["predict"] += 1

    def _condition(self) -> None:
        """Keep the filter sane: floor constraint, bounded covariance, health flag."""
        ekf = self._ekf
        x = ekf.x
        if x[2, 0] < 0.0:  # the floor is z = 0
            x[2, 0] = 0.0
            if x[5, 0] < 0.0:
                x[5, 0] = 0.0
        P = ekf.P
        d = P.diagonal()
        if not (np.isfinite(P).all() and np.isfinite(x).all()):
            self._healthy = False
            return
        if d.max() > MAX_COVARIANCE or d.min() < MIN_COVARIANCE:
            P = 0.5 * (P + P.T)
            d = P.diagonal().copy()
            s = np.ones(6)
            hi = d > MAX_COVARIANCE
            s[hi] = np.sqrt(MAX_COVARIANCE / d[hi])
            P = P * s[:, None] * s[None, :]
            lo = d < MIN_COVARIANCE
            if lo.any():
                P[lo, lo] = MIN_COVARIANCE
            ekf.P = P
        self._healthy = bool(
            abs(x[0, 0]) < MAX_POSITION_M
            and abs(x[1, 0]) < MAX_POSITION_M
            and abs(x[2, 0]) < MAX_POSITION_M
            and abs(x[3, 0]) < MAX_VELOCITY_MPS
            and abs(x[4, 0]) < MAX_VELOCITY_MPS
            and abs(x[5, 0]) < MAX_VELOCITY_MPS
        )

    def _r22(self) -> float:
        qx, qy = self._qx, self._qy
        return 1.0 - 2.0 * (qx * qx + qy * qy)

    def on_range(self, s: RangeSample) -> None:
        """A ToF sample: h = z / R22 (``mm_tof.c``)."""
        if not s.valid:
            self.rejected["range"] += 1
            return
        r = s.range_m
        std = s.std_m
        if r - r != 0.0 or std - std != 0.0 or r < 0.0:
            self.dropped["range"] += 1
            return
        r22 = self._r22()
        if r22 < MIN_R22:
            self.rejected["range"] += 1
            return
        self._height = r * r22
        if not self.calibrated:
            return
        if std <= 0.0:  # a driver that reports no std: the firmware's law at the measured distance
            std = 0.0025 * (1.0 + math.exp(math.log(0.2 / 0.0025) / 1.5 * (r - 2.5)))
        sd = std * self._tof_scale
        self._R1[0, 0] = sd * sd
        self._z1[0, 0] = r
        ekf = self._ekf
        inv = 1.0 / r22
        self._H = np.array([[0.0, 0.0, inv, 0.0, 0.0, 0.0]])
        self._hx = np.array([[ekf.x[2, 0] * inv]])
        ekf.update(self._z1, self._get_H, self._get_hx, R=self._R1)
        self._condition()
        self.updates["range"] += 1

    def on_flow(self, s: FlowSample) -> None:
        """A flow sample: both axes in one update (``mm_flow.c`` model)."""
        n = self._fg_n
        if n > 0:
            f = self._fg_sum
            inv = 1.0 / n
            wx, wy = f[0] * inv, f[1] * inv
            f[0] = f[1] = f[2] = 0.0
            self._fg_n = 0
        else:
            wx, wy = self._p, self._q_rate
        if not s.valid:
            self.rejected["flow"] += 1
            return
        dpx, dpy, dt = s.dpixel_x, s.dpixel_y, s.dt
        chk = dpx + dpy + dt
        if chk - chk != 0.0:
            self.dropped["flow"] += 1
            return
        if not dt > 0.0:
            self.rejected["flow"] += 1
            return
        qx, qy, qz, qw = self._qx, self._qy, self._qz, self._qw
        xx, yy, zz = qx * qx, qy * qy, qz * qz
        r22 = 1.0 - 2.0 * (xx + yy)
        if r22 < MIN_R22:
            self.rejected["flow"] += 1
            return
        if not self.calibrated:
            return
        xy, xz, yz = qx * qy, qx * qz, qy * qz
        qwx, qwy, qwz = qw * qx, qw * qy, qw * qz
        # columns 0 and 1 of R (body -> world): body velocity = R^T v
        r00, r10, r20 = 1.0 - 2.0 * (yy + zz), 2.0 * (xy + qwz), 2.0 * (xz - qwy)
        r01, r11, r21 = 2.0 * (xy - qwz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz + qwx)
        ekf = self._ekf
        x = ekf.x
        z = x[2, 0]
        vx, vy, vz = x[3, 0], x[4, 0], x[5, 0]
        vbx = r00 * vx + r10 * vy + r20 * vz
        vby = r01 * vx + r11 * vy + r21 * vz
        floored = z < FLOW_MIN_Z_M
        if floored:
            z = FLOW_MIN_Z_M
        c = dt * self._flow_k
        g = c * r22 / z  # d(h)/d(v_body)
        self._hx = np.array([[g * vbx - c * wy], [g * vby + c * wx]])
        dzx = 0.0 if floored else -g * vbx / z
        dzy = 0.0 if floored else -g * vby / z
        self._H = np.array(
            [
                [0.0, 0.0, dzx, g * r00, g * r10, g * r20],
                [0.0, 0.0, dzy, g * r01, g * r11, g * r21],
            ]
        )
        zm = self._z2
        zm[0, 0] = dpx * FLOW_RESOLUTION
        zm[1, 0] = dpy * FLOW_RESOLUTION
        ekf.update(zm, self._get_H, self._get_hx, R=self._R2)
        self._condition()
        self.updates["flow"] += 1

    # ------------------------------------------------------------------ output

    def attitude_rpy(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) in rad, the types.py convention (pitch positive nose down)."""
        rpy = self._rpy
        if rpy is None:
            qx, qy, qz, qw = self._qx, self._qy, self._qz, self._qw
            gx = 2.0 * (qx * qz - qw * qy)
            gy = 2.0 * (qw * qx + qy * qz)
            gz = qw * qw - qx * qx - qy * qy + qz * qz
            if gx > 1.0:
                gx = 1.0
            elif gx < -1.0:
                gx = -1.0
            rpy = (
                math.atan2(gy, gz),
                -math.asin(gx),
                math.atan2(2.0 * (qw * qz + qx * qy), qw * qw + qx * qx - qy * qy - qz * qz),
            )
            self._rpy = rpy
        return rpy

    def quaternion(self) -> tuple[float, float, float, float]:
        """Attitude as (x, y, z, w), body -> world."""
        return (self._qx, self._qy, self._qz, self._qw)

    def rates(self) -> Vec3:
        """The latest bias-corrected gyro (p, q, r), rad/s, body frame."""
        return (self._p, self._q_rate, self._r)

    @property
    def covariance(self) -> np.ndarray:
        return self._ekf.P.copy()

    @property
    def healthy(self) -> bool:
        return self._healthy

    def estimate(self) -> StateEstimate:
        x = self._ekf.x[:, 0].tolist()
        return StateEstimate(
            timestamp=self._t,
            position=(x[0], x[1], x[2]),
            velocity=(x[3], x[4], x[5]),
            attitude=self.attitude_rpy(),
            height_m=self._height,
            valid=self.calibrated and self._healthy,
        )
