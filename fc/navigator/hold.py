"""Hold (and Position without sticks): hold where the vehicle stops; DO_REPOSITION moves the hold point."""

from __future__ import annotations

import math

from quadsitl.fc.navigator.base import OK, Answer


class HoldMode:
    """Hold's one request: DO_REPOSITION."""

    def reposition(self, t: float, target_ned: tuple[float, float, float], yaw_rad: float | None) -> Answer:
        """Go to a point and hold there (DO_REPOSITION); NaN on an axis keeps where the vehicle is."""
        denied = self._mode_denied("hold")
        if denied is not None:
            return Answer(False, "Reposition denied: no position estimate")
        self._take_over()
        if not self.armed or self.landed:
            return Answer(False, "Reposition denied: not flying")
        here = self.ref.pos
        target = tuple(h if math.isnan(v) else v for v, h in zip(target_ned, here))
        if yaw_rad is not None and math.isfinite(yaw_rad):
            self.yaw = yaw_rad
        self.mode = "hold"
        self._fly([target], "hold", t)  # type: ignore[list-item]
        return OK
