"""Scenario flight logic: arm, take off, hold, fly the trajectory, hold, land, disarm. Pure.

`ScenarioFlight.update(t_s, estimate)` returns the setpoint for this tick: the phase, whether the
motors are armed, the reference (position, velocity, acceleration, jerk in NED) and the yaw target:
`yaw_deg` when the scenario gives it, else the heading the vehicle has when take-off starts (PX4's way).
The tracked leg is the paper's cubic (or a cubic of its form); take-off and landing are septics from
rest to rest (fc/moves.py), continuous in acceleration and jerk, so they kick no sliding surface.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

from quadsitl.common.config import ConfigError, spec
from quadsitl.common.rotation import euler_from_quat
from quadsitl.fc.estimator import Estimate
from quadsitl.fc.land_detector import LANDED_HEIGHT_M, LandDetector, still
from quadsitl.fc.moves import Path, smooth_rest_to_rest
from quadsitl.fc.trajectory import Cubic, Reference, Segment, hold, rest_to_rest

_new = tuple.__new__  # _new(T, (...)): NamedTuple T without its Python-level __new__ (every field given, defaults too)


@dataclass(frozen=True)
class TrajectoryConfig:
    """The tracked leg: the paper's r(t) on x (Fig. 4), on x and y together, or a general cubic."""

    type: Literal["paper", "paper_xy", "cubic"] = spec("paper")
    to_ned_m: tuple[float, float, float] = spec((20.0, 0.0, 0.0), unit="m", doc="cubic only: displacement")
    duration_s: float = spec(60.0, unit="s", gt=0.0, doc="cubic only (the paper's T is 60 s)")


@dataclass(frozen=True)
class FlightConfig:
    """A scenario's `flight:` section."""

    altitude_m: float = spec(5.0, unit="m", gt=0.2, le=100.0, doc="hold altitude above home")
    arm_delay_s: float = spec(1.0, unit="s", ge=0.0, doc="spin-up time between arming and take-off")
    takeoff_duration_s: float = spec(5.0, unit="s", gt=0.0)
    hold_before_s: float = spec(3.0, unit="s", ge=0.0)
    trajectory: TrajectoryConfig = spec(default_factory=TrajectoryConfig)
    hold_after_s: float = spec(3.0, unit="s", ge=0.0)
    land_duration_s: float = spec(5.0, unit="s", gt=0.0)
    yaw_deg: float | None = spec(
        None, unit="deg", ge=-180.0, le=180.0,
        doc="heading to hold (NED, 0 = north); none (the default): the heading the vehicle has at take-off, as PX4")
    max_duration_s: float = spec(300.0, unit="s", gt=0.0, doc="give up (and land) after this long")
    auto_start: bool = spec(True, doc="fly this plan at once (quadsitl fly); false: wait on the ground for a ground station")

    def __post_init__(self) -> None:
        if self.trajectory.type == "cubic" and all(v == 0.0 for v in self.trajectory.to_ned_m):
            raise ConfigError("trajectory.to_ned_m: a cubic leg needs a non-zero displacement")


Phase = Literal["preflight", "spinup", "takeoff", "hold_before", "trajectory", "hold_after", "land", "landed",
                "ready", "hold", "position", "offboard", "mission", "return", "orbit"]
# the scenario plan's phases, then the ground-commanded modes of fc/commander.py (indices are logged)
PHASES: tuple[Phase, ...] = ("preflight", "spinup", "takeoff", "hold_before", "trajectory", "hold_after", "land", "landed",
                             "ready", "hold", "position", "offboard", "mission", "return", "orbit")

LAND_SINK_M = 0.5  # the landing reference ends this far below the floor, so the vehicle settles
GIVE_UP_AFTER_S = 30.0  # a landing not detected this long after its reference ended: the run is over


def heading_of(est: Estimate) -> float:
    """The estimate's heading (yaw about NED down) [rad]."""
    return euler_from_quat(est.quat)[2]


class AttitudeTarget(NamedTuple):
    """Offboard attitude or rates with thrust (SET_ATTITUDE_TARGET), already checked; None for what is ignored."""

    quat: tuple[float, float, float, float] | None  # body FRD -> NED, [w, x, y, z]
    rates_frd: tuple[float | None, float | None, float | None]  # rad/s per axis
    thrust: float  # collective, a fraction of the rotors' maximum (PX4's normalised thrust)


class Setpoint(NamedTuple):
    phase: Phase
    armed: bool
    ref: Reference
    yaw_rad: float
    trajectory_time_s: float  # time since the trajectory leg began (negative before, held after)
    attitude: AttitudeTarget | None = None  # offboard attitude: the position SMC is bypassed
    yaw_rate_rad_s: float = 0.0  # the heading's rate of turn (orbit, offboard yaw rate): the yaw PD's feed-forward


class ScenarioFlight:
    def __init__(self, cfg: FlightConfig) -> None:
        self.cfg = cfg
        self.phase: Phase = "preflight"
        self.phase_start_s = 0.0
        self.origin = (0.0, 0.0, 0.0)
        self.leg: Segment | Path | None = None
        self.trajectory_start_s = math.inf
        self.land_detector = LandDetector()
        self.yaw_given = cfg.yaw_deg is not None  # else the heading is the vehicle's, taken at take-off
        self.yaw = math.radians(cfg.yaw_deg) if self.yaw_given else 0.0
        self.done = False
        self.gave_up = False  # done without a detected landing
        self._last_ref = hold((0.0, 0.0, 0.0))

    def _enter(self, phase: Phase, t: float, leg: Segment | Path | None = None) -> None:
        self.phase = phase
        self.phase_start_s = t
        self.leg = leg

    def _hold_point(self) -> tuple[float, float, float]:
        return (self.origin[0], self.origin[1], self.origin[2] - self.cfg.altitude_m)

    def _trajectory_leg(self, t: float) -> Segment:
        c = self.cfg.trajectory
        start = self._hold_point()
        if c.type == "paper":
            return Segment(start, (1.0, 0.0, 0.0), Cubic.paper(), t)
        if c.type == "paper_xy":
            return Segment(start, (1.0, 1.0, 0.0), Cubic.paper(), t)
        end = (start[0] + c.to_ned_m[0], start[1] + c.to_ned_m[1], start[2] + c.to_ned_m[2])
        return rest_to_rest(start, end, c.duration_s, t)

    def update(self, t: float, est: Estimate) -> Setpoint:
        c = self.cfg
        elapsed = t - self.phase_start_s
        if not self.yaw_given and self.phase in ("preflight", "spinup") and est.valid:
            self.yaw = heading_of(est)  # on the ground: the heading it has (kept from the start of take-off on)
        if self.phase == "preflight":
            if est.valid:
                self.origin = est.position_ned
                self._last_ref = hold(self.origin)
                self._enter("spinup", t)
        elif self.phase == "spinup" and elapsed >= c.arm_delay_s:
            self._enter("takeoff", t, smooth_rest_to_rest(self.origin, self._hold_point(), c.takeoff_duration_s, t))
        elif self.phase == "takeoff" and t >= self.leg.end_s:
            self._enter("hold_before", t)
        elif self.phase == "hold_before" and elapsed >= c.hold_before_s:
            self.trajectory_start_s = t
            self._enter("trajectory", t, self._trajectory_leg(t))
        elif self.phase == "trajectory" and t >= self.leg.end_s:
            self._enter("hold_after", t)
        elif self.phase == "hold_after" and elapsed >= c.hold_after_s:
            self._begin_landing(t)
        if self.phase not in ("preflight", "land", "landed") and t >= c.max_duration_s:
            self._begin_landing(t)
        if self.phase == "land" and elapsed > c.land_duration_s + GIVE_UP_AFTER_S:
            self._enter("landed", t)  # never came down (diverged, tumbling): stop the motors and end the run
            self.gave_up = True
            self.done = True
        if self.phase == "land":
            low = -est.position_ned[2] + self.origin[2] < LANDED_HEIGHT_M
            if self.land_detector.update(t, low, still(est.velocity_ned), True):
                self._enter("landed", t)
                self.done = True

        if self.leg is not None and self.phase in ("takeoff", "trajectory", "land"):
            ref = self.leg.at(t)
        else:  # holding (or not yet flying): stay where the last reference ended, at rest
            ref = hold(self._last_ref.pos)
        self._last_ref = ref
        armed = self.phase not in ("preflight", "landed")
        return _new(Setpoint, (self.phase, armed, ref, self.yaw, t - self.trajectory_start_s, None, 0.0))

    def _begin_landing(self, t: float) -> None:
        here = self._last_ref.pos
        floor = (here[0], here[1], self.origin[2] + LAND_SINK_M)
        self._enter("land", t, smooth_rest_to_rest(here, floor, self.cfg.land_duration_s, t))
