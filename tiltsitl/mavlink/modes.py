"""PX4 flight modes as HEARTBEAT ``custom_mode`` values (docs/mavlink.md).

PX4 packs its mode into the 32-bit ``custom_mode`` as ``main << 16 | sub << 24`` (the low 16 bits
stay zero); only AUTO has sub-modes. MAVSDK, MAVProxy and QGroundControl decode the number this way
when the HEARTBEAT says autopilot PX4. Names follow PX4's (QGroundControl shows AUTO.LOITER as
"Hold"); ``name_of`` and ``parse`` convert between names and numbers. The main and sub-mode numbers
are pymavlink's (``mavutil.PX4_CUSTOM_*``); the packing and the names are this module's.
"""

from __future__ import annotations

from pymavlink import mavutil

MAIN_SHIFT = 16
SUB_SHIFT = 24
_BYTE = 0xFF

# PX4_CUSTOM_MAIN_MODE (px4_custom_mode.h), as pymavlink's mavutil names them
MAIN_MANUAL = mavutil.PX4_CUSTOM_MAIN_MODE_MANUAL
MAIN_ALTCTL = mavutil.PX4_CUSTOM_MAIN_MODE_ALTCTL
MAIN_POSCTL = mavutil.PX4_CUSTOM_MAIN_MODE_POSCTL
MAIN_AUTO = mavutil.PX4_CUSTOM_MAIN_MODE_AUTO
MAIN_ACRO = mavutil.PX4_CUSTOM_MAIN_MODE_ACRO
MAIN_OFFBOARD = mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD
MAIN_STABILIZED = mavutil.PX4_CUSTOM_MAIN_MODE_STABILIZED

# PX4_CUSTOM_SUB_MODE_AUTO
SUB_AUTO_READY = mavutil.PX4_CUSTOM_SUB_MODE_AUTO_READY
SUB_AUTO_TAKEOFF = mavutil.PX4_CUSTOM_SUB_MODE_AUTO_TAKEOFF
SUB_AUTO_LOITER = mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LOITER
SUB_AUTO_MISSION = mavutil.PX4_CUSTOM_SUB_MODE_AUTO_MISSION
SUB_AUTO_RTL = mavutil.PX4_CUSTOM_SUB_MODE_AUTO_RTL
SUB_AUTO_LAND = mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LAND
SUB_AUTO_FOLLOW_TARGET = mavutil.PX4_CUSTOM_SUB_MODE_AUTO_FOLLOW_TARGET

# PX4_CUSTOM_SUB_MODE_POSCTL: the orbit (DO_ORBIT) is a sub-mode of POSCTL
SUB_POSCTL_ORBIT = 1


def custom_mode(main: int, sub: int = 0) -> int:
    """The HEARTBEAT custom_mode of a PX4 main mode and sub-mode."""
    return (main & _BYTE) << MAIN_SHIFT | (sub & _BYTE) << SUB_SHIFT


def split(mode: int) -> tuple[int, int]:
    """custom_mode -> (main, sub)."""
    return (mode >> MAIN_SHIFT) & _BYTE, (mode >> SUB_SHIFT) & _BYTE


MANUAL = custom_mode(MAIN_MANUAL)
ALTCTL = custom_mode(MAIN_ALTCTL)
POSCTL = custom_mode(MAIN_POSCTL)
ACRO = custom_mode(MAIN_ACRO)
OFFBOARD = custom_mode(MAIN_OFFBOARD)            # 393216
STABILIZED = custom_mode(MAIN_STABILIZED)
AUTO_READY = custom_mode(MAIN_AUTO, SUB_AUTO_READY)
TAKEOFF = custom_mode(MAIN_AUTO, SUB_AUTO_TAKEOFF)
HOLD = LOITER = custom_mode(MAIN_AUTO, SUB_AUTO_LOITER)  # 50593792
MISSION = custom_mode(MAIN_AUTO, SUB_AUTO_MISSION)
RTL = custom_mode(MAIN_AUTO, SUB_AUTO_RTL)
LAND = custom_mode(MAIN_AUTO, SUB_AUTO_LAND)
FOLLOW_TARGET = custom_mode(MAIN_AUTO, SUB_AUTO_FOLLOW_TARGET)
ORBIT = custom_mode(MAIN_POSCTL, SUB_POSCTL_ORBIT)

# Canonical name of each mode (what name_of returns).
_NAMES: dict[int, str] = {
    MANUAL: "MANUAL",
    ALTCTL: "ALTCTL",
    POSCTL: "POSCTL",
    ACRO: "ACRO",
    OFFBOARD: "OFFBOARD",
    STABILIZED: "STABILIZED",
    AUTO_READY: "READY",
    TAKEOFF: "TAKEOFF",
    HOLD: "HOLD",
    MISSION: "MISSION",
    RTL: "RTL",
    LAND: "LAND",
    FOLLOW_TARGET: "FOLLOW_TARGET",
    ORBIT: "ORBIT",
}
# Every spelling parse accepts (upper case): the canonical names, PX4's "AUTO.X" forms, and aliases.
_ALIASES: dict[str, int] = {
    **{name: mode for mode, name in _NAMES.items()},
    **{f"AUTO.{name}": mode for mode, name in _NAMES.items() if split(mode)[0] == MAIN_AUTO},
    "LOITER": HOLD,
    "AUTO.LOITER": HOLD,
    "POSITION": POSCTL,
    "ALTITUDE": ALTCTL,
    "RETURN": RTL,
    "AUTO.RETURN": RTL,
    "FOLLOWME": FOLLOW_TARGET,
}


def name_of(mode: int) -> str:
    """The PX4 name of a custom_mode ("OFFBOARD", "HOLD", ...); "CUSTOM(<main>.<sub>)" if unknown."""
    name = _NAMES.get(mode)
    if name is not None:
        return name
    main, sub = split(mode)
    return f"CUSTOM({main}.{sub})"


def parse(name: str) -> int:
    """A mode name (case-insensitive; "HOLD", "LOITER", "AUTO.LOITER", "OFFBOARD", ...) -> custom_mode."""
    try:
        return _ALIASES[name.strip().upper()]
    except KeyError:
        raise ValueError(f"unknown flight mode {name!r}; expected one of {', '.join(sorted(_ALIASES))}") from None
