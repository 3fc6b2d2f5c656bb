"""Reference trajectories: the paper's r(t) and rest-to-rest cubic segments, with derivatives.

The paper's r(t) = a t^2 - b t^3 (eq. 9-12) with a = 0.208, b = 0.00231 is a rest-to-rest cubic of
D = 249.6 m over T = 60 s: a = 3D/T^2, b = 2D/T^3. The same form moves between any two points.
A `Reference` carries position, velocity, acceleration and jerk (the SMC subtracts the jerk from e4).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

PAPER_A = 0.208
PAPER_B = 0.00231
PAPER_T_S = 60.0


class Reference(NamedTuple):
    """A 3-D reference in NED: position, velocity, acceleration, jerk, and snap (the SMC's feed-forward)."""

    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    acc: tuple[float, float, float]
    jerk: tuple[float, float, float]
    snap: tuple[float, float, float] = (0.0, 0.0, 0.0)


_new = tuple.__new__  # _new(T, (...)): NamedTuple T without its Python-level __new__ (every field given, defaults too)
_ZERO3 = (0.0, 0.0, 0.0)


def hold(p: tuple[float, float, float]) -> Reference:
    return _new(Reference, (p, _ZERO3, _ZERO3, _ZERO3, _ZERO3))


@dataclass(frozen=True)
class Cubic:
    """r(t) = a t^2 - b t^3 on [0, T], held at r(T) after; scalar."""

    a: float
    b: float
    duration_s: float

    @classmethod
    def rest_to_rest(cls, distance: float, duration_s: float) -> "Cubic":
        return cls(3.0 * distance / duration_s**2, 2.0 * distance / duration_s**3, duration_s)

    @classmethod
    def paper(cls) -> "Cubic":
        return cls(PAPER_A, PAPER_B, PAPER_T_S)

    def at(self, t: float) -> tuple[float, float, float, float]:
        """(r, r', r'', r''') at time t since the start."""
        if t <= 0.0:
            return 0.0, 0.0, 0.0, 0.0
        if t >= self.duration_s:  # held at the end (the paper's rounded a, b end at 0.012 m/s, not 0)
            t = self.duration_s
            return self.a * t * t - self.b * t * t * t, 0.0, 0.0, 0.0
        return (
            self.a * t * t - self.b * t * t * t,
            2.0 * self.a * t - 3.0 * self.b * t * t,
            2.0 * self.a - 6.0 * self.b * t,
            -6.0 * self.b,
        )


@dataclass(frozen=True)
class Segment:
    """A cubic move from `start` to `start + direction * profile` (NED), per axis scaled."""

    start: tuple[float, float, float]
    delta: tuple[float, float, float]  # per-axis distance multiplying the unit profile
    profile: Cubic  # a profile of distance 1, or the paper's own (delta = 1 on its axes)
    t0_s: float

    @property
    def end_s(self) -> float:
        return self.t0_s + self.profile.duration_s

    def at(self, t: float) -> Reference:
        r, v, a, j = self.profile.at(t - self.t0_s)
        d = self.delta
        s = self.start
        return _new(Reference, (
            (s[0] + d[0] * r, s[1] + d[1] * r, s[2] + d[2] * r),
            (d[0] * v, d[1] * v, d[2] * v),
            (d[0] * a, d[1] * a, d[2] * a),
            (d[0] * j, d[1] * j, d[2] * j),
            _ZERO3,
        ))


def rest_to_rest(start: tuple[float, float, float], end: tuple[float, float, float], duration_s: float, t0_s: float) -> Segment:
    """A rest-to-rest cubic between two NED points."""
    delta = (end[0] - start[0], end[1] - start[1], end[2] - start[2])
    return Segment(start, delta, Cubic.rest_to_rest(1.0, duration_s), t0_s)
