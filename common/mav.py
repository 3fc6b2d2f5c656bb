"""The MAVLink codec every part uses: pymavlink's generated MAVLink 2 `development` dialect.

`development` is `common` plus the messages still in review, among them the standard modes protocol
(AVAILABLE_MODES, CURRENT_MODE) that PX4 1.15 and QGroundControl 4.4 use; PX4 builds with it too.

pymavlink defaults to MAVLink 1 and reads that choice from the environment at import time, so this
module sets MAVLINK20 before the import; every part imports the dialect from here.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import development as mavlink  # noqa: E402

# Identities on the links (docs/design.md): the fc is system 1 component 1 (MAV_COMP_ID_AUTOPILOT1).
FC_SYSTEM, FC_COMPONENT = 1, mavlink.MAV_COMP_ID_AUTOPILOT1
PLANT_SYSTEM, PLANT_COMPONENT = 1, 51  # the simulator, as a separate component of system 1
BRIDGE_SYSTEM, BRIDGE_COMPONENT = 1, 191  # MAV_COMP_ID_ONBOARD_COMPUTER-style router slot


def codec(system: int, component: int) -> mavlink.MAVLink:
    """A MAVLink 2 encoder/parser with robust parsing (bad bytes become BAD_DATA, never exceptions)."""
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    mav.robust_parsing = True
    return mav


def wire_int(value: float, lo: int = -32767, hi: int = 32767) -> int:
    """Round a value into the integer range a MAVLink field carries (int16 by default); NaN gives 0."""
    if value != value:
        return 0
    return lo if value < lo else hi if value > hi else round(value)


def param_int(value: float, lo: int, hi: int) -> int | None:
    """A command parameter that must be a whole number in [lo, hi] (a message id, a stream id), or None.

    COMMAND_LONG carries every parameter as a float: NaN, +/-inf, 1e30 and 3.5 all arrive here.
    """
    if not (lo <= value <= hi) or value != int(value):  # NaN fails the first test; inf the first too
        return None
    return int(value)
