"""What a link server may see of the simulated vehicle: the narrow view it serves its protocol from.

A wire-protocol server (CRTP, MAVLink) answers as the vehicle's firmware would: it reads the
onboard estimate and the latest sensor samples, submits setpoints to the commander, drives the
motors in a motor test, resets the estimator and forwards the AI-deck's bytes. That is all it
gets: :class:`SimulatedVehicle` is the whole interface, implemented over the simulation by
``gatenav.sitl.vehicle_view.VehicleView`` and by a fake in the tests. It never sees the physics, the
ground truth or the simulation's internals.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable, NamedTuple, Protocol

from gatenav.hal.types import BatteryState, FlowSample, Frame, ImuSample, RangeSample, Setpoint, StateEstimate, Vec3

if TYPE_CHECKING:
    from gatenav.sitl.firmware.commander import ControlSetpoint
    from gatenav.sitl.firmware.high_level import HighLevelCommander
    from gatenav.sitl.firmware.supervisor import Supervisor
    from gatenav.sitl.firmware.log_table import LogTable
    from gatenav.sitl.firmware.memory import MemoryTable
    from gatenav.sitl.firmware.parameters import ParameterTable


class StartPose(NamedTuple):
    """Where the vehicle was put down: world x, y (m), the resting height z (m), yaw (rad)."""

    x: float
    y: float
    z: float
    yaw: float


class VehicleEstimator(Protocol):
    """The onboard estimator, as far as a link server touches it."""

    def rates(self) -> Vec3:
        """Body rates (rad/s), as the attitude loop sees them."""

    def reset(self, position: Vec3 = (0.0, 0.0, 0.0), yaw: float = 0.0) -> None:
        """Restart the filter at ``position`` and ``yaw`` (the firmware's ``kalman.resetEstimation``)."""

    def position_variance(self) -> Vec3:
        """The filter's x, y, z position variances (m^2): the firmware's ``kalman.varP{X,Y,Z}``."""


class SimulatedVehicle(Protocol):
    """The vehicle a link server serves: time, estimate, sensor samples, commands, motors, AI-deck bytes."""

    @property
    def t(self) -> float:
        """Simulated time (s) since the vehicle started."""

    @property
    def estimator(self) -> VehicleEstimator: ...

    def estimate(self) -> StateEstimate:
        """The onboard estimate (never ground truth)."""

    @property
    def last_imu(self) -> ImuSample | None: ...

    @property
    def last_range(self) -> RangeSample | None: ...

    @property
    def last_flow(self) -> FlowSample | None: ...

    @property
    def tof_max_range_m(self) -> float:
        """The ToF's specified maximum range (DISTANCE_SENSOR's max_distance)."""

    @property
    def flow_rad_per_count(self) -> float:
        """One flow count (0.1 px) as an angle, for OPTICAL_FLOW_RAD."""

    def battery(self) -> BatteryState | None:
        """The cell's state now; None when the battery is not modelled."""

    def setpoint(self) -> ControlSetpoint:
        """The commander's current setpoint, after its watchdog."""

    def submit(self, sp: Setpoint) -> None:
        """Hand a setpoint to the firmware's commander, stamped now (it feeds the watchdog)."""

    def submit_control(self, sp: ControlSetpoint) -> None:
        """Hand a setpoint in the firmware's per-axis form (position, absolute yaw) to the commander, stamped now."""

    def notify_setpoint_stop(self) -> None:
        """The low-level setpoint stream has ended (cflib's ``send_notify_setpoint_stop``): the commander
        relaxes its priority and the high-level commander takes over again."""

    @property
    def supervisor(self) -> Supervisor:
        """The firmware's supervisor: its info bits, arming, crash recovery, emergency stop (CRTP port 9)."""

    @property
    def high_level(self) -> HighLevelCommander:
        """The firmware's high-level commander: takeoff, land, go_to (CRTP port 8)."""

    @property
    def parameters(self) -> ParameterTable:
        """The firmware's parameter table (``group.name``), shared by every link server."""

    @property
    def memories(self) -> MemoryTable:
        """The firmware's memories (``mem.c``): the high-level commander's trajectory memory (CRTP port 4)."""

    @property
    def log_table(self) -> LogTable:
        """The firmware's log variables (``group.name``, C type, a getter in the firmware's units)."""

    def set_motor_override(self, pwm: tuple[int, int, int, int] | None) -> None:
        """Drive the four motors directly (``motorPowerSet``); None gives them back to the controller."""

    @property
    def thrust(self) -> float:
        """The position loop's thrust command (PWM units; 0 with the motors off)."""

    @property
    def thrust_base(self) -> float:
        """The hover thrust the position loop adds its output to (``posCtlPid.thrustBase``)."""

    @property
    def pwm(self) -> tuple[int, int, int, int]:
        """The four PWMs the mixer (or a motor override) sends now."""

    @property
    def start_pose(self) -> StartPose: ...

    def on_gap8_bytes(self, callback: Callable[[bytes], None]) -> None:
        """Call ``callback(data)`` with every chunk the GAP8 writes to its UART (never, without a GAP8)."""

    @property
    def last_frame(self) -> Frame | None:
        """The newest camera frame delivered to the AI-deck (its ``seq`` tells a new one); None without a camera."""
