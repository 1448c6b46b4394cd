"""The simulated firmware's config section (``sitl.firmware``): the PID cascade, the watchdog, the
supervisor and the high-level commander.

Gains and limits from the Crazyflie firmware's ``platform_defaults_cf2.h`` and ``controller_pid.c``;
the supervisor's from ``platform_defaults.h`` and ``supervisor.c``; the high-level commander's from
``crtp_commander_high_level.c`` and ``stabilizer_types.h``.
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


class SupervisorConfig(_Section):
    """``supervisor.c`` / ``supervisor_state_machine.c``: arming, can-fly, tumble and crash handling."""

    # CONFIG_MOTORS_REQUIRE_ARMING is off on a Crazyflie 2.1 (brushed): it arms itself once its
    # pre-flight checks pass (AUTO_ARMING 1); false = a brushless CF, armed by the user
    auto_arm: bool = True
    rate_hz: float = Field(25.0, gt=0)  # stabilizer_types.h RATE_SUPERVISOR (RATE_25_HZ)
    tumble_check: bool = True  # platform_defaults.h SUPERVISOR_TUMBLE_CHECK_ENABLE (param supervisor.tmblChckEn)
    tumble_tilt_acc_z_g: float = 0.5  # SUPERVISOR_TUMBLE_CHECK_ACCEPTED_TILT_ACCZ: 60 deg tilt at rest
    tumble_tilt_time_s: float = Field(1.0, ge=0)  # SUPERVISOR_TUMBLE_CHECK_ACCEPTED_TILT_TIME 1000 ms
    upside_down_acc_z_g: float = -0.2  # SUPERVISOR_TUMBLE_CHECK_ACCEPTED_UPSIDEDOWN_ACCZ
    upside_down_time_s: float = Field(0.1, ge=0)  # SUPERVISOR_TUMBLE_CHECK_ACCEPTED_UPSIDEDOWN_TIME 100 ms
    preflight_timeout_s: float = Field(30.0, ge=0)  # PREFLIGHT_TIMEOUT_MS (param supervisor.prefltTimeout)
    landed_timeout_s: float = Field(3.0, ge=0)  # LANDING_TIMEOUT_MS (param supervisor.landedTimeout)
    spinup_timeout_s: float = Field(2.0, ge=0)  # ARMING_SPINUP_TIMEOUT_MS (param supervisor.spinupTimeout)
    crash_detect_g: float = Field(0.0, ge=0, le=20)  # Kconfig SUPERVISOR_CRASH_DETECTION_G: 0 = off
    is_flying_hysteresis_s: float = Field(2.0, ge=0)  # supervisor.c IS_FLYING_HYSTERESIS_THRESHOLD
    emergency_stop_watchdog_s: float = Field(1.0, gt=0)  # DEFAULT_EMERGENCY_STOP_WATCHDOG_TIMEOUT
    # gatenav's, not the firmware's: the pre-flight checks also wait for a valid estimate (the
    # firmware's Kalman filter is valid as soon as the gyro is calibrated; this filter may not be)
    require_valid_estimate: bool = True


class HighLevelConfig(_Section):
    """``crtp_commander_high_level.c`` / ``planner.c``: takeoff, land, go_to as 7th-order polynomials."""

    rate_hz: float = Field(100.0, gt=0)  # stabilizer_types.h RATE_HL_COMMANDER (RATE_100_HZ)
    takeoff_velocity_mps: float = Field(0.5, gt=0)  # defaultTakeoffVelocity (param hlCommander.vtoff)
    land_velocity_mps: float = Field(0.5, gt=0)  # defaultLandingVelocity (param hlCommander.vland)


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
    supervisor: SupervisorConfig = SupervisorConfig()
    high_level: HighLevelConfig = HighLevelConfig()

    @model_validator(mode="after")
    def _watchdog_order(self) -> "FirmwareConfig":
        # commander.c levels out first and cuts the motors later: a shutdown before the level-out
        # would drop the drone without the level-out ever happening
        if self.watchdog_shutdown_s < self.watchdog_level_s:
            raise FieldError("watchdog_shutdown_s", f"{self.watchdog_shutdown_s} s must be at least "
                             f"watchdog_level_s ({self.watchdog_level_s} s)")
        return self
