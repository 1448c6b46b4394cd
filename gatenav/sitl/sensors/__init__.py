"""Sensor models of the simulated Crazyflie: BMI088 IMU, Flow-deck VL53L1x ToF and PMW3901 flow.

The models are pure: the simulator computes the geometric truth (body rates,
specific force, the range along the ToF beam, body velocity) and the models
add what the real parts add (noise, bias, quantisation, dropouts). None of
them touches PyBullet. Each draws its noise from the ``numpy.random.Generator``
it is given, in blocks, so a run is bit-for-bit repeatable for a seed.
"""

from .flow import FlowModel
from .imu import ImuModel
from .tof import ToFModel, tof_std_m

__all__ = ["FlowModel", "ImuModel", "ToFModel", "tof_std_m"]
