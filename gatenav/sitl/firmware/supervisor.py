"""The supervisor of the simulated Crazyflie: may it fly, is it flying, is it armed, tumbled, locked.

Modelled on the firmware's ``supervisor.c`` and ``supervisor_state_machine.c`` (bitcraze
crazyflie-firmware, CRTP protocol 12). Every ``1 / rate_hz`` (25 Hz, ``RATE_SUPERVISOR``) the
supervisor gathers its conditions (armed, flying, tumbled, the commander watchdog's warning and
timeout, emergency stop, crashed, the pre-flight and landing timeouts, the motors' spin-up) and
takes at most one transition of the state machine, in the firmware's tables' order:

* not initialised -> pre-flight checks not passed: once the sensors are calibrated (the firmware's
  stabilizer loop, which runs the supervisor, waits for ``sensorsAreCalibrated()``);
* pre-flight checks not passed -> passed (not tumbled; here also: the estimate valid) -> arming
  (armed: automatically on a Crazyflie 2.1, or by ``send_arming_request(True)``) -> ready to fly;
* ready to fly -> flying (a motor above idle) -> landed (2 s below idle) -> reset -> not passed;
* flying -> warning, level out (setpoint older than 500 ms) -> flying again (fresh setpoint), or
  -> exception, free fall (older than 2 s, or emergency stop) -> locked (reboot required);
* flying -> crashed (tumbled: tilted over 60 deg for 1 s, upside down for 0.1 s) -> not passed once
  a crash recovery is asked for and it is upright again.

It "can fly" in ready to fly, flying, warning-level-out and landed; in any other state the
setpoint is replaced by the null setpoint (motors off: :meth:`Supervisor.override`), so setpoints
sent before the vehicle can fly do not lift it, as on the drone. Its ``supervisor.info`` bitfield
(``updateLogData``) is what cflib's ``Supervisor`` reads on CRTP port 9.

Left out: the brushless checks (DSHOT RPM at arming, motors not responding: the rpm-valid
condition is always set, as the firmware does without bidirectional DSHOT), the deck supervisor's
faults, the console ``infdmp`` dump.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING

from .commander import DISABLE, NULL_SETPOINT, RATE, ControlSetpoint
from .log_table import LogVariable
from .parameters import Parameter

if TYPE_CHECKING:
    from .config import SupervisorConfig
    from .high_level import HighLevelCommander


class State(IntEnum):
    """``supervisorState_t``, in the firmware's order."""

    NOT_INITIALIZED = 0
    PRE_FLIGHT_CHECKS_NOT_PASSED = 1
    PRE_FLIGHT_CHECKS_PASSED = 2
    ARMING = 3
    READY_TO_FLY = 4
    FLYING = 5
    LANDED = 6
    RESET = 7
    WARNING_LEVEL_OUT = 8
    EXCEPTION_FREE_FALL = 9
    LOCKED = 10
    CRASHED = 11


# supervisor_state_machine.c stateNames
STATE_NAMES = {
    State.NOT_INITIALIZED: "Not initialized", State.PRE_FLIGHT_CHECKS_NOT_PASSED: "Pre-flight checks not passed",
    State.PRE_FLIGHT_CHECKS_PASSED: "Pre-flight checks passed", State.ARMING: "Arming",
    State.READY_TO_FLY: "Ready to fly", State.FLYING: "Flying", State.LANDED: "Landed", State.RESET: "Reset",
    State.WARNING_LEVEL_OUT: "Warning, level out", State.EXCEPTION_FREE_FALL: "Exception, free fall",
    State.LOCKED: "Locked", State.CRASHED: "Crashed",
}

# supervisorConditions_t -> condition bits (SUPERVISOR_CB_*)
ARMED, IS_FLYING, IS_TUMBLED, WDT_WARNING, WDT_TIMEOUT, EMERGENCY_STOP, CRASHED = (1 << k for k in range(7))
PREFLIGHT_TIMEOUT, LANDING_TIMEOUT, DECK_FAULT, RPM_AT_ARMING_VALID, SPINUP_TIMEOUT, MOTORS_NOT_RESPONDING = (
    1 << k for k in range(7, 13))
ESTIMATE_NOT_VALID = 1 << 13  # gatenav's: the estimate is not valid yet (blocks the pre-flight checks)
NONE = 0

# supervisor.info bits (updateLogData; cflib's Supervisor BIT_*)
INFO_CAN_BE_ARMED, INFO_IS_ARMED, INFO_AUTO_ARMED, INFO_CAN_FLY = 0x0001, 0x0002, 0x0004, 0x0008
INFO_IS_FLYING, INFO_IS_TUMBLED, INFO_IS_LOCKED, INFO_IS_CRASHED = 0x0010, 0x0020, 0x0040, 0x0080
INFO_HL_ACTIVE, INFO_HL_FINISHED, INFO_HL_DISABLED, INFO_DECK_FAULT = 0x0100, 0x0200, 0x0400, 0x0800

ALL, ANY, ALWAYS, NEVER = "all", "any", "always", "never"  # SupervisorConditionCombiner_t


@dataclass(frozen=True)
class Transition:
    """``SupervisorStateTransition_t``: taken when the triggers match and the blockers do not."""

    new_state: State
    triggers: int = NONE
    negated_triggers: int = NONE
    trigger_combiner: str = ALL
    blockers: int = NONE
    negated_blockers: int = NONE
    blocker_combiner: str = NEVER


def conditions_met(conditions: int, req: int, neg: int, combiner: str) -> bool:
    """``areConditionsMet``: all of ``req`` set and none of ``neg`` (ALL), or any of ``req`` set or
    not all of ``neg`` set (ANY)."""
    if combiner == ALL:
        return (~conditions & req) == 0 and (conditions & neg) == 0
    if combiner == ANY:
        return (conditions & req) != 0 or (~conditions & neg) != 0
    return combiner == ALWAYS


T = Transition
S = State
# supervisor_state_machine.c transitions*, state by state, in order (the first that matches is taken);
# ESTIMATE_NOT_VALID sits beside the deck fault in the pre-flight states
TRANSITIONS: dict[State, tuple[Transition, ...]] = {
    S.NOT_INITIALIZED: (T(S.PRE_FLIGHT_CHECKS_NOT_PASSED, trigger_combiner=ALWAYS),),
    S.PRE_FLIGHT_CHECKS_NOT_PASSED: (
        T(S.EXCEPTION_FREE_FALL, EMERGENCY_STOP, trigger_combiner=ANY),
        T(S.PRE_FLIGHT_CHECKS_PASSED, trigger_combiner=ALWAYS,
          blockers=IS_TUMBLED | DECK_FAULT | ESTIMATE_NOT_VALID, blocker_combiner=ANY),
    ),
    S.PRE_FLIGHT_CHECKS_PASSED: (
        T(S.EXCEPTION_FREE_FALL, EMERGENCY_STOP, trigger_combiner=ANY),
        T(S.PRE_FLIGHT_CHECKS_NOT_PASSED, IS_TUMBLED | DECK_FAULT | ESTIMATE_NOT_VALID, trigger_combiner=ANY),
        T(S.ARMING, ARMED, trigger_combiner=ALL, blockers=IS_TUMBLED, blocker_combiner=ANY),
    ),
    S.ARMING: (
        T(S.EXCEPTION_FREE_FALL, EMERGENCY_STOP, trigger_combiner=ANY),
        T(S.PRE_FLIGHT_CHECKS_NOT_PASSED, IS_TUMBLED | SPINUP_TIMEOUT, ARMED, ANY),
        T(S.READY_TO_FLY, RPM_AT_ARMING_VALID, trigger_combiner=ALL),
    ),
    S.READY_TO_FLY: (
        T(S.EXCEPTION_FREE_FALL, EMERGENCY_STOP | MOTORS_NOT_RESPONDING, trigger_combiner=ANY),
        T(S.PRE_FLIGHT_CHECKS_NOT_PASSED, IS_TUMBLED | PREFLIGHT_TIMEOUT | DECK_FAULT | ESTIMATE_NOT_VALID,
          ARMED, ANY),
        T(S.FLYING, IS_FLYING, trigger_combiner=ALL),
    ),
    S.FLYING: (
        T(S.EXCEPTION_FREE_FALL, WDT_TIMEOUT | EMERGENCY_STOP | DECK_FAULT | MOTORS_NOT_RESPONDING,
          trigger_combiner=ANY),
        T(S.CRASHED, IS_TUMBLED, trigger_combiner=ANY),
        T(S.RESET, NONE, ARMED, ALL),
        T(S.WARNING_LEVEL_OUT, WDT_WARNING, trigger_combiner=ALL),
        T(S.LANDED, NONE, IS_FLYING, ALL),
    ),
    S.LANDED: (
        T(S.RESET, LANDING_TIMEOUT, ARMED, ANY),
        T(S.EXCEPTION_FREE_FALL, MOTORS_NOT_RESPONDING, trigger_combiner=ALL),
        T(S.FLYING, IS_FLYING, trigger_combiner=ALL),
    ),
    S.RESET: (T(S.PRE_FLIGHT_CHECKS_NOT_PASSED, trigger_combiner=ALWAYS),),
    S.WARNING_LEVEL_OUT: (
        T(S.EXCEPTION_FREE_FALL, WDT_TIMEOUT | IS_TUMBLED | EMERGENCY_STOP | DECK_FAULT, trigger_combiner=ANY),
        T(S.EXCEPTION_FREE_FALL, MOTORS_NOT_RESPONDING, trigger_combiner=ALL),
        T(S.FLYING, NONE, WDT_WARNING | WDT_TIMEOUT, ALL),
    ),
    S.EXCEPTION_FREE_FALL: (T(S.LOCKED, trigger_combiner=ALWAYS),),
    S.LOCKED: (T(S.LOCKED, trigger_combiner=NEVER, blocker_combiner=ALWAYS),),
    S.CRASHED: (
        T(S.PRE_FLIGHT_CHECKS_NOT_PASSED, NONE, CRASHED | IS_TUMBLED, ALL),
        T(S.LOCKED, EMERGENCY_STOP, trigger_combiner=ALL),
    ),
}
del T, S


# the states override() lets the setpoint through, and the one it levels out in, looked up once: an enum
# member's attribute lookup costs ~0.2 us on Python 3.11, and override runs every tick
_SETPOINT_PASSES = (State.READY_TO_FLY, State.FLYING, State.LANDED)
_WARNING_LEVEL_OUT = State.WARNING_LEVEL_OUT


def state_update(state: State, conditions: int) -> State:
    """``supervisorStateUpdate``: the first transition of ``state`` whose triggers match and whose
    blockers do not, else ``state``."""
    for tr in TRANSITIONS[state]:
        if (conditions_met(conditions, tr.triggers, tr.negated_triggers, tr.trigger_combiner)
                and not conditions_met(conditions, tr.blockers, tr.negated_blockers, tr.blocker_combiner)):
            return tr.new_state
    return state


_CAN_FLY = frozenset({State.READY_TO_FLY, State.FLYING, State.WARNING_LEVEL_OUT, State.LANDED})
_MOTORS_ALLOWED = _CAN_FLY | {State.ARMING}
_STAY_ARMED = _MOTORS_ALLOWED


class Supervisor:
    """The firmware's supervisor over one simulated vehicle; :meth:`update` at ``rate_hz``,
    :meth:`override` on every setpoint before the controller."""

    def __init__(self, cfg: SupervisorConfig, high_level: HighLevelCommander | None = None,
                 wdt_warning_s: float = 0.5, wdt_timeout_s: float = 2.0) -> None:
        self.cfg = cfg
        self.high_level = high_level
        # COMMANDER_WDT_TIMEOUT_STABILIZE / _SHUTDOWN: the commander's watchdog times (sitl.firmware.watchdog_*)
        self.wdt_warning_s = wdt_warning_s
        self.wdt_timeout_s = wdt_timeout_s
        self.state = State.NOT_INITIALIZED
        self.conditions = 0  # latestConditions
        self.info = 0  # infoBitfield (supervisor.info)
        self.can_fly = False
        self.is_flying = False
        self.is_tumbled = False
        self.is_armed = False  # isArmingActivated
        self.is_crashed = False
        self.acc_norm = 0.0  # supervisor.accNorm (g)
        self.param_emergency_stop = 0  # stabilizer.stop
        self.emergency_stop_requested = False  # crtp_supervisor.c isEmergencyStopRequested
        self.emergency_stop_watchdog_t: float | None = None  # the latest CMD_EMERGENCY_STOP_WATCHDOG
        # live copies of the persistent params (the config gives their boot values)
        self.preflight_timeout_s = cfg.preflight_timeout_s
        self.landed_timeout_s = cfg.landed_timeout_s
        self.spinup_timeout_s = cfg.spinup_timeout_s
        self.tumble_check = cfg.tumble_check
        self.crash_detect_g = cfg.crash_detect_g
        self._tumble_start: float | None = None  # initialTumbleTick
        self._latest_thrust_t: float | None = None  # latestThrustTick
        self._latest_arming_t = 0.0  # latestArmingTick (entering ready to fly)
        self._latest_landing_t: float | None = None  # latestLandingTick
        self._spinup_start_t: float | None = None  # armingSpinupStartTick
        self.history: list[tuple[float, State]] = []  # (time, state entered), for tests and reports

    # ------------------------------------------------------------------ queries (supervisor.h)
    @property
    def can_arm(self) -> bool:
        return self.state == State.PRE_FLIGHT_CHECKS_PASSED

    @property
    def is_locked(self) -> bool:
        return self.state == State.LOCKED

    @property
    def motors_allowed(self) -> bool:
        """``supervisorAreMotorsAllowedToRun``."""
        return self.state in _MOTORS_ALLOWED

    @property
    def state_name(self) -> str:
        return STATE_NAMES[self.state]

    # ------------------------------------------------------------------ requests (crtp_supervisor.c)
    def request_arming(self, do_arm: bool) -> bool:
        """``supervisorRequestArming``: arming only from pre-flight checks passed; disarming always."""
        if bool(do_arm) == self.is_armed:
            return True
        if do_arm and not self.can_arm:
            return False
        self.is_armed = bool(do_arm)
        return True

    def request_crash_recovery(self, do_recovery: bool = True) -> bool:
        """``supervisorRequestCrashRecovery``: clears the crash once upright; False = mark crashed."""
        if do_recovery and not self.is_crashed:
            return True
        if do_recovery and self.is_crashed and not self.is_tumbled:
            self.is_crashed = False
            return True
        if not do_recovery:
            self.is_crashed = True
            return True
        return False

    def emergency_stop(self) -> None:
        """CMD_EMERGENCY_STOP: stays requested until reboot (free fall, then locked)."""
        self.emergency_stop_requested = True

    def emergency_stop_watchdog(self, now: float) -> None:
        """CMD_EMERGENCY_STOP_WATCHDOG: from now on it must be repeated within 1 s."""
        self.emergency_stop_watchdog_t = now

    # ------------------------------------------------------------------ the 25 Hz update
    def update(self, now: float, acc_g: tuple[float, float, float] | None, setpoint_age_s: float,
               pwm: tuple[int, int, int, int], sensors_calibrated: bool, estimate_valid: bool) -> None:
        """``supervisorUpdate``: gather the conditions, take at most one transition, refresh the info
        bits. Nothing happens before the sensors are calibrated (the stabilizer loop waits)."""
        if not sensors_calibrated:
            return
        cond = self._conditions(now, acc_g, setpoint_age_s, pwm, estimate_valid)
        new = state_update(self.state, cond)
        if new != self.state:
            prev, self.state = self.state, new
            self._post_transition(prev, now)
            self.history.append((now, new))
        self.conditions = cond
        self._update_info(cond, now)

    def _is_flying_check(self, now: float, pwm) -> bool:
        # power_distribution_quadrotor.c: the idle thrust of a brushed Crazyflie is 0
        if max(pwm) > 0:
            self._latest_thrust_t = now
        t = self._latest_thrust_t
        return t is not None and now - t < self.cfg.is_flying_hysteresis_s

    def _is_tumbled_check(self, now: float, acc) -> bool:
        c = self.cfg
        ax, ay, az = acc
        self.acc_norm = math.sqrt(ax * ax + ay * ay + az * az)
        if self.crash_detect_g > 0.0 and abs(self.acc_norm - 1.0) > self.crash_detect_g:
            return True
        if abs(ax) < 0.1 and abs(ay) < 0.1 and abs(az) < 0.1:  # free fall is a valid flight mode
            self._tumble_start = None
        if az < c.tumble_tilt_acc_z_g:  # also true upside down
            if self._tumble_start is None:
                self._tumble_start = now
            tumbled_s = now - self._tumble_start
            if az < c.upside_down_acc_z_g and tumbled_s > c.upside_down_time_s:
                return True
            if tumbled_s > c.tumble_tilt_time_s:
                return True
        else:
            self._tumble_start = None
        return False

    def _conditions(self, now: float, acc, setpoint_age_s: float, pwm, estimate_valid: bool) -> int:
        cond = 0
        if self.is_armed:
            cond |= ARMED
        if self._is_flying_check(now, pwm):
            cond |= IS_FLYING
        if acc is not None and self._is_tumbled_check(now, acc) and self.tumble_check:
            cond |= IS_TUMBLED
        if setpoint_age_s > self.wdt_warning_s:
            cond |= WDT_WARNING
        if setpoint_age_s > self.wdt_timeout_s:
            cond |= WDT_TIMEOUT
        wd = self.emergency_stop_watchdog_t
        if wd is not None and not now < wd + self.cfg.emergency_stop_watchdog_s:
            cond |= EMERGENCY_STOP
        if self.emergency_stop_requested or self.param_emergency_stop:
            cond |= EMERGENCY_STOP
        if self.is_crashed:
            cond |= CRASHED
        if self.state == State.READY_TO_FLY and now - self._latest_arming_t > self.preflight_timeout_s:
            cond |= PREFLIGHT_TIMEOUT
        if self._latest_landing_t is not None and now - self._latest_landing_t > self.landed_timeout_s:
            cond |= LANDING_TIMEOUT
        cond |= RPM_AT_ARMING_VALID  # no bidirectional DSHOT on a brushed Crazyflie
        if (self.state == State.ARMING and self._spinup_start_t is not None
                and now - self._spinup_start_t > self.spinup_timeout_s):
            cond |= SPINUP_TIMEOUT
        if self.cfg.require_valid_estimate and not estimate_valid:
            cond |= ESTIMATE_NOT_VALID
        return cond

    def _post_transition(self, prev: State, now: float) -> None:
        """``postTransitionActions``."""
        new = self.state
        self._spinup_start_t = now if new == State.ARMING else None
        if new == State.READY_TO_FLY:
            self._latest_arming_t = now
        if new == State.LANDED:
            self._latest_landing_t = now
        if new == State.CRASHED:
            self.request_crash_recovery(False)
        if new not in _STAY_ARMED:
            self.request_arming(False)
        if self.cfg.auto_arm and new == State.PRE_FLIGHT_CHECKS_PASSED:
            self.request_arming(True)

    def _update_info(self, cond: int, now: float) -> None:
        """``updateLogData``: the flags and the info bitfield cflib reads."""
        s = self.state
        self.can_fly = s in _CAN_FLY
        self.is_flying = s in (State.FLYING, State.WARNING_LEVEL_OUT)
        self.is_tumbled = bool(cond & IS_TUMBLED)
        info = 0
        if self.can_arm:
            info |= INFO_CAN_BE_ARMED
        if self.is_armed:
            info |= INFO_IS_ARMED
        if self.cfg.auto_arm:
            info |= INFO_AUTO_ARMED
        if self.can_fly:
            info |= INFO_CAN_FLY
        if self.is_flying:
            info |= INFO_IS_FLYING
        if self.is_tumbled:
            info |= INFO_IS_TUMBLED
        if s == State.LOCKED:
            info |= INFO_IS_LOCKED
        if self.is_crashed:
            info |= INFO_IS_CRASHED
        hl = self.high_level
        if hl is not None:
            info |= hl.info_bits(now)
        self.info = info

    # ------------------------------------------------------------------ every tick
    def override(self, sp: ControlSetpoint) -> ControlSetpoint:
        """``supervisorOverrideSetpoint`` (and the stabilizer's null setpoint while it cannot fly):
        level out in warning-level-out, the null setpoint (motors off) wherever motors may not run
        or it cannot fly; the setpoint itself otherwise."""
        s = self.state
        if s in _SETPOINT_PASSES:
            return sp
        if s == _WARNING_LEVEL_OUT:
            return ControlSetpoint(mode_xy=DISABLE, mode_z=sp.mode_z, velocity_body=sp.velocity_body,
                                   vx=sp.vx, vy=sp.vy, vz=sp.vz, x=sp.x, y=sp.y, z=sp.z, roll_deg=0.0,
                                   pitch_deg=0.0, yaw_rate_dps=0.0, mode_yaw=RATE, timestamp=sp.timestamp)
        return NULL_SETPOINT

    # ------------------------------------------------------------------ CRTP port 9 (crtp_supervisor.c)
    def info_request(self, cmd: int) -> bytes | None:
        """The answer's payload to an info-channel request (``handleSupervisorInfo``): one byte for the
        single bits (CMD 0x01..0x0B), the u16 bitfield for CMD_GET_STATE_BITFIELD (0x0C); None if unknown."""
        if cmd == 0x0C:
            return bytes([0x80 | cmd, self.info & 0xFF, self.info >> 8])
        if 0x01 <= cmd <= 0x0B:
            return bytes([0x80 | cmd, (self.info >> (cmd - 1)) & 1])
        return None

    # ------------------------------------------------------------------ params and log (supervisor.c)
    def parameters(self) -> list[Parameter]:
        def ms(attr):
            return (lambda: round(getattr(self, attr) * 1000.0),
                    lambda v: setattr(self, attr, v / 1000.0))

        pre, land, spin = ms("preflight_timeout_s"), ms("landed_timeout_s"), ms("spinup_timeout_s")
        return [
            Parameter("stabilizer", "stop", "uint8_t", lambda: self.param_emergency_stop,
                      lambda v: setattr(self, "param_emergency_stop", int(v)), "nonzero: motors off (then locked)"),
            Parameter("supervisor", "infdmp", "uint8_t", lambda: 0, lambda v: None,
                      "nonzero dumps the supervisor state to the console (not served: no console)"),
            Parameter("supervisor", "prefltTimeout", "uint16_t", *pre, "ms armed before it must fly"),
            Parameter("supervisor", "landedTimeout", "uint16_t", *land, "ms landed before it resets"),
            Parameter("supervisor", "tmblChckEn", "uint8_t", lambda: int(self.tumble_check),
                      lambda v: setattr(self, "tumble_check", bool(v)), "0 disables the tumble check"),
            Parameter("supervisor", "spinupTimeout", "uint16_t", *spin, "ms of motor spin-up before arming aborts"),
            Parameter("supervisor", "crashDetectGs", "float", lambda: self.crash_detect_g,
                      lambda v: setattr(self, "crash_detect_g", max(0.0, v)), "max | |acc| - 1 g |; 0 = off"),
        ]

    def log_variables(self) -> list[LogVariable]:
        return [
            LogVariable("supervisor", "info", "uint16_t", lambda: self.info, "the supervisor's info bitfield"),
            LogVariable("supervisor", "accNorm", "float", lambda: self.acc_norm, "|acc| (g) of the tumble check"),
            LogVariable("sys", "canfly", "uint8_t", lambda: int(self.can_fly), "deprecated: supervisor.info bit 3"),
            LogVariable("sys", "isFlying", "uint8_t", lambda: int(self.is_flying), "deprecated: bit 4"),
            LogVariable("sys", "isTumbled", "uint8_t", lambda: int(self.is_tumbled), "deprecated: bit 5"),
        ]


__all__ = ["State", "STATE_NAMES", "Supervisor", "Transition", "TRANSITIONS", "state_update"]
