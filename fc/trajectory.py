"""Reference trajectories: the paper's r(t) and rest-to-rest cubic segments, with derivatives.

The paper's r(t) = a t^2 - b t^3 (eq. 9-12) with a = 0.208, b = 0.00231 is a rest-to-rest cubic of
D = 249.6 m over T = 60 s: a = 3D/T^2, b = 2D/T^3. The same form moves between any two points.
A `Reference` carries position, velocity, acceleration and jerk (the SMC subtracts the jerk from e4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

PAPER_A = 0.208
PAPER_B = 0.00231
PAPER_T_S = 60.0


class Reference(NamedTuple):
    """A 3-D reference in NED: position, velocity, acceleration, jerk."""

    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    acc: tuple[float, float, float]
    jerk: tuple[float, float, float]


def hold(p: tuple[float, float, float]) -> Reference:
    return Reference(p, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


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
        return Reference(
            (s[0] + d[0] * r, s[1] + d[1] * r, s[2] + d[2] * r),
            (d[0] * v, d[1] * v, d[2] * v),
            (d[0] * a, d[1] * a, d[2] * a),
            (d[0] * j, d[1] * j, d[2] * j),
        )


def rest_to_rest(start: tuple[float, float, float], end: tuple[float, float, float], duration_s: float, t0_s: float) -> Segment:
    """A rest-to-rest cubic between two NED points."""
    delta = (end[0] - start[0], end[1] - start[1], end[2] - start[2])
    return Segment(start, delta, Cubic.rest_to_rest(1.0, duration_s), t0_s)


def shortest_duration(distance: float, max_speed: float, max_accel: float) -> float:
    """Shortest T of a rest-to-rest cubic over `distance` within speed and acceleration limits.

    Peak speed 1.5 D/T (at T/2), peak acceleration 6 D/T^2 (at the ends).
    """
    d = abs(distance)
    if d == 0.0:
        return 0.0
    return max(1.5 * d / max_speed, (6.0 * d / max_accel) ** 0.5)


@dataclass(frozen=True)
class Move:
    """A cubic from a moving start (position and velocity) to rest at `end`, per axis (NED).

    p(tau) = p0 + v0 tau + c2 tau^2 + c3 tau^3 with p(T) = end and p'(T) = 0: the rest-to-rest cubic
    when v0 = 0, and a constant-deceleration stop when end = p0 + v0 T / 2. Velocity is continuous at
    the start, so switching from a moving reference to a move does not kick the sliding surface.
    """

    start: tuple[float, float, float]
    start_vel: tuple[float, float, float]
    end: tuple[float, float, float]
    t0_s: float
    duration_s: float

    @property
    def end_s(self) -> float:
        return self.t0_s + self.duration_s

    def at(self, t: float) -> Reference:
        tau = min(max(t - self.t0_s, 0.0), self.duration_s)
        T = self.duration_s
        pos, vel, acc, jerk = [], [], [], []
        for p0, v0, p1 in zip(self.start, self.start_vel, self.end):
            if T <= 0.0:
                pos.append(p1), vel.append(0.0), acc.append(0.0), jerk.append(0.0)
                continue
            c2 = (3.0 * (p1 - p0) - 2.0 * v0 * T) / (T * T)
            c3 = (-2.0 * (p1 - p0) + v0 * T) / (T * T * T)
            moving = tau < T
            pos.append(p0 + v0 * tau + c2 * tau * tau + c3 * tau * tau * tau)
            vel.append(v0 + 2.0 * c2 * tau + 3.0 * c3 * tau * tau if moving else 0.0)
            acc.append(2.0 * c2 + 6.0 * c3 * tau if moving else 0.0)
            jerk.append(6.0 * c3 if moving else 0.0)
        return Reference(tuple(pos), tuple(vel), tuple(acc), tuple(jerk))  # type: ignore[arg-type]

    def peak_accel(self) -> tuple[float, float]:
        """Largest |acceleration| (horizontal norm, vertical): at one end of the cubic."""
        a, b = self.at(self.t0_s).acc, self.at(self.end_s - 1e-9).acc
        return max(math.hypot(a[0], a[1]), math.hypot(b[0], b[1])), max(abs(a[2]), abs(b[2]))


@dataclass(frozen=True)
class Limits:
    """Speed and acceleration limits of shaped moves (PX4's MPC_* parameters)."""

    xy_speed: float
    up_speed: float
    down_speed: float
    xy_accel: float
    z_accel: float


def move_to(ref: Reference, end: tuple[float, float, float], t0_s: float, lim: Limits) -> Move:
    """The shortest `Move` from `ref` (where it is and how fast it goes) to rest at `end` within `lim`."""
    dxy = math.hypot(end[0] - ref.pos[0], end[1] - ref.pos[1])
    dz = end[2] - ref.pos[2]
    T = max(shortest_duration(dxy, lim.xy_speed, lim.xy_accel),
            shortest_duration(dz, lim.down_speed if dz > 0 else lim.up_speed, lim.z_accel), 0.05)
    for _ in range(40):  # a moving start may need longer than rest-to-rest: stretch until within limits
        m = Move(ref.pos, ref.vel, end, t0_s, T)
        axy, az = m.peak_accel()
        if axy <= lim.xy_accel * 1.001 and az <= lim.z_accel * 1.001:
            return m
        T *= 1.15
    return m


def brake(ref: Reference, t0_s: float, lim: Limits) -> Move:
    """Stop from `ref` at constant deceleration within `lim` (a hold entered while moving)."""
    vxy, vz = math.hypot(ref.vel[0], ref.vel[1]), abs(ref.vel[2])
    T = max(vxy / lim.xy_accel, vz / lim.z_accel, 0.05)
    end = tuple(p + v * T / 2.0 for p, v in zip(ref.pos, ref.vel))
    return Move(ref.pos, ref.vel, end, t0_s, T)  # type: ignore[arg-type]
