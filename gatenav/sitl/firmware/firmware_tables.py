"""The simulated Crazyflie's parameter and log tables: what cflib and cfclient find in the TOCs.

The real firmware declares its parameters and log variables next to their owners
(``PARAM_GROUP_START`` / ``LOG_GROUP_START`` blocks); a client reads the whole table of
contents on connect and its tabs look entries up by name, so a name the firmware always
defines (every ``deck.bc*``, even for a deck that is absent) must be there or the tab raises.
Here, too, an entry lives with its owner when the SITL has one (the PID cascade's
``parameters()`` / ``log_variables()``, the supervisor's, the high-level commander's); this
module holds the rest:

* :func:`vehicle_parameters` / :func:`vehicle_log_variables`: entries over the vehicle's narrow
  view (:class:`~gatenav.sitl.links.vehicle.SimulatedVehicle`): the estimate and sensor samples,
  the battery, the motors, the estimator reset and the motor test (``kalman.resetEstimation``,
  ``motorPowerSet.*``);
* :func:`firmware_defaults`: what the SITL does not simulate, under the firmware's names, types
  and read-only flags with the firmware's defaults. A write the SITL cannot honour is refused
  (:class:`ParameterError`; the CRTP server then echoes the value still held) rather than
  stored and ignored; a value that has no effect on the real drone either without its deck
  (``ring.*`` with no LED ring) is stored;
* :func:`collect`: the simulation's tables, owners first, then the two above for names no owner
  declared.

Every declaration below is the firmware's (crazyflie-firmware, the file named in the comment):
group, name, C type, ``PARAM_RONLY``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Iterable

from gatenav.hal.geometry import GRAVITY

from .log_table import LogTable, LogVariable
from .parameters import Parameter, ParameterError, ParameterTable

if TYPE_CHECKING:
    from gatenav.sitl.links.vehicle import SimulatedVehicle

# every deck.bc* the firmware defines (src/deck/drivers/src/*.c, PARAM_UINT8 | PARAM_RONLY, &isInit), with
# the SITL's decks attached: the Flow deck v2 (whose init also initialises the bcZRanger2 driver,
# flowdeck_v1v2.c flowdeck2Init) and the AI-deck
DECKS_PRESENT = ("bcFlow2", "bcZRanger2", "bcAI")
DECK_PARAMS = (
    "bcACS37800", "bcActiveMarker", "bcAI", "bcCam", "bcCamLink", "bcBigQuad", "bcBuzzer", "bcColorLedBot",
    "bcColorLedTop", "bcCPPM", "cpxOverUART2", "bcFlapperDeck", "bcFlow", "bcFlow2", "bcGTGPS", "bcLedRing",
    "bcLhTester", "bcLighthouse4", "bcLoadcell", "bcDWM1000", "bcLoco", "bcMultiranger", "bcOA", "bcServo",
    "bcUSD", "bcZRanger", "bcZRanger2",
)
# stabilizer.c: StateEstimatorType / ControllerType (estimator.h, controller.h)
ESTIMATOR_AUTO, ESTIMATOR_KALMAN = 0, 2
CONTROLLER_AUTO, CONTROLLER_PID = 0, 1


def _const(group: str, name: str, ctype: str, value: float, doc: str = "") -> Parameter:
    """A read-only parameter (``PARAM_RONLY`` in the firmware)."""
    return Parameter(group, name, ctype, lambda: value, None, doc)


def _fixed(group: str, name: str, ctype: str, value: float, why: str, accept: Iterable[float] = ()) -> Parameter:
    """Writable in the firmware, one value in the SITL: ``value`` (or one of ``accept``, which the SITL
    resolves to ``value``, as the firmware's auto-select does) is taken, anything else refused."""
    ok = {float(value), *(float(a) for a in accept)}

    def write(v: float) -> None:
        if float(v) not in ok:
            raise ParameterError(f"{group}.{name}: {v:g} is not simulated ({why})")

    return Parameter(group, name, ctype, lambda: value, write, why)


def _stored(group: str, name: str, ctype: str, value: float, doc: str = "") -> Parameter:
    """A value the SITL keeps and nothing reads (as the firmware keeps it without its deck)."""
    box = [float(value)]
    return Parameter(group, name, ctype, lambda: box[0], lambda v: box.__setitem__(0, float(v)), doc)


# ---------------------------------------------------------------------------------------- over the view
def vehicle_parameters(v: SimulatedVehicle) -> list[Parameter]:
    """``kalman.resetEstimation`` and ``kalman.initial*`` (estimator_kalman.c) and ``motorPowerSet.*``
    (motors.c), acting on the vehicle through its view."""
    x0, y0, z0, yaw0 = v.start_pose
    initial = {"initialX": x0, "initialY": y0, "initialZ": z0, "initialYaw": yaw0}  # m, m, m, rad
    reset = [0.0]
    motors = {"enable": 0.0, "m1": 0.0, "m2": 0.0, "m3": 0.0, "m4": 0.0}

    def write_reset(value: float) -> None:
        if value and v.thrust > 0.0:
            # the firmware resets in flight too, and the drone falls: refused here, the value stays
            raise ParameterError("kalman.resetEstimation: refused while the motors run")
        reset[0] = value
        if value:
            v.estimator.reset(position=(initial["initialX"], initial["initialY"], initial["initialZ"]),
                              yaw=initial["initialYaw"])

    def write_motor(key: str):
        def write(value: float) -> None:
            motors[key] = value
            if motors["enable"]:
                v.set_motor_override(tuple(int(motors[f"m{i}"]) for i in range(1, 5)))
            else:
                v.set_motor_override(None)
        return write

    out = [Parameter("kalman", "resetEstimation", "uint8_t", lambda: reset[0], write_reset,
                     "1: restart the filter at kalman.initial* (refused in flight)")]
    out += [Parameter("kalman", k, "float", (lambda k=k: initial[k]), (lambda x, k=k: initial.__setitem__(k, x)))
            for k in initial]
    out += [Parameter("motorPowerSet", k, "uint8_t" if k == "enable" else "uint16_t", (lambda k=k: motors[k]),
                      write_motor(k), "motor test: PWM per motor while enable is 1") for k in motors]
    return out


def vehicle_log_variables(v: SimulatedVehicle) -> list[LogVariable]:
    """The estimate (stabilizer.c ``stateEstimate``, ``stabilizer``), the sensors (``gyro`` deg/s, ``acc``
    in g, range.c ``range.zrange`` mm, flowdeck_v1v2.c ``motion``), pm_stm32f4.c ``pm``, motors.c
    ``motor``, estimator_kalman.c ``kalman.varP*``, stabilizer.c ``ctrltarget``, and ``sitl.time``
    (simulated time, s; not the firmware's: for latency checks). ``stateEstimate.pitch`` and
    ``stabilizer.pitch`` keep the firmware's legacy sign (nose up positive)."""
    L = LogVariable
    r2d = math.degrees

    def att(k: int, sign: float = 1.0):
        return lambda: sign * r2d(v.estimate().attitude[k])

    def quat(k: int):
        def get() -> float:
            r, p, y = v.estimate().attitude
            cr, sr, cp, sp, cy, sy = (math.cos(r / 2), math.sin(r / 2), math.cos(p / 2), math.sin(p / 2),
                                      math.cos(y / 2), math.sin(y / 2))
            return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy,
                    cr * cp * cy + sr * sp * sy)[k]  # x, y, z, w
        return get

    def gyro(k: int):
        return lambda: r2d(v.last_imu.gyro[k]) if v.last_imu is not None else 0.0

    def acc(k: int):
        return lambda: v.last_imu.acc[k] / GRAVITY if v.last_imu is not None else (1.0 if k == 2 else 0.0)

    def zrange() -> float:
        r = v.last_range
        return r.range_m * 1000.0 if r is not None and r.valid and math.isfinite(r.range_m) else 65535.0

    def flow(attr: str):
        def get() -> float:
            f = v.last_flow
            return float(getattr(f, attr)) if f is not None and f.valid else 0.0
        return get

    def battery(attr: str):
        def get() -> float:
            b = v.battery()
            if attr == "vbat":
                return b.voltage if b is not None else 4.1
            if attr == "level":
                return 100.0 * b.remaining if b is not None else 100.0
            return 3.0 if b is not None and b.low else 0.0  # pm.state: lowPower (pm.h PMStates) or battery
        return get

    def variance(k: int):
        return lambda: v.estimator.position_variance()[k] if v.estimate().valid else 100.0

    def setpoint(attr: str):
        return lambda: float(getattr(v.setpoint(), attr))

    out = [L("stateEstimate", n, "float", (lambda k=k: v.estimate().position[k])) for k, n in enumerate("xyz")]
    out += [L("stateEstimate", n, "float", (lambda k=k: v.estimate().velocity[k]))
            for k, n in enumerate(("vx", "vy", "vz"))]
    out += [L("stateEstimate", "roll", "float", att(0)), L("stateEstimate", "pitch", "float", att(1, -1.0)),
            L("stateEstimate", "yaw", "float", att(2))]
    out += [L("stateEstimate", f"q{n}", "float", quat(k)) for k, n in enumerate("xyzw")]
    out += [L("stabilizer", "roll", "float", att(0)), L("stabilizer", "pitch", "float", att(1, -1.0)),
            L("stabilizer", "yaw", "float", att(2)), L("stabilizer", "thrust", "float", lambda: float(v.thrust))]
    out += [L("gyro", n, "float", gyro(k)) for k, n in enumerate("xyz")]
    out += [L("acc", n, "float", acc(k)) for k, n in enumerate("xyz")]
    out += [L("controller", "accelz", "float", acc(2))]  # controller_pid.c: sensors->acc.z, g
    out += [L("range", "zrange", "uint16_t", zrange)]
    out += [L("motion", "deltaX", "int16_t", flow("dpixel_x")), L("motion", "deltaY", "int16_t", flow("dpixel_y")),
            L("motion", "squal", "uint8_t", flow("squal"))]
    out += [L("pm", "vbat", "float", battery("vbat")), L("pm", "batteryLevel", "uint8_t", battery("level")),
            L("pm", "state", "int8_t", battery("state")),
            L("pm", "vbatMV", "uint16_t", lambda: 1000.0 * battery("vbat")())]
    out += [L("motor", f"m{i}", "uint16_t", (lambda k=i - 1: float(v.pwm[k]))) for i in range(1, 5)]
    out += [L("kalman", f"varP{n}", "float", variance(k)) for k, n in enumerate("XYZ")]
    out += [L("kalman", f"state{n}", "float", (lambda k=k: v.estimate().position[k])) for k, n in enumerate("XYZ")]
    out += [L("ctrltarget", n, "float", setpoint(a)) for n, a in (
        ("x", "x"), ("y", "y"), ("z", "z"), ("vx", "vx"), ("vy", "vy"), ("vz", "vz"),
        ("yaw", "yaw_rate_dps"))]  # stabilizer.c logs setpoint.attitudeRate.yaw as ctrltarget.yaw
    out += [L("sitl", "time", "float", lambda: v.t)]
    return out


# ---------------------------------------------------------------------------------------- not simulated
def firmware_defaults(v: SimulatedVehicle) -> tuple[list[Parameter], list[LogVariable]]:
    """The firmware's entries the SITL has no owner for, with the firmware's defaults."""
    C, F, S = _const, _fixed, _stored
    params = [C("deck", n, "uint8_t", 1.0 if n in DECKS_PRESENT else 0.0, "deck attached") for n in DECK_PARAMS]
    params += [
        # version.vtpl: the git revision the firmware was built from; this firmware is gatenav's simulator
        C("firmware", "revision0", "uint32_t", 0), C("firmware", "revision1", "uint16_t", 0),
        C("firmware", "modified", "uint8_t", 1),
        C("firmware", "sitl", "uint8_t", 1, "not the firmware's: 1 on gatenav's SITL"),
        C("cpu", "flash", "uint16_t", 1024, "system.c: flash size, kB (STM32F405)"),
        C("cpu", "id0", "uint32_t", 0), C("cpu", "id1", "uint32_t", 0), C("cpu", "id2", "uint32_t", 0),
        C("system", "selftestPassed", "int8_t", 1),
        # stabilizer.c: only the Kalman filter and the PID controller are simulated
        F("stabilizer", "estimator", "uint8_t", ESTIMATOR_KALMAN, "only the Kalman estimator",
          accept=(ESTIMATOR_AUTO,)),
        F("stabilizer", "controller", "uint8_t", CONTROLLER_PID, "only the PID controller",
          accept=(CONTROLLER_AUTO,)),
        # supervisor.c (the supervisor's own entries replace these when the SITL has one)
        F("stabilizer", "stop", "uint8_t", 0, "no emergency stop without the supervisor"),
        F("commander", "enHighLevel", "uint8_t", 0, "commander.c; no high-level commander in this SITL"),
        # sensors_bmi088_bmp3xx.c: no barometer is simulated; the IMU is mounted level
        C("imu_sensors", "BMP3XX", "uint8_t", 0, "barometer present (not simulated)"),
        F("imu_sensors", "imuPhi", "float", 0.0, "IMU mounting angle, deg"),
        F("imu_sensors", "imuTheta", "float", 0.0, "IMU mounting angle, deg"),
        F("imu_sensors", "imuPsi", "float", 0.0, "IMU mounting angle, deg"),
        # health.c: the propeller and battery tests are not simulated
        F("health", "startPropTest", "uint8_t", 0, "the propeller test is not simulated"),
        F("health", "startBatTest", "uint8_t", 0, "the battery test is not simulated"),
        S("health", "propTestThreshold", "float", 0.0), S("health", "propTestThresholdL", "float", 0.01),
        S("health", "propTestPWMRatio", "uint16_t", 0), S("health", "batTestPWMRatio", "uint16_t", 0),
        # crtp_commander_rpyt.c: the roll/pitch/yaw-rate/thrust commander's modes (only its all-zero unlock
        # packet is served), at their defaults
        F("flightmode", "althold", "uint8_t", 0, "no RPYT commander"),
        F("flightmode", "poshold", "uint8_t", 0, "no RPYT commander"),
        F("flightmode", "posSet", "uint8_t", 0, "no RPYT commander"),
        F("flightmode", "yawMode", "uint8_t", 2, "XMODE (DEFAULT_YAW_MODE)"),
        F("flightmode", "stabModeRoll", "uint8_t", 1, "ANGLE"),
        F("flightmode", "stabModePitch", "uint8_t", 1, "ANGLE"),
        F("flightmode", "stabModeYaw", "uint8_t", 0, "RATE"),
        # pm_stm32f4.c: the simulated battery's low flag comes from sitl.battery
        F("pm", "lowVoltage", "float", 3.2, "DEFAULT_BAT_LOW_VOLTAGE; the SITL's low flag is sitl.battery's"),
        F("pm", "criticalLowVoltage", "float", 3.0, "DEFAULT_BAT_CRITICAL_LOW_VOLTAGE"),
        F("powerDist", "idleThrust", "uint32_t", 0, "power_distribution_quadrotor.c; no idle thrust"),
        F("motion", "disable", "uint8_t", 0, "flowdeck_v1v2.c: the flow always feeds the filter"),
        # ledring12.c: kept, as the firmware keeps them without the deck
        S("ring", "effect", "uint8_t", 6, "CONFIG_DECK_LEDRING_DEFAULT_EFFECT"),
        C("ring", "neffect", "uint32_t", 18, "effectsFct[] has effects 0..18"),
        S("ring", "solidRed", "uint8_t", 20), S("ring", "solidGreen", "uint8_t", 20),
        S("ring", "solidBlue", "uint8_t", 20), S("ring", "headlightEnable", "uint8_t", 0),
        S("ring", "emptyCharge", "float", 3.1), S("ring", "fullCharge", "float", 4.2),
        S("ring", "fadeColor", "uint32_t", 0), S("ring", "fadeTime", "float", 0.5),
        # supervisor.c at its defaults (platform_defaults.h), until a supervisor declares its own
        F("supervisor", "infdmp", "uint8_t", 0, "no supervisor in this SITL"),
        F("supervisor", "prefltTimeout", "uint16_t", 30000, "PREFLIGHT_TIMEOUT_MS"),
        F("supervisor", "landedTimeout", "uint16_t", 3000, "LANDING_TIMEOUT_MS"),
        F("supervisor", "tmblChckEn", "uint8_t", 1, "SUPERVISOR_TUMBLE_CHECK_ENABLE"),
        F("supervisor", "spinupTimeout", "uint16_t", 2000, "ARMING_SPINUP_TIMEOUT_MS"),
        F("supervisor", "crashDetectGs", "float", 0.0, "CONFIG_SUPERVISOR_CRASH_DETECTION_G 0: off"),
    ]
    L = LogVariable
    logs = [
        # supervisor.c: without a supervisor the SITL may always fly; no tumble detection
        L("sys", "canfly", "uint8_t", lambda: 1.0), L("sys", "isFlying", "uint8_t", lambda: float(v.thrust > 0.0)),
        L("sys", "isTumbled", "uint8_t", lambda: 0.0),
    ]
    # health.c: no test has run
    logs += [L("health", f"motorVar{a}M{i}", "float", lambda: 0.0) for i in range(1, 5) for a in "XY"]
    logs += [L("health", n, t, lambda: 0.0) for n, t in (("motorPass", "uint8_t"), ("batterySag", "float"),
                                                        ("batteryPass", "uint8_t"), ("motorTestCount", "uint16_t"))]
    # the hover thrust, read-only where no PID cascade declares it (a vehicle seen only through its view)
    params.append(_const("posCtlPid", "thrustBase", "uint16_t", v.thrust_base))
    return params, logs


# ---------------------------------------------------------------------------------------- the collector
def collect(vehicle: SimulatedVehicle, owners: Iterable[object] = (), params: ParameterTable | None = None,
            logs: LogTable | None = None) -> tuple[ParameterTable, LogTable]:
    """The vehicle's tables: every owner's ``parameters()`` / ``log_variables()`` (a name declared twice
    by owners is an error), then the entries over the view and the firmware's defaults for the names
    no owner declared. Fills ``params`` / ``logs`` when given (entries already there count as owned)."""
    params = ParameterTable() if params is None else params
    logs = LogTable() if logs is None else logs
    for owner in owners:
        for p in getattr(owner, "parameters", lambda: [])():
            params.add(p)
        for lv in getattr(owner, "log_variables", lambda: [])():
            logs.add(lv)
    defaults_p, defaults_l = firmware_defaults(vehicle)
    for p in (*vehicle_parameters(vehicle), *defaults_p):
        if p.full_name not in params:
            params.add(p)
    for lv in (*vehicle_log_variables(vehicle), *defaults_l):
        if lv.full_name not in logs:
            logs.add(lv)
    return params, logs
