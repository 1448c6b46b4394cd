"""Hardware abstraction layer: the vehicle as the flight software sees it.

The contracts every layer above builds on: interfaces (``interfaces``), plain data
types (``types``), the geometry and camera model (``geometry``, ``camera_model``), the config
schema's base (``config_base``) and the AI-deck link (``aideck``). The backends that implement
the interfaces live in ``backends`` (the SITL adapter, cflib, pymavlink) and nothing outside
that folder imports them; ``backends.registry`` picks one by name.
"""

from .interfaces import ByteStream, Camera, Clock, Commander, FlowDeck, Hal, Imu, Motors, StateEstimator, TruthSource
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
