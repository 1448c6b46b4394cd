"""PX4's flight modes as the SITL's MAVLink endpoint flies and reports them.

A PX4 HEARTBEAT carries ``custom_mode`` as the union ``px4_custom_mode``
(PX4 ``src/modules/commander/px4_custom_mode.h``): byte 2 the main mode, byte 3 the
sub mode of the AUTO modes, so ``custom_mode = main << 16 | sub << 24``. pymavlink
(``mavutil.interpret_px4_mode``, ``px4_map``), MAVProxy and QGroundControl name
the modes from these two bytes once the heartbeat says MAV_AUTOPILOT_PX4.

Only the modes the SITL really flies are here: POSCTL and LOITER both hold the
position where they were entered (no sticks exist to move it), OFFBOARD flies
the client's setpoints, TAKEOFF climbs and then holds, LAND descends and
disarms, RTL flies back over the start point at its height and lands.
"""

from __future__ import annotations

from typing import NamedTuple

# px4_custom_mode.h: PX4_CUSTOM_MAIN_MODE_* and PX4_CUSTOM_SUB_MODE_AUTO_*
MAIN_POSCTL, MAIN_AUTO, MAIN_OFFBOARD = 3, 4, 6
SUB_TAKEOFF, SUB_LOITER, SUB_RTL, SUB_LAND = 2, 3, 5, 6

# MAV_MODE_FLAG bits PX4 sets with each mode (pymavlink mavutil.px4_map)
_CUSTOM, _MANUAL, _STABILIZE, _GUIDED, _AUTO = 1, 64, 16, 8, 4
_AUTO_FLAGS = _AUTO | _STABILIZE | _GUIDED


class Px4Mode(NamedTuple):
    name: str  # what pymavlink / MAVProxy print (mavutil.interpret_px4_mode)
    main: int
    sub: int
    base_flags: int

    @property
    def custom_mode(self) -> int:
        return (self.main << 16) | (self.sub << 24)


MODES: dict[str, Px4Mode] = {
    "posctl": Px4Mode("POSCTL", MAIN_POSCTL, 0, _CUSTOM | _MANUAL | _STABILIZE),
    "offboard": Px4Mode("OFFBOARD", MAIN_OFFBOARD, 0, _CUSTOM | _AUTO_FLAGS),
    "takeoff": Px4Mode("TAKEOFF", MAIN_AUTO, SUB_TAKEOFF, _CUSTOM | _AUTO_FLAGS),
    "loiter": Px4Mode("LOITER", MAIN_AUTO, SUB_LOITER, _CUSTOM | _AUTO_FLAGS),
    "rtl": Px4Mode("RTL", MAIN_AUTO, SUB_RTL, _CUSTOM | _AUTO_FLAGS),
    "land": Px4Mode("LAND", MAIN_AUTO, SUB_LAND, _CUSTOM | _AUTO_FLAGS),
}
HOLDING = ("posctl", "loiter")  # the modes that keep the position they were entered at


def mode_from_custom(main: int, sub: int) -> str | None:
    """Our mode for PX4's (main, sub) pair; None for a PX4 mode the SITL does not fly (MANUAL, MISSION...)."""
    for key, m in MODES.items():
        if m.main == main and (main != MAIN_AUTO or m.sub == sub):
            return key
    return None


def split_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a HEARTBEAT / SET_MODE ``custom_mode`` (px4_custom_mode.h byte layout)."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


# Link-loss actions, our names <-> PX4's enumerations (commander_params.c)
# COM_OBL_RC_ACT: 0 Position, 1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm
OBL_ACTIONS = {"hold": 5, "land": 4, "return": 3, "disarm": 7}
OBL_FROM_PX4 = {0: "hold", 1: "hold", 2: "hold", 3: "return", 4: "land", 5: "hold", 6: "disarm", 7: "disarm"}
# NAV_DLL_ACT: 0 Disabled, 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm
DLL_ACTIONS = {"none": 0, "hold": 1, "return": 2, "land": 3, "disarm": 6}
DLL_FROM_PX4 = {0: "none", 1: "hold", 2: "return", 3: "land", 5: "disarm", 6: "disarm"}
ACTION_MODE = {"hold": "loiter", "land": "land", "return": "rtl"}  # "disarm" cuts the motors, "none" does nothing
