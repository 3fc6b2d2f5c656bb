"""Shaped moves: jerk-limited profiles with continuous r, r', r'' and r''' (and bounded snap), pure.

The sliding-mode tracker (fc/smc.py) works on position, velocity, acceleration and jerk errors; a
reference whose acceleration or jerk steps kicks its sliding surface. Every move the commander makes
is therefore built from polynomial pieces whose velocity, acceleration and jerk are continuous:

- a velocity change (`ramp`): velocity follows the quintic from (v0, a0, j0) to (v1, 0, 0) over tau, so
  a change asked while the reference accelerates continues from where it is; after tau the velocity
  stays v1. From rest to v1 it is the quintic smoothstep, peak acceleration 15/8 dv/tau and peak jerk
  10/sqrt(3) dv/tau^2;
- a straight line from rest to rest (`line`): ramp up to the cruise speed, cruise, ramp down, the
  cruise speed the highest the speed, acceleration and jerk limits allow on the line's direction
  (the same shape as PX4's jerk-limited VelocitySmoothing, one derivative smoother);
- a move from a moving reference to rest at a point (`move_to`): the septic from the full state (p, v,
  a, j) to (p1, 0, 0, 0), or a brake and then a line, whichever ends sooner.

Limits are PX4's MPC_* parameters: speed per direction, MPC_ACC_HOR, MPC_ACC_UP_MAX, MPC_ACC_DOWN_MAX
and MPC_JERK_AUTO. Every piece's snap is its own derivative: the SMC's r'''' feed-forward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from quadsitl.fc.trajectory import Reference

Vec = tuple[float, float, float]
ZERO: Vec = (0.0, 0.0, 0.0)
SMOOTH_ACC = 15.0 / 8.0  # peak of the quintic smoothstep's first derivative
SMOOTH_JERK = 10.0 / math.sqrt(3.0)  # peak of its second derivative
AT_REST = 1e-9  # |v|, |a|, |j| below this: the reference is at rest
MIN_DURATION_S = 0.02
CHECK_SAMPLES = 48  # samples of a piece checked against the limits (the septic's peaks are not closed-form)


@dataclass(frozen=True)
class Limits:
    """Speed, acceleration and jerk limits of shaped moves (PX4's MPC_* parameters)."""

    xy_speed: float
    up_speed: float
    down_speed: float
    xy_accel: float
    up_accel: float
    down_accel: float
    jerk: float

    def along(self, u: Vec) -> tuple[float, float, float]:
        """The speed, acceleration and jerk allowed along the unit vector `u` (NED)."""
        h, z = math.hypot(u[0], u[1]), u[2]
        zs = self.down_speed if z > 0 else self.up_speed
        za = self.down_accel if z > 0 else self.up_accel
        v = min(self.xy_speed / h if h > 1e-12 else math.inf, zs / abs(z) if abs(z) > 1e-12 else math.inf)
        a = min(self.xy_accel / h if h > 1e-12 else math.inf, za / abs(z) if abs(z) > 1e-12 else math.inf)
        return v, a, self.jerk


@dataclass(frozen=True)
class Piece:
    """Per-axis polynomials in tau = t - t0 on [0, duration]: coefficients of tau^0, tau^1, ..."""

    t0_s: float
    duration_s: float
    coeffs: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]
    # per axis, the coefficients of the position and of its four derivatives (k c_k, k (k-1) c_k, ...), each
    # the product the sums need; and the sums themselves written out for these lengths (_evaluator)
    _terms: tuple = field(init=False, repr=False, compare=False)
    _at: object = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        terms = []
        for c in self.coeffs:
            n = len(c)
            terms.append((c, [k * c[k] for k in range(1, n)], [k * (k - 1) * c[k] for k in range(2, n)],
                          [k * (k - 1) * (k - 2) * c[k] for k in range(3, n)],
                          [k * (k - 1) * (k - 2) * (k - 3) * c[k] for k in range(4, n)]))
        object.__setattr__(self, "_terms", tuple(terms))
        object.__setattr__(self, "_at", _evaluator(tuple(len(c) for c in self.coeffs)))

    def __reduce__(self):  # pickled as what it is made of (its generated evaluator is made again)
        return (Piece, (self.t0_s, self.duration_s, self.coeffs))

    def at_tau(self, tau: float) -> Reference:
        """Position and its four derivatives at tau: per axis, sum_k c_k tau^k and its derivatives."""
        return self._at(tau, self._terms)

    def within(self, lim: Limits, speed_xy: float, speed_z: float) -> bool:
        """Whether the piece keeps within the acceleration and jerk limits (and the given speeds), sampled."""
        for i in range(CHECK_SAMPLES + 1):
            r = self.at_tau(self.duration_s * i / CHECK_SAMPLES)
            if (math.hypot(r.acc[0], r.acc[1]) > lim.xy_accel * 1.001
                    or r.acc[2] < -lim.up_accel * 1.001 or r.acc[2] > lim.down_accel * 1.001
                    or math.sqrt(sum(x * x for x in r.jerk)) > lim.jerk * 1.001
                    or math.hypot(r.vel[0], r.vel[1]) > speed_xy * 1.001 or abs(r.vel[2]) > speed_z * 1.001):
                return False
        return True


@dataclass(frozen=True)
class Path:
    """A move: pieces back to back, then the final velocity kept (zero for a stop)."""

    pieces: tuple[Piece, ...]
    end: Vec  # position at the end of the last piece
    end_vel: Vec = ZERO

    @property
    def t0_s(self) -> float:
        return self.pieces[0].t0_s

    @property
    def end_s(self) -> float:
        last = self.pieces[-1]
        return last.t0_s + last.duration_s

    def at(self, t: float) -> Reference:
        for piece in self.pieces:
            if t < piece.t0_s + piece.duration_s:
                return piece.at_tau(max(t - piece.t0_s, 0.0))
        dt = t - self.end_s
        v = self.end_vel
        return Reference(tuple(p + x * dt for p, x in zip(self.end, v)), v, ZERO, ZERO)  # type: ignore[arg-type]

    def then(self, other: "Path") -> "Path":
        return Path(self.pieces + other.pieces, other.end, other.end_vel)


_EVALUATORS: dict[tuple[int, ...], object] = {}


def _evaluator(lengths: tuple[int, ...]):
    """Piece.at_tau for pieces whose axes have these coefficient counts: per axis and derivative order, the sum
    0.0 + sum_k term_k * tau^k written out (powers by repeated products, terms in ascending order, as a loop
    adds them; tests/test_moves.py holds it to the loop): one generated function per shape, made once."""
    fn = _EVALUATORS.get(lengths)
    if fn is not None:
        return fn
    lines = ["def at(tau, terms):", "    w0 = 1.0"]
    for k in range(1, max(lengths, default=1)):
        lines.append(f"    w{k} = w{k - 1} * tau")
    sums: list[list[str]] = [[] for _ in range(5)]
    for i, n in enumerate(lengths):
        lines.append(f"    t{i} = terms[{i}]")
        for order in range(5):
            count = max(n - order, 0)
            sums[order].append(" + ".join(["0.0"] + [f"t{i}[{order}][{k}] * w{k}" for k in range(count)]))
    lines.append("    return R(" + ", ".join("(" + ", ".join(axis) + ",)" for axis in sums) + ")")
    scope: dict = {"R": Reference}
    exec("\n".join(lines), scope)  # noqa: S102 - our own code, from three small integers
    fn = _EVALUATORS[lengths] = scope["at"]
    return fn


def _ramp_coeffs(p0: float, v0: float, a0: float, j0: float, v1: float, tau: float, a1: float = 0.0) -> tuple[float, ...]:
    """Position coefficients whose velocity is the quintic from (v0, a0, j0) to (v1, a1, 0) over tau."""
    d = v1 - v0 - a0 * tau - 0.5 * j0 * tau * tau
    e = a1 - a0 - j0 * tau
    f = -j0
    x = 10.0 * d - 4.0 * e * tau + 0.5 * f * tau * tau  # c3 tau^3 ... of the velocity polynomial
    y = -15.0 * d + 7.0 * e * tau - f * tau * tau
    z = 6.0 * d - 3.0 * e * tau + 0.5 * f * tau * tau
    c3, c4, c5 = x / tau ** 3, y / tau ** 4, z / tau ** 5
    return (p0, v0, 0.5 * a0, j0 / 6.0, c3 / 4.0, c4 / 5.0, c5 / 6.0)


def _velocity_coeffs(v0: float, a0: float, j0: float, v1: float, tau: float) -> tuple[float, ...]:
    """The velocity quintic of `_ramp_coeffs` itself (its coefficients of tau^0 ... tau^5)."""
    pc = _ramp_coeffs(0.0, v0, a0, j0, v1, tau)
    return tuple(k * pc[k] for k in range(1, len(pc)))


# the septic's end conditions as a linear map: (D, E tau, F tau^2, G tau^3) -> (c4 tau^4, ..., c7 tau^7)
_SEPTIC = ((35.0, -15.0, 2.5, -1.0 / 6.0), (-84.0, 39.0, -7.0, 0.5), (70.0, -34.0, 6.5, -0.5),
           (-20.0, 10.0, -2.0, 1.0 / 6.0))


def _septic_coeffs(p0: float, v0: float, a0: float, j0: float, p1: float, T: float) -> tuple[float, ...]:
    """Position coefficients of the septic from (p0, v0, a0, j0) to (p1, 0, 0, 0) over T."""
    rhs = (p1 - (p0 + v0 * T + 0.5 * a0 * T * T + j0 * T ** 3 / 6.0),
           -(v0 + a0 * T + 0.5 * j0 * T * T) * T,
           -(a0 + j0 * T) * T * T,
           -j0 * T ** 3)
    c = [sum(m * r for m, r in zip(row, rhs)) / T ** (4 + i) for i, row in enumerate(_SEPTIC)]
    return (p0, v0, 0.5 * a0, j0 / 6.0, *c)


def at_rest(ref: Reference) -> bool:
    return all(abs(x) <= AT_REST for x in (*ref.vel, *ref.acc, *ref.jerk))


def ramp(ref: Reference, v1: Vec, t0_s: float, lim: Limits) -> Path:
    """The quickest velocity change from `ref`'s state to `v1` within `lim`; the velocity is kept after."""
    dv = [b - a for a, b in zip(ref.vel, v1)]
    tau = max(_change_time(dv, lim), 1.5 * math.sqrt(sum(x * x for x in ref.acc)) / lim.jerk)
    piece = None
    for _ in range(60):  # an acceleration under way takes longer to bring back: stretch until within the limits
        piece = Piece(t0_s, tau, tuple(_ramp_coeffs(p, v, a, j, w, tau)  # type: ignore[arg-type]
                                       for p, v, a, j, w in zip(ref.pos, ref.vel, ref.acc, ref.jerk, v1)))
        if piece.within(lim, math.inf, math.inf):  # (an acceleration under way may overshoot v1 a little)
            break
        tau *= 1.2
    return Path((piece,), piece.at_tau(tau).pos, tuple(v1))  # type: ignore[arg-type]


def _change_time(dv, lim: Limits) -> float:
    """The shortest quintic smoothstep for the velocity change `dv` from rest within the limits."""
    dxy, dz = math.hypot(dv[0], dv[1]), abs(dv[2])
    return max(SMOOTH_ACC * dxy / lim.xy_accel, SMOOTH_ACC * dz / min(lim.up_accel, lim.down_accel),
               math.sqrt(SMOOTH_JERK * math.sqrt(dxy * dxy + dz * dz) / lim.jerk), MIN_DURATION_S)


class TurningRamp:
    """A velocity change in a frame that turns at a constant rate W: a body-frame velocity setpoint with a yaw
    rate (MAVSDK's `VelocityBodyYawspeed`), which asks for a circle of radius |v| / W.

    In the heading frame the wanted velocity v_b is constant, so one plan follows it without lag: v_h(tau) is
    the quintic from the start to v_b, and in NED, with R = R(psi0 + W tau) and J the quarter turn,

        v = R v_h,  a = R (v_h' + W J v_h),  j = R (v_h'' + 2 W J v_h' - W^2 v_h),
        s = R (v_h''' + 3 W J v_h'' - 3 W^2 v_h' - W^3 J v_h);

    the start state is mapped back the same way, so r' to r''' stay continuous. The position is the velocity
    integrated tick by tick (trapezoid; `at` must be asked at non-decreasing times, as the commander does).
    """

    def __init__(self, ref: Reference, v_body: Vec, yaw0_rad: float, rate_rad_s: float, t0_s: float,
                 lim: Limits) -> None:
        self.yaw0, self.rate, self.t0_s = yaw0_rad, rate_rad_s, t0_s
        self.v_body = tuple(v_body)
        w = rate_rad_s
        vh = _unturn(ref.vel, yaw0_rad)
        ah = _sub(_unturn(ref.acc, yaw0_rad), _quarter(vh, w))
        jh = _sub(_sub(_unturn(ref.jerk, yaw0_rad), _quarter(ah, 2.0 * w)), _scale(vh, -w * w))
        tau = max(_change_time(_sub(v_body, vh), lim), 1.5 * math.sqrt(sum(x * x for x in ref.acc)) / lim.jerk)
        for _ in range(40):
            self.piece = Piece(t0_s, tau, tuple(_velocity_coeffs(v, a, j, g, tau)  # type: ignore[arg-type]
                                                for v, a, j, g in zip(vh, ah, jh, v_body)))
            if self._within(lim):
                break
            tau *= 1.2  # (a turn asking more than MPC_ACC_HOR on the circle itself is flown as it asks)
        self._t, self._pos = t0_s, tuple(ref.pos)
        self._vel = self._derivatives(t0_s)[0]

    @property
    def end_s(self) -> float:
        return self.t0_s + self.piece.duration_s

    def _derivatives(self, t: float) -> tuple[Vec, Vec, Vec, Vec]:
        tau = t - self.t0_s
        if tau < self.piece.duration_s:
            h = self.piece.at_tau(max(tau, 0.0))  # (its "position" is v_h: the piece holds velocities)
            vh, ah, jh, sh = h.pos, h.vel, h.acc, h.jerk
        else:
            vh, ah, jh, sh = self.v_body, ZERO, ZERO, ZERO
        w, yaw = self.rate, self.yaw0 + self.rate * tau
        vel = vh
        acc = _add(ah, _quarter(vh, w))
        jerk = _add(_add(jh, _quarter(ah, 2.0 * w)), _scale(vh, -w * w))
        snap = _add(_add(sh, _quarter(jh, 3.0 * w)), _add(_scale(ah, -3.0 * w * w), _quarter(vh, -w ** 3)))
        return tuple(_turn(x, yaw) for x in (vel, acc, jerk, snap))  # type: ignore[return-value]

    def _within(self, lim: Limits) -> bool:
        for i in range(CHECK_SAMPLES + 1):
            _, a, j, _ = self._derivatives(self.t0_s + self.piece.duration_s * i / CHECK_SAMPLES)
            if math.hypot(a[0], a[1]) > lim.xy_accel * 1.001 or math.sqrt(sum(x * x for x in j)) > lim.jerk * 1.001:
                return False
        return True

    def at(self, t: float) -> Reference:
        vel, acc, jerk, snap = self._derivatives(t)
        if t > self._t:
            dt = t - self._t
            self._pos = tuple(p + 0.5 * (a + b) * dt for p, a, b in zip(self._pos, self._vel, vel))
            self._t, self._vel = t, vel
        return Reference(self._pos, vel, acc, jerk, snap)  # type: ignore[arg-type]


def _turn(v: Vec, yaw: float) -> Vec:
    """Heading frame (forward, right, down) -> NED."""
    c, s = math.cos(yaw), math.sin(yaw)
    return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])


def _unturn(v: Vec, yaw: float) -> Vec:
    return _turn(v, -yaw)


def _quarter(v: Vec, w: float) -> Vec:
    """w J v: the horizontal part turned a quarter (J = [[0, -1], [1, 0]]) and scaled; no vertical part."""
    return (-w * v[1], w * v[0], 0.0)


def _add(a: Vec, b: Vec) -> Vec:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _sub(a: Vec, b: Vec) -> Vec:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _scale(v: Vec, k: float) -> Vec:
    """k v on the horizontal part only (the turn's terms); the vertical part is 0."""
    return (k * v[0], k * v[1], 0.0)


def brake(ref: Reference, t0_s: float, lim: Limits) -> Path:
    """Stop from `ref` (moving, accelerating) as quickly as the limits allow; `end` is where it stops."""
    return ramp(ref, ZERO, t0_s, lim)


def line(start: Vec, end: Vec, t0_s: float, lim: Limits) -> Path:
    """Rest to rest on the straight line: ramp up to cruise, cruise, ramp down (fastest within `lim`)."""
    delta = [b - a for a, b in zip(start, end)]
    dist = math.sqrt(sum(x * x for x in delta))
    if dist < 1e-9:
        return Path((Piece(t0_s, MIN_DURATION_S, tuple((p,) for p in end)),), tuple(end))  # type: ignore[arg-type]
    u = tuple(x / dist for x in delta)
    vmax, amax, jmax = lim.along(u)  # type: ignore[arg-type]

    def ramp_time(vc: float) -> float:
        return max(SMOOTH_ACC * vc / amax, math.sqrt(SMOOTH_JERK * vc / jmax), MIN_DURATION_S)

    vc = vmax
    if vc * ramp_time(vc) > dist:  # never reaches the speed limit: the cruise speed whose ramps cover dist
        lo, hi = 0.0, vmax
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if mid * ramp_time(mid) < dist else (lo, mid)
        vc = lo
    tau = ramp_time(vc)
    cruise = max(dist - vc * tau, 0.0) / vc
    half = 0.5 * vc * tau  # distance of each ramp
    pieces = [Piece(t0_s, tau, tuple(_ramp_coeffs(p, 0.0, 0.0, 0.0, vc * k, tau) for p, k in zip(start, u)))]
    t = t0_s + tau
    if cruise > 1e-9:
        pieces.append(Piece(t, cruise, tuple((p + k * half, vc * k) for p, k in zip(start, u))))
        t += cruise
    s = dist - half  # where the ramp down starts along the line
    pieces.append(Piece(t, tau, tuple(_ramp_coeffs(p + k * s, vc * k, 0.0, 0.0, 0.0, tau) for p, k in zip(start, u))))
    return Path(tuple(pieces), tuple(end))  # type: ignore[arg-type, arg-type]


def septic(ref: Reference, end: Vec, t0_s: float, lim: Limits) -> Path:
    """The quickest septic from `ref`'s full state to rest at `end` within `lim`."""
    d = math.dist(ref.pos, end)
    v = math.sqrt(sum(x * x for x in ref.vel))
    T = max(math.sqrt(7.5 * d / lim.xy_accel), (52.5 * d / lim.jerk) ** (1.0 / 3.0), 2.0 * v / lim.xy_accel,
            MIN_DURATION_S)
    vxy = max(lim.xy_speed, math.hypot(ref.vel[0], ref.vel[1]))
    vz = max(lim.up_speed, lim.down_speed, abs(ref.vel[2]))
    piece = None
    for _ in range(60):
        piece = Piece(t0_s, T, tuple(_septic_coeffs(p, v, a, j, q, T)  # type: ignore[arg-type]
                                     for p, v, a, j, q in zip(ref.pos, ref.vel, ref.acc, ref.jerk, end)))
        if piece.within(lim, vxy, vz):
            break
        T *= 1.2
    return Path((piece,), tuple(end))  # type: ignore[arg-type]


def move_to(ref: Reference, end: Vec, t0_s: float, lim: Limits) -> Path:
    """The move from `ref` to rest at `end`: a line from rest; from a moving reference the septic, or a brake
    and then a line when that ends sooner (a far target asked while moving the other way)."""
    if at_rest(ref):
        return line(ref.pos, end, t0_s, lim)
    direct = septic(ref, end, t0_s, lim)
    stop = brake(ref, t0_s, lim)
    via = stop.then(line(stop.end, end, stop.end_s, lim))
    return direct if direct.end_s <= via.end_s else via


def smooth_rest_to_rest(start: Vec, end: Vec, duration_s: float, t0_s: float) -> Path:
    """The septic from rest to rest in a given time (a scenario's take-off and landing)."""
    coeffs = tuple(_septic_coeffs(p, 0.0, 0.0, 0.0, q, duration_s) for p, q in zip(start, end))
    return Path((Piece(t0_s, duration_s, coeffs),), tuple(end))  # type: ignore[arg-type]
