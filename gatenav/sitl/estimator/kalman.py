"""The firmware's error-state EKF (``estimator_kalman.c`` / ``kalman_core.c``; Mueller, Hamer and D'Andrea 2015).

``EstimatorConfig.attitude = "kalman"`` (the default). An EKF over the 9 error states of ``kalman_core``: position x, y, z (world), velocity px, py, pz in the
*body* frame and the attitude error D0, D1, D2 (a small rotation in the body frame,
R_true = R exp([D]x)). The attitude itself is the quaternion beside the filter (integrated from the
gyro at the IMU rate by the base class, so :meth:`attitude_rpy` is current at 500 Hz); after every
update the error is moved into it and the covariance is rotated with it ("finalize" in
``kalman_core``). Prediction at ``rate_hz`` from the mean gyro and accelerometer since the previous
one::

    dv_b/dt = a_b - omega x v_b - g R^T e_z,   dp/dt = R v_b,   dR/dt = R [omega]x

In flight (:meth:`OnboardEstimator.set_flying`) only the accelerometer's z (thrust) is used and the
body x/y specific force is taken as 0, as the firmware's ``quadIsFlying`` branch does: the
accelerometer then says nothing about the tilt, the tilt is seen through the body velocity that flow
and ToF measure, and a manoeuvre's acceleration no longer pulls it toward level (what the Mahony
filter does). On the ground the full accelerometer is used, and while the IMU says the vehicle sits
still a zero-velocity update levels it. Until the first ``set_flying`` the state is unknown: full
accelerometer, no zero-velocity update.

Updates (the base class's ``mm_tof.c`` / ``mm_flow.c`` models) with analytic Jacobians including the
attitude terms; the ToF behind an innovation gate (:class:`InnovationGate`, ``TOF_GATE_*``), and
without flow for ``FLOW_LOSS_S`` a weak prior on the body x/y velocity.

The arithmetic of the prediction and of every update (update, finalize, conditioning) is compiled
(:mod:`kalman_kernel`, one call each, in place on ``x`` and ``P``); :class:`FilterArrays` holds the
arrays (filterpy's :class:`ExtendedKalmanFilter` did, and its import cost ~1 s of every start-up), and
the tests check the kernel against filterpy's update and predict. What stays here is the model: when to predict and with what, the Jacobians of
the measurements, the innovation gate, the ground and flow-loss updates.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from gatenav.hal.geometry import GRAVITY
from gatenav.hal.types import Vec3

from . import front_kernel, kalman_kernel
from .front_kernel import QW, QX
from .base import ADMITTED, MAX_COVARIANCE, MAX_POSITION_M, MAX_VELOCITY_MPS, REFUSED, SURFACE_STEP, OnboardEstimator

if TYPE_CHECKING:  # annotations only: gatenav.sitl imports this package, not the other way round
    from gatenav.sitl.config import EstimatorConfig, FlowConfig

INITIAL_ATTITUDE_STD_RAD = 0.01  # kalman_core.c stdDevInitialAttitude_rollpitch / _yaw
# Process noise in kalman_core.c's form, a std added once per prediction:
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
# On the ground: zero-velocity update while the IMU says the vehicle sits still
ZUPT_STD_MPS = 0.02
ZUPT_MAX_ACC_DEV_MPS2 = 0.3  # | |acc| - g | below this ...
ZUPT_MAX_GYRO_RAD_S = 0.05  # ... and |gyro| below this (and not flying) counts as at rest
# Without flow (a textureless floor, flow out of range): body x/y velocity is unobserved, and so is the
# tilt, which the prediction turns into velocity; the velocity covariance would grow to MAX_COVARIANCE
# and, linearised around a wrong velocity, the ToF updates would then tilt the attitude. After
# FLOW_LOSS_S without a flow update, each prediction adds the weak prior v_body_xy = 0 +-
# FLOW_LOSS_STD_MPS: it bounds the velocity std (to ~0.2 m/s with the default process noise, a ~20 s
# time constant) and keeps the attitude sane; velocity and position then dead-reckon and drift.
FLOW_LOSS_S = 0.5
FLOW_LOSS_STD_MPS = 10.0
# ToF innovation gate (not in the firmware). Flying through a gate, the beam hits the gate's bottom bar
# for a few samples: a reading more than TOF_GATE_SIGMA sigmas (of the innovation) from the prediction
# is not used. After TOF_GATE_MAX_REJECTS consecutive rejections (0.25 s at 40 Hz) the surface under
# the drone has stepped (a box; a bar under a slow drone): the surface's height moves by the step and
# the estimate does not (OnboardEstimator.on_range); a reading that fits the take-off floor again
# brings the surface back to it.
TOF_GATE_SIGMA = 5.0
TOF_GATE_MAX_REJECTS = 10
# Linear rotor drag in the flying prediction (a_body_xy = -k v_body_xy), 1/s. 0 as in kalman_core.c,
# which leaves it to the process noise; ~0.19 would match this vehicle model (see the process noise above).
ROTOR_DRAG_PER_S = 0.0
# kalman_core.c state indices
KC_X, KC_Y, KC_Z, KC_PX, KC_PY, KC_PZ, KC_D0, KC_D1, KC_D2 = range(9)


class FilterArrays:
    """The filter's state ``x`` (n, 1), covariance ``P`` and process noise ``Q``, as filterpy's
    ``ExtendedKalmanFilter(dim_x=n, ...)`` starts them (zeros, identity, identity): the arrays the
    compiled kernel works on in place. No method: the prediction and every update are
    :mod:`kalman_kernel`'s."""

    def __init__(self, dim_x: int, dim_z: int = 0, dim_u: int = 0) -> None:
        self.x = np.zeros((dim_x, 1))
        self.P = np.eye(dim_x)
        self.Q = np.eye(dim_x)


class InnovationGate:
    """Refuses a scalar measurement whose innovation y has y^2 > sigma^2 S, at most ``max_rejects``
    times in a row; the next outsider is PERSISTENT (and the count starts again): the caller decides
    what a persistent outsider means."""

    INSIDE, REFUSED, PERSISTENT = "inside", "refused", "persistent"

    def __init__(self, sigma: float, max_rejects: int):
        self.sigma = sigma
        self.max_rejects = max_rejects
        self.rejects = 0  # consecutive readings refused

    def reset(self) -> None:
        self.rejects = 0

    @property
    def refusing(self) -> bool:
        """The last reading was refused."""
        return self.rejects > 0

    def fits(self, y: float, S: float) -> bool:
        """Inside the gate: y^2 <= sigma^2 S."""
        return not y * y > self.sigma * self.sigma * S

    def judge(self, y: float, S: float) -> str:
        if self.fits(y, S):
            self.rejects = 0
            return self.INSIDE
        if self.rejects < self.max_rejects:
            self.rejects += 1
            return self.REFUSED
        self.rejects = 0
        return self.PERSISTENT


_RANGE_VERDICT = {InnovationGate.INSIDE: ADMITTED, InnovationGate.REFUSED: REFUSED,
                  InnovationGate.PERSISTENT: SURFACE_STEP}


def _compiled_matrix(a) -> bool:
    """What the compiled entries of ``KalmanEstimator.use_direct_calls`` read x and P as."""
    return type(a) is np.ndarray and a.ndim == 2 and a.dtype == np.float64 and a.flags.c_contiguous


class KalmanEstimator(OnboardEstimator):
    """kalman_core.c's 9-state error-state EKF (see the module docstring)."""

    mode = "kalman"
    n_states = 9
    _ekf_class = FilterArrays
    _symmetrize_always = True  # finalize's P rotation leaves P slightly asymmetric

    def __init__(self, cfg: EstimatorConfig, flow_cfg: FlowConfig, imu_rate_hz: float):
        self._F = np.eye(9)
        self._H_zupt = np.zeros((3, 9))
        self._H_zupt[0, KC_PX] = self._H_zupt[1, KC_PY] = self._H_zupt[2, KC_PZ] = 1.0
        self._z3 = np.zeros((3, 1))
        self._R3 = np.eye(3) * ZUPT_STD_MPS**2
        self._R_noflow = np.eye(2) * FLOW_LOSS_STD_MPS**2
        self._z_zero2 = np.zeros((2, 1))
        self._H_flow, self._hx_flow = np.zeros((2, 9)), np.zeros((2, 1))  # flow_measure's scratch
        self._tof_gate = InnovationGate(TOF_GATE_SIGMA, TOF_GATE_MAX_REJECTS)
        kalman_kernel.warm_up()
        super().__init__(cfg, flow_cfg, imu_rate_hz)
        self._q4 = self._fe[QX:QW + 1]  # the quaternion the kernels update in place (x, y, z, w): a view
        # the 100 Hz kernels (use_direct_calls swaps in their compiled entries): propagate, condition, flow_measure
        self._k = self._dispatched = (kalman_kernel.propagate, kalman_kernel.condition, kalman_kernel.flow_measure)
        self._direct_k = None  # their compiled entries, once use_direct_calls has made them
        self._kx = self._kP = None  # the filter's x and P last checked for the compiled entries
        self._to_world, self._rpy_into = front_kernel.to_world, front_kernel.rpy_into

    def use_direct_calls(self, direct) -> None:
        """The front end's (``OnboardEstimator.use_direct_calls``) and the 100 Hz kernels' calls through
        ``direct``. The filter's x and P are filterpy's attributes, which a reset (and the Python reference
        path) assigns anew: each call checks that they are the arrays last seen, and an array not seen before
        goes to the compiled entries only if it is a C-contiguous float64 matrix (what they read), else to
        numba's dispatchers. Every other array argument is this object's own buffer."""
        super().use_direct_calls(direct)
        ekf, fe = self._ekf, self._fe
        x, P, flag = ekf.x, ekf.P, True
        self._direct_k = (
            direct(kalman_kernel.propagate, x, P, self._F, np.zeros(9), 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                   0.0, 0.01, 0.0, flag),
            direct(kalman_kernel.condition, x, P, self._q4, self._min_cov, MAX_COVARIANCE, MAX_POSITION_M,
                   MAX_VELOCITY_MPS),
            direct(kalman_kernel.flow_measure, x, P, self._z2, self._R2, self._q4, self._min_cov, MAX_COVARIANCE,
                   MAX_POSITION_M, MAX_VELOCITY_MPS, 1.0, flag, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, self._H_flow,
                   self._hx_flow),
        )
        self._to_world = direct(front_kernel.to_world, fe, 0.0, 0.0, 0.0)
        self._rpy_into = direct(front_kernel.rpy_into, fe)

    def _kernels(self) -> tuple:
        """(propagate, condition, flow_measure) for the filter's x and P now (``use_direct_calls``)."""
        ekf = self._ekf
        x, P = ekf.x, ekf.P
        if x is self._kx and P is self._kP:
            return self._k
        direct = self._direct_k
        if direct is not None and _compiled_matrix(x) and _compiled_matrix(P):
            self._k, self._kx, self._kP = direct, x, P
        else:
            self._k, self._kx, self._kP = self._dispatched, None, None
        return self._k

    def reset(self, position: Vec3 = (0.0, 0.0, 0.0), yaw: float = 0.0) -> None:
        super().reset(position, yaw)
        self._tof_gate.reset()

    def _initial_variances(self) -> list[float]:
        return super()._initial_variances() + [INITIAL_ATTITUDE_STD_RAD**2] * 3

    # ------------------------------------------------------------------ prediction

    def _build_q(self, dt: float) -> None:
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
        self._qdiag = np.array([pxy, pxy, pz, vxy, vxy, vz, drp, drp, dyaw])
        self._ekf.Q = np.diag(self._qdiag)
        self._dt = dt

    def _propagate(self, t: float, dt: float, fresh: bool) -> None:
        """kalman_core.c kalmanCorePredict: nonlinear state propagation, analytic Jacobian F, P <- F P F^T + Q
        (the arithmetic in :func:`kalman_kernel.propagate`)."""
        if abs(dt - self._dt) > 1e-9:
            self._build_q(dt)
        ax, ay, az = self._acc_last
        wx, wy, wz = self._gyro_last
        flying = self._flying is True
        if flying:  # quadIsFlying: thrust is along body z only (rotor drag neglected)
            ax = ay = 0.0
        kd = ROTOR_DRAG_PER_S if flying else 0.0
        ekf = self._ekf
        qx, qy, qz, qw = self._q4.tolist()
        self._kernels()[0](ekf.x, ekf.P, self._F, self._qdiag, qx, qy, qz, qw, ax, ay, az, wx, wy, wz, dt, kd,
                           fresh)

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
        self._measure(self._z_zero2, self._H_zupt[0:2], ekf.x[3:5].copy(), self._R_noflow)
        self.updates["no_flow"] += 1

    def _zupt(self) -> None:
        """At rest on the ground: body velocity = 0 (with the full accelerometer this levels the tilt)."""
        ekf = self._ekf
        self._measure(self._z3, self._H_zupt, ekf.x[3:6].copy(), self._R3)
        self.updates["zupt"] += 1

    # ------------------------------------------------------------------ updates

    def _measure(self, z: np.ndarray, H: np.ndarray, hx: np.ndarray, R: np.ndarray) -> None:
        """Update, finalize (kalman_core.c kalmanCoreFinalize: the attitude error into the quaternion,
        P rotated with it) and condition, in one :func:`kalman_kernel.measure` call."""
        ekf = self._ekf
        status = kalman_kernel.measure(ekf.x, ekf.P, np.ascontiguousarray(H), hx, z, R, self._q4, self._min_cov,
                                       MAX_COVARIANCE, MAX_POSITION_M, MAX_VELOCITY_MPS)
        front_kernel.rpy_into(self._fe)  # the quaternion moved (finalize)
        self._healthy = status == kalman_kernel.HEALTHY

    def _condition(self) -> None:
        """base.OnboardEstimator._condition, in :func:`kalman_kernel.condition`."""
        ekf = self._ekf
        status = self._kernels()[1](ekf.x, ekf.P, self._q4, self._min_cov, MAX_COVARIANCE, MAX_POSITION_M,
                                    MAX_VELOCITY_MPS)
        self._healthy = status == kalman_kernel.HEALTHY

    def _stop_at_floor(self, x: np.ndarray) -> None:
        """Remove the world-z component (into the floor) of the body velocity."""
        r20, r21, r22 = self._rot_row2()
        vz = r20 * x[3, 0] + r21 * x[4, 0] + r22 * x[5, 0]
        if vz < 0.0:
            x[3, 0] -= vz * r20
            x[4, 0] -= vz * r21
            x[5, 0] -= vz * r22

    def _range_jacobian(self, z: float, inv_r22: float, r20: float, r21: float) -> np.ndarray:
        H = np.zeros((1, 9))
        H[0, KC_Z] = inv_r22
        # dR22/dD0 = -R21, dR22/dD1 = R20
        zi2 = z * inv_r22 * inv_r22
        H[0, KC_D0] = zi2 * r21
        H[0, KC_D1] = -zi2 * r20
        return H

    def _range_gate(self, innovation: float, H: np.ndarray, r_var: float) -> str:
        # refused max_rejects times in a row, and still outside: the surface under the drone has stepped
        return _RANGE_VERDICT[self._tof_gate.judge(innovation, self._innovation_var(H, r_var))]

    def _range_fits(self, innovation: float, H: np.ndarray, r_var: float) -> bool:
        return self._tof_gate.fits(innovation, self._innovation_var(H, r_var))

    def _innovation_var(self, H: np.ndarray, r_var: float) -> float:
        """S = H P H^T + R of a scalar measurement."""
        return float((H @ self._ekf.P @ H.T)[0, 0]) + r_var

    def _range_gate_reset(self) -> None:
        self._tof_gate.reset()

    def _flow_blocked(self) -> bool:
        # The flow deck's ToF and flow sensor look at the same spot: while the ToF gate refuses readings
        # (something under the drone, e.g. a gate's bottom bar), the flow is scaled by that nearer
        # surface, not the floor, and would read the speed 2x too high over a bar at half the height.
        return self._tof_gate.refusing

    def _flow_jacobian(self, x: np.ndarray, R: tuple, z: float, floored: bool, c: float, g: float):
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
        return H, vbx, vby

    # ------------------------------------------------------------------ output

    def _flow_update(self, zm: np.ndarray, x: np.ndarray, R: tuple, z: float, floored: bool, c: float, g: float,
                     wx: float, wy: float) -> None:
        """base's flow update with :meth:`_flow_jacobian`'s H, in one :func:`kalman_kernel.flow_measure` call."""
        k = self._kernels()
        if x is not self._kx or zm is not self._z2:  # another x than the filter's, another measurement buffer
            k = self._dispatched
        status = k[2](x, self._ekf.P, zm, self._R2, self._q4, self._min_cov, MAX_COVARIANCE, MAX_POSITION_M,
                      MAX_VELOCITY_MPS, z, floored, c, g, wx, wy, R[6], R[7], self._H_flow, self._hx_flow)
        self._rpy_into(self._fe)  # the quaternion moved (finalize)
        self._healthy = status == kalman_kernel.HEALTHY

    def _world_velocity(self, v: Vec3) -> Vec3:
        # to_world(rowmajor_from_quat(q), v), compiled: every estimate asks
        return self._to_world(self._fe, float(v[0]), float(v[1]), float(v[2]))

    def _body_velocity(self, v: Vec3) -> Vec3:
        return v
