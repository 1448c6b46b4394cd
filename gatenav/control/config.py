"""The flight side's config section (``control.*``): the camera calibration and the IBVS law."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from gatenav.hal.camera_model import CameraModel, CameraMount
from gatenav.hal.config_base import FieldError, positive
from gatenav.hal.config_base import Section as _Section
from gatenav.hal.types import CameraIntrinsics


# --------------------------------------------------------------------------- control


class FlightCameraConfig(_Section):
    """What the flight side knows of the camera (its calibration), to interpret corner pixels.

    Defaults equal the SITL's HM01B0 model (sitl.sensors.camera, the 160 x 160 crop); on a real
    drone put your calibration here."""

    image_size: tuple[int, int] = (160, 160)
    focal_px: float = Field(166.7, gt=0)
    principal_point_px: tuple[float, float] = (79.5, 79.5)
    mount_position_m: tuple[float, float, float] = (0.025, 0.0, 0.015)  # body FLU
    mount_pitch_up_deg: float = Field(0.0, ge=-90, le=90)

    @field_validator("image_size")
    @classmethod
    def _positive_size(cls, size: tuple[int, int]) -> tuple[int, int]:
        return positive(size, "width and height")

    def camera_model(self) -> CameraModel:
        w, h = self.image_size
        cx, cy = self.principal_point_px
        intr = CameraIntrinsics(int(w), int(h), self.focal_px, self.focal_px, cx, cy, name="flight_calibration")
        return CameraModel(intr, CameraMount(tuple(self.mount_position_m), self.mount_pitch_up_deg))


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
    # fewer visible corners: not the full law (see partial_law). 2 points determine the 4
    # unknowns only just: from 45 deg off axis the drone then circled the gate (vy and yaw fighting)
    min_corners: int = Field(3, ge=1, le=4)
    # with 1..min_corners-1 corners: steer them towards their own desired positions, without vy
    # (Ibvs._partial; the mission never takes it for a standoff). False: no command (the mission
    # yawed the seen corners to the image centre, and locked with one gate edge centred: issue 12)
    partial_law: bool = True
    smoothing: float = Field(0.0, ge=0, lt=1)  # exponential feature smoothing factor (0: off)
    # a corner moving farther than this between detections is an outlier (.inf: no outliers)
    max_jump_px: float = Field(60.0, gt=0, allow_inf_nan=True)
    # a corner rejected as a jump this many detections in a row is taken as it is (its history reset)
    outlier_reset_after: int = Field(3, ge=1)
    # Far from a gate, yawing and sliding sideways move its four corners alike: only the gate's
    # perspective tells them apart, a ~2 px signal at 4.5 m that the CNN's corner error swamps (the
    # law then slid full speed into a wall from +45 deg). Beyond lateral_none_beyond_m (range from the
    # gate's size) the law solves for vx, vz and yaw alone; within lateral_full_within_m it is the
    # paper's 4-DOF law; between, a linear blend. docs/ibvs.md, "Lateral motion and range"
    lateral_full_within_m: float = Field(2.5, gt=0)
    lateral_none_beyond_m: float = Field(4.0, gt=0)
    # The gate's known width, checked: its two vertical edges back-projected at the depths their
    # lengths give must stand gate_opening_m[0] apart, within this fraction. A network cannot place a
    # corner outside its input: with part of the gate beyond the crop's edge the shipped CNN put the
    # missing edge inside the image, flagged visible (40 px off in the median), and the law read the
    # narrow gate as a turned one and slid the drone beside it at full speed (moving gates). On 150
    # rendered lab views the CNN's whole views measured 0.69-0.83 m (1st-99th percentile, bias -3 %),
    # its views of a gate partly out of the crop 0.34-0.76 m (median 0.55). Such a view gives no
    # sideways command and no standoff (IbvsCommand.inconsistent; the mission backs off when near).
    # docs/ibvs.md, "The gate's width". .inf: no check
    max_width_error: float = Field(0.15, gt=0, allow_inf_nan=True)

    @field_validator("gate_opening_m")
    @classmethod
    def _positive_opening(cls, size: tuple[float, float]) -> tuple[float, float]:
        return positive(size, "width and height")

    @model_validator(mode="after")
    def _lateral_band(self) -> "IbvsConfig":
        if self.lateral_none_beyond_m < self.lateral_full_within_m:
            raise FieldError("lateral_none_beyond_m", f"{self.lateral_none_beyond_m} must be at least "
                             f"lateral_full_within_m ({self.lateral_full_within_m})")
        return self


class ControlConfig(_Section):
    camera: FlightCameraConfig = FlightCameraConfig()
    ibvs: IbvsConfig = IbvsConfig()
