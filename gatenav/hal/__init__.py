"""Hardware abstraction layer: the vehicle as the flight software sees it.

Interfaces (``interfaces``), plain data types (``types``), the backend
registry (``registry``) and in-memory byte pipes (``bytepipe``). Nothing in
here imports a backend.
"""

from .interfaces import ByteStream, Camera, Clock, Commander, FlowDeck, Hal, Imu, Motors, StateEstimator, TruthSource
from .registry import available_backends, build_hal, register_backend
from .types import (
    CameraIntrinsics,
    FlowDeckSample,
    FlowSample,
    Frame,
    HoverSetpoint,
    ImuSample,
    MotorCommand,
    RangeSample,
    Setpoint,
    StateEstimate,
    StopSetpoint,
    TruthState,
    VehicleEvent,
    VelocityWorldSetpoint,
)

__all__ = [name for name in dir() if not name.startswith("_")]
