"""The SITL's config sections (``sitl.*``): vehicle, sensors, estimator, firmware, GAP8, UART, servers.

Defaults carry their sources (firmware files, datasheets, the paper).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from gatenav.hal.config_base import Section as _Section
from gatenav.hal.config_base import registered
from gatenav.perception.registry import detector_choices

from .firmware.config import FirmwareConfig, PidGains  # noqa: F401 (sections of this tree)
from .links.config import SitlCrtpConfig, SitlMavlinkConfig  # noqa: F401
from .sensors.config import CameraConfig, FlowConfig, ImuConfig, SensorsConfig, ToFConfig  # noqa: F401


# --------------------------------------------------------------------------- vehicle


class VehicleConfig(_Section):
    """Crazyflie 2.1 + AI-deck + Flow-deck v2 as one rigid body."""

    # cf2x.urdf (gym-pybullet-drones) 27 g + AI-deck 4.4 g + Flow-deck 1.6 g (Bitcraze datasheets)
    bare_mass_kg: float = Field(0.027, gt=0)
    aideck_mass_kg: float = Field(0.0044, ge=0)
    flowdeck_mass_kg: float = Field(0.0016, ge=0)
    # cf2x.urdf inertia of the bare frame; the decks' share is added in sitl.vehicle
    bare_inertia_kgm2: tuple[float, float, float] = (1.4e-5, 1.4e-5, 2.17e-5)
    arm_length_m: float = Field(0.0397, gt=0)  # cf2x.urdf, centre to motor
    kf: float = Field(3.16e-10, gt=0)  # N/rpm^2, cf2x.urdf
    km: float = Field(7.94e-12, gt=0)  # N m/rpm^2, cf2x.urdf
    # rpm = scale * pwm + const (Foerster 2015 system identification, as used by gym-pybullet-drones)
    pwm2rpm_scale: float = 0.2685
    pwm2rpm_const: float = 4070.3
    # first-order motor+prop lag; brushed 7x16 mm motors, ~20 ms (our choice, see docs/sitl.md)
    motor_time_constant_s: float = Field(0.02, gt=0)
    drag: bool = True
    # BaseAviary._drag: F = -C * sum(omega_rad_s) * v_body
    drag_coeff_xy: float = 9.1785e-7
    drag_coeff_z: float = 10.311e-7
    ground_effect: bool = True
    # BaseAviary._groundEffect (Shi et al. 2019)
    ground_effect_coeff: float = 11.36859
    prop_radius_m: float = 0.0231
    ground_effect_h_clip_m: float = 0.038
    # collision box: 92 mm motor-to-motor diagonal, ~30 mm tall with both decks
    collision_box_m: tuple[float, float, float] = (0.092, 0.092, 0.03)


# --------------------------------------------------------------------------- estimator


class EstimatorConfig(_Section):
    # "kalman": attitude errors are EKF states, as the firmware's estimator_kalman.c;
    # "mahony": attitude from the complementary filter (sensfusion6.c), translation from the EKF
    attitude: Literal["kalman", "mahony"] = "kalman"
    # sensfusion6.c (the firmware's Mahony filter): twoKp = 2 * 0.4, twoKi = 2 * 0.001
    mahony_kp: float = 0.4
    mahony_ki: float = 0.001
    rate_hz: float = Field(100.0, gt=0)  # kalman prediction rate (estimator_kalman.c)
    acc_process_std_mps2: float = Field(0.5, ge=0)  # process noise on acceleration
    flow_std_counts: float = Field(2.0, gt=0)  # flowdeck_v1v2.c flowStdFixed
    tof_std_scale: float = Field(1.0, gt=0)
    initial_height_m: float = 0.0
    gyro_calibration_s: float = Field(1.0, ge=0)  # time at rest used to find the gyro bias


# --------------------------------------------------------------------------- firmware


# --------------------------------------------------------------------------- sim


class PhysicsConfig(_Section):
    rate_hz: float = Field(500.0, gt=0)  # lockstep with the firmware's attitude loop


class BatteryConfig(_Section):
    """One 250 mAh LiPo cell, drained in proportion to the rotors' mechanical power (sum of rpm^3)."""

    enabled: bool = True
    # hover time from full to the low-battery flag: the paper's Crazyflie with AI-deck flew ~4 min
    hover_endurance_s: float = Field(240.0, gt=0)
    low_voltage: float = Field(3.3, gt=0)  # sag-free cell voltage where the low flag is raised (~5 % left)


class OracleConfig(_Section):
    """The oracle gate detector: true corners projected through the camera model, made imperfect."""

    noise_px: float = Field(1.0, ge=0)  # std per visible corner; the paper's int8 CNN: 1.45 px RMSE (Table II)
    miss_rate: float = Field(0.0, ge=0, le=1)  # share of frames with no detection at all
    corner_dropout: float = Field(0.0, ge=0, le=1)  # a visible corner reported not visible
    max_range_m: float = Field(8.0, gt=0)  # a gate farther away is not detected
    min_visible_corners: int = Field(1, ge=1, le=4)  # fewer corners in the image: no detection


# the SITL's own detector: ground truth made imperfect (gatenav/sitl/oracle.py), no network
ORACLE_DETECTOR = "oracle"


def gap8_detectors() -> tuple[str, ...]:
    """What ``sitl.gap8.detector`` may name: the oracle, or a network of the detector registry
    (gatenav/perception/registry.py, aliases included)."""
    return (ORACLE_DETECTOR, *detector_choices())


class Gap8Config(_Section):
    """The simulated GAP8: frames in at the camera rate, detections out on the UART."""

    enabled: bool = True  # needs the camera
    # the oracle, or a trained network of the detector registry (docs/models.md) run on each rendered frame
    detector: str = ORACLE_DETECTOR
    precision: Literal["float", "int8"] = "int8"  # networks: int8 as the GAP8 runs them, or float32
    runtime: Literal["torch", "onnxruntime"] = "onnxruntime"  # int8 needs onnxruntime
    weights: str | None = None  # a .pt / .onnx file; None: the shipped weights of the model and precision
    # frame-to-result time of one inference. The paper's CNN kept up with the 30 fps camera (30 Hz
    # closed loop), so an inference is under the 33.3 ms frame period; 30 ms also keeps up when frames
    # land on the 2 ms physics ticks 32 ms apart
    inference_latency_s: float = Field(0.030, ge=0)
    status_rate_hz: float = Field(1.0, ge=0)  # heartbeat; 0: none
    oracle: OracleConfig = OracleConfig()

    @field_validator("detector")
    @classmethod
    def _known_detector(cls, detector: str) -> str:
        return registered(detector, gap8_detectors(), "detector")


class UartConfig(_Section):
    """How the simulated GAP8 and the flight side are joined."""

    # pipe: in memory, lockstep, deterministic. pty: a real tty pair, the flight side reads the slave
    # through pyserial. socket: the GAP8 serves TCP on host:port (0 = any free port), the flight side
    # connects with pyserial's socket:// and so can `gatenav uart sniff`. pty and socket deliver
    # bytes in wall-clock time, so they are not bit-for-bit deterministic.
    transport: Literal["pipe", "pty", "socket"] = "pipe"
    host: str = "127.0.0.1"
    port: int = Field(0, ge=0, le=65535)
    baud: int = Field(576000, gt=0)  # CPX UART (aideck firmware); IDSIA's GAP8 links: 115200


class StartConfig(_Section):
    position_m: tuple[float, float] = (0.0, 0.0)
    yaw_deg: float = 0.0


class SitlConfig(_Section):
    world: str = "two_gates"  # a name in gatenav/sitl/worlds/ or a path to a world YAML
    gui: bool = False
    realtime: bool = False  # pace the simulation to wall-clock time (useful with the GUI)
    physics: PhysicsConfig = PhysicsConfig()
    vehicle: VehicleConfig = VehicleConfig()
    sensors: SensorsConfig = SensorsConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    firmware: FirmwareConfig = FirmwareConfig()
    start: StartConfig = StartConfig()
    gap8: Gap8Config = Gap8Config()
    uart: UartConfig = UartConfig()
    battery: BatteryConfig = BatteryConfig()
    crtp: SitlCrtpConfig = SitlCrtpConfig()  # the CRTP server for cflib
    mavlink: SitlMavlinkConfig = SitlMavlinkConfig()  # the MAVLink endpoint
    # a contact with a wall or gate, or touching the floor faster than this, is a crash
    crash_speed_mps: float = Field(1.0, gt=0)

    @model_validator(mode="after")
    def _networks_need_pixels(self) -> "SitlConfig":
        cam = self.sensors.camera
        if self.gap8.enabled and self.gap8.detector != ORACLE_DETECTOR and cam.enabled and not cam.render:
            raise ValueError(f"gap8.detector {self.gap8.detector!r} looks at pixels: it needs "
                             "sensors.camera.render true (only the oracle runs on blank frames)")
        return self
