"""The MAVLink parameter protocol's view of the SITL: PX4 names, PX4 encoding.

Two kinds of entries, in this order (their index is their place in the list):

* the endpoint's own settings under PX4's names (``COM_OF_LOSS_T``, ``COM_OBL_RC_ACT``,
  ``COM_DL_LOSS_T``, ``NAV_DLL_ACT``, ``MIS_TAKEOFF_ALT``, ``MPC_TKO_SPEED``,
  ``MPC_LAND_SPEED``, ``MAV_SYS_ID``, ``MAV_COMP_ID``), live: a PARAM_SET changes
  the vehicle's behaviour at once;
* PX4 gain names mapped onto the shared firmware table ``vehicle.parameters`` (the
  same entries cflib and cfclient write over CRTP). Only names whose firmware entry
  exists at the time of the request are listed. Values stay in the Crazyflie
  firmware's units (its PID gains act on its own error units and thrust counts),
  not PX4's: the names say which loop, not PX4's scaling. A PX4 name covering both
  horizontal axes (MPC_XY_*) reads the x entry and writes x and y.

Encoding as PX4 does it (``mavlink_parameters.cpp``): a float parameter's value is the
float; an integer parameter's 4 bytes are copied into the float field unchanged
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), which MAVProxy decodes when the
heartbeat says MAV_AUTOPILOT_PX4 (``mavproxy_param.handle_px4_param_value``).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Callable

from gatenav.sitl.firmware.parameters import ParameterError, ParameterTable

REAL32, INT32 = 9, 6  # MAV_PARAM_TYPE_REAL32, MAV_PARAM_TYPE_INT32 (MAVLink common)
_CTYPE_TO_MAV = {"float": REAL32, "uint8_t": 1, "int8_t": 2, "uint16_t": 3, "int16_t": 4, "uint32_t": 5, "int32_t": INT32}

# PX4 name -> firmware entries (the first is read; all are written)
PX4_TO_FIRMWARE: dict[str, tuple[str, ...]] = {
    "MC_ROLLRATE_P": ("pid_rate.roll_kp",), "MC_ROLLRATE_I": ("pid_rate.roll_ki",),
    "MC_ROLLRATE_D": ("pid_rate.roll_kd",),
    "MC_PITCHRATE_P": ("pid_rate.pitch_kp",), "MC_PITCHRATE_I": ("pid_rate.pitch_ki",),
    "MC_PITCHRATE_D": ("pid_rate.pitch_kd",),
    "MC_YAWRATE_P": ("pid_rate.yaw_kp",), "MC_YAWRATE_I": ("pid_rate.yaw_ki",), "MC_YAWRATE_D": ("pid_rate.yaw_kd",),
    "MC_ROLL_P": ("pid_attitude.roll_kp",), "MC_PITCH_P": ("pid_attitude.pitch_kp",), "MC_YAW_P": ("pid_attitude.yaw_kp",),
    "MPC_XY_P": ("posCtlPid.xKp", "posCtlPid.yKp"), "MPC_Z_P": ("posCtlPid.zKp",),
    "MPC_XY_VEL_P_ACC": ("velCtlPid.vxKp", "velCtlPid.vyKp"), "MPC_XY_VEL_I_ACC": ("velCtlPid.vxKi", "velCtlPid.vyKi"),
    "MPC_XY_VEL_D_ACC": ("velCtlPid.vxKd", "velCtlPid.vyKd"),
    "MPC_Z_VEL_P_ACC": ("velCtlPid.vzKp",), "MPC_Z_VEL_I_ACC": ("velCtlPid.vzKi",), "MPC_Z_VEL_D_ACC": ("velCtlPid.vzKd",),
}


@dataclass
class MavParam:
    name: str  # at most 16 characters (PARAM_VALUE.param_id)
    mav_type: int
    get: Callable[[], float]
    set: Callable[[float], None] | None  # None: read-only
    lo: float = -math.inf
    hi: float = math.inf


def encode_value(value: float, mav_type: int) -> float:
    """The float PARAM_VALUE carries: the value itself, or an integer's bytes reinterpreted (PX4 bytewise)."""
    if mav_type == REAL32:
        return float(value)
    return struct.unpack("<f", struct.pack("<i", int(round(value))))[0]


def decode_value(raw: float, sent_type: int, mav_type: int) -> float:
    """What a PARAM_SET means: an integer type sent bytewise (PX4, MAVProxy) is unpacked; a REAL32 sent for an
    integer parameter (a plain pymavlink param_set_send) is taken as the number it is."""
    if sent_type != REAL32 and mav_type != REAL32:
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


def firmware_params(table: ParameterTable) -> list[MavParam]:
    """The PX4 names whose firmware entries exist in ``table`` now."""
    out = []
    for px4, names in PX4_TO_FIRMWARE.items():
        if not all(n in table for n in names):
            continue
        first = table[names[0]]
        writable = all(not table[n].read_only for n in names)

        def setter(v: float, names=names) -> None:
            for n in names:
                table.set(n, v)

        out.append(MavParam(px4, _CTYPE_TO_MAV.get(first.ctype, REAL32), lambda n=names[0]: table.get(n),
                            setter if writable else None))
    return out


class ParamServer:
    """The parameter list (own + mapped), looked up by id or index, and the PARAM_SET rules."""

    def __init__(self, own: list[MavParam], table: ParameterTable) -> None:
        self.own = own
        self.table = table
        self.sets = 0
        self.refused = 0

    def all(self) -> list[MavParam]:
        return self.own + firmware_params(self.table)

    def find(self, name: str) -> tuple[int, MavParam] | None:
        for i, p in enumerate(self.all()):
            if p.name == name:
                return i, p
        return None

    def set(self, p: MavParam, value: float) -> str | None:
        """Write; None when done, else why not (one line for a STATUSTEXT)."""
        if p.set is None:
            return f"{p.name} is read-only"
        if not math.isfinite(value) or not p.lo <= value <= p.hi:
            return f"{p.name}: {value:g} outside {p.lo:g}..{p.hi:g}"
        try:
            p.set(value if p.mav_type == REAL32 else float(int(round(value))))
        except (ParameterError, ValueError) as err:
            return str(err)[:50]
        self.sets += 1
        return None
