"""What every navigator mode shares: answers, the moves' limits, stopping, holding and flying through targets."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from quadsitl.fc.flight import heading_of
from quadsitl.fc.moves import Limits, Path, brake, move_to
from quadsitl.fc.orbit import Orbit
from quadsitl.fc.trajectory import Reference, hold

SEVERITY_CRITICAL, SEVERITY_WARNING, SEVERITY_NOTICE, SEVERITY_INFO = 2, 4, 5, 6
REBASE_POS_M, REBASE_VEL_M_S = 1.0, 1.0  # reference and vehicle this far apart: a stop or move starts from the vehicle
IN_AIR_HEIGHT_M = 0.3


class Answer(NamedTuple):
    ok: bool
    reason: str = ""
    temporary: bool = False  # refused now, may work soon (MAV_RESULT_TEMPORARILY_REJECTED)


OK = Answer(True)


OK = Answer(True)


@dataclass
class _Leg:
    """A queue of targets the vehicle moves through, then what to do at the end."""

    targets: list[tuple[float, float, float]]
    then: str  # "hold", "land" or "next" (the mission's next item)
    move: Path | None = None
    limits: Limits | None = None  # the moves' limits, when not the MPC_* ones (a landing's descent)



class Navigator:
    """The moves every mode makes (a mixin of fc/commander.py's Commander, on its state)."""

    def _say(self, severity: int, text: str) -> None:
        self.events.append((severity, text))

    def _limits(self, jerk: str = "MPC_JERK_AUTO") -> Limits:
        p = self.params
        return Limits(p["MPC_XY_VEL_MAX"], p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"], p["MPC_ACC_HOR"],
                      p["MPC_ACC_UP_MAX"], p["MPC_ACC_DOWN_MAX"], p[jerk])

    def _home(self) -> tuple[float, float, float]:
        return self.origin if self.origin is not None else (0.0, 0.0, 0.0)

    def _from_vehicle(self) -> None:
        """Where the reference and the vehicle are apart (a position + velocity setpoint far ahead, a move the
        vehicle could not follow), the next stop or move starts from the vehicle's estimated state, as PX4's does."""
        est = self.est
        if est is None or not est.valid or self.landed:
            return
        r = self.ref
        if math.dist(r.pos, est.position_ned) > REBASE_POS_M or math.dist(r.vel, est.velocity_ned) > REBASE_VEL_M_S:
            self.ref = Reference(est.position_ned, est.velocity_ned, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    def _stop_point(self) -> tuple[float, float, float]:
        """Where the reference would come to rest braking at the acceleration limits (itself when still)."""
        self._from_vehicle()
        if all(v == 0.0 for v in self.ref.vel):
            return self.ref.pos
        return brake(self.ref, self.last_t, self._limits()).end

    def _hold_here(self) -> None:
        """Stop where the reference is (braking if it moves) and hold; from the vehicle if the two are apart."""
        self._from_vehicle()
        self.leg = None
        if any(v != 0.0 for v in self.ref.vel) and not self.landed:
            self.leg = _Leg([], "hold", brake(self.ref, self.last_t, self._limits()))

    def _fly(self, targets: list[tuple[float, float, float]], then: str, t: float, limits: Limits | None = None) -> None:
        """Move through `targets`, braking first if the reference is moving, then do `then`."""
        if self.landed:
            self.ref = hold(self.ground_ned)
            self._lift_off()
        self._phase = self.mode
        self._from_vehicle()
        self.leg = _Leg(list(targets), then, limits=limits)
        if any(v != 0.0 for v in self.ref.vel):
            self.leg.move = brake(self.ref, t, self._limits())  # stop, then go: never a loop back
        else:
            self._next_move(t)

    def _next_move(self, t: float) -> None:
        leg = self.leg
        if leg.targets:
            leg.move = move_to(self.ref, leg.targets.pop(0), t, leg.limits or self._limits())
        else:
            leg.move = None

    def _follow_leg(self, t: float) -> Reference:
        leg = self.leg
        if leg.move is not None:
            ref = leg.move.at(t)
            if t < leg.move.end_s:
                return ref
            self.ref = ref
            if leg.targets:
                self._next_move(t)
                return leg.move.at(t)
        ref = hold(leg.move.end if leg.move is not None else self.ref.pos)
        self.ref = ref
        then = leg.then
        self.leg = None
        if then == "land":
            self._land_here(t)
            return self.leg.move.at(t)
        if then == "orbit" and self.orbit_plan is not None:  # on the circle: round it
            c, radius, speed, behaviour, yaw0 = self.orbit_plan
            lim = self._limits()
            self.orbit_path = Orbit.start(c, radius, speed, ref.pos, t, lim.xy_accel, behaviour, yaw0, lim.jerk)
            return self.orbit_path.at(t)
        if then == "next":
            self._mission_arrived(t)
            return self.leg.move.at(t) if self.leg is not None and self.leg.move is not None else ref
        if self.mode == "takeoff":
            self.mode = "hold"
        return ref

    def _keep_heading(self) -> None:
        """On the ground with no scenario yaw: the heading to hold is the one the vehicle has."""
        if not self.yaw_given and self.est is not None and self.est.valid:
            self.yaw = heading_of(self.est)

    def _lift_off(self) -> None:
        self.landed = False
        self.land_detector.reset()
        self.disarm_at = None
