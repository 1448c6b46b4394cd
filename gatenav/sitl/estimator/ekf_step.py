"""filterpy's EKF predict and update, the same operations in the same order, without its generic work.

``ExtendedKalmanFilter.update`` checks and converts its arguments, deep-copies the measurement and
copies the posterior on every call, and calls ``scipy.linalg.inv`` (whose argument validation costs
more than inverting a 1x1 or 2x2); ``predict`` copies the prior. That generic work was over a
third of a ToF or flow update's time (40 and 100 of them a simulated second). These functions do
only the arithmetic, with the same numpy calls on the same operands, so the results are the same
bits (a test compares them with filterpy on random inputs). The filter object of the filters that use
these (the mahony one) stays filterpy's, as the holder of ``x``, ``P``, ``F``, ``Q`` and ``_I``; the attributes nobody reads (``z``, ``x_post``,
``P_post``, ``x_prior``, ``P_prior``, the likelihoods) are no longer kept current.
"""

from __future__ import annotations

import numpy as np
from numpy import dot


def _inv(S: np.ndarray) -> np.ndarray:
    """``scipy.linalg.inv(S)``, the same bits: a finite non-zero 1x1 is one IEEE division (what LAPACK
    does). Anything else goes through ``scipy.linalg.inv``, which raises or warns as filterpy's did.
    (Calling scipy's private kernel for the 2x2 flow innovation saved another ~1 % of the loop; not
    worth depending on a private name.)"""
    if S.shape == (1, 1):
        s = float(S[0, 0])
        if s - s == 0.0 and s != 0.0:  # finite and non-zero
            return np.array([[1.0 / s]])
    import scipy.linalg  # here, not at the top: ~0.3 s of a start-up that may never come here

    return scipy.linalg.inv(S)


def update(ekf, z: np.ndarray, H: np.ndarray, hx: np.ndarray, R: np.ndarray) -> None:
    """``ekf.update(z, lambda x: H, lambda x: hx, R=R)`` for array ``z`` and ``R``."""
    P = ekf.P
    PHT = dot(P, H.T)
    S = dot(H, PHT) + R
    SI = _inv(S)
    K = PHT.dot(SI)
    y = np.subtract(z, hx)
    ekf.x = ekf.x + dot(K, y)
    # (I-KH)P(I-KH)' + KRK', filterpy's Joseph form
    I_KH = ekf._I - dot(K, H)
    ekf.P = dot(I_KH, P).dot(I_KH.T) + dot(K, R).dot(K.T)
    ekf.S, ekf.SI, ekf.K, ekf.y = S, SI, K, y


def predict_covariance(ekf) -> None:
    """``ekf.predict()`` of a filter whose state the caller propagated (``predict_x`` does nothing)."""
    ekf.P = dot(ekf.F, ekf.P).dot(ekf.F.T) + ekf.Q
