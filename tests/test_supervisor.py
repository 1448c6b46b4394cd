"""The simulated firmware's supervisor (supervisor.c / supervisor_state_machine.c): states, arming,
calibration gating, tumble and crash, the watchdog's states, and its CRTP bits as cflib decodes them."""

from __future__ import annotations

import math

import pytest

from gatenav.sitl.firmware.commander import ABS, DISABLE, ControlSetpoint
from gatenav.sitl.firmware.config import HighLevelConfig, SupervisorConfig
from gatenav.sitl.firmware.high_level import HighLevelCommander
from gatenav.sitl.firmware.supervisor import (
    ARMED, EMERGENCY_STOP, IS_FLYING, IS_TUMBLED, RPM_AT_ARMING_VALID, WDT_TIMEOUT, WDT_WARNING, State, Supervisor,
    state_update,
)

DT = 0.04  # RATE_SUPERVISOR 25 Hz
LEVEL = (0.0, 0.0, 1.0)
HOVER_PWM = (40000, 40000, 40000, 40000)
OFF = (0, 0, 0, 0)


class Drive:
    """Feeds a supervisor at 25 Hz with chosen inputs; ``age`` is the setpoint's age at each update."""

    def __init__(self, **cfg) -> None:
        self.sup = Supervisor(SupervisorConfig(**cfg), HighLevelCommander(HighLevelConfig()))
        self.t = 0.0
        self.sp_t = 0.0  # when the last setpoint arrived

    def run(self, seconds: float, acc=LEVEL, pwm=OFF, calibrated=True, valid=True, fresh=True) -> list[State]:
        seen = []
        for _ in range(int(round(seconds / DT))):
            self.t = round(self.t + DT, 9)
            if fresh:
                self.sp_t = self.t
            self.sup.update(self.t, acc, self.t - self.sp_t, pwm, calibrated, valid)
            seen.append(self.sup.state)
        return seen

    def fly(self) -> None:
        self.run(0.2)
        assert self.sup.state == State.READY_TO_FLY
        self.run(0.2, pwm=HOVER_PWM)
        assert self.sup.state == State.FLYING


def test_nothing_happens_before_calibration_then_it_arms_itself_and_can_fly_four_updates_later():
    d = Drive()
    assert d.run(1.0, calibrated=False) == [State.NOT_INITIALIZED] * 25
    assert not d.sup.can_fly and d.sup.info == 0
    hover = ControlSetpoint(mode_xy=ABS, mode_z=ABS, z=0.5)
    assert d.sup.override(hover).mode_z == DISABLE  # setpoints before it can fly: motors off
    seen = d.run(0.2)
    assert seen[:4] == [State.PRE_FLIGHT_CHECKS_NOT_PASSED, State.PRE_FLIGHT_CHECKS_PASSED, State.ARMING,
                        State.READY_TO_FLY]
    assert d.sup.can_fly and d.sup.is_armed and d.sup.override(hover) is hover
    assert d.sup.info & 0x000F == 0x000E  # armed, auto-armed, can fly; not "can be armed" (already armed)


def test_an_invalid_estimate_holds_the_preflight_checks():
    d = Drive()
    d.run(2.0, valid=False)
    assert d.sup.state == State.PRE_FLIGHT_CHECKS_NOT_PASSED and not d.sup.can_fly
    d.run(0.2)
    assert d.sup.can_fly
    d.run(0.08, valid=False)  # lost again on the ground: back to not passed, disarmed
    assert d.sup.state in (State.PRE_FLIGHT_CHECKS_NOT_PASSED, State.PRE_FLIGHT_CHECKS_PASSED) and not d.sup.can_fly
    relaxed = Drive(require_valid_estimate=False)
    relaxed.run(0.2, valid=False)
    assert relaxed.sup.can_fly


def test_without_auto_arm_it_waits_for_the_arming_request_and_disarming_is_honoured():
    d = Drive(auto_arm=False)
    d.run(0.08)
    assert d.sup.state == State.PRE_FLIGHT_CHECKS_PASSED and d.sup.can_arm and not d.sup.is_armed
    d.run(1.0)
    assert d.sup.state == State.PRE_FLIGHT_CHECKS_PASSED and d.sup.info & 0x000F == 0x0001  # can be armed only
    assert d.sup.request_arming(True) and d.sup.is_armed
    d.run(0.08)
    assert d.sup.state == State.READY_TO_FLY and d.sup.can_fly
    assert d.sup.request_arming(False) and not d.sup.is_armed
    d.run(0.2)
    assert d.sup.state == State.PRE_FLIGHT_CHECKS_PASSED and not d.sup.can_fly  # stays disarmed
    tumbled = Drive(auto_arm=False)
    tumbled.run(0.08)
    tumbled.run(1.2, acc=(0.0, 0.9, 0.3))  # tilted on the ground: checks fail, arming refused
    assert tumbled.sup.state == State.PRE_FLIGHT_CHECKS_NOT_PASSED
    assert not tumbled.sup.request_arming(True) and not tumbled.sup.is_armed


def test_a_disarm_in_flight_resets_and_auto_arm_rearms():
    d = Drive()
    d.fly()
    d.sup.request_arming(False)
    seen = d.run(0.2, pwm=HOVER_PWM)
    assert seen[:3] == [State.RESET, State.PRE_FLIGHT_CHECKS_NOT_PASSED, State.PRE_FLIGHT_CHECKS_PASSED]


def test_tilted_for_more_than_a_second_in_flight_is_a_crash_and_recovery_needs_it_upright():
    d = Drive()
    d.fly()
    tilted = (0.0, 0.85, 0.4)  # acc z below 0.5 g: tilted past 60 deg
    seen = d.run(0.96, acc=tilted, pwm=HOVER_PWM)
    assert State.CRASHED not in seen  # 1000 ms is allowed
    d.run(0.16, acc=tilted, pwm=HOVER_PWM)
    assert d.sup.state == State.CRASHED and d.sup.is_crashed and not d.sup.is_armed
    assert d.sup.info & 0x00A0 == 0x00A0  # tumbled, crashed
    assert d.sup.override(ControlSetpoint(mode_z=ABS, z=1.0)).mode_z == DISABLE
    assert not d.sup.request_crash_recovery(True)  # still on its side
    d.run(0.2, acc=tilted)
    assert d.sup.state == State.CRASHED
    d.run(0.08)  # put upright: the tumble flag clears
    assert d.sup.request_crash_recovery(True) and not d.sup.is_crashed
    d.run(0.2)
    after = [st for t, st in d.sup.history if t > d.t - 0.2]
    assert after[:1] == [State.PRE_FLIGHT_CHECKS_NOT_PASSED] and d.sup.can_fly  # re-armed, may fly again


def test_upside_down_is_a_crash_after_100ms_and_free_fall_is_not_a_tumble():
    d = Drive()
    d.fly()
    d.run(0.12, acc=(0.0, 0.0, -0.9), pwm=HOVER_PWM)
    assert d.sup.state == State.FLYING  # tumbled for 80 ms so far
    d.run(0.08, acc=(0.0, 0.0, -0.9), pwm=HOVER_PWM)
    assert d.sup.state == State.CRASHED
    f = Drive()
    f.fly()
    f.run(2.0, acc=(0.02, -0.03, 0.05), pwm=HOVER_PWM)  # falling: acc ~0 on every axis
    assert f.sup.state == State.FLYING
    off = Drive(tumble_check=False)
    off.fly()
    off.run(2.0, acc=(0.0, 0.0, -1.0), pwm=HOVER_PWM)
    assert off.sup.state == State.FLYING


def test_the_commander_watchdog_levels_out_then_locks_the_vehicle():
    d = Drive()
    d.fly()
    d.run(0.52, pwm=HOVER_PWM, fresh=False)
    assert d.sup.state == State.WARNING_LEVEL_OUT and d.sup.can_fly and d.sup.is_flying
    sp = d.sup.override(ControlSetpoint(mode_xy=ABS, mode_z=ABS, x=1.0, z=1.0, mode_yaw=ABS, yaw_deg=30.0))
    assert sp.mode_xy == DISABLE and sp.roll_deg == sp.pitch_deg == 0.0 and sp.mode_z == ABS and sp.z == 1.0
    d.run(0.04, pwm=HOVER_PWM)  # a fresh setpoint: flying again
    assert d.sup.state == State.FLYING
    d.run(2.2, pwm=HOVER_PWM, fresh=False)
    assert d.sup.state == State.LOCKED and d.sup.info & 0x0040 and not d.sup.can_fly
    assert d.sup.history[-2][1] == State.EXCEPTION_FREE_FALL
    d.run(1.0, pwm=OFF)
    assert d.sup.state == State.LOCKED and not d.sup.request_arming(True)  # only a reboot helps


def test_emergency_stop_and_its_watchdog_lock_the_vehicle():
    d = Drive()
    d.fly()
    d.sup.emergency_stop()
    d.run(0.08, pwm=HOVER_PWM)
    assert d.sup.state == State.LOCKED and not d.sup.motors_allowed
    w = Drive()
    w.fly()
    w.sup.emergency_stop_watchdog(w.t)
    for _ in range(5):  # kept alive every 0.8 s
        w.run(0.8, pwm=HOVER_PWM)
        w.sup.emergency_stop_watchdog(w.t)
    assert w.sup.state == State.FLYING
    w.run(1.2, pwm=HOVER_PWM)
    assert w.sup.state == State.LOCKED
    p = Drive()
    p.fly()
    p.sup.param_emergency_stop = 1  # stabilizer.stop
    p.run(0.08, pwm=HOVER_PWM)
    assert p.sup.state == State.LOCKED


def test_landing_resets_after_its_timeout_and_a_long_wait_armed_disarms_and_rearms():
    d = Drive()
    d.fly()
    seen = d.run(2.2, pwm=OFF)  # motors off: 2 s later it is no longer flying
    assert seen[:49] == [State.FLYING] * 49 and seen[-1] == State.LANDED  # IS_FLYING_HYSTERESIS_THRESHOLD
    seen = d.run(3.2)
    assert State.RESET in seen and d.sup.state == State.READY_TO_FLY  # 3 s landed, reset, re-armed
    d2 = Drive(preflight_timeout_s=5.0)
    d2.run(0.2)
    seen = d2.run(5.2)
    assert State.PRE_FLIGHT_CHECKS_NOT_PASSED in seen and d2.sup.state == State.READY_TO_FLY


def test_the_state_machine_is_the_firmwares_table():
    # a few rows of supervisor_state_machine.c, checked on the pure function
    armed = ARMED | RPM_AT_ARMING_VALID
    assert state_update(State.FLYING, armed | IS_FLYING | WDT_TIMEOUT | WDT_WARNING) == State.EXCEPTION_FREE_FALL
    assert state_update(State.FLYING, armed | IS_FLYING | IS_TUMBLED) == State.CRASHED
    assert state_update(State.FLYING, RPM_AT_ARMING_VALID | IS_FLYING) == State.RESET  # disarmed
    assert state_update(State.FLYING, armed) == State.LANDED
    assert state_update(State.WARNING_LEVEL_OUT, armed | IS_FLYING | IS_TUMBLED) == State.EXCEPTION_FREE_FALL
    assert state_update(State.WARNING_LEVEL_OUT, armed | IS_FLYING) == State.FLYING
    assert state_update(State.CRASHED, EMERGENCY_STOP | IS_TUMBLED) == State.LOCKED
    assert state_update(State.LOCKED, 0) == State.LOCKED
    assert state_update(State.PRE_FLIGHT_CHECKS_NOT_PASSED, EMERGENCY_STOP) == State.EXCEPTION_FREE_FALL


def test_the_info_bits_are_what_cflib_decodes():
    from cflib.crazyflie.supervisor import Supervisor as CflibSupervisor

    d = Drive()
    d.fly()
    decoder = CflibSupervisor.__new__(CflibSupervisor)  # its decoding only: no Crazyflie behind it
    names = decoder.decode_bitfield(d.sup.info)
    assert {"Is armed", "Is auto armed", "Can fly", "Is flying", "Finished HL trajectory"} == set(names), names
    assert d.sup.info_request(0x0C) == bytes([0x8C, d.sup.info & 0xFF, d.sup.info >> 8])
    assert d.sup.info_request(0x04) == bytes([0x84, 1])  # CMD_CAN_FLY
    assert d.sup.info_request(0x01) == bytes([0x81, 0])  # CMD_CAN_BE_ARMED
    assert d.sup.info_request(0x42) is None
    hl = d.sup.high_level
    assert hl.takeoff(d.t, 1.0, 2.0) == 0
    d.run(0.04, pwm=HOVER_PWM)
    assert "HL control is active" in decoder.decode_bitfield(d.sup.info)


def test_params_and_log_variables_carry_the_firmware_names():
    from gatenav.sitl.firmware.parameters import ParameterTable

    sup = Supervisor(SupervisorConfig())
    table = ParameterTable(sup.parameters())
    assert {p.full_name for p in table} == {"stabilizer.stop", "supervisor.infdmp", "supervisor.prefltTimeout",
                                           "supervisor.landedTimeout", "supervisor.tmblChckEn",
                                           "supervisor.spinupTimeout", "supervisor.crashDetectGs"}
    assert table.get("supervisor.prefltTimeout") == 30000
    table.set("supervisor.prefltTimeout", 1500)
    assert sup.preflight_timeout_s == pytest.approx(1.5)
    table.set("supervisor.tmblChckEn", 0)
    assert sup.tumble_check is False
    logs = {v.full_name: v for v in sup.log_variables()}
    assert {"supervisor.info", "supervisor.accNorm", "sys.canfly", "sys.isFlying", "sys.isTumbled"} == set(logs)
    assert logs["supervisor.info"].ctype == "uint16_t"


def test_in_the_simulation_a_hover_setpoint_from_the_first_tick_waits_for_can_fly_and_does_not_fly_away():
    from gatenav.config import load_config
    from gatenav.hal.types import HoverSetpoint
    from gatenav.sitl.simulator import Simulation

    sim = Simulation(load_config(None, {"sitl.sensors.camera.enabled": False}))
    try:
        peak, first_pwm_t = 0.0, None
        while sim.t < 4.0:
            t = sim.t
            sim.commander.submit(HoverSetpoint(0.0, 0.0, 0.0, 0.5, t), t)
            sim.run_until(t + 0.01)
            if max(sim.pwm) > 0 and first_pwm_t is None:
                first_pwm_t = sim.t
                assert sim.supervisor.can_fly and sim.estimator.calibrated
            peak = max(peak, sim.truth().position[2])
        assert first_pwm_t is not None and first_pwm_t >= sim.sc.estimator.gyro_calibration_s
        assert peak < 0.6, f"peak {peak:.3f} m for a 0.5 m setpoint"
        assert abs(sim.truth().position[2] - 0.5) < 0.06
        assert sim.supervisor.state == State.FLYING
        assert math.isfinite(sim.supervisor.acc_norm) and 0.8 < sim.supervisor.acc_norm < 1.2
    finally:
        sim.close()
