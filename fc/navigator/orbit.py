"""Orbit (MAV_CMD_DO_ORBIT): fly to the circle, then round it (the circle itself: fc/orbit.py)."""

from __future__ import annotations

import math

from quadsitl.fc.navigator.base import OK, Answer
from quadsitl.fc.orbit import orbit_speed


class OrbitMode:
    """Orbit (DO_ORBIT)."""

    def orbit(self, t: float, centre_ned: tuple[float, float, float], radius_m: float, speed_m_s: float,
              yaw_behaviour: int) -> Answer:
        """DO_ORBIT (fc/orbit.py): fly to the circle, then round it; NaN centre axes: where the vehicle is."""
        if not self.armed or self.landed:
            return Answer(False, "Orbit denied: not flying", temporary=True)
        denied = self._mode_denied("orbit")
        if denied is not None:
            return denied
        self._take_over()
        here = self._stop_point()
        c = tuple(h if math.isnan(v) else v for v, h in zip(centre_ned, here))
        lim = self._limits()
        speed = orbit_speed(speed_m_s, radius_m, lim.xy_speed, lim.xy_accel)
        r = abs(radius_m)
        d = math.hypot(here[0] - c[0], here[1] - c[1])
        toward = (c[0] + r * (here[0] - c[0]) / d, c[1] + r * (here[1] - c[1]) / d) if d > 1e-6 else (c[0] + r, c[1])
        self.mode = "orbit"
        self.orbit_plan = (c, radius_m, speed, yaw_behaviour, self.yaw)
        self.orbit_path = None
        self._fly([(toward[0], toward[1], c[2])], "orbit", t)
        return OK
