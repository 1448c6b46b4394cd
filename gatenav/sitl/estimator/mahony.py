"""The firmware's complementary attitude filter (``sensfusion6.c``) with a translational EKF.

``EstimatorConfig.attitude = "mahony"``, kept for comparison with the kalman filter. The attitude is
Mahony's filter at the IMU rate (twoKp = 2 kp, twoKi = 2 ki; the accelerometer's direction pulls the
estimated gravity direction toward it, so a manoeuvre's acceleration tilts it). Translation is a
6-state filterpy EKF [x, y, z, vx, vy, vz] (world frame) whose prediction rotates the mean body
specific force to the world with the Mahony attitude, with white acceleration noise
``acc_process_std_mps2``. The ToF and flow updates are the base class's models without attitude
terms and without the ToF gate; :meth:`set_flying` changes nothing here.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from gatenav.hal.geometry import GRAVITY, rowmajor_from_quat, to_body
from gatenav.hal.types import Vec3

from .base import OnboardEstimator
from .front_kernel import FEEDBACK_MAHONY, INTEG, TWO_KI, TWO_KP

if TYPE_CHECKING:  # annotations only: gatenav.sitl imports this package, not the other way round
    from gatenav.sitl.config import EstimatorConfig, FlowConfig


class MahonyEstimator(OnboardEstimator):
    """sensfusion6.c attitude + a 6-state world-frame EKF (see the module docstring)."""

    mode = "mahony"
    n_states = 6
    _feedback_kind = FEEDBACK_MAHONY  # sensfusion6.c sensfusion6UpdateQImpl's feedback: front_kernel._mahony_feedback

    def __init__(self, cfg: EstimatorConfig, flow_cfg: FlowConfig, imu_rate_hz: float):
        self._sigma_a2 = cfg.acc_process_std_mps2**2
        self._u = np.zeros((3, 1))
        super().__init__(cfg, flow_cfg, imu_rate_hz)
        # the gains live in the front end's array, where the kernel and _gyro_feedback read them
        self._fe[TWO_KP], self._fe[TWO_KI] = 2.0 * cfg.mahony_kp, 2.0 * cfg.mahony_ki

    def reset(self, position: Vec3 = (0.0, 0.0, 0.0), yaw: float = 0.0) -> None:
        super().reset(position, yaw)
        self._fe[INTEG:INTEG + 3] = 0.0  # integral feedback

    # ------------------------------------------------------------------ attitude

    # ------------------------------------------------------------------ prediction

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

    def _propagate(self, t: float, dt: float, fresh: bool) -> None:
        if abs(dt - self._dt) > 1e-9:
            self._build_model(dt)
        bx, by, bz = self._acc_last
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rowmajor_from_quat(*self._quat())
        u = self._u
        u[0, 0] = r00 * bx + r01 * by + r02 * bz
        u[1, 0] = r10 * bx + r11 * by + r12 * bz
        u[2, 0] = r20 * bx + r21 * by + r22 * bz - GRAVITY
        self._ekf.predict(u)
        self._condition()

    # ------------------------------------------------------------------ updates

    def _stop_at_floor(self, x: np.ndarray) -> None:
        if x[5, 0] < 0.0:
            x[5, 0] = 0.0

    def _range_jacobian(self, z: float, inv_r22: float, r20: float, r21: float) -> np.ndarray:
        return np.array([[0.0, 0.0, inv_r22, 0.0, 0.0, 0.0]])

    def _flow_jacobian(self, x: np.ndarray, R: tuple, z: float, floored: bool, c: float, g: float):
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
        return H, vbx, vby

    # ------------------------------------------------------------------ output

    def _world_velocity(self, v: Vec3) -> Vec3:
        return v

    def _body_velocity(self, v: Vec3) -> Vec3:
        return to_body(rowmajor_from_quat(*self._quat()), v)
