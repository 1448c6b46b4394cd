"""The SITL's config sections (``sitl.*``): vehicle, sensors, estimator, firmware, GAP8, UART, servers.

Defaults carry their sources (firmware files, datasheets, the paper).
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, field_validator, model_validator

from gatenav.hal.config_base import FieldError, positive, registered
from gatenav.hal.config_base import Section as _Section
from gatenav.hal.geometry import GRAVITY
from gatenav.perception.detector import GateDetector
from gatenav.perception.registry import detector_choices, detector_spec

from .firmware.config import FirmwareConfig, PidGains  # noqa: F401 (sections of this tree)
from .links.config import SitlAideckWifiConfig, SitlCrtpConfig, SitlMavlinkConfig  # noqa: F401
from .schedule import tick_period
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
    pwm2rpm_scale: float = Field(0.2685, gt=0)
    pwm2rpm_const: float = Field(4070.3, ge=0)
    # first-order motor+prop lag; brushed 7x16 mm motors, ~20 ms (our choice, see docs/sitl.md)
    motor_time_constant_s: float = Field(0.02, gt=0)
    drag: bool = True
    # BaseAviary._drag: F = -C * sum(omega_rad_s) * v_body
    drag_coeff_xy: float = Field(9.1785e-7, ge=0)
    drag_coeff_z: float = Field(10.311e-7, ge=0)
    ground_effect: bool = True
    # BaseAviary._groundEffect (Shi et al. 2019)
    ground_effect_coeff: float = Field(11.36859, ge=0)
    prop_radius_m: float = Field(0.0231, gt=0)
    ground_effect_h_clip_m: float = Field(0.038, gt=0)
    # collision box: 92 mm motor-to-motor diagonal, ~30 mm tall with both decks
    collision_box_m: tuple[float, float, float] = (0.092, 0.092, 0.03)

    @field_validator("bare_inertia_kgm2", "collision_box_m")
    @classmethod
    def _positive(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        return positive(v)

    @model_validator(mode="after")
    def _can_hover(self) -> "VehicleConfig":
        # the hover PWM as sitl/vehicle.py computes it: outside the motors' uint16 the drone cannot
        # take off (or hovers with the motors off), and the flight would fail for no visible reason
        mass = self.bare_mass_kg + self.aideck_mass_kg + self.flowdeck_mass_kg
        hover_pwm = (math.sqrt(mass * GRAVITY / 4.0 / self.kf) - self.pwm2rpm_const) / self.pwm2rpm_scale
        if not 0 < hover_pwm < 65535:
            raise ValueError(f"cannot hover: {mass * 1000:.1f} g needs PWM {hover_pwm:.0f}, outside the motors' "
                             "0..65535 (check bare_mass_kg, kf, pwm2rpm_scale, pwm2rpm_const)")
        return self


# --------------------------------------------------------------------------- estimator


class EstimatorConfig(_Section):
    # "kalman": attitude errors are EKF states, as the firmware's estimator_kalman.c;
    # "mahony": attitude from the complementary filter (sensfusion6.c), translation from the EKF
    attitude: Literal["kalman", "mahony"] = "kalman"
    # sensfusion6.c (the firmware's Mahony filter): twoKp = 2 * 0.4, twoKi = 2 * 0.001
    mahony_kp: float = Field(0.4, ge=0)
    mahony_ki: float = Field(0.001, ge=0)
    rate_hz: float = Field(100.0, gt=0)  # kalman prediction rate (estimator_kalman.c)
    acc_process_std_mps2: float = Field(0.5, ge=0)  # process noise on acceleration
    flow_std_counts: float = Field(2.0, gt=0)  # flowdeck_v1v2.c flowStdFixed
    tof_std_scale: float = Field(1.0, gt=0)
    initial_height_m: float = Field(0.0, ge=0)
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
    # sag-free cell voltage where the low flag is raised (~5 % left); within sitl/battery.py's LiPo
    # curve, 3.0 V empty to 4.2 V full (beyond it the flag is up from the start, or never)
    low_voltage: float = Field(3.3, ge=3.0, lt=4.2)


class OracleConfig(_Section):
    """The oracle gate detector: true corners projected through the camera model, made imperfect."""

    noise_px: float = Field(1.0, ge=0)  # std per visible corner; the paper's int8 CNN: 1.45 px RMSE (Table II)
    miss_rate: float = Field(0.0, ge=0, le=1)  # share of frames with no detection at all
    corner_dropout: float = Field(0.0, ge=0, le=1)  # a visible corner reported not visible
    max_range_m: float = Field(8.0, gt=0, allow_inf_nan=True)  # a gate farther away is not detected (.inf: none)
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
    # int8 sums exact, as the GAP8's int32 accumulators give them; false: onnxruntime's default x86 kernels,
    # whose int16 pair sums saturate on CPUs without VNNI, so a flight then depends on the CPU (the int8
    # flights measured before 2026-12-25). perception/runtime.py, session_options
    int8_exact: bool = True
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

    @model_validator(mode="after")
    def _int8_runs_in_onnxruntime(self) -> "Gap8Config":
        # a network that ships int8 runs it in onnxruntime only (perception/registry.build_detector);
        # an .onnx file picks onnxruntime itself, and a float-only network runs in torch anyway
        if (self.detector != ORACLE_DETECTOR and self.precision == "int8" and self.runtime == "torch"
                and not str(self.weights or "").endswith(".onnx") and "int8" in detector_spec(self.detector).precisions):
            raise FieldError("runtime", "torch runs float weights only; precision int8 needs runtime onnxruntime "
                             "(or set precision float)")
        return self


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


# --------------------------------------------------------------------------- fault injection

# the parameters each kind takes beyond at_s / for_s (the others must be left out)
FAULT_PARAMS = {"uart_delay": ("delay_s",), "tof_cap": ("max_range_m",), "link_stop": ("link",)}


class FaultSpec(_Section):
    """One timed fault (``gatenav/sitl/faults.py``): active from ``at_s`` for ``for_s`` (None: to the end).

    uart_drop: the AI-deck UART delivers nothing; uart_delay: bytes arrive ``delay_s`` late; gap8_kill:
    the GAP8 hangs (no detections, no status); flow_blind: the flow sensor reports squal 0 and no
    motion (a textureless floor); tof_cap: ranges beyond ``max_range_m`` come back out of range (a
    VL53L1x in short mode or bright light); link_stop: the CRTP server, MAVLink endpoint and/or AI-deck Wi-Fi
    (``link``) neither answer nor listen. ``after: takeoff`` counts ``at_s`` from the first tick the
    vehicle is ``TAKEOFF_RISE_M`` above where it started, not from the simulation's start: a client in
    another process (cflib, pymavlink, a ground station) connects and takes off after a delay of its own,
    so "mid-flight" is only sure on that clock. ``after: connect`` counts from the first thing a link
    server heard from a client (the fault's own link for link_stop, else any link)."""

    at_s: float = Field(ge=0, allow_inf_nan=False)  # simulated time it starts (counted from ``after``)
    after: Literal["start", "takeoff", "connect"] = "start"
    kind: Literal["uart_drop", "uart_delay", "gap8_kill", "flow_blind", "tof_cap", "link_stop"]
    for_s: float | None = Field(None, gt=0, allow_inf_nan=False)
    delay_s: float | None = Field(None, gt=0, allow_inf_nan=False)  # uart_delay
    max_range_m: float | None = Field(None, gt=0, allow_inf_nan=False)  # tof_cap
    link: Literal["crtp", "mavlink", "aideck_wifi", "all"] = "all"  # link_stop

    @model_validator(mode="after")
    def _params_of_the_kind(self) -> "FaultSpec":
        takes = FAULT_PARAMS.get(self.kind, ())
        for name in ("delay_s", "max_range_m", "link"):
            if name in takes and name != "link" and getattr(self, name) is None:
                raise ValueError(f"{self.kind} needs {name}")
            if name not in takes and name in self.model_fields_set:
                raise ValueError(f"{self.kind} takes no {name}"
                                 + (f" (it takes {', '.join(takes)})" if takes else ""))
        return self


class FaultsConfig(_Section):
    """Faults injected in flight, each at a simulated time (docs/sitl.md, "Fault injection"). Empty by
    default: a flight without faults is the same bit for bit."""

    inject: tuple[FaultSpec, ...] = ()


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
    aideck_wifi: SitlAideckWifiConfig = SitlAideckWifiConfig()  # the AI-deck's CPX over TCP (Wi-Fi)
    # a contact with a wall or gate, or touching the floor faster than this, is a crash
    crash_speed_mps: float = Field(1.0, gt=0)
    faults: FaultsConfig = FaultsConfig()  # fault injection (gatenav/sitl/faults.py); declared last, it sees the rest

    @field_validator("faults")
    @classmethod
    def _faults_have_something_to_act_on(cls, faults: FaultsConfig, info) -> FaultsConfig:
        # a fault with nothing to act on would pass for one the flight survived: refuse it instead
        d = info.data
        if any(k not in d for k in ("gap8", "sensors", "crtp", "mavlink", "aideck_wifi")):
            return faults  # an earlier field failed; its own error is reported
        gap8 = d["gap8"].enabled and d["sensors"].camera.enabled
        links = {k: d[k].enabled for k in ("crtp", "mavlink", "aideck_wifi")}
        for i, f in enumerate(faults.inject):
            if f.kind in ("uart_drop", "uart_delay", "gap8_kill") and not gap8:
                raise ValueError(f"inject[{i}] ({f.kind}) needs the GAP8: sitl.gap8.enabled and "
                                 "sitl.sensors.camera.enabled")
            wanted = list(links) if f.link == "all" else [f.link]
            if f.kind == "link_stop" and not any(links[k] for k in wanted):
                raise ValueError(f"inject[{i}] (link_stop) needs {' or '.join(f'sitl.{k}.enabled' for k in wanted)}")
            if f.after == "connect" and not any(links.values()):
                raise ValueError(f"inject[{i}] (after: connect) needs a link a client connects to: "
                                 "sitl.crtp.enabled, sitl.mavlink.enabled or sitl.aideck_wifi.enabled")
        return faults

    @model_validator(mode="after")
    def _networks_need_pixels(self) -> "SitlConfig":
        cam = self.sensors.camera
        if self.gap8.enabled and self.gap8.detector != ORACLE_DETECTOR and cam.enabled and not cam.render:
            raise FieldError("gap8.detector", f"{self.gap8.detector!r} looks at pixels: it needs "
                             "sitl.sensors.camera.render true (only the oracle runs on blank frames)")
        if self.gap8.enabled and self.gap8.detector != ORACLE_DETECTOR and cam.enabled:
            # every network of the registry takes a 160 x 160 frame (perception/models, the GAP8's input)
            size = tuple(cam.crop_size if cam.output == "crop" else cam.sensor_size)
            if size != tuple(GateDetector.image_size):
                raise FieldError("sensors.camera.output" if cam.output == "full" else "sensors.camera.crop_size",
                                 f"gap8.detector {self.gap8.detector!r} takes {GateDetector.image_size[0]}x"
                                 f"{GateDetector.image_size[1]} frames, the camera gives {size[0]}x{size[1]}")
        if self.gap8.weights is not None and self.gap8.detector == ORACLE_DETECTOR:
            raise FieldError("gap8.weights", f"{self.gap8.weights!r} is set but gap8.detector is the oracle, "
                             "which runs no network (name the network in sitl.gap8.detector)")
        return self

    @model_validator(mode="after")
    def _rates_divide_the_physics_rate(self) -> "SitlConfig":
        # these devices run every n physics ticks (sitl/schedule.py); the ToF and the camera keep
        # their own clocks, so any rate of theirs is fine
        hz = self.physics.rate_hz
        for field, rate in (("sensors.imu.rate_hz", self.sensors.imu.rate_hz),
                            ("estimator.rate_hz", self.estimator.rate_hz),
                            ("sensors.flow.rate_hz", self.sensors.flow.rate_hz),
                            ("firmware.attitude_rate_hz", self.firmware.attitude_rate_hz),
                            ("firmware.position_rate_hz", self.firmware.position_rate_hz)):
            try:
                tick_period(rate, hz, field)
            except ValueError:
                raise FieldError(field, f"{rate:g} Hz must divide sitl.physics.rate_hz ({hz:g} Hz)") from None
        return self
