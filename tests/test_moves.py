"""Issue 11, item 3: the fc's own moves are jerk-limited profiles with continuous r, r', r'', r''' (fc/moves.py)."""

import math

import pytest

from quadsitl.fc.moves import Limits, TurningRamp, brake, line, move_to, ramp, smooth_rest_to_rest
from quadsitl.fc.trajectory import Reference
from quadsitl.tools.benchmoves import bench_moves

PX4 = Limits(5.0, 3.0, 1.5, 3.0, 4.0, 3.0, 4.0)  # MPC_XY_VEL_MAX 5 here, PX4's accelerations and MPC_JERK_AUTO
STILL = (0.0, 0.0, 0.0)


def derivative_errors(path, samples: int = 1500) -> list[float]:
    """Largest gap between each derivative a path reports and the central difference of the one below it,
    over the move and across its piece boundaries: zero when r, r', r'', r''' are consistent and continuous."""
    h = 1e-6
    worst = [0.0] * 4
    t0, t1 = path.t0_s + 1e-5, path.end_s + 0.2  # (before t0 a path holds its start state)
    for i in range(samples + 1):
        t = t0 + (t1 - t0) * i / samples
        lo, hi, mid = path.at(t - h), path.at(t + h), path.at(t)
        pairs = ((lo.pos, hi.pos, mid.vel), (lo.vel, hi.vel, mid.acc), (lo.acc, hi.acc, mid.jerk))
        for k, (a, b, d) in enumerate(pairs):
            worst[k] = max(worst[k], max(abs((y - x) / (2 * h) - z) for x, y, z in zip(a, b, d)))
        # the jerk is continuous (its own central difference stays near the snap, bounded, away from steps)
        worst[3] = max(worst[3], max(abs(y - x) for x, y in zip(lo.jerk, hi.jerk)))
    return worst


def peaks(path, samples: int = 3000):
    v = a = j = 0.0
    for i in range(samples + 1):
        r = path.at(path.t0_s + (path.end_s - path.t0_s) * i / samples)
        v = max(v, math.hypot(r.vel[0], r.vel[1]))
        a = max(a, math.hypot(r.acc[0], r.acc[1]))
        j = max(j, math.sqrt(sum(x * x for x in r.jerk)))
    return v, a, j


def test_a_line_is_continuous_to_the_jerk_and_within_the_limits():
    for dist in (0.3, 10.0, 100.0):
        p = line((0.0, 0.0, -5.0), (0.6 * dist, 0.8 * dist, -5.0), 2.0, PX4)
        assert max(derivative_errors(p)) < 1e-3, dist
        v, a, j = peaks(p)
        assert v <= 5.0 * 1.001 and a <= 3.0 * 1.001 and j <= 4.0 * 1.001
        end = p.at(p.end_s + 1.0)
        assert end.pos == pytest.approx((0.6 * dist, 0.8 * dist, -5.0), abs=1e-9) and end.vel == STILL
        assert p.at(2.0).acc == pytest.approx(STILL, abs=1e-12)  # starts with no acceleration step
    ten = line(STILL, (10.0, 0.0, 0.0), 0.0, PX4)
    assert ten.end_s == pytest.approx(5.0, abs=0.01)  # 10 m: peaks at 4 m/s, 3 m/s^2, in 5 s
    far = line(STILL, (100.0, 0.0, 0.0), 0.0, PX4)
    assert far.end_s < 100.0 / 5.0 + 4.0 and peaks(far)[0] == pytest.approx(5.0)  # cruises at the speed limit
    up = line((0.0, 0.0, 0.0), (0.0, 0.0, -30.0), 0.0, PX4)
    assert min(up.at(up.t0_s + k * 0.1).vel[2] for k in range(200)) == pytest.approx(-3.0)  # MPC_Z_VEL_MAX_UP


def test_moves_from_a_moving_reference_start_where_it_is():
    moving = Reference((1.0, 2.0, -5.0), (3.0, 1.0, -0.5), (1.0, 0.5, 0.2), (0.2, -0.1, 0.0))
    for path in (brake(moving, 4.0, PX4), move_to(moving, (0.0, 0.0, -5.0), 4.0, PX4),
                 move_to(moving, (40.0, -10.0, -8.0), 4.0, PX4), ramp(moving, (-2.0, 0.0, 0.0), 4.0, PX4)):
        start = path.at(4.0)
        for got, want in zip(start[:4], moving[:4]):
            assert got == pytest.approx(want, abs=1e-9)
        assert max(derivative_errors(path)) < 1e-3
        _, a, j = peaks(path)
        assert a <= 3.0 * 1.001 and j <= 4.0 * 1.001
    stop = brake(moving, 4.0, PX4)
    assert stop.at(stop.end_s + 1.0).vel == STILL and stop.at(stop.end_s + 1.0).pos == pytest.approx(stop.end)
    back = move_to(moving, (0.0, 0.0, -5.0), 4.0, PX4)
    assert back.at(back.end_s).pos == pytest.approx((0.0, 0.0, -5.0), abs=1e-9)


def test_a_velocity_ramp_reaches_and_keeps_the_setpoint():
    r = ramp(Reference((0.0, 0.0, -5.0), STILL, STILL, STILL), (-2.0, 1.0, 0.0), 0.0, PX4)
    assert r.at(r.end_s + 5.0).vel == (-2.0, 1.0, 0.0)
    assert r.at(r.end_s + 5.0).pos[0] == pytest.approx(r.end[0] - 10.0)
    # 2.24 m/s: the jerk limit sets the time (10/sqrt(3) dv / tau^2 = 4 m/s^3), the acceleration peaks at 2.3 m/s^2
    assert r.end_s == pytest.approx(math.sqrt(10.0 / math.sqrt(3.0) * math.sqrt(5.0) / 4.0), rel=1e-6)
    diagonal = ramp(Reference(STILL, STILL, STILL, STILL), (3.0, 4.0, 0.0), 0.0, PX4)
    for k in range(1, 20):  # the change keeps its direction (a per-axis slew would bend the path)
        v = diagonal.at(k * diagonal.end_s / 20).vel
        assert v[1] / v[0] == pytest.approx(4.0 / 3.0)


def test_a_timed_rest_to_rest_septic():
    p = smooth_rest_to_rest((0.0, 0.0, 0.0), (0.0, 0.0, -5.0), 5.0, 1.0)
    assert p.end_s == 6.0 and p.at(6.0).pos == (0.0, 0.0, -5.0)
    assert max(derivative_errors(p)) < 1e-3
    for t in (1.0, 6.0):
        r = p.at(t)
        assert max(abs(x) for x in (*r.vel, *r.acc, *r.jerk)) < 1e-9


def test_a_turning_ramp_is_continuous_and_ends_on_the_circle():
    moving = Reference((0.0, 0.0, -5.0), (1.0, 0.5, 0.0), (0.3, 0.0, 0.0), (0.0, 0.1, 0.0))
    w = math.radians(30.0)
    turn = TurningRamp(moving, (5.0, 0.0, 0.0), 0.2, w, 1.0, PX4)
    for got, want in zip(turn.at(1.0)[1:4], moving[1:4]):
        assert got == pytest.approx(want, abs=1e-9)  # r' to r''' continuous at the start
    h, t, worst, jump = 1e-4, 1.0, 0.0, 0.0
    prev = turn.at(t)
    while t < turn.end_s + 5.0:
        t += h
        r = turn.at(t)
        for lo, hi, d in ((prev.pos, r.pos, r.vel), (prev.vel, r.vel, r.acc), (prev.acc, r.acc, r.jerk)):
            worst = max(worst, max(abs((b - a) / h - x) for a, b, x in zip(lo, hi, d)))
        jump = max(jump, math.dist(prev.jerk, r.jerk))  # the jerk continuous (the snap may step at the end)
        prev = r
    assert worst < 0.01 and jump < 1e-3  # (one-sided differences: O(h) of the next derivative)
    late = turn.at(t)
    assert math.hypot(*late.vel[:2]) == pytest.approx(5.0) and math.hypot(*late.acc[:2]) == pytest.approx(5.0 * w)


def test_the_vehicle_keeps_to_the_shaped_moves_at_px4s_limits():
    """`quadsitl bench moves` in lockstep: the issue's floor is 0.1 m of lag for a 10 m step at PX4's defaults
    (it was 2 m); every move and velocity change stays within it, and the body-velocity circle is flown."""
    lines: list[str] = []
    lags = bench_moves(echo=lines.append)
    assert lags["goto 10 m step"] < 0.1 and lags["offboard 10 m position step"] < 0.1, lines
    assert max(v for k, v in lags.items() if not k.startswith("circle")) < 0.1, lines
    assert lags["circle radius error"] < 0.2 and lags["circle speed error"] < 0.25, lines  # 9.55 m at 5 m/s
    assert any(line.startswith("largest lag behind the profile") for line in lines)


def _sums_as_first_written(piece, tau):
    """Piece.at_tau as it was first written: powers by repeated products, each term k (k-1) ... c_k tau^(k-n)."""
    out = ([], [], [], [], [])
    for c in piece.coeffs:
        n = len(c)
        pw = [1.0] * n
        for k in range(1, n):
            pw[k] = pw[k - 1] * tau
        p = v = a = j = s = 0.0
        for k in range(n):
            ck = c[k]
            p += ck * pw[k]
            if k >= 1:
                v += k * ck * pw[k - 1]
            if k >= 2:
                a += k * (k - 1) * ck * pw[k - 2]
            if k >= 3:
                j += k * (k - 1) * (k - 2) * ck * pw[k - 3]
            if k >= 4:
                s += k * (k - 1) * (k - 2) * (k - 3) * ck * pw[k - 4]
        for lst, x in zip(out, (p, v, a, j, s)):
            lst.append(x)
    return tuple(tuple(x) for x in out)


def test_a_pieces_written_out_sums_are_its_loops_to_the_bit():
    """at_tau runs generated code (one function per shape of piece); its five sums per axis must be the loops'
    to the bit, for every shape the moves make and through NaN, infinities, signed zeros and subnormals."""
    import random

    from quadsitl.fc.moves import Piece

    rnd = random.Random(3)
    odd = [0.0, -0.0, math.nan, math.inf, -math.inf, 1e300, -1e300, 5e-324]
    for _ in range(5000):
        coeffs = tuple(tuple(rnd.choice(odd) if rnd.random() < 0.05 else rnd.gauss(0.0, 10.0 ** rnd.uniform(-6, 6))
                             for _ in range(rnd.choice([1, 2, 3, 4, 5, 6, 7, 8]))) for _ in range(3))
        piece = Piece(0.0, 1.0, coeffs)
        tau = rnd.choice([0.0, -0.0, rnd.uniform(0.0, 5.0), rnd.uniform(0.0, 1e-3), 1e-300, 1e10, math.nan])
        want = repr(_sums_as_first_written(piece, tau))
        assert repr(tuple(piece.at_tau(tau))) == want, (coeffs, tau)
    import pickle  # a piece (its generated code made again) survives a pickle, as a sweep's worker may need

    again = pickle.loads(pickle.dumps(piece))
    assert again == piece and repr(tuple(again.at_tau(0.3))) == repr(tuple(piece.at_tau(0.3)))
