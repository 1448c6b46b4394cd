"""A vehicle for the link servers that is not a simulation: the SimulatedVehicle interface and nothing else.

Its attributes are ``__slots__``, so a server that reached for anything outside the interface (a
simulation field such as ``cascade`` or ``sc``) would raise -- and the servers count what raises.
"""

from __future__ import annotations

from gatenav.hal.types import BatteryState, FlowSample, ImuSample, RangeSample, StateEstimate
from gatenav.sitl.firmware.commander import ControlSetpoint
from gatenav.sitl.firmware.config import HighLevelConfig, SupervisorConfig
from gatenav.sitl.firmware.high_level import HighLevelCommander
from gatenav.sitl.firmware.supervisor import Supervisor
from gatenav.sitl.firmware.firmware_tables import collect
from gatenav.sitl.firmware.log_table import LogTable
from gatenav.sitl.firmware.memory import MemoryTable
from gatenav.sitl.firmware.parameters import ParameterTable
from gatenav.sitl.links.vehicle import SimulatedVehicle, StartPose, VehicleEstimator


def interface_names(proto=SimulatedVehicle) -> set[str]:
    """The public names a Protocol declares (its methods and properties)."""
    return {n for n, v in vars(proto).items() if not n.startswith("_") and (callable(v) or isinstance(v, property))}


class FakeEstimator:
    __slots__ = ("resets",)

    def __init__(self) -> None:
        self.resets: list = []

    def rates(self):
        return (0.1, -0.2, 0.3)

    def reset(self, position=(0.0, 0.0, 0.0), yaw=0.0) -> None:
        self.resets.append((tuple(position), yaw))

    def position_variance(self):
        return (0.001, 0.002, 0.003)


class FakeVehicle:
    """Fixed, recognisable values; records what the server asks of it."""

    __slots__ = ("_t", "_estimator", "submitted", "overrides", "listeners", "_parameters", "_log_table",
                 "_supervisor", "_high_level", "_memories")

    def __init__(self) -> None:
        self._t = 0.0
        self._estimator = FakeEstimator()
        self.submitted: list = []
        self.overrides: list = []
        self.listeners: list = []
        self._high_level = HighLevelCommander(HighLevelConfig())  # the real firmware modules: no physics in them
        self._supervisor = Supervisor(SupervisorConfig(), self._high_level)
        self._memories = MemoryTable([self._high_level.trajectory_memory])
        # the tables a vehicle with no firmware objects has: the entries over this view and the defaults
        self._parameters, self._log_table = collect(self)

    def advance(self, dt: float) -> None:  # the test's clock, not part of the interface
        self._t += dt

    @property
    def t(self) -> float:
        return self._t

    @property
    def estimator(self) -> FakeEstimator:
        return self._estimator

    def estimate(self) -> StateEstimate:
        return StateEstimate(self._t, (1.0, 2.0, 0.75), (0.1, 0.0, 0.0), (0.0, 0.0, 0.5), 0.75, True)

    @property
    def last_imu(self) -> ImuSample:
        return ImuSample(self._t, (0.0, 0.0, 0.1), (0.0, 0.0, 9.81))

    @property
    def last_range(self) -> RangeSample:
        return RangeSample(self._t, 0.75, True)

    @property
    def last_flow(self) -> FlowSample:
        return FlowSample(self._t, 0.01, 3.0, -2.0, 120, True)

    @property
    def tof_max_range_m(self) -> float:
        return 4.0

    @property
    def flow_rad_per_count(self) -> float:
        return 0.001

    def battery(self) -> BatteryState:
        return BatteryState(self._t, 3.9, 0.8, False)

    def setpoint(self) -> ControlSetpoint:
        return ControlSetpoint(vx=0.2, z=0.75)

    def submit(self, sp) -> None:
        self.submitted.append(sp)

    def submit_control(self, sp) -> None:
        self.submitted.append(sp)

    def notify_setpoint_stop(self) -> None:
        self.submitted.append("notify_setpoint_stop")

    @property
    def supervisor(self) -> Supervisor:
        return self._supervisor

    @property
    def high_level(self) -> HighLevelCommander:
        return self._high_level

    @property
    def parameters(self) -> ParameterTable:
        return self._parameters

    @property
    def memories(self) -> MemoryTable:
        return self._memories

    @property
    def log_table(self) -> LogTable:
        return self._log_table

    def set_motor_override(self, pwm) -> None:
        self.overrides.append(pwm)

    @property
    def thrust(self) -> float:
        return 0.0  # on the ground: the estimator may be reset

    @property
    def thrust_base(self) -> float:
        return 36000.0

    @property
    def pwm(self):
        return (1000, 2000, 3000, 4000)

    @property
    def start_pose(self) -> StartPose:
        return StartPose(1.0, 2.0, 0.015, 0.5)

    def on_gap8_bytes(self, callback) -> None:
        self.listeners.append(callback)

    @property
    def last_frame(self):
        return None  # no camera on this vehicle


assert interface_names(FakeVehicle) - {"advance"} == interface_names(), "the fake is the interface"
assert interface_names(FakeEstimator) == interface_names(VehicleEstimator)
