"""Configuration: one YAML file picks the backend and every parameter.

All defaults live here, in one place, each with its source. Loading
validates everything; a bad file fails with one line that names the field
and says what is allowed, e.g.::

    config error in my.yaml: sitl.physics.rate_hz: Input should be a valid number (got 'fast')
    config error in my.yaml: sitl.sensorz: unknown key (allowed: camera, estimator, ...)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = REPO_ROOT / "configs" / "sitl.yaml"


class ConfigError(ValueError):
    """A configuration file that cannot be used; the message is one line."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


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


# --------------------------------------------------------------------------- sensors


class ImuConfig(_Section):
    rate_hz: float = Field(500.0, gt=0)  # the firmware's attitude loop consumes the BMI088 at 500 Hz
    # BMI088 datasheet: gyro 0.014 dps/sqrt(Hz), accel 175 ug/sqrt(Hz), ~250 Hz bandwidth
    gyro_noise_std_dps: float = Field(0.2, ge=0)
    acc_noise_std_mps2: float = Field(0.03, ge=0)
    # turn-on bias; the simulated firmware removes the gyro's at start-up as sensors_bmi088 does
    gyro_bias_std_dps: float = Field(0.5, ge=0)
    acc_bias_std_mps2: float = Field(0.03, ge=0)
    gyro_bias_walk_dps_sqrt_s: float = Field(0.002, ge=0)


class ToFConfig(_Section):
    rate_hz: float = Field(40.0, gt=0)  # zranger2.c
    max_range_m: float = Field(4.0, gt=0)  # zranger2.c: readings past 4 m are flagged out of range
    # zranger2.c: std = a * (1 + exp(k (d - d0))), k = ln(0.2/0.0025)/1.5
    noise_a_m: float = Field(0.0025, ge=0)
    noise_d0_m: float = 2.5
    noise_scale: float = Field(1.0, ge=0)  # multiplies the firmware's std for the simulated noise


class FlowConfig(_Section):
    rate_hz: float = Field(100.0, gt=0)  # flowdeck_v1v2.c task period 10 ms
    npix: float = 35.0  # mm_flow.c
    thetapix: float = 0.71674  # mm_flow.c, 42 deg aperture
    # raw counts: one count is 0.1 px (FLOW_RESOLUTION). The accumulator keeps sub-count motion,
    # so quantisation does not drift; on top, white noise (our choice, gives a few cm/min drift).
    count_noise_std: float = Field(0.25, ge=0)
    outlier_limit_counts: float = 100.0  # flowdeck_v1v2.c drops |counts| >= 100
    min_height_m: float = 0.1  # mm_flow.c floors z at 0.1 m
    squal_textured: int = 60
    squal_threshold: int = 10


class CameraConfig(_Section):
    """Himax HM01B0 on the AI-deck: 324x244 greyscale, forward looking."""

    enabled: bool = True
    rate_hz: float = Field(30.0, gt=0)  # CPX streaming rate, and the paper's closed loop
    sensor_size: tuple[int, int] = (324, 244)
    # f = 0.6 mm lens over 3.6 um pixels (HM01B0 datasheet, paper's Webots model): 166.7 px, ~88 deg HFOV
    focal_px: float = Field(166.7, gt=0)
    # what is rendered: the network's 160x160 centre crop, or the full sensor
    output: Literal["crop", "full"] = "crop"
    crop_size: tuple[int, int] = (160, 160)
    # AI-deck camera ~2.5 cm ahead of the centre, ~1.5 cm above (Bitcraze mechanical drawing, rounded)
    mount_position_m: tuple[float, float, float] = (0.025, 0.0, 0.015)
    mount_pitch_up_deg: float = 0.0
    noise_std_dn: float = Field(3.0, ge=0)  # read noise in digital numbers (0..255)
    vignetting: float = Field(0.35, ge=0, le=1)  # brightness loss at the corners of the full sensor
    motion_blur: bool = False
    exposure_s: float = Field(0.01, gt=0)
    shadows: bool = False
    # frames reach the flight side this long after capture (HM01B0 readout + CPX transfer; our estimate)
    latency_s: float = Field(0.02, ge=0)
    # extra processes that draw bands of each frame beside this one (0: the whole frame here); see
    # gatenav/sitl/camera_pipeline.py. On 2 cores, 1 is fastest (benchmarks/bench_sitl.py)
    render_workers: int = Field(1, ge=0, le=8)
    # false: frames keep their timing and capture pose but carry a blank image (no rendering) -- for
    # runs whose detector does not look at pixels (the oracle), ~5x faster
    render: bool = True


class SensorsConfig(_Section):
    imu: ImuConfig = ImuConfig()
    tof: ToFConfig = ToFConfig()
    flow: FlowConfig = FlowConfig()
    camera: CameraConfig = CameraConfig()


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


class PidGains(_Section):
    kp: float
    ki: float
    kd: float = 0.0
    i_limit: float = 5000.0  # pid.h DEFAULT_PID_INTEGRATION_LIMIT


class FirmwareConfig(_Section):
    """The Crazyflie's PID cascade (controller_pid.c); gains from platform_defaults_cf2.h."""

    attitude_rate_hz: float = 500.0
    position_rate_hz: float = 100.0
    roll_rate: PidGains = PidGains(kp=250.0, ki=500.0, kd=2.5, i_limit=33.3)
    pitch_rate: PidGains = PidGains(kp=250.0, ki=500.0, kd=2.5, i_limit=33.3)
    yaw_rate: PidGains = PidGains(kp=120.0, ki=16.7, kd=0.0, i_limit=166.7)
    roll: PidGains = PidGains(kp=6.0, ki=3.0, kd=0.0, i_limit=20.0)
    pitch: PidGains = PidGains(kp=6.0, ki=3.0, kd=0.0, i_limit=20.0)
    yaw: PidGains = PidGains(kp=6.0, ki=1.0, kd=0.35, i_limit=360.0)
    vel_xy: PidGains = PidGains(kp=25.0, ki=1.0, kd=0.0)
    vel_z: PidGains = PidGains(kp=25.0, ki=15.0, kd=0.0)
    pos_xy: PidGains = PidGains(kp=2.0, ki=0.0, kd=0.0)
    pos_z: PidGains = PidGains(kp=2.0, ki=0.5, kd=0.0)
    roll_pitch_limit_deg: float = 20.0  # PID_VEL_ROLL_MAX / PID_VEL_PITCH_MAX
    rp_limit_overhead: float = 1.10
    vel_max_mps: float = 1.0  # PID_POS_VEL_{X,Y,Z}_MAX
    vel_max_overhead: float = 1.10
    thrust_scale: float = 1000.0  # position_controller_pid.c
    # posCtlPid.thrustBase: 36000 is tuned for a bare 27 g Crazyflie; None = hover PWM of this vehicle,
    # as AI-deck users set it
    thrust_base: float | None = None
    thrust_min: float = 20000.0  # PID_VEL_THRUST_MIN
    watchdog_level_s: float = 0.5  # supervisor.c / commander.c COMMANDER_WDT_TIMEOUT_STABILIZE
    watchdog_shutdown_s: float = 2.0  # COMMANDER_WDT_TIMEOUT_SHUTDOWN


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


class Gap8Config(_Section):
    """The simulated GAP8: frames in at the camera rate, detections out on the UART."""

    enabled: bool = True  # needs the camera
    # oracle: ground truth made imperfect (gatenav/sitl/oracle.py); cnn (= frontnet), fcnn, crupi, dummy: the
    # trained networks of gatenav/perception (docs/models.md), run on each rendered frame
    detector: Literal["oracle", "cnn", "frontnet", "fcnn", "crupi", "dummy"] = "oracle"
    precision: Literal["float", "int8"] = "int8"  # networks: int8 as the GAP8 runs them, or float32
    runtime: Literal["torch", "onnxruntime"] = "onnxruntime"  # int8 needs onnxruntime
    weights: str | None = None  # a .pt / .onnx file; None: the shipped weights of the model and precision
    # frame-to-result time of one inference. The paper's CNN kept up with the 30 fps camera (30 Hz
    # closed loop), so an inference is under the 33.3 ms frame period; 30 ms also keeps up when frames
    # land on the 2 ms physics ticks 32 ms apart
    inference_latency_s: float = Field(0.030, ge=0)
    status_rate_hz: float = Field(1.0, ge=0)  # heartbeat; 0: none
    oracle: OracleConfig = OracleConfig()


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


# --------------------------------------------------------------------------- link backends (issue 7)
# The SITL's CRTP server and MAVLink endpoint (sitl.crtp, sitl.mavlink), and the hardware backends that
# talk to a real vehicle -- or to those servers -- through cflib and pymavlink (crazyflie, mavlink).
# See docs/backends.md.


class SitlCrtpConfig(_Section):
    """The simulated Crazyflie answering CRTP over UDP, one packet per datagram (cflib's udp:// driver)."""

    enabled: bool = False
    host: str = "127.0.0.1"  # loopback unless told otherwise
    port: int = Field(19850, ge=0, le=65535)  # 19850: the CrazySim / cflib scan convention; 0 = any free port
    protocol_version: int = Field(10, ge=0, le=255)  # >= 9: cflib sends hover type 10, velocity-world type 8
    # fault injection: from this much simulated time on, the vehicle neither answers nor listens
    silence_after_s: float | None = Field(None, ge=0)


class SitlMavlinkConfig(_Section):
    """The simulated vehicle speaking MAVLink 2 over UDP (a ground station or the mavlink backend connects)."""

    enabled: bool = False
    host: str = "127.0.0.1"
    port: int = Field(14560, ge=0, le=65535)  # the vehicle listens here: clients use udpout:HOST:PORT
    # extra places that always get telemetry, "host:port" (QGroundControl listens on 127.0.0.1:14550)
    outputs: tuple[str, ...] = ()
    system_id: int = Field(1, ge=1, le=255)
    component_id: int = Field(1, ge=0, le=255)  # MAV_COMP_ID_AUTOPILOT1
    telemetry_rate_hz: float = Field(50.0, gt=0)  # ATTITUDE, LOCAL_POSITION_NED, DISTANCE_SENSOR, OPTICAL_FLOW_RAD
    slow_rate_hz: float = Field(2.0, gt=0)  # SYS_STATUS, BATTERY_STATUS
    signing_key_file: str | None = None  # 32-byte key (raw, or 64 hex digits); set: unsigned messages are refused
    tlog: str | None = None  # write every message sent and received to this .tlog (MAVProxy/QGC replay it)
    # no setpoint and no heartbeat from any client for this long while flying: the vehicle lands itself
    offboard_timeout_s: float = Field(1.0, gt=0)
    land_speed_mps: float = Field(0.3, gt=0)
    takeoff_speed_mps: float = Field(0.5, gt=0)
    silence_after_s: float | None = Field(None, ge=0)  # fault injection, as sitl.crtp.silence_after_s


class CrazyflieConfig(_Section):
    """backend: crazyflie -- a Crazyflie through cflib (radio, USB, or the SITL's CRTP server)."""

    uri: str = "radio://0/80/2M/E7E7E7E7E7"  # SITL: udp://127.0.0.1:19850
    # the AI-deck's detections: a pyserial URL (USB-UART on the GAP8's UART: /dev/ttyUSB0; SITL: socket://...)
    aideck_uart_url: str | None = None
    aideck_uart_baud: int = Field(576000, gt=0)
    log_period_ms: int = Field(10, ge=10, le=2540)  # cflib log periods are in 10 ms units
    connect_timeout_s: float = Field(20.0, gt=0)
    link_timeout_s: float = Field(0.5, gt=0)  # no log packet for this long: link_lost, estimate invalid
    reset_estimator: bool = True  # kalman.resetEstimation before flight, as the cflib examples do
    max_position_variance: float = Field(0.01, gt=0)  # kalman.varP{X,Y,Z} below this: estimate valid
    low_battery_v: float = Field(3.3, gt=0)  # or pm.state == lowPower
    params: dict[str, float] = Field(default_factory=dict)  # set through cflib after connecting
    rw_cache: str | None = None  # cflib TOC cache folder


class MavlinkConfig(_Section):
    """backend: mavlink -- a MAVLink 2 vehicle through pymavlink."""

    connection: str = "udpout:127.0.0.1:14560"  # any pymavlink string: udpin:, udpout:, tcp:, /dev/ttyACM0
    baud: int = Field(57600, gt=0)  # serial links only
    source_system: int = Field(255, ge=1, le=255)  # a ground station
    source_component: int = Field(190, ge=0, le=255)  # MAV_COMP_ID_MISSIONPLANNER
    target_system: int = Field(1, ge=1, le=255)
    target_component: int = Field(1, ge=0, le=255)
    frame: Literal["body_ned", "body_frd"] = "body_ned"  # SET_POSITION_TARGET_LOCAL_NED frame (8 or 12)
    heartbeat_rate_hz: float = Field(1.0, gt=0)
    heartbeat_timeout_s: float = Field(1.5, gt=0)  # no vehicle heartbeat for this long: link_lost, estimate invalid
    telemetry_timeout_s: float = Field(0.5, gt=0)  # LOCAL_POSITION_NED older than this: estimate invalid
    connect_timeout_s: float = Field(20.0, gt=0)
    signing_key_file: str | None = None
    auto_arm: bool = True  # arm with MAV_CMD_COMPONENT_ARM_DISARM before the first setpoint
    # the hover setpoint's absolute height becomes a vertical speed on this side: vz = kp (z* - z)
    height_kp: float = Field(1.5, gt=0)
    max_vz_mps: float = Field(0.5, gt=0)
    aideck_uart_url: str | None = None  # detections over a pyserial URL, as for crazyflie
    aideck_uart_baud: int = Field(576000, gt=0)


# --------------------------------------------------------------------------- end of link backends (issue 7)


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
    crtp: SitlCrtpConfig = SitlCrtpConfig()  # issue 7: CRTP server for cflib
    mavlink: SitlMavlinkConfig = SitlMavlinkConfig()  # issue 7: MAVLink endpoint
    # a contact with a wall or gate, or touching the floor faster than this, is a crash
    crash_speed_mps: float = Field(1.0, gt=0)

    @model_validator(mode="after")
    def _networks_need_pixels(self) -> "SitlConfig":
        cam = self.sensors.camera
        if self.gap8.enabled and self.gap8.detector != "oracle" and cam.enabled and not cam.render:
            raise ValueError(f"gap8.detector {self.gap8.detector!r} looks at pixels: it needs "
                             "sensors.camera.render true (only the oracle runs on blank frames)")
        return self


# --------------------------------------------------------------------------- mission


class ScriptSegment(_Section):
    name: str
    duration_s: float = Field(gt=0)
    vx: float = 0.0  # m/s, yaw-aligned body frame
    vy: float = 0.0
    climb_m: float = 0.0  # height change spread over the segment
    yaw_rate_dps: float = 0.0


def _default_script() -> tuple[ScriptSegment, ...]:
    return (
        ScriptSegment(name="hover", duration_s=3.0),
        ScriptSegment(name="forward", duration_s=4.0, vx=0.5),
        ScriptSegment(name="hover", duration_s=1.5),
        ScriptSegment(name="sideways", duration_s=2.0, vy=0.5),
        ScriptSegment(name="hover", duration_s=1.5),
        ScriptSegment(name="up", duration_s=2.0, climb_m=0.3),
        ScriptSegment(name="yaw", duration_s=1.0, yaw_rate_dps=90.0),
        ScriptSegment(name="hover", duration_s=2.0),
    )


class GateMissionConfig(_Section):
    """The paper's gate-to-gate state machine (Sec. IV-B), plus search, failsafes and a time limit."""

    duration_s: float = Field(600.0, gt=0)  # land after this long in the air (the battery usually ends it first)
    ibvs_done_px: float = Field(8.0, gt=0)  # paper: servo until the IBVS error is under 8 px
    # open-loop "move forward, then turn" (paper: 1.0 m from its 0.5 m standoff, i.e. 0.5 m past the
    # gate). Ours: 1.4 m from the 1.1 m standoff, 0.3 m past: after the turn the passed gate's corners
    # stay out of the crop up to 0.27 m off its axis (0.17 m from 0.5 m past), and from 45 deg the drone
    # is up to ~0.3 m off when it turns (docs/ibvs.md, "The two-gate circuit")
    traverse_distance_m: float = Field(1.4, gt=0)
    traverse_speed_mps: float = Field(0.5, gt=0)
    turn_deg: float = 180.0  # paper
    # add the passed gate's yaw (measured from its edges at the standoff) to the turn, so the drone
    # ends facing back along the gate's axis; at most align_max_deg. Off: the paper's fixed turn
    align_turn: bool = True
    align_max_deg: float = Field(30.0, ge=0)
    turn_rate_dps: float = Field(90.0, gt=0)
    min_confidence: float = Field(0.5, ge=0, le=1)  # a detection below this is "no gate"
    detection_stale_s: float = Field(0.3, gt=0)  # no detection for this long: hover in place
    search_after_s: float = Field(1.5, gt=0)  # no gate for this long: turn in place to look for one
    search_yaw_rate_dps: float = Field(30.0, gt=0)
    # too few corners for the IBVS (one in view): yaw toward it at this many deg/s per px off centre
    recentre_gain_dps_per_px: float = Field(0.5, gt=0)
    link_lost_s: float = Field(2.0, gt=0)  # no bytes at all from the GAP8 for this long: land
    # a planned landing (mission time, battery) waits for the next standoff in front of a gate, so the
    # drone does not land on a gate it is passing through (it did, on gate_b's bottom bar); at most this
    # long (the battery's low flag leaves ~5 %, ~12 s of hover)
    land_defer_max_s: float = Field(10.0, ge=0)
    min_height_m: float = Field(0.4, gt=0)  # IBVS height commands are kept within these
    max_height_m: float = Field(1.8, gt=0)


class MissionConfig(_Section):
    kind: Literal["scripted", "gates"] = "scripted"
    control_rate_hz: float = Field(100.0, gt=0)
    takeoff_height_m: float = Field(1.0, gt=0)
    takeoff_speed_mps: float = Field(0.5, gt=0)
    takeoff_settle_s: float = Field(1.0, ge=0)
    land_speed_mps: float = Field(0.3, gt=0)
    script: tuple[ScriptSegment, ...] = Field(default_factory=_default_script)
    gates: GateMissionConfig = GateMissionConfig()
    progress_every_s: float = Field(1.0, gt=0)


# --------------------------------------------------------------------------- top level


# --------------------------------------------------------------------------- control


class FlightCameraConfig(_Section):
    """What the flight side knows of the camera (its calibration), to interpret corner pixels.

    Defaults equal the SITL's HM01B0 model (sitl.sensors.camera, the 160 x 160 crop); on a real
    drone put your calibration here."""

    image_size: tuple[int, int] = (160, 160)
    focal_px: float = Field(166.7, gt=0)
    principal_point_px: tuple[float, float] = (79.5, 79.5)
    mount_position_m: tuple[float, float, float] = (0.025, 0.0, 0.015)  # body FLU
    mount_pitch_up_deg: float = 0.0


class IbvsConfig(_Section):
    """Image-based visual servoing, the paper's law v = lambda pinv(L) (p* - p)."""

    gain: float = Field(0.5, gt=0)  # lambda; the paper flew with 0.5
    depth_m: float = Field(0.5, gt=0)  # constant feature depth in L (paper: 0.5 m)
    # constant: depth_m for every corner (the paper). gate_size: each corner's depth from the known gate
    # height and its vertical edge in the image (depth_m when no edge is seen). See docs/ibvs.md
    depth_mode: Literal["constant", "gate_size"] = "gate_size"
    # p*: the gate's corners seen from this far in front of its centre, level, centred. The paper says
    # 0.5 m; with our 160 x 160 crop (~51 deg) an 0.8 m opening only fits from ~0.9 m (see docs/ibvs.md)
    desired_distance_m: float = Field(1.1, gt=0)
    gate_opening_m: tuple[float, float] = (0.8, 0.8)  # inner width, height of the gates flown
    max_speed_mps: float = Field(1.0, gt=0)  # firmware PID_POS_VEL_*_MAX; per axis
    max_vz_mps: float = Field(0.5, gt=0)
    max_yaw_rate_dps: float = Field(90.0, gt=0)
    # fewer visible corners: no IBVS command (the mission yaws toward them). 2 points determine the 4
    # unknowns only just: from 45 deg off axis the drone then circled the gate (vy and yaw fighting)
    min_corners: int = Field(3, ge=1, le=4)
    smoothing: float = Field(0.0, ge=0, lt=1)  # exponential feature smoothing factor (0: off)
    max_jump_px: float = Field(60.0, gt=0)  # a corner moving farther than this between detections is an outlier
    # Far from a gate, yawing and sliding sideways move its four corners alike: only the gate's
    # perspective tells them apart, a ~2 px signal at 4.5 m that the CNN's corner error swamps (the
    # law then slid full speed into a wall from +45 deg). Beyond lateral_none_beyond_m (range from the
    # gate's size) the law solves for vx, vz and yaw alone; within lateral_full_within_m it is the
    # paper's 4-DOF law; between, a linear blend. docs/ibvs.md, "Lateral motion and range"
    lateral_full_within_m: float = Field(2.5, gt=0)
    lateral_none_beyond_m: float = Field(4.0, gt=0)

    @model_validator(mode="after")
    def _lateral_band(self) -> "IbvsConfig":
        if self.lateral_none_beyond_m < self.lateral_full_within_m:
            raise ValueError(f"lateral_none_beyond_m ({self.lateral_none_beyond_m}) must be at least "
                             f"lateral_full_within_m ({self.lateral_full_within_m})")
        return self


class ControlConfig(_Section):
    camera: FlightCameraConfig = FlightCameraConfig()
    ibvs: IbvsConfig = IbvsConfig()


class GatenavConfig(_Section):
    backend: str = "sitl"
    seed: int = 0
    mission: MissionConfig = MissionConfig()
    control: ControlConfig = ControlConfig()
    sitl: SitlConfig = SitlConfig()
    crazyflie: CrazyflieConfig = CrazyflieConfig()  # issue 7: backend: crazyflie
    mavlink: MavlinkConfig = MavlinkConfig()  # issue 7: backend: mavlink

    @model_validator(mode="after")
    def _known_backend(self) -> "GatenavConfig":
        from gatenav.hal.registry import available_backends

        if self.backend not in available_backends():
            raise ValueError(f"unknown backend {self.backend!r} (allowed: {', '.join(available_backends())})")
        return self


def _allowed_keys(model: type[BaseModel], loc: tuple) -> list[str]:
    """Field names of the section that holds ``loc`` (for 'unknown key' errors)."""
    for part in loc[:-1]:
        field = model.model_fields.get(str(part))
        ann = getattr(field, "annotation", None) if field else None
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            model = ann
        else:
            return []
    return sorted(model.model_fields)


def format_validation_error(err: ValidationError) -> str:
    first = err.errors()[0]
    loc = tuple(first["loc"])
    where = ".".join(str(p) for p in loc) or "(top level)"
    if first["type"] == "extra_forbidden":
        allowed = _allowed_keys(GatenavConfig, loc)
        return f"{where}: unknown key (allowed: {', '.join(allowed)})"
    msg = first["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    if first["type"] not in ("value_error", "missing") and "input" in first:
        inp = repr(first["input"])
        msg = f"{msg} (got {inp[:60]})"
    more = len(err.errors()) - 1
    if more:
        msg += f" [+{more} more]"
    if first["type"] == "value_error" and not loc:
        return f"backend: {msg}" if "backend" in msg else msg
    return f"{where}: {msg}"


def config_from_dict(data: dict[str, Any], source: str = "<dict>") -> GatenavConfig:
    if not isinstance(data, dict):
        raise ConfigError(f"config error in {source}: the file must hold a mapping of sections, got {type(data).__name__}")
    try:
        return GatenavConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"config error in {source}: {format_validation_error(err)}") from None


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> GatenavConfig:
    """Load and validate a YAML config; ``overrides`` is merged on top (dotted keys allowed)."""
    path = Path(path) if path is not None else DEFAULT_CONFIG
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"config error: cannot read {path}: {err.strerror}") from None
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark else ""
        raise ConfigError(f"config error in {path}:{where} not valid YAML") from None
    if overrides:
        data = merge(data, expand_dotted(overrides))
    return config_from_dict(data, str(path))


def expand_dotted(flat: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    return out


def merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out
