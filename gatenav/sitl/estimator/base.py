"""What every onboard filter does the same way, and how a filter is picked.

:class:`OnboardEstimator` is both the constructor the simulator calls
(``OnboardEstimator(cfg, flow_cfg, imu_rate_hz)`` returns the filter registered for
``cfg.attitude``, see :func:`register_filter`) and the base class of the filters. It owns:

* the IMU front end: gyro calibration (the first ``gyro_calibration_s`` of samples, vehicle at
  rest on the floor, average to the gyro bias as the firmware's ``sensors_bmi088`` does before it
  lets the drone arm; the same window gives the accelerometer scale, |acc| at rest reads g, and the
  initial roll and pitch), bias and scale correction, the quaternion integration at the IMU rate;
* the prediction schedule (the mean gyro and accelerometer since the previous prediction);
* the ToF (``mm_tof.c``: h = z / R22) and flow (``mm_flow.c``, both axes in one update) measurement
  functions, the covariance bounds and the floor constraint;
* the outputs (:meth:`estimate`, :meth:`attitude_rpy`, :meth:`rates`, ...);
* whether the estimate is lost (:meth:`_judge`, after every prediction), from the filter's own
  evidence (the sensors' quality, its innovation gate, its covariance), not from the state bounds
  alone (``kalman_supervisor.c``'s check, kept): in flight, no usable ToF
  reading for ``TOF_LOST_S`` (out of range, refused) -> the height is lost; no usable flow for
  ``FLOW_LOST_S`` (squal under the threshold: a textureless floor) -> the lateral velocity is lost;
  most ToF readings of the last second refused by the innovation gate; the height or horizontal
  velocity standard deviation (from P) above ``HEIGHT_STD_LIMIT_M`` / ``VELOCITY_STD_LIMIT_MPS``;
  the state out of bounds (``kalman_supervisor.c``). The estimate's ``valid`` is then False and its
  ``invalid_reason`` says which; on the ground (motors off) the sensors are not asked for.

A filter subclass sets ``mode`` (its ``EstimatorConfig.attitude`` name), ``n_states`` (states 0..2
are the world position and 3..5 the velocity in every filter; any further ones are attitude) and
fills in the hooks below (``_propagate``, the Jacobians, ``_stop_at_floor``, the velocity frame); it
sets up its own constants before calling ``super().__init__``, which ends with :meth:`reset`.

Per-IMU-sample math, once the gyro is calibrated, is :mod:`.front_kernel`'s (compiled; the attitude,
the rates, the sums and the calibration's bias and scale live in its array ``_fe``, which the
filters read and write too); the predictions and updates are numpy (or, for the kalman filter, its
compiled kernel). A NaN
or inf in any input is ignored and counted in :attr:`OnboardEstimator.dropped`; invalid,
too-tilted and gated samples are counted in :attr:`OnboardEstimator.rejected`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from gatenav.hal.geometry import GRAVITY, quat_from_rpy, rowmajor_from_quat
from gatenav.hal.types import FlowSample, ImuSample, RangeSample, StateEstimate, Vec3

from . import ekf_step, front_kernel
from .front_kernel import (ACC_N, ACC_SCALE, ACC_SUM, BIAS, FEEDBACK, FEEDBACK_NONE, FG_N, FG_SUM,
                           IMU_DT, PG_SUM, QW, QX, RATE_P, RATE_R, ROLL, T, YAW)

_front_on_imu = front_kernel.on_imu
_front_on_imu_array = front_kernel.on_imu_array
_take_prediction_sums = front_kernel.take_prediction_sums
_take_flow_sums = front_kernel.take_flow_sums

if TYPE_CHECKING:  # annotations only: gatenav.sitl imports this package, not the other way round
    from gatenav.sitl.config import EstimatorConfig, FlowConfig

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
# the flow update uses the mean gyro over the flow sample (the firmware takes the latest sample)

# When the estimate is lost (_judge). On the 4-minute oracle endurance flight over the lab floor (the
# default config, seeds 0, 1 and 2) the longest gap between applied flow updates in flight was 0.14 s and between
# ToF updates 0.14 s (a gate's bottom bar under the beam; the kalman ToF gate refuses at most 0.25 s,
# TOF_GATE_MAX_REJECTS), at most 5 readings in a row were refused, the height std stayed under 0.01 m
# and the horizontal velocity std under 0.074 m/s. The thresholds sit well clear of that:
# - the height matters most (the floor and the ceiling are a metre away and a dead-reckoned z drifts
#   with the square of time): 0.5 s without a usable ToF reading, 2x the gate's longest refusal;
TOF_LOST_S = 0.5
# - without flow the lateral velocity is unobserved (the kalman filter's weak prior only bounds its
#   std near 0.2 m/s, see FLOW_LOSS_S): 1.0 s, over which a drift of <= 0.2 m/s costs <= 0.2 m, and long
#   enough for a patchy floor's short gaps;
FLOW_LOST_S = 1.0
# - erratic ToF readings (not a floor step, which the gate follows after 10 refusals): more than half
#   of the last second's readings refused by the innovation gate;
TOF_REFUSED_WINDOW = 40  # readings, 1 s at 40 Hz
TOF_REFUSED_MAX = 20
# - the filter's own uncertainty: a height std 25x and a horizontal velocity std ~7x the largest of
#   that flight (the sensors' timeouts above come first; these catch a filter that receives readings
#   but no longer converges, e.g. a ToF reporting a std of metres)
HEIGHT_STD_LIMIT_M = 0.25
VELOCITY_STD_LIMIT_MPS = 0.5

_NAN = float("nan")

# what becomes of a ToF reading (OnboardEstimator._range_gate)
ADMITTED, REFUSED, SURFACE_STEP = "admitted", "refused", "surface_step"

# EstimatorConfig.attitude -> filter class (register_filter; the package __init__ registers the built-in ones)
_FILTERS: dict[str, type[OnboardEstimator]] = {}


def register_filter(cls: type[OnboardEstimator]) -> type[OnboardEstimator]:
    """Make ``cls`` the filter that ``EstimatorConfig.attitude == cls.mode`` builds."""
    _FILTERS[cls.mode] = cls
    return cls


def available_filters() -> list[str]:
    return list(_FILTERS)


class OnboardEstimator:
    """The SITL's onboard state estimator; ``OnboardEstimator(cfg, ...)`` builds the filter ``cfg.attitude`` names."""

    mode: ClassVar[str]  # the EstimatorConfig.attitude value of this filter
    n_states: ClassVar[int]
    # the filter object that holds ``x`` and ``P`` (and, for a filter that calls its methods, does the
    # work): None is filterpy's ExtendedKalmanFilter, imported when one is built. filterpy imports
    # scipy.stats, ~1 s of a mission's start-up, which the kalman filter (its own holder) does not pay
    _ekf_class: ClassVar[type | None] = None
    # symmetrise P on every conditioning, not only when a bound is hit (an error-state filter's
    # finalize rotation leaves P slightly asymmetric after every update)
    _symmetrize_always: ClassVar[bool] = False
    # the attitude feedback front_kernel computes for this filter (_gyro_feedback's), or None: a filter
    # whose _gyro_feedback is its own, run in Python
    _feedback_kind: ClassVar[float | None] = FEEDBACK_NONE

    def __new__(cls, cfg: EstimatorConfig | None = None, *args, **kwargs):
        if cls is OnboardEstimator:
            attitude = getattr(cfg, "attitude", None)
            if attitude not in _FILTERS:
                raise ValueError(
                    f"sitl.estimator.attitude: unknown filter {attitude!r} (allowed: {', '.join(available_filters())})"
                )
            cls = _FILTERS[attitude]
        return super().__new__(cls)

    def __init__(self, cfg: EstimatorConfig, flow_cfg: FlowConfig, imu_rate_hz: float):
        self.cfg = cfg
        self.flow_cfg = flow_cfg
        self.imu_rate_hz = float(imu_rate_hz)
        self._imu_dt = 1.0 / self.imu_rate_hz
        fe = self._fe = np.zeros(front_kernel.N_FE)  # the IMU front end's state (front_kernel's layout)
        fe[QW] = fe[ACC_SCALE] = 1.0
        fe[IMU_DT] = self._imu_dt
        fe[FEEDBACK] = FEEDBACK_NONE if self._feedback_kind is None else self._feedback_kind
        # the attitude loop's inputs, read by the compiled cascade without a copy
        self.rpy_view = fe[ROLL:YAW + 1]
        self.rates_view = fe[RATE_P:RATE_R + 1]
        self._fast = False  # calibrated and the feedback compiled: on_imu is front_kernel's
        front_kernel.warm_up()
        self._on_imu_array = _front_on_imu_array  # use_direct_calls: its compiled entry
        self._take_prediction_sums, self._take_flow_sums = _take_prediction_sums, _take_flow_sums  # the same
        self._flow_k = flow_cfg.npix / flow_cfg.thetapix
        self._flow_r = (cfg.flow_std_counts * FLOW_RESOLUTION) ** 2
        self._tof_scale = cfg.tof_std_scale
        self._nominal_dt = 1.0 / cfg.rate_hz
        self._n_cal = int(round(cfg.gyro_calibration_s * self.imu_rate_hz))

        self.dropped: dict[str, int] = {"imu": 0, "predict": 0, "range": 0, "flow": 0}
        # invalid or too tilted (not counted as drops); "range_gate": ToF readings the innovation gate refused
        # "flow_gate": flow samples refused while the ToF gate was refusing readings
        self.rejected: dict[str, int] = {"range": 0, "flow": 0, "range_gate": 0, "flow_gate": 0}
        self.updates: dict[str, int] = {"predict": 0, "range": 0, "flow": 0, "zupt": 0, "no_flow": 0,
                                        "surface_step": 0}

        # gyro calibration
        self.calibrated = False
        self._cal_n = 0
        self._cal = [0.0] * 6  # gyro sums, acc sums
        self._cal_acc_norm = 0.0
        self._flying: bool | None = None  # unknown until set_flying is called

        n = self.n_states
        ekf_class = self._ekf_class
        if ekf_class is None:
            from filterpy.kalman import ExtendedKalmanFilter as ekf_class
        self._ekf = ekf_class(dim_x=n, dim_z=2, dim_u=3)
        self._dt = -1.0  # the dt the prediction's model (F, B, Q) was built for
        self._z1 = np.zeros((1, 1))
        self._z2 = np.zeros((2, 1))
        self._R1 = np.zeros((1, 1))
        self._R2 = np.eye(2) * self._flow_r
        self._min_cov = np.array([MIN_COVARIANCE] * 6 + [MIN_ATTITUDE_COVARIANCE] * (n - 6))
        self._min_cov_list = self._min_cov.tolist()

        self.reset((0.0, 0.0, cfg.initial_height_m), 0.0)
        if self._n_cal <= 0:
            self._finish_calibration()

    # ------------------------------------------------------------------ the front end's state

    @property
    def calibrated(self) -> bool:
        """Whether the gyro calibration is done (the samples then go to the filter)."""
        return self._calibrated

    @calibrated.setter
    def calibrated(self, flag: bool) -> None:
        self._est = None
        self._calibrated = bool(flag)
        self._fast = self._calibrated and self._feedback_kind is not None

    @property
    def gyro_bias(self) -> Vec3:
        """The gyro bias the calibration found, rad/s, subtracted from every sample."""
        return tuple(self._fe[BIAS:BIAS + 3].tolist())

    @gyro_bias.setter
    def gyro_bias(self, value: Vec3) -> None:
        self._fe[BIAS:BIAS + 3] = (float(value[0]), float(value[1]), float(value[2]))

    @property
    def acc_scale(self) -> float:
        """The accelerometer scale from the calibration (|acc| at rest reads g)."""
        return float(self._fe[ACC_SCALE])

    @acc_scale.setter
    def acc_scale(self, value: float) -> None:
        self._fe[ACC_SCALE] = float(value)

    def _quat(self) -> tuple[float, float, float, float]:
        """The attitude quaternion (x, y, z, w), body -> world."""
        return tuple(self._fe[QX:QW + 1].tolist())

    def _set_quat(self, qx: float, qy: float, qz: float, qw: float) -> None:
        """A new attitude (a filter's update); its roll, pitch and yaw follow."""
        self._est = None
        fe = self._fe
        fe[QX:QW + 1] = (qx, qy, qz, qw)
        front_kernel.rpy_into(fe)

    # ------------------------------------------------------------------ the filter's hooks

    def _initial_variances(self) -> list[float]:
        """The diagonal of P after :meth:`reset`, one entry per state."""
        return [s * s for s in INITIAL_POSITION_STD_M] + [INITIAL_VELOCITY_STD_MPS**2] * 3

    def _gyro_feedback(self, gx: float, gy: float, gz: float, ax: float, ay: float, az: float) -> Vec3:
        """The rate the quaternion integrates, from the corrected gyro and accelerometer: the gyro itself."""
        return gx, gy, gz

    def _propagate(self, t: float, dt: float, fresh: bool) -> None:
        """The prediction over ``dt`` from ``_acc_last`` / ``_gyro_last`` (``fresh``: new IMU samples came)."""
        raise NotImplementedError

    def _range_jacobian(self, z: float, inv_r22: float, r20: float, r21: float) -> np.ndarray:
        """(1, n_states) d(z / R22)/d(state)."""
        raise NotImplementedError

    def _range_gate(self, innovation: float, H: np.ndarray, r_var: float) -> str:
        """What becomes of a ToF reading: ADMITTED into the filter, REFUSED (an innovation gate), or a
        SURFACE_STEP (refused for long enough that the surface under the drone has moved). Here every
        reading is admitted."""
        return ADMITTED

    def _range_fits(self, innovation: float, H: np.ndarray, r_var: float) -> bool:
        """Whether the gate would take this innovation (no counting); without a gate, always."""
        return True

    def _range_gate_reset(self) -> None:
        """Forget the gate's run of refusals (the reading fits another surface)."""

    def _flow_blocked(self) -> bool:
        """Whether flow is refused (counted as ``flow_gate``) though the sample is valid."""
        return False

    def _flow_jacobian(self, x: np.ndarray, R: tuple, z: float, floored: bool, c: float, g: float):
        """(H (2, n_states), body vx, body vy) of the flow model at state ``x`` (``z`` floored at
        FLOW_MIN_Z_M; ``c`` = dt npix / thetapix, ``g`` = c R22 / z = d(h)/d(v_body))."""
        raise NotImplementedError

    def _flow_update(self, zm: np.ndarray, x: np.ndarray, R: tuple, z: float, floored: bool, c: float, g: float,
                     wx: float, wy: float) -> None:
        """The flow measurement ``zm`` (2, 1) into the filter: the Jacobian (:meth:`_flow_jacobian`), the
        predicted measurement (body velocity x g less the rotation's flow, c times the mean gyro ``wx``,
        ``wy``), :meth:`_measure`. A filter may do all of it in one compiled call (kalman)."""
        H, vbx, vby = self._flow_jacobian(x, R, z, floored, c, g)
        hx = np.array([[g * vbx - c * wy], [g * vby + c * wx]])
        self._measure(zm, H, hx, self._R2)

    def _finalize(self) -> None:
        """After a measurement update: move an error state into the nominal one; nothing by default."""

    def _measure(self, z: np.ndarray, H: np.ndarray, hx: np.ndarray, R: np.ndarray) -> None:
        """One measurement into the filter: the EKF update, :meth:`_finalize`, :meth:`_condition`."""
        ekf_step.update(self._ekf, z, H, hx, R)
        self._finalize()
        self._condition()

    def _stop_at_floor(self, x: np.ndarray) -> None:
        """The position was just clamped to z = 0: remove the velocity into the floor from ``x``."""
        raise NotImplementedError

    def _world_velocity(self, v: Vec3) -> Vec3:
        """The state's velocity (x[3:6]) in the world frame."""
        raise NotImplementedError

    def _body_velocity(self, v: Vec3) -> Vec3:
        """The state's velocity (x[3:6]) in the body frame."""
        raise NotImplementedError

    # ------------------------------------------------------------------ state

    def reset(self, position: Vec3 = (0.0, 0.0, 0.0), yaw: float = 0.0) -> None:
        """Position (m, world) and yaw (rad); zero velocity; level attitude (or roll/pitch from the
        calibration window, if calibrated). Keeps the gyro calibration."""
        self._est = None
        self._yaw0 = float(yaw)
        roll = pitch = 0.0
        if self.calibrated:
            roll, pitch, _ = self.attitude_rpy()
        self._set_attitude(roll, pitch, float(yaw))
        ekf = self._ekf
        x = np.zeros((self.n_states, 1))
        x[0:3, 0] = [float(position[0]), float(position[1]), float(position[2])]
        ekf.x = x
        ekf.P = np.diag(self._initial_variances()).astype(float)
        self._healthy = True
        self._t_predict: float | None = None
        fe = self._fe
        fe[T] = 0.0
        fe[ACC_SUM:ACC_N + 1] = 0.0  # accelerometer sums and their count, since the last prediction
        self._acc_last = (0.0, 0.0, GRAVITY)
        fe[PG_SUM:PG_SUM + 3] = 0.0  # gyro sums for the prediction
        self._gyro_last = (0.0, 0.0, 0.0)
        fe[FG_SUM:FG_N + 1] = 0.0  # gyro sums for the flow update, their count
        fe[RATE_P:RATE_R + 1] = 0.0
        self._height = _NAN
        # the height (world z) of the surface under the drone that the ToF and flow see: the take-off
        # floor (0) until the ToF gate gives up refusing a surface step (on_range), then that surface's
        self._ground = 0.0
        self._t_flow: float | None = None  # time of the last flow update
        # lost-estimate evidence (_judge): when a ToF / flow update was last applied (or the motors last
        # off), why the latest sample was not used, the gate's refusals over the last readings
        self._t_range_ok: float | None = None
        self._t_flow_ok: float | None = None
        self._range_problem = "no reading"
        self._flow_problem = "no sample"
        self._refusals = [False] * TOF_REFUSED_WINDOW
        self._refusal_i = 0
        self._refused_n = 0
        self._lost = ""

    def _set_attitude(self, roll: float, pitch: float, yaw: float) -> None:
        self._set_quat(*quat_from_rpy(roll, pitch, yaw))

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

        Until the first call the state is unknown (an IMU cannot tell rest from steady flight). What a
        filter does with it is in its module (kalman: thrust-only prediction in flight, a zero-velocity
        update on the ground; mahony: nothing)."""
        self._est = None
        self._flying = bool(flag)

    @property
    def flying(self) -> bool | None:
        """The last :meth:`set_flying`, None before the first call."""
        return self._flying

    # ------------------------------------------------------------------ IMU

    def on_imu(self, s: ImuSample) -> None:
        """One IMU sample (gyro rad/s, accelerometer m/s^2, body frame): the calibration's, or bias- and
        scale-corrected into the sums, the rates and the attitude."""
        gx, gy, gz = s.gyro
        ax, ay, az = s.acc
        self._on_imu(float(s.timestamp), float(gx), float(gy), float(gz), float(ax), float(ay), float(az))

    def use_direct_calls(self, direct) -> None:
        """Call the IMU front end through ``direct`` (the simulation's ``kernels.direct``: numba's
        compiled entry, no per-call dispatch): ``on_imu_array``'s ``s`` must then be a C-contiguous
        float64 array of six, as the simulation's own buffer is."""
        self._on_imu_array = direct(_front_on_imu_array, self._fe, 0.0, np.zeros(6))
        # the 100 Hz takers of the sums read only the front end's own array
        self._take_prediction_sums = direct(_take_prediction_sums, self._fe)
        self._take_flow_sums = direct(_take_flow_sums, self._fe)

    def on_imu_array(self, t: float, s: np.ndarray) -> None:
        """:meth:`on_imu` of a sample at ``t`` held in an array (gyro x3, accelerometer x3, float64):
        the simulation's 500 Hz path, which makes no objects."""
        self._est = None
        if self._fast:
            if self._on_imu_array(self._fe, t, s):
                self.dropped["imu"] += 1
            return
        self._on_imu(t, *s.tolist())

    def _on_imu(self, t: float, gx: float, gy: float, gz: float, ax: float, ay: float, az: float) -> None:
        self._est = None
        fe = self._fe
        if self._fast:
            if _front_on_imu(fe, t, gx, gy, gz, ax, ay, az):
                self.dropped["imu"] += 1
            return
        chk = gx + gy + gz + ax + ay + az
        if chk - chk != 0.0:  # NaN or inf somewhere
            self.dropped["imu"] += 1
            return
        fe[T] = t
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
            fe[RATE_P:RATE_R + 1] = (gx, gy, gz)
            if self._cal_n >= self._n_cal:
                self._finish_calibration()
            return
        # a filter whose feedback front_kernel does not know: its feedback between the kernel's two halves
        gx, gy, gz, ax, ay, az = front_kernel.correct_and_sum(fe, t, gx, gy, gz, ax, ay, az)
        front_kernel.integrate(fe, *self._gyro_feedback(gx, gy, gz, ax, ay, az))

    # ------------------------------------------------------------------ prediction

    def predict(self, t: float) -> None:
        """Propagate the EKF to time ``t`` (call at ``cfg.rate_hz``)."""
        self._est = None
        if t - t != 0.0:
            self.dropped["predict"] += 1
            return
        tl = self._t_predict
        dt = self._nominal_dt if tl is None else t - tl
        if tl is not None and dt <= 0.0:
            return
        self._t_predict = t
        n, a0, a1, a2, g0, g1, g2 = self._take_prediction_sums(self._fe)  # cleared there when n > 0
        fresh = n > 0
        if fresh:
            inv = 1.0 / n
            self._acc_last = (a0 * inv, a1 * inv, a2 * inv)
            self._gyro_last = (g0 * inv, g1 * inv, g2 * inv)
        if not self.calibrated:
            return
        if dt > MAX_PREDICT_DT_S:
            dt = MAX_PREDICT_DT_S
        self._propagate(t, dt, fresh)
        self.updates["predict"] += 1
        self._judge(t)

    def _judge(self, t: float) -> None:
        """Whether the estimate is lost, and why (module docstring): after every prediction, when the
        covariance is at its largest."""
        if self._flying is not True:  # on the ground nothing is asked of the sensors (the PMW3901 cannot
            self._t_range_ok = self._t_flow_ok = t  # focus at 1.5 cm); in the air the clocks run from here
            self._lost = ""
            return
        if self._t_range_ok is None:  # flying from the first prediction: the clocks start now
            self._t_range_ok = t
        if self._t_flow_ok is None:
            self._t_flow_ok = t
        lost = ""
        if t - self._t_range_ok > TOF_LOST_S:
            lost = f"height lost: no usable ToF reading for {TOF_LOST_S:g} s ({self._range_problem})"
            self._height = _NAN
        elif t - self._t_flow_ok > FLOW_LOST_S:
            lost = f"flow lost: no usable flow for {FLOW_LOST_S:g} s ({self._flow_problem})"
        elif self._refused_n > TOF_REFUSED_MAX:
            lost = (f"height lost: the ToF gate refused {self._refused_n} of the last {TOF_REFUSED_WINDOW} "
                    "readings")
        else:
            P = self._ekf.P
            z_std = math.sqrt(max(0.0, float(P[2, 2])))
            v_std = math.sqrt(max(0.0, float(max(P[3, 3], P[4, 4]))))
            if not z_std <= HEIGHT_STD_LIMIT_M:
                lost = f"height std {z_std:.2f} m above {HEIGHT_STD_LIMIT_M:g} m"
            elif not v_std <= VELOCITY_STD_LIMIT_MPS:
                lost = f"velocity std {v_std:.2f} m/s above {VELOCITY_STD_LIMIT_MPS:g} m/s"
        self._lost = lost

    def _gate_outcome(self, refused: bool) -> None:
        """Count one ToF reading in or out of the innovation gate, over the last TOF_REFUSED_WINDOW."""
        i = self._refusal_i
        self._refused_n += int(refused) - int(self._refusals[i])
        self._refusals[i] = refused
        self._refusal_i = (i + 1) % TOF_REFUSED_WINDOW

    @property
    def lost_reason(self) -> str:
        """Why the estimate is invalid ("" while it is valid)."""
        if not self.calibrated:
            return "calibrating the gyro (vehicle at rest)"
        if not self._healthy:
            return "state out of bounds"
        return self._lost

    def _condition(self) -> None:
        """Keep the filter sane: floor constraint, symmetric bounded covariance, health flag."""
        ekf = self._ekf
        x = ekf.x
        if x[2, 0] < 0.0:  # the floor is z = 0: no position below it, no velocity into it
            x[2, 0] = 0.0
            self._stop_at_floor(x)
        P = ekf.P
        # a finite sum means every entry is finite (a NaN or inf carries through a sum); only a
        # non-finite one (or an overflow) needs the entry-by-entry check
        chk = float(P.sum()) + float(x.sum())
        if chk - chk != 0.0 and not (np.isfinite(P).all() and np.isfinite(x).all()):
            self._healthy = False
            return
        if self._symmetrize_always:
            P = 0.5 * (P + P.T)
            ekf.P = P
        d = P.diagonal()
        dl = d.tolist()  # finite here, so Python's max and < decide as numpy's do
        if max(dl) > MAX_COVARIANCE or any(v < m for v, m in zip(dl, self._min_cov_list)):
            P = 0.5 * (P + P.T)
            d = P.diagonal().copy()
            s = np.ones(self.n_states)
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
        qx, qy, qz, qw = self._fe[QX:QW + 1].tolist()
        return (2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy))

    # ------------------------------------------------------------------ ToF

    def on_range(self, s: RangeSample) -> None:
        """A ToF sample: h = z / R22 (``mm_tof.c``)."""
        self._est = None
        if not s.valid:
            self.rejected["range"] += 1
            self._range_problem = "out of range"
            return
        r = s.range_m
        std = s.std_m
        if r - r != 0.0 or std - std != 0.0 or r < 0.0:
            self.dropped["range"] += 1
            self._range_problem = "unreadable"
            return
        r20, r21, r22 = self._rot_row2()
        if r22 < MIN_R22:
            self.rejected["range"] += 1
            self._range_problem = "tilted"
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
        g = self._ground
        h = (z - g) * inv
        H = self._range_jacobian(z - g, inv, r20, r21)
        if g != 0.0 and not self._range_fits(r - h, H, rr):
            # off the surface it stepped onto: back over the take-off floor?
            H0 = self._range_jacobian(z, inv, r20, r21)
            if self._range_fits(r - z * inv, H0, rr):
                self._ground = g = 0.0
                h, H = z * inv, H0
                self._range_gate_reset()
        verdict = self._range_gate(r - h, H, rr)
        if verdict == REFUSED:
            self.rejected["range_gate"] += 1
            self._range_problem = "refused by the innovation gate"
            self._gate_outcome(True)
            return
        self._gate_outcome(False)
        self._t_range_ok = s.timestamp
        if verdict == SURFACE_STEP:
            # refused TOF_GATE_MAX_REJECTS times in a row, steadily: the surface under the drone stepped
            # (a box, a gate's bottom bar under a slow drone), the drone did not (the IMU integrated no
            # such jump). The surface moves, not the estimate: believing the reading as a height moved
            # the estimate by the step in one update, and the height loop then climbed the step at
            # 1.7 m/s (docs/sitl.md, "A step of the surface")
            self._ground = z - r * r22
            self.updates["surface_step"] += 1
            return
        self._measure(self._z1, H, np.array([[h]]), self._R1)
        self.updates["range"] += 1

    # ------------------------------------------------------------------ flow

    def on_flow(self, s: FlowSample) -> None:
        """A flow sample: both axes in one update (``mm_flow.c`` model)."""
        self._est = None
        n, f0, f1, wx, wy = self._take_flow_sums(self._fe)  # cleared there when n > 0
        if n > 0:
            inv = 1.0 / n
            wx, wy = f0 * inv, f1 * inv
        if not s.valid:
            self.rejected["flow"] += 1
            q, qmin = s.squal, self.flow_cfg.squal_threshold
            self._flow_problem = f"squal {q} < {qmin}: no texture" if q < qmin else "outlier counts"
            return
        dpx, dpy, dt = s.dpixel_x, s.dpixel_y, s.dt
        chk = dpx + dpy + dt
        if chk - chk != 0.0:
            self.dropped["flow"] += 1
            self._flow_problem = "unreadable"
            return
        if not dt > 0.0:
            self.rejected["flow"] += 1
            self._flow_problem = "no interval"
            return
        R = rowmajor_from_quat(*self._fe[QX:QW + 1].tolist())
        r22 = R[8]
        if r22 < MIN_R22:
            self.rejected["flow"] += 1
            self._flow_problem = "tilted"
            return
        if not self.calibrated:
            return
        if self._flow_blocked():
            self.rejected["flow_gate"] += 1
            self._flow_problem = "refused while the ToF gate refuses"
            return
        ekf = self._ekf
        x = ekf.x
        z = x[2, 0] - self._ground  # the flow is scaled by the distance to the surface it sees
        floored = z < FLOW_MIN_Z_M
        if floored:
            z = FLOW_MIN_Z_M
        c = dt * self._flow_k
        g = c * r22 / z  # d(h)/d(v_body)
        zm = self._z2
        zm[0, 0] = dpx * FLOW_RESOLUTION
        zm[1, 0] = dpy * FLOW_RESOLUTION
        self._flow_update(zm, x, R, z, floored, c, g, wx, wy)
        self._t_flow = s.timestamp
        self.updates["flow"] += 1
        self._t_flow_ok = s.timestamp

    # ------------------------------------------------------------------ output

    def attitude_rpy(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) in rad, the types.py convention (pitch positive nose down); kept current
        with the quaternion (``front_kernel.rpy_into``)."""
        return tuple(self.rpy_view.tolist())

    def quaternion(self) -> tuple[float, float, float, float]:
        """Attitude as (x, y, z, w), body -> world."""
        return self._quat()

    def rates(self) -> Vec3:
        """The latest bias-corrected gyro (p, q, r), rad/s, body frame."""
        return tuple(self.rates_view.tolist())

    @property
    def covariance(self) -> np.ndarray:
        """P, n_states x n_states, in the filter's state order (see its module)."""
        return self._ekf.P.copy()

    def position_variance(self) -> tuple[float, float, float]:
        """The variances of the world position x, y, z (m^2): the first three diagonal entries of P."""
        P = self._ekf.P
        return (float(P[0, 0]), float(P[1, 1]), float(P[2, 2]))

    @property
    def healthy(self) -> bool:
        """Within the state bounds (``kalman_supervisor.c``); :attr:`lost_reason` has the rest."""
        return self._healthy

    def body_velocity(self) -> Vec3:
        """Velocity in the body frame, m/s."""
        x = self._ekf.x[3:6, 0].tolist()
        return self._body_velocity((x[0], x[1], x[2]))

    def estimate(self) -> StateEstimate:
        """The current estimate. One object until the state changes (every mutating method clears it):
        the firmware's loops, the high-level commander and the HAL ask 3-4 times a control step, and an
        estimate costs ~7 us to make (a frozen dataclass, the velocity rotated to the world)."""
        e = self._est
        if e is None:
            e = self._est = self._make_estimate()
        return e

    def _make_estimate(self) -> StateEstimate:
        x = self._ekf.x[0:6, 0].tolist()
        return StateEstimate(
            timestamp=float(self._fe[T]),
            position=(x[0], x[1], x[2]),
            velocity=self._world_velocity((x[3], x[4], x[5])),
            attitude=self.attitude_rpy(),
            height_m=self._height,
            valid=self.calibrated and self._healthy and not self._lost,
            invalid_reason=self.lost_reason,
        )
