"""The simulated firmware's config section (``sitl.firmware``): the PID cascade and the watchdog.

Gains and limits from the Crazyflie firmware's ``platform_defaults_cf2.h`` and ``controller_pid.c``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from gatenav.hal.config_base import Section as _Section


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
