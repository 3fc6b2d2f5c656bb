"""Return: climb to RTL_RETURN_ALT, fly over home or the nearest rally point (RTL_TYPE), land there."""

from __future__ import annotations

import math

from quadsitl.fc.navigator.base import OK, Answer


class ReturnMode:
    """Return (NAV_RETURN_TO_LAUNCH, the Return mode and failsafes) and the rally points it may use."""

    def return_to_launch(self, t: float) -> Answer:
        denied = self._mode_denied("return")
        if denied is not None and self.is_armed:
            return denied
        self._take_over()
        self.mode = "return"
        if not self.armed or self.landed:
            return OK
        here = self._stop_point()
        self._fly(self._return_path(here), "land", t)
        return OK

    def _return_path(self, here: tuple[float, float, float]) -> list[tuple[float, float, float]]:
        """Return: climb to at least RTL_RETURN_ALT above home, fly over the destination (home, or with RTL_TYPE 0
        the nearest of home and the rally points), then land there."""
        home = self._home()
        dest = home
        if self.params["RTL_TYPE"] == 0 and self.rally:
            dest = min((home, *self.rally), key=lambda p: math.hypot(p[0] - here[0], p[1] - here[1]))
        alt = max(self.params["RTL_RETURN_ALT"], home[2] - here[2])
        z = home[2] - alt
        return [(here[0], here[1], z), (dest[0], dest[1], z)]

    def set_rally(self, points: tuple[tuple[float, float, float], ...]) -> None:
        self.rally = tuple(points)
