"""The simulation as a link server sees it: :class:`VehicleView`, the ``SimulatedVehicle`` interface
of ``gatenav.sitl.links.vehicle`` over one :class:`~gatenav.sitl.simulator.Simulation`.

The CRTP server, the MAVLink endpoint and the AI-deck's Wi-Fi get only this view, and so do the
firmware's parameter and log tables (``firmware/firmware_tables.py``), which the simulation builds
over it. It imports nothing of the simulation at run time, so the simulation can hand it out.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable

from gatenav.hal.types import BatteryState, Setpoint

from .links.vehicle import StartPose

if TYPE_CHECKING:
    from gatenav.hal.types import FlowSample, Frame, ImuSample, RangeSample, StateEstimate

    from .firmware.commander import ControlSetpoint
    from .firmware.high_level import HighLevelCommander
    from .firmware.memory import MemoryTable
    from .firmware.log_table import LogTable
    from .firmware.parameters import ParameterTable
    from .firmware.supervisor import Supervisor
    from .links.vehicle import VehicleEstimator
    from .simulator import Simulation


class VehicleView:
    """The :class:`~gatenav.sitl.links.vehicle.SimulatedVehicle` over one :class:`Simulation`: all a
    link server sees of it."""

    __slots__ = ("_sim",)

    def __init__(self, sim: Simulation) -> None:
        self._sim = sim

    @property
    def t(self) -> float:
        return self._sim.t

    @property
    def estimator(self) -> VehicleEstimator:
        return self._sim.estimator

    def estimate(self) -> StateEstimate:
        return self._sim.estimator.estimate()

    @property
    def last_imu(self) -> ImuSample | None:
        return self._sim.last_imu

    @property
    def last_range(self) -> RangeSample | None:
        return self._sim.last_range

    @property
    def last_flow(self) -> FlowSample | None:
        return self._sim.last_flow

    @property
    def tof_max_range_m(self) -> float:
        return self._sim.sc.sensors.tof.max_range_m

    @property
    def flow_rad_per_count(self) -> float:
        fc = self._sim.sc.sensors.flow
        return 0.1 * fc.thetapix / fc.npix  # one count is 0.1 px

    def battery(self) -> BatteryState | None:
        b = self._sim.battery
        return b.read() if b is not None else None

    def setpoint(self) -> ControlSetpoint:
        sim = self._sim
        return sim.commander.current(sim.t)

    def submit(self, sp: Setpoint) -> None:
        sim = self._sim
        sim.commander.submit(sp, sim.t)

    def submit_control(self, sp: ControlSetpoint) -> None:
        sim = self._sim
        sim.commander.submit_control(sp, sim.t)

    def notify_setpoint_stop(self) -> None:
        self._sim.notify_setpoint_stop()

    @property
    def supervisor(self) -> Supervisor:
        return self._sim.supervisor

    @property
    def high_level(self) -> HighLevelCommander:
        return self._sim.high_level

    @property
    def parameters(self) -> ParameterTable:
        return self._sim.parameters

    @property
    def memories(self) -> MemoryTable:
        return self._sim.memories

    @property
    def log_table(self) -> LogTable:
        return self._sim.log_table

    def set_motor_override(self, pwm: tuple[int, int, int, int] | None) -> None:
        self._sim.motor_override = pwm

    @property
    def thrust(self) -> float:
        return self._sim.cascade.thrust

    @property
    def thrust_base(self) -> float:
        return self._sim.cascade.thrust_base

    @property
    def pwm(self) -> tuple[int, int, int, int]:
        return self._sim.pwm

    @property
    def start_pose(self) -> StartPose:
        sim = self._sim
        x0, y0 = sim.sc.start.position_m
        return StartPose(x0, y0, sim.vehicle.rest_height(), math.radians(sim.sc.start.yaw_deg))

    def on_gap8_bytes(self, callback: Callable[[bytes], None]) -> None:
        if self._sim.gap8 is not None:
            self._sim.gap8.on_bytes(callback)

    @property
    def last_frame(self) -> Frame | None:
        return self._sim.latest_frame()
