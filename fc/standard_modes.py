"""MAVLink's standard modes protocol as PX4 (1.15+) answers it, for QGroundControl 4.4+ and other stations.

A station asks for AVAILABLE_MODES with REQUEST_MESSAGE (435; param2 0: every mode, else the 1-based
index) and gets one message per mode: its standard mode where it has one (MAV_STANDARD_MODE), PX4's
custom mode, properties (NOT_USER_SELECTABLE for a mode only a command enters) and a name for modes that
are not standard. CURRENT_MODE (436) goes out on every mode change and every 2 s, with the mode last
asked for beside the one flown (they differ after a failsafe); AVAILABLE_MODES_MONITOR (437) carries the
set's sequence number (the set never changes here). MAV_CMD_DO_SET_STANDARD_MODE (262) selects a
standard mode. Pure tables and lookups; fc/server.py and fc/ground.py put them on the wire.
"""

from __future__ import annotations

from typing import NamedTuple

from quadsitl.common.mav import mavlink as M
from quadsitl.fc.commander import (PX4_AUTO_LAND, PX4_AUTO_LOITER, PX4_AUTO_MISSION, PX4_AUTO_RTL, PX4_AUTO_TAKEOFF,
                          PX4_OFFBOARD, PX4_ORBIT, PX4_POSCTL)


class ModeInfo(NamedTuple):
    mode: str  # the commander's name for it
    custom_mode: int  # PX4's custom_mode (main << 16 | sub << 24)
    standard_mode: int  # MAV_STANDARD_MODE, NON_STANDARD (0) where there is none
    properties: int  # MAV_MODE_PROPERTY bits
    name: str  # shown by stations for non-standard modes (empty for standard ones, as the spec asks)


AVAILABLE: tuple[ModeInfo, ...] = (  # PX4's mapping of its modes to standard ones
    ModeInfo("position", PX4_POSCTL, M.MAV_STANDARD_MODE_POSITION_HOLD, 0, ""),
    ModeInfo("hold", PX4_AUTO_LOITER, M.MAV_STANDARD_MODE_NON_STANDARD, 0, "Hold"),
    ModeInfo("takeoff", PX4_AUTO_TAKEOFF, M.MAV_STANDARD_MODE_TAKEOFF, 0, ""),
    ModeInfo("land", PX4_AUTO_LAND, M.MAV_STANDARD_MODE_LAND, 0, ""),
    ModeInfo("mission", PX4_AUTO_MISSION, M.MAV_STANDARD_MODE_MISSION, 0, ""),
    ModeInfo("return", PX4_AUTO_RTL, M.MAV_STANDARD_MODE_SAFE_RECOVERY, 0, ""),
    ModeInfo("offboard", PX4_OFFBOARD, M.MAV_STANDARD_MODE_NON_STANDARD, 0, "Offboard"),
    ModeInfo("orbit", PX4_ORBIT, M.MAV_STANDARD_MODE_ORBIT, M.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE, ""),
)
MODES_SEQ = 0  # AVAILABLE_MODES_MONITOR's sequence: the set is fixed
_BY_CUSTOM = {m.custom_mode: m for m in AVAILABLE}
_BY_STANDARD = {m.standard_mode: m for m in AVAILABLE if m.standard_mode != M.MAV_STANDARD_MODE_NON_STANDARD}


def modes_for_index(index: int) -> tuple[ModeInfo, ...] | None:
    """AVAILABLE_MODES' param2: 0 every mode, 1..N one of them; None for an index out of range."""
    if index == 0:
        return AVAILABLE
    if 1 <= index <= len(AVAILABLE):
        return (AVAILABLE[index - 1],)
    return None


def standard_mode_of(custom_mode: int) -> int:
    """The standard mode a custom mode shows as (a failsafe's Descend shows as Land, as PX4 shows it)."""
    info = _BY_CUSTOM.get(custom_mode)
    return info.standard_mode if info is not None else M.MAV_STANDARD_MODE_NON_STANDARD


def mode_for_standard(standard_mode: int) -> str | None:
    """DO_SET_STANDARD_MODE: the commander's mode for a standard mode, None when this vehicle has none."""
    info = _BY_STANDARD.get(standard_mode)
    return info.mode if info is not None else None


def current_mode_fields(custom_mode: int, intended_custom_mode: int) -> tuple[int, int, int]:
    """CURRENT_MODE's fields in pymavlink's order: standard mode, custom mode, the one last asked for."""
    return standard_mode_of(custom_mode), custom_mode, intended_custom_mode


def available_modes_fields(index: int) -> list[tuple]:
    """AVAILABLE_MODES' fields for REQUEST_MESSAGE param2 (0: every mode), in pymavlink's order; [] for none."""
    chosen = modes_for_index(index)
    if chosen is None:
        return []
    return [(len(AVAILABLE), AVAILABLE.index(m) + 1, m.standard_mode, m.custom_mode, m.properties, m.name.encode())
            for m in chosen]
