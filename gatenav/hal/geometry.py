"""Frames and rotations, once for everyone (conventions: ``gatenav.hal.types``).

Rotation matrices come in two shapes: numpy (3, 3) arrays where numpy is already in use, and
row-major 9-tuples (PyBullet's ``getMatrixFromQuaternion`` layout) for the 500 Hz loops, where a
tuple and three unrolled dot products are several times cheaper than a numpy call. ``to_body``
and ``to_world`` are those unrolled products; the simulator's bit-for-bit determinism depends on
their operation order staying as it is.
"""

from __future__ import annotations

import math

import numpy as np

# m/s^2; the Crazyflie firmware's GRAVITY_MAGNITUDE (physicalConstants.h) is 9.81 as well
GRAVITY = 9.81

Vec3 = tuple[float, float, float]


def to_body(R: tuple, v) -> Vec3:
    """R^T v: a world-frame vector in the body frame (R row-major, body -> world)."""
    return (
        R[0] * v[0] + R[3] * v[1] + R[6] * v[2],
        R[1] * v[0] + R[4] * v[1] + R[7] * v[2],
        R[2] * v[0] + R[5] * v[1] + R[8] * v[2],
    )


def to_world(R: tuple, v) -> Vec3:
    """R v: a body-frame vector in the world frame (R row-major, body -> world)."""
    return (
        R[0] * v[0] + R[1] * v[1] + R[2] * v[2],
        R[3] * v[0] + R[4] * v[1] + R[5] * v[2],
        R[6] * v[0] + R[7] * v[1] + R[8] * v[2],
    )


def rowmajor_from_quat(qx: float, qy: float, qz: float, qw: float) -> tuple[float, ...]:
    """R (body -> world) of a unit quaternion (x, y, z, w), row major."""
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    return (
        1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy),
        2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx),
        2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy),
    )  # fmt: skip


def quat_to_matrix(q_xyzw) -> np.ndarray:
    """(3, 3) R (body -> world) of a quaternion (x, y, z, w); tolerates a non-unit norm."""
    x, y, z, w = q_xyzw
    x, y, z, w = float(x), float(y), float(z), float(w)
    n = x * x + y * y + z * z + w * w
    s = 2.0 / n if n > 0 else 0.0
    # one flat tuple reshaped: the same nine floats as nested lists, ~2 us sooner (every frame asks)
    return np.array(
        (1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w),
         s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w),
         s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y))
    ).reshape(3, 3)


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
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


def rpy_from_rowmajor(R: tuple) -> Vec3:
    """ZYX Euler angles (roll, pitch, yaw) of a row-major rotation matrix."""
    pitch = math.asin(max(-1.0, min(1.0, -R[6])))
    roll = math.atan2(R[7], R[8])
    yaw = math.atan2(R[3], R[0])
    return (roll, pitch, yaw)


def skew(v) -> np.ndarray:
    """[v]x, so that [v]x w = v x w."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rot_y(angle_rad: float) -> np.ndarray:
    """(3, 3) rotation about +y by ``angle_rad``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
