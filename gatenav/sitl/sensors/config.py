"""The simulated sensors' config sections (``sitl.sensors.*``): IMU, ToF, optical flow, camera.

Defaults carry their sources (datasheets, firmware drivers).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from gatenav.hal.config_base import FieldError, positive
from gatenav.hal.cores import CORES_ENV, usable_cores  # noqa: F401 (CORES_ENV re-exported)
from gatenav.hal.config_base import Section as _Section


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
    npix: float = Field(35.0, gt=0)  # mm_flow.c
    thetapix: float = Field(0.71674, gt=0)  # mm_flow.c, 42 deg aperture
    # raw counts: one count is 0.1 px (FLOW_RESOLUTION). The accumulator keeps sub-count motion,
    # so quantisation does not drift; on top, white noise (our choice, gives a few cm/min drift).
    count_noise_std: float = Field(0.25, ge=0)
    outlier_limit_counts: float = Field(100.0, gt=0)  # flowdeck_v1v2.c drops |counts| >= 100
    min_height_m: float = Field(0.1, gt=0)  # mm_flow.c floors z at 0.1 m (the flow divides by it)
    # PMW3901 surface quality, one byte (datasheet register 0x07: 0..255)
    squal_textured: int = Field(60, ge=0, le=255)
    squal_threshold: int = Field(10, ge=0, le=255)


class CameraConfig(_Section):
    """Himax HM01B0 on the AI-deck: 324x244 greyscale, forward looking."""

    enabled: bool = True
    rate_hz: float = Field(30.0, gt=0)  # CPX streaming rate, and the paper's closed loop
    sensor_size: tuple[int, int] = (324, 244)  # width, height in pixels
    # f = 0.6 mm lens over 3.6 um pixels (HM01B0 datasheet, paper's Webots model): 166.7 px, ~88 deg HFOV
    focal_px: float = Field(166.7, gt=0)
    # what is rendered: the network's 160x160 centre crop, or the full sensor
    output: Literal["crop", "full"] = "crop"
    crop_size: tuple[int, int] = (160, 160)
    # AI-deck camera ~2.5 cm ahead of the centre, ~1.5 cm above (Bitcraze mechanical drawing, rounded)
    mount_position_m: tuple[float, float, float] = (0.025, 0.0, 0.015)
    mount_pitch_up_deg: float = Field(0.0, ge=-90, le=90)
    noise_std_dn: float = Field(3.0, ge=0)  # read noise in digital numbers (0..255)
    # how it is drawn (camera/postprocess.py): "table", 16 bits of the rng a pixel through N(0,1)'s quantiles
    # (4.5x cheaper); "gaussian", numpy's standard_normal, the frames and datasets drawn before 2026-12-24
    read_noise: Literal["table", "gaussian"] = "table"
    vignetting: float = Field(0.35, ge=0, le=1)  # brightness loss at the corners of the full sensor
    motion_blur: bool = False
    exposure_s: float = Field(0.01, gt=0)
    shadows: bool = False
    # frames reach the flight side this long after capture (HM01B0 readout + CPX transfer; our estimate)
    latency_s: float = Field(0.02, ge=0)
    # extra processes that draw bands of each frame beside this one (0: the whole frame here); see
    # gatenav/sitl/camera/pipeline.py. Worth 1 with "tiny" on 2 cores (benchmarks/bench_sitl.py); with "gl"
    # a frame is ~1 ms and bands no longer pay (docs/sitl.md, Speed), so 0
    render_workers: int = Field(0, ge=0, le=8)
    # true: one process, the simulated AI-deck, draws each whole frame, adds its noise and runs the GAP8's
    # network on it while this one flies on (gatenav/sitl/camera/aideck.py; render_workers unused): the
    # same flight, byte for byte, as render_workers 0 without it. "auto": on where this process may use
    # two or more cores (on one core the worker only takes turns with the loop; an experiment's flight may
    # use its share of them, CORES_ENV); see aideck_worker_on
    aideck_worker: bool | Literal["auto"] = "auto"
    # with the AI-deck worker running the network: every Nth frame's network runs in this process instead,
    # on the image the worker sent, when the simulated GAP8 asks for it (0: every frame's in the worker).
    # For a machine where the worker is the slower half; the same network on the same image gives the same
    # bytes wherever it runs (tests/test_aideck_worker.py). 0 by default: on the 2-core VM the split was
    # neither faster nor slower (16 interleaved pairs, median 1.00; docs/sitl.md, "The network split")
    main_network_every: int = Field(0, ge=0)
    # false: frames keep their timing and capture pose but carry a blank image (no rendering) -- for
    # runs whose detector does not look at pixels (the oracle), ~5x faster
    render: bool = True
    # who draws the frames: a name in gatenav/sitl/camera/registry.py ("gl": OpenGL on a headless EGL
    # context, ~9x cheaper than "tiny", PyBullet's TinyRenderer, which it matches to the pixel but for
    # a few edge pixels; where EGL is missing it draws with "tiny" and says so in one line).
    # Checked when the camera is built, so loading a config never imports a renderer's libraries
    renderer: str = "gl"

    @field_validator("sensor_size", "crop_size")
    @classmethod
    def _positive_size(cls, size: tuple[int, int]) -> tuple[int, int]:
        return positive(size, "width and height")

    @model_validator(mode="after")
    def _crop_on_the_sensor(self) -> "CameraConfig":
        # the crop is a centred window of the sensor (hal/camera_model.sensor_window)
        (w, h), (sw, sh) = self.crop_size, self.sensor_size
        if w > sw or h > sh:
            raise FieldError("crop_size", f"{list(self.crop_size)} does not fit the sensor_size {list(self.sensor_size)}")
        return self


def aideck_worker_on(cfg: CameraConfig) -> bool:
    """Whether frames are drawn (and the network run) in the AI-deck worker: ``aideck_worker`` true, or
    "auto" on a process that may use two or more cores. Either way the flight is the same, byte for byte
    (tests/test_aideck_worker.py); only the wall time differs."""
    if cfg.aideck_worker == "auto":
        return usable_cores() >= 2
    return bool(cfg.aideck_worker)


class SensorsConfig(_Section):
    imu: ImuConfig = ImuConfig()
    tof: ToFConfig = ToFConfig()
    flow: FlowConfig = FlowConfig()
    camera: CameraConfig = CameraConfig()
