"""Land where the vehicle is (braking first), and the blind Descend failsafe (no altitude to land on)."""

from __future__ import annotations

from dataclasses import replace

from quadsitl.fc.flight import LAND_SINK_M
from quadsitl.fc.navigator.base import OK, Answer, SEVERITY_CRITICAL
from quadsitl.fc.trajectory import Reference

DESCEND_PRESS_M_S = 1.0  # landed after a blind descent: asked to sink this much faster than it seems to


class LandMode:
    """Land (NAV_LAND, the Land mode, the Land failsafes) and the blind Descend."""

    def land(self, t: float) -> Answer:
        denied = self._mode_denied("land")
        if denied is not None and self.is_armed:
            return denied
        self._take_over()
        if not self.armed or self.landed:
            self.mode = "land"
            return OK
        self.mode = "land"
        self._land_here(t)
        return OK

    def _land_here(self, t: float) -> None:
        here = self._stop_point()  # brake, then descend: never back past the point where land was asked
        floor = self.ground_ned[2] if self.origin is None else max(self.ground_ned[2], self._home()[2])
        end = (here[0], here[1], floor + LAND_SINK_M)
        self._fly([end], "hold", t, replace(self._limits(), down_speed=self.params["MPC_LAND_SPEED"]))
        self._phase = "land"

    def _descend(self, t: float, text: str) -> str:
        """Switch to the blind descent (PX4's Descend), say why."""
        self._take_over()
        self._say(SEVERITY_CRITICAL, text)
        self.mode = "descend"
        self.leg = None
        self._descend_since = t
        return "descend"

    def _descend_ref(self) -> Reference:
        """Descend: no altitude or position to hold, so the reference follows the estimate (no position
        error) and asks for MPC_LAND_SPEED down and no horizontal motion, held on IMU-propagated velocity.
        Landed, it asks for DESCEND_PRESS_M_S more than the (drifting) estimate's sink: thrust stays low."""
        p, v = self.est.position_ned, self.est.velocity_ned
        zero = (0.0, 0.0, 0.0)
        sink = v[2] + DESCEND_PRESS_M_S if self.landed else self.params["MPC_LAND_SPEED"]
        return Reference(p, (0.0, 0.0, sink), zero, zero)
