"""The simulated firmware's config section (``sitl.firmware``): the PID cascade and the watchdog.

Gains and limits from the Crazyflie firmware's ``platform_defaults_cf2.h`` and ``controller_pid.c``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from gatenav.hal.config_base import FieldError
from gatenav.hal.config_base import Section as _Section

# the motor PWM is a uint16 (motors.c): thrust values live in 0..65535
UINT16_MAX = 65535


class PidGains(_Section):
    # a negative gain turns the loop's feedback positive: never a tuning, always a sign error
    kp: float = Field(ge=0)
    ki: float = Field(ge=0)
    kd: float = Field(0.0, ge=0)
    i_limit: float = Field(5000.0, ge=0)  # pid.h DEFAULT_PID_INTEGRATION_LIMIT


class FirmwareConfig(_Section):
    """The Crazyflie's PID cascade (controller_pid.c); gains from platform_defaults_cf2.h."""

    attitude_rate_hz: float = Field(500.0, gt=0)  # must divide sitl.physics.rate_hz
    position_rate_hz: float = Field(100.0, gt=0)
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
    roll_pitch_limit_deg: float = Field(20.0, gt=0, lt=90)  # PID_VEL_ROLL_MAX / PID_VEL_PITCH_MAX
    rp_limit_overhead: float = Field(1.10, gt=0)
    vel_max_mps: float = Field(1.0, gt=0)  # PID_POS_VEL_{X,Y,Z}_MAX
    vel_max_overhead: float = Field(1.10, gt=0)
    thrust_scale: float = Field(1000.0, gt=0)  # position_controller_pid.c
    # posCtlPid.thrustBase: 36000 is tuned for a bare 27 g Crazyflie; None = hover PWM of this vehicle,
    # as AI-deck users set it
    thrust_base: float | None = Field(None, gt=0, le=UINT16_MAX)
    thrust_min: float = Field(20000.0, ge=0, le=UINT16_MAX)  # PID_VEL_THRUST_MIN
    watchdog_level_s: float = Field(0.5, gt=0)  # supervisor.c / commander.c COMMANDER_WDT_TIMEOUT_STABILIZE
    watchdog_shutdown_s: float = Field(2.0, gt=0)  # COMMANDER_WDT_TIMEOUT_SHUTDOWN

    @model_validator(mode="after")
    def _watchdog_order(self) -> "FirmwareConfig":
        # commander.c levels out first and cuts the motors later: a shutdown before the level-out
        # would drop the drone without the level-out ever happening
        if self.watchdog_shutdown_s < self.watchdog_level_s:
            raise FieldError("watchdog_shutdown_s", f"{self.watchdog_shutdown_s} s must be at least "
                             f"watchdog_level_s ({self.watchdog_level_s} s)")
        return self
