"""What the simulated STM32 estimates: attitude, position and velocity.

Control in the SITL uses only this package's output, never the physics truth.
``OnboardEstimator(cfg, flow_cfg, imu_rate_hz)`` builds the filter that ``EstimatorConfig.attitude``
names; each filter is one module:

* ``"kalman"`` (default, :mod:`.kalman`): the firmware's ``estimator_kalman.c`` / ``kalman_core.c``
  error-state EKF over position (world), body velocity and a small attitude error, the quaternion
  beside it; thrust-only prediction in flight, a zero-velocity update on the ground, a ToF
  innovation gate, a weak velocity prior when flow is missing.
* ``"mahony"`` (:mod:`.mahony`): the firmware's complementary filter (``sensfusion6.c``) for the
  attitude and a 6-state world-frame EKF for translation.

What both do the same way lives in :mod:`.base` (:class:`OnboardEstimator`): gyro calibration at
rest, the quaternion integration at the IMU rate, the prediction schedule, the ToF (``mm_tof.c``)
and flow (``mm_flow.c``) measurement models, the covariance bounds, the outputs, and the judgement
of when the estimate is lost (no usable ToF or flow for a while in flight, erratic ToF, the height or
velocity std over a limit: ``StateEstimate.valid`` False with its ``invalid_reason``). A third filter
is a subclass of :class:`OnboardEstimator` in its own module, registered below with
:func:`register_filter`, and a new value of ``EstimatorConfig.attitude``.
"""

from __future__ import annotations

from gatenav.hal.geometry import GRAVITY

from .base import MAX_COVARIANCE, OnboardEstimator, available_filters, register_filter
from .kalman import KalmanEstimator
from .mahony import MahonyEstimator

register_filter(KalmanEstimator)
register_filter(MahonyEstimator)

__all__ = [
    "GRAVITY",
    "MAX_COVARIANCE",
    "KalmanEstimator",
    "MahonyEstimator",
    "OnboardEstimator",
    "available_filters",
    "register_filter",
]
