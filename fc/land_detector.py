"""The one land detector (PX4's, simplified), used by the commander and by a scenario's own plan. Pure.

Landed: low (within LANDED_HEIGHT_M of the ground), still (vertical speed under LANDED_SPEED_M_S and not
sliding, under LANDED_XY_SPEED_M_S) and asked to be no higher, all for LANDED_TIME_S without a break.
"""

from __future__ import annotations

import math

LANDED_HEIGHT_M = 0.08
LANDED_SPEED_M_S = 0.15
LANDED_XY_SPEED_M_S = 0.5  # PX4's land detector also wants the vehicle not sliding
LANDED_TIME_S = 0.5


def still(velocity_ned: tuple[float, float, float]) -> bool:
    """Slow enough to be on the ground: vertically and horizontally."""
    return abs(velocity_ned[2]) < LANDED_SPEED_M_S and math.hypot(velocity_ned[0], velocity_ned[1]) < LANDED_XY_SPEED_M_S


class LandDetector:
    def __init__(self) -> None:
        self.since: float | None = None  # when the conditions began to hold

    def reset(self) -> None:
        self.since = None

    def update(self, t: float, low: bool, is_still: bool, asked_down: bool) -> bool:
        """True once the vehicle has been low, still and asked down for LANDED_TIME_S."""
        if not (low and is_still and asked_down):
            self.since = None
            return False
        if self.since is None:
            self.since = t
        return t - self.since >= LANDED_TIME_S
