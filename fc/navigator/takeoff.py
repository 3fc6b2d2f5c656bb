"""Takeoff: climb to MIS_TAKEOFF_ALT (or the altitude asked) above home, then hold."""

from __future__ import annotations

import math

from quadsitl.fc.navigator.base import Answer, OK


class TakeoffMode:
    """Takeoff (NAV_TAKEOFF, the Takeoff mode)."""

    def takeoff(self, t: float, altitude_m: float | None, yaw_rad: float | None = None) -> Answer:
        """Climb to `altitude_m` above home (MIS_TAKEOFF_ALT when None), then hold."""
        denied = self._mode_denied("takeoff")
        if denied is not None:
            return denied
        self._take_over()
        if not self.armed:
            return Answer(False, "Takeoff denied: disarmed")
        alt = self.params["MIS_TAKEOFF_ALT"] if altitude_m is None else altitude_m
        if not 0.5 <= alt <= 500.0:
            return Answer(False, f"Takeoff denied: altitude {alt:.1f} m outside 0.5..500 m")
        here = self._stop_point() if not self.landed else self.ground_ned
        target = (here[0], here[1], min(self._home()[2] - alt, here[2]))  # in the air: climb, never descend
        if yaw_rad is not None and math.isfinite(yaw_rad):
            self.yaw = yaw_rad
        elif self.landed:
            self._keep_heading()  # no yaw asked: climb on the heading it has (in the air: the one it holds)
        self.mode = "takeoff"
        self._fly([target], "hold", t)
        return OK
