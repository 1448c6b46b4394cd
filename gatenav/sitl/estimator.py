"""What the simulated STM32 estimates: attitude, position and velocity.

Control in the SITL uses only this module's output, never the physics truth.
``EstimatorConfig.attitude`` picks one of two filters:

* ``"kalman"`` (default): the firmware's ``estimator_kalman.c`` /
  ``kalman_core.c`` (Mueller, Hamer and D'Andrea 2015). One filterpy
  :class:`ExtendedKalmanFilter` over the 9 error states of ``kalman_core``:
  position x, y, z (world), velocity px, py, pz in the *body* frame and the
  attitude error D0, D1, D2 (a small rotation in the body frame,
  R_true = R exp([D]x)). The attitude itself is a quaternion beside the filter;
  after every update the error is moved into it and the covariance is rotated
  with it ("finalize" in ``kalman_core``). Prediction at ``rate_hz`` from the
  mean gyro and accelerometer since the previous one::

      dv_b/dt = a_b - omega x v_b - g R^T e_z,   dp/dt = R v_b,   dR/dt = R [omega]x

  In flight (:meth:`OnboardEstimator.set_flying`) only the accelerometer's z
  (thrust) is used and the body x/y specific force is taken as 0, as the
  firmware's ``quadIsFlying`` branch does: the accelerometer then says nothing
  about the tilt, the tilt is seen through the body velocity that flow and ToF
  measure, and a manoeuvre's acceleration no longer pulls it toward level (what
  the Mahony filter does). On the ground the full accelerometer is used, and
  while the IMU says the vehicle sits still a zero-velocity update levels it.
  Between predictions the gyro is integrated into the quaternion at the IMU
  rate, so :meth:`OnboardEstimator.attitude_rpy` is current at 500 Hz.
  Updates: ToF (``mm_tof.c``: h = z / R22, behind an innovation gate, see
  ``TOF_GATE_*``) and optical flow (``mm_flow.c`` on the body velocity, both
  axes in one update), with analytic Jacobians including the attitude terms.
* ``"mahony"``: the firmware's complementary filter (``sensfusion6.c``, twoKp =
  2 kp, twoKi = 2 ki) at the IMU rate for the attitude, and a 6-state EKF
  [x, y, z, vx, vy, vz] (world) for translation whose prediction rotates the mean
  body specific force to the world with the Mahony attitude. Updates as above
  (no attitude terms, no ToF gate).

Both modes: the first ``gyro_calibration_s`` of IMU samples (vehicle at rest on
the floor) are averaged to find the gyro bias, as the firmware's
``sensors_bmi088`` does before it lets the drone arm; the same window gives the
accelerometer scale (|acc| at rest reads g) and the initial roll and pitch.

Per-IMU-sample math is plain Python floats; numpy only inside the predictions
and updates. A NaN or inf in any input is ignored and counted in
:attr:`OnboardEstimator.dropped`; invalid, too-tilted and gated samples are
counted in :attr:`OnboardEstimator.rejected`.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from gatenav.sitl.config import EstimatorConfig, FlowConfig
from gatenav.hal.types import FlowSample, ImuSample, RangeSample, StateEstimate, Vec3
from gatenav.hal.geometry import GRAVITY, quat_from_rpy, rowmajor_from_quat  # noqa: F401 (GRAVITY re-exported)

FLOW_RESOLUTION = 0.1  # mm_flow.c: px per raw count
FLOW_MIN_Z_M = 0.1  # mm_flow.c floors z at 0.1 m
MIN_R22 = 0.1  # mm_tof.c: no ToF update when the drone is tilted past ~84 deg
# kalman_core.c bounds: covariance entries capped at 100 (here: a diagonal entry, scaling its row and
# column so P stays positive semi-definite), state within +-100 m and +-10 m/s to count as healthy.
MAX_COVARIANCE = 100.0
MIN_COVARIANCE = 1e-6
MIN_ATTITUDE_COVARIANCE = 1e-10  # rad^2; the attitude is known far better than 1 mrad
MAX_POSITION_M = 100.0
MAX_VELOCITY_MPS = 10.0
MAX_PREDICT_DT_S = 0.1  # a gap longer than this (a stalled caller) is integrated as this
# initial standard deviations after reset (our choice; the firmware uses 100 m for x/y, 1 m for z, 0.01 m/s)
INITIAL_POSITION_STD_M = (0.01, 0.01, 0.01)
INITIAL_VELOCITY_STD_MPS = 0.01
INITIAL_ATTITUDE_STD_RAD = 0.01  # kalman_core.c stdDevInitialAttitude_rollpitch / _yaw
# the flow update uses the mean gyro over the flow sample (the firmware takes the latest sample)

# --- kalman mode: process noise in kalman_core.c's form, a std added once per prediction:
#   P[X,X]   += (procNoiseAcc_xy dt^2 + procNoiseVel dt + procNoisePos)^2   (z: procNoiseAcc_z)
#   P[PX,PX] += (procNoiseAcc_xy dt + procNoiseVel)^2                       (pz: procNoiseAcc_z)
#   P[D0,D0] += (measNoiseGyro_rollpitch dt + procNoiseAtt)^2               (D2: measNoiseGyro_yaw)
# procNoiseAcc_xy is EstimatorConfig.acc_process_std_mps2 (0.5, the firmware's default); it also has to
# cover the rotor drag the flying model leaves out (~0.19 1/s * v_body on this vehicle, 0.1 m/s^2 at 0.5 m/s).
PROC_NOISE_ACC_Z_FACTOR = 2.0  # procNoiseAcc_z = 2 * procNoiseAcc_xy (firmware: 1.0 vs 0.5)
PROC_NOISE_VEL = 0.0  # firmware 0
PROC_NOISE_POS = 0.0  # firmware 0
PROC_NOISE_ATT = 0.0  # firmware 0
# Firmware: 0.1 rad/s for both, sized for a real frame's vibration. The simulated BMI088 is far cleaner
# (0.2 deg/s white at 500 Hz, bias walk 0.002 deg/s/sqrt(s)); a smaller value trusts the gyro more and lets
# flow move the tilt less per sample. Chosen on the 60 s SITL pattern flight (see tests/test_estimator.py).
MEAS_NOISE_GYRO_ROLLPITCH = 0.1  # rad/s
MEAS_NOISE_GYRO_YAW = 0.1  # rad/s
# --- kalman mode, on the ground: zero-velocity update while the IMU says the vehicle sits still
ZUPT_STD_MPS = 0.02
ZUPT_MAX_ACC_DEV_MPS2 = 0.3  # | |acc| - g | below this ...
ZUPT_MAX_GYRO_RAD_S = 0.05  # ... and |gyro| below this (and not flying) counts as at rest
# --- kalman mode without flow (a textureless floor, flow out of range): body x/y velocity is unobserved,
# and so is the tilt, which the prediction turns into velocity; the velocity covariance would grow to
# MAX_COVARIANCE and, linearised around a wrong velocity, the ToF updates would then tilt the attitude.
# After FLOW_LOSS_S without a flow update, each prediction adds the weak prior v_body_xy = 0 +-
# FLOW_LOSS_STD_MPS: it bounds the velocity std (to ~0.2 m/s with the default process noise, a ~20 s time
# constant) and keeps the attitude sane; velocity and position then dead-reckon and drift.
FLOW_LOSS_S = 0.5
FLOW_LOSS_STD_MPS = 10.0
# --- kalman mode: ToF innovation gate (not in the firmware). Flying through a gate, the beam hits the
# gate's bottom bar for a few samples: a reading more than TOF_GATE_SIGMA sigmas (of the innovation) from
# the prediction is not used. After TOF_GATE_MAX_REJECTS consecutive rejections (0.25 s at 40 Hz) readings
# are believed again until one falls inside the gate, so a real step of the floor is followed.
TOF_GATE_SIGMA = 5.0
TOF_GATE_MAX_REJECTS = 10

_NAN = float("nan")
# Linear rotor drag in the flying prediction (a_body_xy = -k v_body_xy), 1/s. 0 as in kalman_core.c,
# which leaves it to the process noise; ~0.19 would match this vehicle model (see docstring above).
ROTOR_DRAG_PER_S = 0.0
# kalman_core.c state indices
KC_X, KC_Y, KC_Z, KC_PX, KC_PY, KC_PZ, KC_D0, KC_D1, KC_D2 = range(9)
_I3 = np.eye(3)


def _skew(x: float, y: float, z: float) -> np.ndarray:
    """[v]x, so that [v]x w = v x w."""
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _small_rotation(x: float, y: float, z: float) -> np.ndarray:
    """exp(-[v]x) to second order, I - [v]x + [v]x^2 / 2 (kalman_core.c's finalize matrix)."""
    S = _skew(x, y, z)
    return _I3 - S + 0.5 * (S @ S)


class _ErrorStateEKF(ExtendedKalmanFilter):
    """filterpy's EKF whose state propagation the caller does (kalman_core's nonlinear prediction):
    set ``x`` and ``F`` (the Jacobian), then :meth:`predict` propagates ``P``."""

    def predict_x(self, u=0):
        pass


class OnboardEstimator:
    """The SITL's onboard state estimator (see the module docstring for the two modes)."""

    def __init__(self, cfg: EstimatorConfig, flow_cfg: FlowConfig, imu_rate_hz: float):
        self.cfg = cfg
        self.flow_cfg = flow_cfg
        self.mode = cfg.attitude
        self._kalman = cfg.attitude == "kalman"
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
        # invalid or too tilted (not counted as drops); "range_gate": ToF readings the innovation gate refused
        # "flow_gate": flow samples refused while the ToF gate was refusing readings
        self.rejected: dict[str, int] = {"range": 0, "flow": 0, "range_gate": 0, "flow_gate": 0}
        self.updates: dict[str, int] = {"predict": 0, "range": 0, "flow": 0, "zupt": 0, "no_flow": 0}

        # gyro calibration
        self.calibrated = False
        self.gyro_bias: Vec3 = (0.0, 0.0, 0.0)
        self.acc_scale = 1.0
        self._cal_n = 0
        self._cal = [0.0] * 6  # gyro sums, acc sums
        self._cal_acc_norm = 0.0
        self._flying: bool | None = None  # unknown until set_flying is called

        n = 9 if self._kalman else 6
        self._n = n
        self._ekf = _ErrorStateEKF(dim_x=n, dim_z=2, dim_u=3) if self._kalman else ExtendedKalmanFilter(6, 2, 3)
        self._dt = -1.0  # the dt F, B and Q were built for
        self._u = np.zeros((3, 1))
        self._z1 = np.zeros((1, 1))
        self._z2 = np.zeros((2, 1))
        self._z3 = np.zeros((3, 1))
        self._R1 = np.zeros((1, 1))
        self._R2 = np.eye(2) * self._flow_r
        self._R3 = np.eye(3) * ZUPT_STD_MPS**2
        self._R_noflow = np.eye(2) * FLOW_LOSS_STD_MPS**2
        self._H = None
        self._hx = None
        self._get_H = lambda _x: self._H
        self._get_hx = lambda _x: self._hx
        self._min_cov = np.array([MIN_COVARIANCE] * 6 + [MIN_ATTITUDE_COVARIANCE] * (n - 6))
        if self._kalman:
            self._F = np.eye(9)
            self._H_zupt = np.zeros((3, 9))
            self._H_zupt[0, KC_PX] = self._H_zupt[1, KC_PY] = self._H_zupt[2, KC_PZ] = 1.0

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
        x = np.zeros((self._n, 1))
        x[0:3, 0] = [float(position[0]), float(position[1]), float(position[2])]
        ekf.x = x
        var = [s * s for s in INITIAL_POSITION_STD_M] + [INITIAL_VELOCITY_STD_MPS**2] * 3
        if self._kalman:
            var += [INITIAL_ATTITUDE_STD_RAD**2] * 3
        ekf.P = np.diag(var).astype(float)
        self._healthy = True
        self._t_predict: float | None = None
        self._t = 0.0
        self._acc_sum = [0.0, 0.0, 0.0]
        self._acc_n = 0
        self._acc_last = (0.0, 0.0, GRAVITY)
        self._pg_sum = [0.0, 0.0, 0.0]  # gyro sums for the prediction
        self._gyro_last = (0.0, 0.0, 0.0)
        self._fg_sum = [0.0, 0.0, 0.0]  # gyro sums for the flow update
        self._fg_n = 0
        self._p = self._q_rate = self._r = 0.0
        self._height = _NAN
        self._tof_rejects = 0  # consecutive ToF readings refused by the gate
        self._t_flow: float | None = None  # last flow update (kalman mode: flow-loss fallback)

    def _set_attitude(self, roll: float, pitch: float, yaw: float) -> None:
        self._qx, self._qy, self._qz, self._qw = quat_from_rpy(roll, pitch, yaw)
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

    def set_flying(self, flag: bool) -> None:
        """Whether the motors are commanded; the simulator calls it before each prediction.

        Kalman mode: flying, the prediction uses the thrust (accelerometer z) only; on the ground, the
        full accelerometer plus a zero-velocity update while the IMU is still. Until the first call the
        state is unknown: full accelerometer, no zero-velocity update (an IMU cannot tell rest from
        steady flight). No effect in mahony mode."""
        self._flying = bool(flag)

    @property
    def flying(self) -> bool | None:
        """The last :meth:`set_flying`, None before the first call."""
        return self._flying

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
        f = self._pg_sum
        f[0] += gx
        f[1] += gy
        f[2] += gz
        f = self._fg_sum
        f[0] += gx
        f[1] += gy
        f[2] += gz
        self._fg_n += 1

        dt = self._imu_dt
        qx, qy, qz, qw = self._qx, self._qy, self._qz, self._qw
        if not self._kalman:
            # --- sensfusion6.c sensfusion6UpdateQImpl (Mahony), gyro already in rad/s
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
        # q <- q (x) (1, omega dt / 2), normalised (kalman mode: the nominal attitude between predictions)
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

    # ------------------------------------------------------------------ prediction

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
        fresh = n > 0
        if fresh:
            inv = 1.0 / n
            a = self._acc_sum
            self._acc_last = (a[0] * inv, a[1] * inv, a[2] * inv)
            a[0] = a[1] = a[2] = 0.0
            g = self._pg_sum
            self._gyro_last = (g[0] * inv, g[1] * inv, g[2] * inv)
            g[0] = g[1] = g[2] = 0.0
            self._acc_n = 0
        if not self.calibrated:
            return
        if dt > MAX_PREDICT_DT_S:
            dt = MAX_PREDICT_DT_S
        if self._kalman:
            self._predict_kalman(t, dt, fresh)
        else:
            self._predict_mahony(dt)
        self.updates["predict"] += 1

    def _build_model_mahony(self, dt: float) -> None:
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

    def _predict_mahony(self, dt: float) -> None:
        if abs(dt - self._dt) > 1e-9:
            self._build_model_mahony(dt)
        bx, by, bz = self._acc_last
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rowmajor_from_quat(self._qx, self._qy, self._qz, self._qw)
        u = self._u
        u[0, 0] = r00 * bx + r01 * by + r02 * bz
        u[1, 0] = r10 * bx + r11 * by + r12 * bz
        u[2, 0] = r20 * bx + r21 * by + r22 * bz - GRAVITY
        self._ekf.predict(u)
        self._condition()

    def _build_q_kalman(self, dt: float) -> None:
        """kalman_core.c addProcessNoise, as a diagonal Q for ``dt``."""
        axy = self.cfg.acc_process_std_mps2
        az = PROC_NOISE_ACC_Z_FACTOR * axy
        dt2 = dt * dt
        pxy = (axy * dt2 + PROC_NOISE_VEL * dt + PROC_NOISE_POS) ** 2
        pz = (az * dt2 + PROC_NOISE_VEL * dt + PROC_NOISE_POS) ** 2
        vxy = (axy * dt + PROC_NOISE_VEL) ** 2
        vz = (az * dt + PROC_NOISE_VEL) ** 2
        drp = (MEAS_NOISE_GYRO_ROLLPITCH * dt + PROC_NOISE_ATT) ** 2
        dyaw = (MEAS_NOISE_GYRO_YAW * dt + PROC_NOISE_ATT) ** 2
        self._ekf.Q = np.diag([pxy, pxy, pz, vxy, vxy, vz, drp, drp, dyaw])
        self._dt = dt

    def _predict_kalman(self, t: float, dt: float, fresh: bool) -> None:
        """kalman_core.c kalmanCorePredict: nonlinear state propagation, analytic Jacobian F."""
        if abs(dt - self._dt) > 1e-9:
            self._build_q_kalman(dt)
        ax, ay, az = self._acc_last
        wx, wy, wz = self._gyro_last
        flying = self._flying is True
        if flying:  # quadIsFlying: thrust is along body z only (rotor drag neglected)
            ax = ay = 0.0
        kd = ROTOR_DRAG_PER_S if flying else 0.0
        qx, qy, qz, qw = self._qx, self._qy, self._qz, self._qw
        if fresh:
            # The quaternion already holds the gyro integrated to t (on_imu); the translation is
            # propagated with the attitude at the middle of the interval: q (x) (1, -omega dt / 4).
            h = -0.25 * dt
            hx, hy, hz = wx * h, wy * h, wz * h
            mw = qw - qx * hx - qy * hy - qz * hz
            mx = qx + qw * hx + qy * hz - qz * hy
            my = qy + qw * hy - qx * hz + qz * hx
            mz = qz + qw * hz + qx * hy - qy * hx
            rn = 1.0 / math.sqrt(mw * mw + mx * mx + my * my + mz * mz)
            qx, qy, qz, qw = mx * rn, my * rn, mz * rn, mw * rn
        else:  # no IMU sample since the last prediction: nothing rotated, and nothing to integrate
            wx = wy = wz = 0.0
        R = rowmajor_from_quat(qx, qy, qz, qw)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R

        ekf = self._ekf
        X, Y, Z, px, py, pz = ekf.x[0:6, 0].tolist()
        if kd:
            ax = -kd * px
            ay = -kd * py
        # body velocity: dv/dt = a - omega x v - g R^T e_z
        g = GRAVITY
        dvx = ax - (wy * pz - wz * py) - g * r20
        dvy = ay - (wz * px - wx * pz) - g * r21
        dvz = az - (wx * py - wy * px) - g * r22
        # position: R (v + dv dt / 2) dt
        hdt = 0.5 * dt
        mx, my, mz = px + hdt * dvx, py + hdt * dvy, pz + hdt * dvz
        xn = np.empty((9, 1))
        xn[:, 0] = (
            X + dt * (r00 * mx + r01 * my + r02 * mz),
            Y + dt * (r10 * mx + r11 * my + r12 * mz),
            Z + dt * (r20 * mx + r21 * my + r22 * mz),
            px + dt * dvx,
            py + dt * dvy,
            pz + dt * dvz,
            0.0,
            0.0,
            0.0,
        )

        # Jacobian (kalman_core.c's A), with the attitude error as R_true = R exp([D]x)
        F = self._F
        Rm = np.array(R).reshape(3, 3)
        F[0:3, 3:6] = Rm * dt  # position from body velocity
        F[0:3, 6:9] = (Rm @ _skew(px, py, pz)) * -dt  # position from attitude error: -R [v]x dt
        F[3:6, 3:6] = _I3 - _skew(wx, wy, wz) * dt  # body velocity from body velocity: I - [omega]x dt
        if kd:
            F[3, 3] -= kd * dt
            F[4, 4] -= kd * dt
        F[3:6, 6:9] = _skew(r20, r21, r22) * (-g * dt)  # body velocity from attitude error: -g [R^T e_z]x dt
        # attitude error from attitude error: exp(-[omega dt]x) (the firmware uses omega dt / 2 here)
        F[6:9, 6:9] = _small_rotation(wx * dt, wy * dt, wz * dt)
        ekf.x = xn
        ekf.F = F
        ekf.predict()

        if self._flying is False:
            ax, ay, az = self._acc_last
            wx, wy, wz = self._gyro_last
            if (
                abs(math.sqrt(ax * ax + ay * ay + az * az) - GRAVITY) < ZUPT_MAX_ACC_DEV_MPS2
                and wx * wx + wy * wy + wz * wz < ZUPT_MAX_GYRO_RAD_S**2
            ):
                self._zupt()
                return
        tf = self._t_flow
        if tf is None:
            self._t_flow = t
        elif t - tf > FLOW_LOSS_S:
            self._no_flow_update()
            return
        self._condition()

    def _no_flow_update(self) -> None:
        """No flow for a while: the weak prior body x/y velocity = 0 +- FLOW_LOSS_STD_MPS."""
        ekf = self._ekf
        self._H = self._H_zupt[0:2]
        self._hx = ekf.x[3:5].copy()
        ekf.update(self._z2, self._get_H, self._get_hx, R=self._R_noflow)
        self._finalize()
        self._condition()
        self.updates["no_flow"] += 1

    def _zupt(self) -> None:
        """At rest on the ground: body velocity = 0 (with the full accelerometer this levels the tilt)."""
        ekf = self._ekf
        self._H = self._H_zupt
        self._hx = ekf.x[3:6].copy()
        ekf.update(self._z3, self._get_H, self._get_hx, R=self._R3)
        self._finalize()
        self._condition()
        self.updates["zupt"] += 1

    def _finalize(self) -> None:
        """kalman_core.c kalmanCoreFinalize: move the attitude error D into the quaternion, D = 0, and
        rotate the covariance with the reference: P <- A P A^T, A_DD = exp(-[D/2]x) to second order
        (first order in D this is the exact Jacobian of the reset, I - [D]x / 2)."""
        ekf = self._ekf
        x = ekf.x
        v0, v1, v2 = x[6, 0], x[7, 0], x[8, 0]
        if v0 == 0.0 and v1 == 0.0 and v2 == 0.0:
            return
        angle = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        if not angle < 10.0:  # kalman_core.c: a diverged error is not applied
            x[6:9, 0] = 0.0
            return
        ca = math.cos(0.5 * angle)
        sa = math.sin(0.5 * angle) / angle
        dx, dy, dz, dw = sa * v0, sa * v1, sa * v2, ca
        qx, qy, qz, qw = self._qx, self._qy, self._qz, self._qw
        nw = qw * dw - qx * dx - qy * dy - qz * dz
        nx = qw * dx + qx * dw + qy * dz - qz * dy
        ny = qw * dy - qx * dz + qy * dw + qz * dx
        nz = qw * dz + qx * dy - qy * dx + qz * dw
        rn = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        self._qx, self._qy, self._qz, self._qw = nx * rn, ny * rn, nz * rn, nw * rn
        self._rpy = None
        x[6:9, 0] = 0.0
        A = _small_rotation(0.5 * v0, 0.5 * v1, 0.5 * v2)
        P = ekf.P
        P[:, 6:9] = P[:, 6:9] @ A.T
        P[6:9, :] = A @ P[6:9, :]

    def _condition(self) -> None:
        """Keep the filter sane: floor constraint, symmetric bounded covariance, health flag."""
        ekf = self._ekf
        x = ekf.x
        kalman = self._kalman
        if x[2, 0] < 0.0:  # the floor is z = 0: no position below it, no velocity into it
            x[2, 0] = 0.0
            if kalman:
                r20, r21, r22 = self._rot_row2()
                vz = r20 * x[3, 0] + r21 * x[4, 0] + r22 * x[5, 0]
                if vz < 0.0:
                    x[3, 0] -= vz * r20
                    x[4, 0] -= vz * r21
                    x[5, 0] -= vz * r22
            elif x[5, 0] < 0.0:
                x[5, 0] = 0.0
        P = ekf.P
        if not (np.isfinite(P).all() and np.isfinite(x).all()):
            self._healthy = False
            return
        if kalman:
            P = 0.5 * (P + P.T)
            ekf.P = P
        d = P.diagonal()
        if d.max() > MAX_COVARIANCE or (d < self._min_cov).any():
            P = 0.5 * (P + P.T)
            d = P.diagonal().copy()
            s = np.ones(self._n)
            hi = d > MAX_COVARIANCE
            s[hi] = np.sqrt(MAX_COVARIANCE / d[hi])
            P = P * s[:, None] * s[None, :]
            lo = np.flatnonzero(d < self._min_cov)
            if lo.size:
                P[lo, lo] = self._min_cov[lo]
            ekf.P = P
        self._healthy = bool(
            abs(x[0, 0]) < MAX_POSITION_M
            and abs(x[1, 0]) < MAX_POSITION_M
            and abs(x[2, 0]) < MAX_POSITION_M
            and abs(x[3, 0]) < MAX_VELOCITY_MPS
            and abs(x[4, 0]) < MAX_VELOCITY_MPS
            and abs(x[5, 0]) < MAX_VELOCITY_MPS
        )

    def _rot_row2(self) -> tuple[float, float, float]:
        """(R20, R21, R22): the world z axis in the body frame."""
        qx, qy, qz, qw = self._qx, self._qy, self._qz, self._qw
        return (2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy))

    # ------------------------------------------------------------------ ToF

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
        r20, r21, r22 = self._rot_row2()
        if r22 < MIN_R22:
            self.rejected["range"] += 1
            return
        self._height = r * r22
        if not self.calibrated:
            return
        if std <= 0.0:  # a driver that reports no std: the firmware's law at the measured distance
            std = 0.0025 * (1.0 + math.exp(math.log(0.2 / 0.0025) / 1.5 * (r - 2.5)))
        sd = std * self._tof_scale
        rr = sd * sd
        self._R1[0, 0] = rr
        self._z1[0, 0] = r
        ekf = self._ekf
        z = ekf.x[2, 0]
        inv = 1.0 / r22
        h = z * inv
        if self._kalman:
            H = np.zeros((1, 9))
            H[0, KC_Z] = inv
            # dR22/dD0 = -R21, dR22/dD1 = R20
            zi2 = z * inv * inv
            H[0, KC_D0] = zi2 * r21
            H[0, KC_D1] = -zi2 * r20
            # innovation gate
            y = r - h
            S = float((H @ ekf.P @ H.T)[0, 0]) + rr
            if y * y > TOF_GATE_SIGMA * TOF_GATE_SIGMA * S:
                if self._tof_rejects < TOF_GATE_MAX_REJECTS:
                    self._tof_rejects += 1
                    self.rejected["range_gate"] += 1
                    return
            else:
                self._tof_rejects = 0
        else:
            H = np.array([[0.0, 0.0, inv, 0.0, 0.0, 0.0]])
        self._H = H
        self._hx = np.array([[h]])
        ekf.update(self._z1, self._get_H, self._get_hx, R=self._R1)
        if self._kalman:
            self._finalize()
        self._condition()
        self.updates["range"] += 1

    # ------------------------------------------------------------------ flow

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
        R = rowmajor_from_quat(self._qx, self._qy, self._qz, self._qw)
        r22 = R[8]
        if r22 < MIN_R22:
            self.rejected["flow"] += 1
            return
        if not self.calibrated:
            return
        if self._kalman and self._tof_rejects > 0:
            # The flow deck's ToF and flow sensor look at the same spot: while the ToF gate refuses
            # readings (something under the drone, e.g. a gate's bottom bar), the flow is scaled by
            # that nearer surface, not the floor, and would read the speed 2x too high over a bar at
            # half the height.
            self.rejected["flow_gate"] += 1
            return
        ekf = self._ekf
        x = ekf.x
        z = x[2, 0]
        floored = z < FLOW_MIN_Z_M
        if floored:
            z = FLOW_MIN_Z_M
        c = dt * self._flow_k
        g = c * r22 / z  # d(h)/d(v_body)
        if self._kalman:
            vbx, vby = x[3, 0], x[4, 0]
            H = np.zeros((2, 9))
            H[0, KC_PX] = H[1, KC_PY] = g
            if not floored:
                H[0, KC_Z] = -g * vbx / z
                H[1, KC_Z] = -g * vby / z
            # d(R22)/dD0 = -R21, d(R22)/dD1 = R20
            cz = c / z
            r20, r21 = R[6], R[7]
            H[0, KC_D0] = -cz * vbx * r21
            H[0, KC_D1] = cz * vbx * r20
            H[1, KC_D0] = -cz * vby * r21
            H[1, KC_D1] = cz * vby * r20
        else:
            # columns 0 and 1 of R (body -> world): body velocity = R^T v
            r00, r10, r20 = R[0], R[3], R[6]
            r01, r11, r21 = R[1], R[4], R[7]
            vx, vy, vz = x[3, 0], x[4, 0], x[5, 0]
            vbx = r00 * vx + r10 * vy + r20 * vz
            vby = r01 * vx + r11 * vy + r21 * vz
            dzx = 0.0 if floored else -g * vbx / z
            dzy = 0.0 if floored else -g * vby / z
            H = np.array(
                [
                    [0.0, 0.0, dzx, g * r00, g * r10, g * r20],
                    [0.0, 0.0, dzy, g * r01, g * r11, g * r21],
                ]
            )
        self._H = H
        self._hx = np.array([[g * vbx - c * wy], [g * vby + c * wx]])
        zm = self._z2
        zm[0, 0] = dpx * FLOW_RESOLUTION
        zm[1, 0] = dpy * FLOW_RESOLUTION
        ekf.update(zm, self._get_H, self._get_hx, R=self._R2)
        if self._kalman:
            self._finalize()
            self._t_flow = s.timestamp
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
        """P: 9 x 9 (kalman: x, y, z, px, py, pz, D0, D1, D2) or 6 x 6 (mahony: x, y, z, vx, vy, vz)."""
        return self._ekf.P.copy()

    @property
    def healthy(self) -> bool:
        return self._healthy

    def body_velocity(self) -> Vec3:
        """Velocity in the body frame, m/s."""
        x = self._ekf.x[3:6, 0].tolist()
        if self._kalman:
            return (x[0], x[1], x[2])
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rowmajor_from_quat(self._qx, self._qy, self._qz, self._qw)
        return (
            r00 * x[0] + r10 * x[1] + r20 * x[2],
            r01 * x[0] + r11 * x[1] + r21 * x[2],
            r02 * x[0] + r12 * x[1] + r22 * x[2],
        )

    def estimate(self) -> StateEstimate:
        x = self._ekf.x[0:6, 0].tolist()
        vx, vy, vz = x[3], x[4], x[5]
        if self._kalman:  # body -> world
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = rowmajor_from_quat(self._qx, self._qy, self._qz, self._qw)
            vx, vy, vz = (
                r00 * x[3] + r01 * x[4] + r02 * x[5],
                r10 * x[3] + r11 * x[4] + r12 * x[5],
                r20 * x[3] + r21 * x[4] + r22 * x[5],
            )
        return StateEstimate(
            timestamp=self._t,
            position=(x[0], x[1], x[2]),
            velocity=(vx, vy, vz),
            attitude=self.attitude_rpy(),
            height_m=self._height,
            valid=self.calibrated and self._healthy,
        )
