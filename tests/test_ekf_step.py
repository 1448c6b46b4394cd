"""The hand-written EKF steps against filterpy's: the same bits on random filters (the flights depend on it)."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

from gatenav.sitl.estimator import ekf_step


def _filter(rng: np.random.Generator, n: int) -> ExtendedKalmanFilter:
    ekf = ExtendedKalmanFilter(dim_x=n, dim_z=2)
    A = rng.normal(size=(n, n))
    ekf.P = A @ A.T * rng.uniform(1e-4, 1.0) + np.eye(n) * 1e-6  # symmetric positive definite
    ekf.x = rng.normal(size=(n, 1))
    ekf.F = np.eye(n) + rng.normal(scale=0.05, size=(n, n))
    ekf.Q = np.diag(rng.uniform(1e-8, 1e-3, n))
    return ekf


def _twins(seed: int, n: int) -> tuple[ExtendedKalmanFilter, ExtendedKalmanFilter]:
    return _filter(np.random.default_rng(seed), n), _filter(np.random.default_rng(seed), n)


@pytest.mark.parametrize("n, m", [(9, 1), (9, 2), (9, 3), (6, 1), (6, 2)])
def test_update_is_filterpys_bit_for_bit(n, m):
    for seed in range(200):
        ref, ours = _twins(seed, n)
        rng = np.random.default_rng(1000 + seed)
        H = rng.normal(size=(m, n))
        H[:, rng.random(n) < 0.5] = 0.0  # sparse, as the ToF and flow Jacobians are
        hx = rng.normal(size=(m, 1))
        z = hx + rng.normal(scale=0.1, size=(m, 1))
        R = np.diag(rng.uniform(1e-6, 1e-1, m))
        ref.update(z, lambda _x: H, lambda _x: hx, R=R)
        ekf_step.update(ours, z, H, hx, R)
        assert ours.x.tobytes() == ref.x.tobytes()
        assert ours.P.tobytes() == ref.P.tobytes()
        assert ours.K.tobytes() == ref.K.tobytes()


def test_predict_is_filterpys_bit_for_bit():
    for seed in range(200):
        ref, ours = _twins(seed, 9)
        ref.predict_x = lambda u=0: None  # the error-state filter propagates x itself
        ref.predict()
        ekf_step.predict_covariance(ours)
        assert ours.P.tobytes() == ref.P.tobytes()
        assert ours.x.tobytes() == ref.x.tobytes()


def test_a_singular_or_nan_innovation_still_raises():
    ekf = _filter(np.random.default_rng(0), 9)
    H = np.zeros((1, 9))
    with pytest.raises(np.linalg.LinAlgError):  # S = 0: nothing to invert, as in filterpy
        ekf_step.update(ekf, np.ones((1, 1)), H, np.zeros((1, 1)), np.zeros((1, 1)))
    with pytest.raises(np.linalg.LinAlgError):  # a singular 2x2 raises as filterpy's inv did
        ekf_step.update(ekf, np.ones((2, 1)), np.zeros((2, 9)), np.zeros((2, 1)), np.zeros((2, 2)))
    with pytest.raises(ValueError):  # scipy's finiteness check
        ekf_step.update(ekf, np.ones((1, 1)), H, np.zeros((1, 1)), np.full((1, 1), np.nan))
