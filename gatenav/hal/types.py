"""Plain data types that cross the HAL boundary.

Conventions, used everywhere in gatenav:

* World frame: right-handed, z up (the room's floor is z = 0).
* Body frame: FLU (x forward, y left, z up), origin at the centre of mass.
* Attitude: ZYX Euler angles in radians, R = Rz(yaw) Ry(pitch) Rx(roll),
  right-handed about the body axes, so positive pitch is nose *down* and
  positive roll is right side down. (The Crazyflie firmware's legacy
  ``stateEstimate.pitch`` has the opposite sign; backends convert.)
* Quaternions are (x, y, z, w), as PyBullet and the firmware's log use them.
* Time is seconds on the HAL clock, never wall time.
* Motors are numbered as on the Crazyflie: M1 front-right, M2 back-right,
  M3 back-left, M4 front-left; commands are 16-bit PWM ratios (0..65535).

Types are frozen dataclasses of floats and tuples: cheap to build at 500 Hz,
safe to share between modules.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Union

import numpy as np

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class CameraIntrinsics:
    """Pinhole intrinsics of the image the flight software receives."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    name: str = "camera"

    def as_matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, slots=True)
class Pose:
    """A rigid body's pose in the world frame: position (m) and attitude quaternion (x, y, z, w)."""

    position: Vec3
    quaternion: tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class Frame:
    """One greyscale frame: ``image`` is uint8 of shape (height, width).

    ``capture_pose`` is the body's pose when the frame was taken, where the backend knows it (the
    SITL's ground truth, or a motion-capture system); None on a plain camera. Flight code must not
    steer by it: it is for judges, ground-truth labels and drawings."""

    image: np.ndarray
    timestamp: float  # capture time (middle of exposure), HAL clock
    intrinsics: CameraIntrinsics
    seq: int = 0
    capture_pose: Pose | None = None


@dataclass(frozen=True, slots=True)
class ImuSample:
    timestamp: float
    gyro: Vec3  # rad/s, body frame
    acc: Vec3  # m/s^2, specific force in the body frame (reads +g on z when resting)


@dataclass(frozen=True, slots=True)
class RangeSample:
    """A VL53L1x (Flow-deck ToF) reading along the body -z axis."""

    timestamp: float
    range_m: float  # NaN when invalid
    valid: bool
    std_m: float = 0.0  # the noise the sensor driver reports (firmware model)


@dataclass(frozen=True, slots=True)
class FlowSample:
    """A PMW3901 reading: pixel motion accumulated since the previous sample.

    ``dpixel_x``/``dpixel_y`` are raw counts in the firmware's body
    convention (``flowdeck_v1v2.c`` after its axis swap); one count is a
    tenth of a pixel (``FLOW_RESOLUTION`` in ``mm_flow.c``).
    """

    timestamp: float
    dt: float
    dpixel_x: float
    dpixel_y: float
    squal: int  # surface quality, 0..255; low means no texture below
    valid: bool


@dataclass(frozen=True, slots=True)
class FlowDeckSample:
    range: RangeSample | None
    flow: FlowSample | None


@dataclass(frozen=True, slots=True)
class MotorCommand:
    timestamp: float
    pwm: tuple[int, int, int, int]


@dataclass(frozen=True, slots=True)
class HoverSetpoint:
    """The firmware's hover setpoint (generic commander type 10)."""

    vx: float  # m/s, yaw-aligned body frame
    vy: float  # m/s, yaw-aligned body frame
    yaw_rate_dps: float  # deg/s, positive = counter-clockwise seen from above
    z: float  # m, absolute height
    timestamp: float = 0.0


@dataclass(frozen=True, slots=True)
class VelocityWorldSetpoint:
    """The firmware's velocity-world setpoint (generic commander type 1)."""

    vx: float
    vy: float
    vz: float
    yaw_rate_dps: float
    timestamp: float = 0.0


@dataclass(frozen=True, slots=True)
class StopSetpoint:
    """Motors off now (generic commander type 0)."""

    timestamp: float = 0.0


Setpoint = Union[HoverSetpoint, VelocityWorldSetpoint, StopSetpoint]


@dataclass(frozen=True, slots=True)
class StateEstimate:
    timestamp: float
    position: Vec3  # m, world
    velocity: Vec3  # m/s, world
    attitude: Vec3  # roll, pitch, yaw in rad (see module docstring)
    height_m: float  # height above ground along the ToF beam, NaN if unknown
    valid: bool = True
    # why ``valid`` is False, in a few words ("flow lost: ...", "height lost: ..."); "" when valid or
    # when the backend does not say. Not a flight-log column: the mission's land reason carries it
    invalid_reason: str = ""


@dataclass(frozen=True, slots=True)
class TruthState:
    """Where the vehicle really is (SITL physics, or a motion-capture system)."""

    timestamp: float
    position: Vec3
    velocity: Vec3
    attitude: Vec3
    angular_velocity: Vec3  # rad/s, body frame


@dataclass(frozen=True, slots=True)
class BatteryState:
    timestamp: float
    voltage: float  # V, one LiPo cell
    remaining: float  # 0..1 of the usable charge
    low: bool  # the firmware's low-battery flag: time to land


@dataclass(frozen=True, slots=True)
class VehicleEvent:
    """Something the mission must hear about: a crash, a link loss, a watchdog."""

    timestamp: float
    kind: str  # "collision", "crash", "watchdog_level", "watchdog_motors_off", "link_lost", ...
    detail: str = ""
    data: dict = field(default_factory=dict)
