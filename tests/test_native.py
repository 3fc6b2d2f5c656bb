"""The optional C pieces (common/native.py) against their Python references: the same bits, or the same error.

fc/_control.c is the controller law and the thrust-priority mixer. Inputs are drawn from a seeded generator
over ordinary flight, hard saturation, near-vertical pitch, the tilt limit and every switching function, and
include what a hostile or broken estimate gives: NaN, +/-inf, 1e300, integers, lists. Where the Python raises,
the C path must raise the same (it hands such inputs to the Python).
"""

from __future__ import annotations

import math
import struct
import sys

import numpy as np
import pytest

from quadsitl.common.native import optional_extension
from quadsitl.common.rotation import quat_from_euler
from quadsitl.common.vehicle import GRAVITY_M_S2, load_vehicle
from quadsitl.fc.controller import ControlOutput, PaperController
from quadsitl.fc.estimator import Estimate
from quadsitl.fc.mixer import Mixer, MixerOutput
from quadsitl.fc.params import ParameterStore
from quadsitl.fc.smc import SmcOutput
from quadsitl.fc.trajectory import Reference

_control = optional_extension("quadsitl.fc._control")
needs_c = pytest.mark.skipif(_control is None, reason="the optional C pieces are not built here")


def bits(value):
    """A result as comparable bits: floats by their IEEE pattern (any NaN is one NaN), containers by item."""
    if isinstance(value, float):
        return "nan" if math.isnan(value) else struct.pack("<d", value)
    if isinstance(value, (tuple, list)):
        return (type(value).__name__, tuple(bits(v) for v in value))
    return (type(value).__name__, value)


def outcome(fn, *args):
    try:
        return "ok", bits(fn(*args))
    except Exception as exc:  # the same error is part of "the same answer"
        return "raised", type(exc).__name__


class Counting:
    """A C module standing in for itself that counts the calls it answered (not None), per function."""

    def __init__(self, module) -> None:
        self.module, self.answered, self.calls = module, {}, {}

    def __getattr__(self, name: str):
        fn = getattr(self.module, name)

        def counted(*args):
            out = fn(*args)
            self.calls[name] = self.calls.get(name, 0) + 1
            self.answered[name] = self.answered.get(name, 0) + (out is not None)
            return out
        return counted


HOSTILE = [math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0, -0.0, 1, 5e-324]


def random_case(rng: np.random.Generator, hostile: bool):
    roll, pitch = rng.normal(0.0, 0.3, 2)
    if rng.random() < 0.1:
        pitch = float(rng.choice([-1.0, 1.0])) * (math.pi / 2 - 10.0 ** -rng.uniform(1, 9))  # near vertical
    q = quat_from_euler(float(roll), float(pitch), float(rng.uniform(-4, 4)))
    scale = 10.0 ** rng.uniform(-3, 2)  # small errors to far off (saturating every limit)
    fields = {
        "pos": tuple(rng.normal(0, scale, 3).tolist()), "vel": tuple(rng.normal(0, scale, 3).tolist()),
        "quat": q, "rates": tuple(rng.normal(0, 1.0, 3).tolist()),
        "rpos": tuple(rng.normal(0, 5, 3).tolist()), "rvel": tuple(rng.normal(0, 2, 3).tolist()),
        "racc": tuple(rng.normal(0, 1, 3).tolist()), "rjerk": tuple(rng.normal(0, 1, 3).tolist()),
        "rsnap": tuple(rng.normal(0, 1, 3).tolist()),
    }
    yaw_ref, yaw_rate_ref = float(rng.uniform(-10, 10)), float(rng.normal(0, 0.5))
    if hostile:
        name = list(fields)[int(rng.integers(len(fields)))]
        values = list(fields[name])
        values[int(rng.integers(len(values)))] = HOSTILE[int(rng.integers(len(HOSTILE)))]
        fields[name] = values if rng.random() < 0.3 else tuple(values)  # a list is an input too
        if rng.random() < 0.2:
            yaw_ref = HOSTILE[int(rng.integers(len(HOSTILE)))]
    est = Estimate(0, fields["pos"], fields["vel"], fields["quat"], fields["rates"], True)
    ref = Reference(fields["rpos"], fields["rvel"], fields["racc"], fields["rjerk"], fields["rsnap"])
    return est, ref, yaw_ref, yaw_rate_ref


def controllers(switching: str, overrides: dict | None = None):
    g = ParameterStore().controller_gains()  # the defaults, then what the case changes
    g.switching = switching
    for k, v in (overrides or {}).items():
        setattr(g, k, v)
    inertia = [0.0123, 0.0, 0.0002, 0.0, 0.0131, 0.0, 0.0002, 0.0, 0.0234]
    return PaperController(1.2, inertia, g, use_c=True), PaperController(1.2, inertia, g, use_c=False)


@needs_c
@pytest.mark.parametrize("switching", ["sign", "saturation", "tanh"])
def test_c_law_gives_the_python_laws_bits(switching):
    c, py = controllers(switching)
    assert c.use_c and not py.use_c
    rng = np.random.default_rng(["sign", "saturation", "tanh"].index(switching))
    limited = fast = 0
    for i in range(6000):
        est, ref, yaw_ref, yaw_rate_ref = random_case(rng, hostile=i % 3 == 0)
        want = outcome(py.update, est, ref, yaw_ref, yaw_rate_ref)
        assert outcome(c.update, est, ref, yaw_ref, yaw_rate_ref) == want, (est, ref, yaw_ref, yaw_rate_ref)
        if want[0] == "ok" and i % 3:
            out = c.update(est, ref, yaw_ref, yaw_rate_ref)
            assert type(out) is ControlOutput and type(out.smc_f) is SmcOutput and type(out.tilt_limited) is bool
            limited += out.tilt_limited
            fast += _control.paper_update(c._consts, est.position_ned, est.velocity_ned, est.quat, est.rates_frd,
                                          ref.pos, ref.vel, ref.acc, ref.jerk, ref.snap, yaw_ref,
                                          yaw_rate_ref) is not None
    assert limited > 100  # the tilt limit's bisection was taken, not only the plain path
    assert fast > 3500  # and the ordinary cases really ran in C


@needs_c
def test_c_law_follows_gain_and_model_changes_and_hands_odd_gains_to_python():
    c, py = controllers("sign")
    rng = np.random.default_rng(7)
    cases = [random_case(rng, hostile=False) for _ in range(200)]
    for ctrl in (c, py):
        g = ctrl.gains
        g.alt_kp, g.k1 = 3.0, 1.5
        ctrl.set_gains(g)
        ctrl.mass_kg = 1.5
        ctrl.inertia = [0.02, 0.0, 0.0, 0.0, 0.02, 0.0, 0.0, 0.0, 0.04]
    for case in cases:
        assert outcome(c.update, *case) == outcome(py.update, *case)
    # SMC_PHI = 0 (refused by the parameter store, reachable in code): Python divides by zero, so must C
    c, py = controllers("saturation", {"boundary": 0.0})
    for case in cases[:20]:
        assert outcome(c.update, *case) == outcome(py.update, *case) == ("raised", "ZeroDivisionError")
    # big_g = c1 + g = 0: the snap inverse divides by zero in Python
    c, py = controllers("sign", {"c1_min": -GRAVITY_M_S2, "c1_max": -GRAVITY_M_S2})
    for case in cases[:20]:
        assert outcome(c.update, *case) == outcome(py.update, *case) == ("raised", "ZeroDivisionError")
    # gains that are not floats (a ControlGains made in code): ints keep the Python's int results and zeros'
    # signs, a string its TypeError; the C leaves them all to the Python
    for odd, want in (({"rho": 0, "yaw_kd": 0, "yaw_kp": 0, "c1_min": -5, "c1_max": 8}, "ok"),
                      ({"alt_kp": "4"}, "raised"), ({"k1": "1"}, "raised")):
        c, py = controllers("sign", odd)
        assert c._consts == ()
        for case in cases[:20]:
            got = outcome(c.update, *case)
            assert got == outcome(py.update, *case) and got[0] == want, (odd, got)


@needs_c
@pytest.mark.parametrize("vehicle", ["paper-plus", "px4-quad-x"])
def test_c_thrust_priority_mixer_gives_the_python_mixers_bits(vehicle):
    v = load_vehicle(vehicle)
    c, py = Mixer(v, use_c=True), Mixer(v, use_c=False)
    assert c.use_c and not py.use_c
    rng = np.random.default_rng(3)
    saturated = 0
    for i in range(8000):
        thrust = float(rng.uniform(-5.0, 60.0))
        torque = tuple(rng.normal(0.0, 10.0 ** rng.uniform(-3, 1), 3).tolist())
        if i % 4 == 0:
            bad = list(torque) + [thrust]
            bad[int(rng.integers(4))] = HOSTILE[int(rng.integers(len(HOSTILE)))]
            thrust, torque = bad[3], tuple(bad[:3])
        want = outcome(py.mix, thrust, torque)
        assert outcome(c.mix, thrust, torque) == want, (thrust, torque)
        if want[0] == "ok":
            out = c.mix(thrust, torque)
            assert type(out) is MixerOutput and type(out.controls) is list
            saturated += out.torque_scale_rp < 1.0 or out.torque_scale_yaw < 1.0
    assert saturated > 500  # the fit and scaling paths were taken


def test_pure_python_switch_is_honoured(monkeypatch):
    from quadsitl.common import native
    from quadsitl.common.fastmav import FastPacker, FastParser
    from quadsitl.plant.dynamics import RigidBody, RotorSet

    v = load_vehicle("paper-plus")
    with native.python_only():  # what objects made inside run
        made = [controllers("sign")[0], Mixer(v, use_c=True), FastParser(use_c=True), FastPacker(1, 1), RigidBody(v),
                RotorSet(v, 0.001)]
        assert not any(m.use_c for m in made)
    if _control is not None:
        assert controllers("sign")[0].use_c and Mixer(v).use_c and FastParser().use_c and RigidBody(v).use_c

    monkeypatch.setenv("QUADSITL_PURE_PYTHON", "1")
    assert native.optional_extension("quadsitl.fc._control") is None
    monkeypatch.setenv("QUADSITL_PURE_PYTHON", "0")
    assert native.pure_python() is False
    assert native.optional_extension("quadsitl.no_such_module") is None


def test_a_flight_with_the_c_pieces_is_the_python_references_flight():
    """The whole short paper flight, in process, both ways: the same metrics to the last bit (wall time aside)."""
    from quadsitl.common.native import python_only
    from quadsitl.tools.fly import flight_metrics
    from tests.test_fly import SHORT

    with python_only():
        reference, _ = flight_metrics("paper-case1", SHORT, 3)
    fast, _ = flight_metrics("paper-case1", SHORT, 3)
    for m in (reference, fast):
        m.pop("wall")
    assert fast == reference
    assert reference["tracking"]["steady"]["samples"] > 1000  # it flew


def test_the_c_results_are_the_objects_python_builds(monkeypatch):
    """The named tuples the C pieces make (allocated as tuple.__new__ allocates one, without its copy) hash as
    their tuples, are tracked by the GC, hold exactly the Python's item types, and leave no reference behind."""
    import gc

    from quadsitl.common import fastmav
    from quadsitl.tools.inprocess import InProcessFlight
    from quadsitl.common.scenario import read_scenario

    if _control is None or fastmav._framing is None:
        pytest.skip("the optional C pieces are not built here")
    f = InProcessFlight.from_scenario(read_scenario("paper-case1", []), 0)
    f.fc.sim_link.send(f.fc.telemetry.heartbeat(f.fc.status()))
    f.plant._handle_incoming()
    for _ in range(1200):  # into the flight: armed, the controller and mixer running
        f.exchange()
    fc = f.fc.fc
    tick = f.fc.last
    mixed = fc.mixer.mix(tick.control.thrust_n, tick.control.torque_frd_nm, fc._pv["MIX_MODE"])
    packer = fastmav.FastPacker(1, 1)
    decoded = [*f.fc.parser.parse(packer.pack("HIL_SENSOR", 7, *[0.5] * 13, 63, 0)),  # a fast type, and one with an array
               *f.plant.parser.parse(packer.pack("HIL_ACTUATOR_CONTROLS", 7, [0.5] * 16, 0, 1))]
    assert [type(m).__name__ for m in decoded] == ["hil_sensor", "hil_actuator_controls"]
    made = [tick.control, tick.control.smc_f, tick.control.smc_r, mixed, fc.battery.state, *decoded]
    assert [type(m).__name__ for m in made[:5]] == ["ControlOutput", "SmcOutput", "SmcOutput", "MixerOutput", "BatteryState"]
    with monkeypatch.context() as m:  # the Python's own objects for the same inputs, to compare item types with
        m.setattr(_control, "paper_update", lambda *a: None)
        m.setattr(_control, "mix_thrust_priority", lambda *a: None)
        reference = [fc.controller.law.update(tick.estimate, tick.setpoint.ref, tick.setpoint.yaw_rad),
                     fc.mixer.mix(tick.control.thrust_n, tick.control.torque_frd_nm, fc._pv["MIX_MODE"])]
    for c, py in zip([tick.control, mixed], reference):
        assert type(c) is type(py) and [type(v) for v in c] == [type(v) for v in py]
    for m in made:
        assert isinstance(m, tuple) and gc.is_tracked(m), m
        try:
            expected = hash(tuple(m))
        except TypeError:  # it holds a list (the mixer's controls): neither hashes
            with pytest.raises(TypeError):
                hash(m)
        else:  # (can fail only where tuples cache their hash: Python 3.14 on)
            assert hash(m) == expected, m
    types = [type(m) for m in made]
    counts = []
    for _ in range(2):  # each instance made is released with it: the same number alive after 300 frames more
        for _ in range(300):
            f.exchange()
            f.plant.parser.parse(packer.pack("HIL_ACTUATOR_CONTROLS", 7, [0.5] * 16, 0, 1))
        gc.collect()
        counts.append([sys.getrefcount(t) for t in types])
    assert counts[0] == counts[1]


def state_bits(obj, names):
    return {n: bits(getattr(obj, n)) for n in names}


_estimation = optional_extension("quadsitl.fc._estimation")


@pytest.mark.skipif(_estimation is None, reason="the optional C pieces are not built here")
def test_c_rate_observer_gives_the_python_observers_bits_and_state(monkeypatch):
    from quadsitl.fc import rate_observer
    from quadsitl.fc.rate_observer import RateObserver

    counted = Counting(rate_observer._estimation)
    monkeypatch.setattr(rate_observer, "_estimation", counted)

    rng = np.random.default_rng(5)
    for tc in (0.0, 0.02):
        c = RateObserver((0.0123, 0.0131, 0.0234), tc, use_c=True)
        py = RateObserver((0.0123, 0.0131, 0.0234), tc, use_c=False)
        for i in range(6000):
            gyro = tuple(rng.normal(0.0, 10.0 ** rng.uniform(-3, 1), 3).tolist())
            dt = float(rng.choice([0.004, 0.004, 0.0039, 0.0, 0.2, -0.004]))
            if i % 7 == 0:
                gyro = tuple(HOSTILE[int(rng.integers(len(HOSTILE)))] if k == i % 3 else g for k, g in enumerate(gyro))
            cmd = tuple(rng.normal(0.0, 0.05, 3).tolist())
            if i % 11 == 0:
                cmd = (1e300, -1e300, 0.0)  # a command whose model acceleration overflows
            c.torque_cmd = py.torque_cmd = cmd
            assert outcome(c.update, gyro, dt) == outcome(py.update, gyro, dt), (i, gyro, dt)
            names = ("torque", "rate", "accel", "p", "started")
            assert state_bits(c, names) == state_bits(py, names), i
            if i % 500 == 0 or not all(math.isfinite(v) for v in c.rate):  # a fault's NaNs must not stay
                for o in (c, py):
                    o.started = False
    assert counted.answered["observe"] > 0.6 * counted.calls["observe"], counted.answered  # the C really ran


@pytest.mark.skipif(_estimation is None, reason="the optional C pieces are not built here")
def test_c_imu_step_gives_the_python_estimators_bits_and_state(monkeypatch):
    from quadsitl.fc import estimator
    from quadsitl.fc.estimator import Estimator, EstimatorConfig, ImuReading

    counted = Counting(estimator._estimation)
    monkeypatch.setattr(estimator, "_estimation", counted)

    rng = np.random.default_rng(8)
    c, py = Estimator(EstimatorConfig()), Estimator(EstimatorConfig())
    py.use_c = False
    assert c.use_c
    t = 0
    names = ("quat", "x", "rates", "time_us", "have_attitude")
    for i in range(6000):
        t += int(rng.choice([4000, 4000, 3999, 0, 60000, -4000]))
        accel = tuple((np.array([0.0, 0.0, -9.80665]) + rng.normal(0, 10.0 ** rng.uniform(-2, 1.5), 3)).tolist())
        gyro = tuple(rng.normal(0, 10.0 ** rng.uniform(-3, 1.5), 3).tolist())
        if i % 9 == 0:
            pick = int(rng.integers(6))
            values = list(accel + gyro)
            values[pick] = HOSTILE[int(rng.integers(len(HOSTILE)))]
            accel, gyro = tuple(values[:3]), tuple(values[3:])
        reading = ImuReading(t, accel, gyro)
        assert outcome(c.on_imu, reading) == outcome(py.on_imu, reading), (i, reading)
        assert state_bits(c, names) == state_bits(py, names), (i, reading)
        assert bits(c.history[-1] if c.history else None) == bits(py.history[-1] if py.history else None), i
        if i % 100 == 0:
            assert bits(list(c.history)) == bits(list(py.history)), i
        if i % 700 == 0 or not all(math.isfinite(v) for v in (*c.quat, *c.x)):  # a restart (a plant's), so a
            c.reset()  # hostile reading's NaNs do not stay
            py.reset()
            py.use_c = False
    assert c.use_c
    for name in ("quat_step", "propagate_ned"):  # the C really ran, on most of the samples
        assert counted.answered[name] > 0.6 * counted.calls[name], (counted.answered, counted.calls)


@pytest.mark.skipif(_estimation is None, reason="the optional C pieces are not built here")
@pytest.mark.parametrize("gps", [False, True])
def test_c_pose_fusion_walks_give_the_python_estimators_bits_and_history(gps, monkeypatch):
    """Delayed poses (or GPS fixes, whose tilt correction turns the stored attitudes the other way) on a moving,
    turning estimate: the attitude corrections over the stored steps and the replay after a position correction
    (fc/_estimation.c's rotate_attitudes and replay; for a pose its comparison before the gates, pose_innovation,
    and after them both walks with the correction between them, pose_correct) leave the same bits everywhere,
    through hostile readings."""
    from quadsitl.common.rotation import quat_from_euler as q_of
    from quadsitl.fc import estimator
    from quadsitl.fc.estimator import Estimator, EstimatorConfig, GpsReading, ImuReading, PoseReading

    counted = Counting(estimator._estimation)
    monkeypatch.setattr(estimator, "_estimation", counted)
    rng = np.random.default_rng(21 + gps)
    c, py = Estimator(EstimatorConfig()), Estimator(EstimatorConfig())
    py.use_c = False
    names = ("quat", "x", "gyro_bias", "time_us", "have_pose", "have_position", "pose_count")
    pending = []
    for k in range(4000):
        t = 4000 * k
        accel = tuple((np.array([0.5, -0.3, -9.80665]) + rng.normal(0, 0.3, 3)).tolist())
        gyro = tuple((np.array([0.01, -0.02, 0.3]) + rng.normal(0, 0.01, 3)).tolist())
        for e in (c, py):
            e.on_imu(ImuReading(t, accel, gyro))
        if k % (25 if gps else 2) == 0:  # the vehicle's truth at t, delivered 12-30 ms late
            s = 4e-3 * k
            pos = (0.25 * s * s, -0.15 * s * s, -5.0 + float(rng.normal(0, 0.02)))
            vel = (0.5 * s, -0.3 * s, float(rng.normal(0, 0.05)))
            if gps:
                m = GpsReading(t, pos, vel, 0.5)
            else:
                m = PoseReading(t, pos, q_of(*rng.normal(0, 0.02, 2).tolist(), 0.3 * s), (vel[0], vel[1], vel[2]))
            if k % 37 == 0:  # hostile: a value only the Python answers, or an outlier the gates refuse
                field = 1 + int(rng.integers(len(m) - 1 - gps))
                bad = list(m[field])
                bad[int(rng.integers(len(bad)))] = HOSTILE[int(rng.integers(len(HOSTILE)))]
                m = m._replace(**{m._fields[field]: tuple(bad)})
            pending.append((t + int(rng.integers(3000, 7500)) * 4, m))
        while pending and pending[0][0] <= t:
            m = pending.pop(0)[1]
            a = outcome(c.on_gps if gps else c.on_pose, m)
            assert a == outcome(py.on_gps if gps else py.on_pose, m), (k, m)
            assert state_bits(c, names) == state_bits(py, names), (k, m)
            assert bits(list(c.history)) == bits(list(py.history)), (k, m)
        if not all(math.isfinite(v) for v in (*c.quat, *c.x)):  # a hostile reading's NaNs must not stay
            c.reset()
            py.reset()
            py.use_c = False
    assert c.use_c
    names = ("rotate_attitudes",) if gps else ("pose_innovation", "pose_correct")  # a pose's in two calls
    for name in names:  # the C really ran, on most of the corrections
        assert counted.answered.get(name, 0) > 0.6 * counted.calls.get(name, 1), (counted.answered, counted.calls)


@pytest.mark.skipif(_estimation is None, reason="the optional C pieces are not built here")
def test_c_pose_walks_leave_what_they_refuse_untouched():
    """Past MAX_REPLAY stored steps, or on an entry that is not the estimator's (a tuple of six with floats), the C
    walks answer None and change nothing: the Python then walks the same history."""
    from collections import deque

    def history(n):
        return deque((4000 * j, (1.0, 0.0, 0.0, 0.0), (0.1 * j,) * 9, (0.0, 0.0, 0.1), 0.004, (0.0, 0.0, -9.8))
                     for j in range(n))

    dq = (0.9999999, 0.0001, 0.0002, 0.0003)
    for h, since in ((history(300), 0), (history(10), 12), (history(10), -1)):
        before = list(h)
        assert _estimation.rotate_attitudes((1.0, 0.0, 0.0, 0.0), h, since, dq, True) is None
        assert _estimation.replay(h, since, [0.0] * 9) is None
        assert list(h) == before
    h = history(10)
    h[7] = (28000, (1.0, 0.0, 0.0, 0.0), (0.0,) * 9, (0.0, 0.0, 1), 0.004, (0.0, 0.0, -9.8))  # an integer acceleration
    before = list(h)
    assert _estimation.replay(h, 2, [0.0] * 9) is None and list(h) == before
    h[7] = (28000, (1.0, 0.0, 0.0, math.nan), (0.0,) * 9, (0.0, 0.0, 0.0), 0.004, (0.0, 0.0, -9.8))
    before = list(h)
    assert _estimation.rotate_attitudes((1.0, 0.0, 0.0, 0.0), h, 2, dq, False) is None and list(h) == before
    assert _estimation.rotate_attitudes((1.0, 0.0, 0.0, 0.0), h, 8, dq, False) is not None  # after the bad one
    assert list(h)[:8] == before[:8] and list(h)[8] != before[8]

    k = ((0.1, 0.01), (0.2, 0.3), (0.01, 0.02))
    bias = [0.001, 0.002, 0.003]

    def pose(h, i, t_us=30000, e=(1e-3, -2e-3, 5e-4), p=(0.5, 0.1, -1.0), kk=k, gain=0.05):
        return _estimation.pose_correct((1.0, 0.0, 0.0, 0.0), h, i, bias, t_us, *e, gain, 0.01, kk, p, (0.1, 0.0, 0.0))

    for h, i in ((history(300), 40), (history(10), 10), (history(10), -1), (history(10), 2.0)):  # past MAX_REPLAY or no index
        before = list(h)
        assert pose(h, i) is None and list(h) == before and bias == [0.001, 0.002, 0.003]
    h = history(10)
    for bad in (dict(t_us=1 << 70), dict(t_us=7.5), dict(e=(math.nan, 0.0, 0.0)), dict(e=(1e300, 0.0, 0.0)),
                dict(p=(math.inf, 0.0, 0.0)), dict(kk=((0.1, 0.01), (0.2, 0.3))), dict(kk=[[0.1, 0.01]] * 3),
                dict(gain=1)):
        before = list(h)
        assert pose(h, 3, **bad) is None and list(h) == before and bias == [0.001, 0.002, 0.003], bad
    h[7] = (28000, (1.0, 0.0, 0.0, 0.0), (0.0,) * 9, (0.0, 0.0, 1), 0.004, (0.0, 0.0, -9.8))  # an integer acceleration
    before = list(h)
    assert pose(h, 2) is None and list(h) == before and bias == [0.001, 0.002, 0.003]
    quat, x = pose(h, 8)  # after the bad one: entries 8 and 9 corrected, the bias moved
    assert list(h)[:8] == before[:8] and list(h)[8][1:3] != before[8][1:3] and list(h)[9][2] == tuple(x)
    assert bias != [0.001, 0.002, 0.003] and quat != (1.0, 0.0, 0.0, 0.0)
    h = history(10)
    before = list(h)
    quat, x = pose(h, None)  # no stored step at the pose's time: the attitude and bias only, as _fuse does nothing
    assert x is None and list(h) == before and quat != (1.0, 0.0, 0.0, 0.0)

    def seen(h, t_us=30000, quat=(1.0, 0.0, 0.0, 0.0), x=None):
        x = [0.0] * 9 if x is None else x
        return _estimation.pose_innovation(h, t_us, quat, x, (0.9998, 0.02, 0.0, 0.0), (1.0, 0.5, 0.0))

    from quadsitl.fc.estimator import Estimator

    h = history(10)
    i, v_ned, ex, ey, ez, att, p_then, v_then = seen(h)
    x = list(h[7][2])
    Estimator._propagate(x, h[7][3], 0.002)  # the step at 28 ms, carried 2 ms: _predicted
    assert i == 7 and p_then == (x[0], x[3], x[6]) and v_then == (x[1], x[4], x[7]) and p_then[0] != 0.7
    assert seen(h, t_us=28000)[0] == 7 and seen(h, t_us=-1)[0] is None and seen(deque())[0] is None
    assert seen(h, t_us=-1)[6] == (0.0, 0.0, 0.0)  # before the first step: the state now, as _predicted
    for bad in (dict(t_us=1 << 70), dict(t_us=30000.0), dict(quat=(1.0, 0.0, 0.0, math.nan)), dict(x=(0.0,) * 9),
                dict(x=[0.0] * 8), dict(x=[0.0] * 8 + [math.inf])):
        before = list(h)
        assert seen(h, **bad) is None and list(h) == before, bad
    h[7] = (28000, (1.0, 0.0, 0.0, 0.0), (0.0,) * 9, (0.0, 0.0, 1), 0.004, (0.0, 0.0, -9.8))  # an integer acceleration
    assert seen(h) is None and seen(h, t_us=24000)[0] == 6  # refused only where the Python reads the bad step
    h[3] = (12000.0, (1.0, 0.0, 0.0, 0.0), (0.0,) * 9, (0.0, 0.0, 0.0), 0.004, (0.0, 0.0, -9.8))  # a float time
    assert seen(h, t_us=24000)[0] == 6 and seen(h, t_us=12000) is None


@needs_c
def test_c_battery_drain_gives_the_python_states(monkeypatch):
    """Battery.step both ways over random controls, times and parameters (ints where PX4 keeps ints, hostile
    values, the linear drain the C leaves to the Python): the same BatteryState bits and the same Battery."""
    from quadsitl.fc import battery
    from quadsitl.fc.battery import Battery
    from quadsitl.fc.params import ParameterStore

    counted = Counting(battery._control)
    monkeypatch.setattr(battery, "_control", counted)
    vehicle = load_vehicle("paper-plus", "vehicle")
    rng = np.random.default_rng(31)
    names = ("consumed_mah", "energy_j", "current_a", "last_us", "state")
    levels, flat = set(), False
    for run in range(60):
        values = dict(ParameterStore({}).values)
        # a few mAh (a plain mapping: the store refuses under 100) runs through every level and flat within the run
        values["BAT1_CAPACITY"] = float(rng.choice([2.0, 5.0, 10.0, 5000.0]))
        if run % 6 == 5:
            values["BAT_EMERGEN_THR"] = 0  # an int threshold: compared as the Python compares it
        if run % 4 == 1:
            values["BAT1_N_CELLS"] = float(values["BAT1_N_CELLS"])  # a plain mapping may hold it as a float
        if run % 4 == 2:
            values["BAT_SIM_IDLE_W"] = int(rng.integers(0, 20))  # an int: the Python keeps it one until armed
        if run % 10 == 3:
            values["SIM_BAT_DRAIN"] = 30.0  # PX4's simulator drain: the Python's
        if run % 10 == 7:
            values["BAT1_CAPACITY"] = 5000  # an int capacity: the Python keeps ints in consumed_mah, the C refuses
        if run % 20 == 9:
            values["BAT1_CAPACITY"] = float(rng.choice([0.0, -0.0]))  # the Python divides by it and raises
        if run % 20 == 13:
            values[str(rng.choice(["BAT_SIM_EFF", "BAT1_R_INTERNAL"]))] = math.nan if run % 40 == 13 else 0.0
        if values["BAT1_CAPACITY"] == 0.0:  # the Python divides by it, from its first state on: the C refuses
            with pytest.raises(ZeroDivisionError):
                Battery(values, vehicle)
            for armed in (True, False):
                assert _control.battery_step(values, vehicle.torque_coefficient_nm_per_rad2_s2, vehicle.max_rotor_speed_rad_s,
                                             0.0, 0.0, 0.0, 0, 4000, [0.5] * 4, armed) is None
            continue
        c, py = Battery(values, vehicle), Battery(dict(values), vehicle)
        py.use_c = False
        if run % 30 == 19:
            for b in (c, py):  # a mapping that lost a key: the Python raises KeyError where it reads it
                del b._values["BAT_CRIT_THR"]
        t = int(rng.integers(-5, 5)) * 1000
        for k in range(300):
            t += int(rng.choice([4000, 4000, 4000, 0, -4000, 8000]))
            u = rng.uniform(-0.2, 1.2, 4).tolist()
            if k % 23 == 0:
                u[int(rng.integers(4))] = HOSTILE[int(rng.integers(len(HOSTILE)))]
            armed = bool(k % 50 != 0)
            assert outcome(c.step, t, u, armed) == outcome(py.step, t, u, armed), (run, k, u)
            assert state_bits(c, names) == state_bits(py, names), (run, k)
            if c.use_c and counted.answered.get("battery_step"):
                levels.add(c.state.level)
                flat = flat or c.consumed_mah == values["BAT1_CAPACITY"] > 0.0
    assert counted.answered["battery_step"] > 0.6 * counted.calls["battery_step"], counted.answered
    assert {0, 1, 2, 3} <= levels and flat  # every level seen on the C's answers, and a pack run flat
    for name, level in (("BAT_EMERGEN_THR", 3), ("BAT_CRIT_THR", 2), ("BAT_LOW_THR", 1)):  # a charge on a threshold
        values = dict(ParameterStore({}).values, BAT1_CAPACITY=10.0, BAT_SIM_IDLE_W=0.0)
        values[name] = 1.0 - 9.0 / 10.0  # the charge left at 9 of 10 mAh, exactly
        c, py = Battery(values, vehicle), Battery(dict(values), vehicle)
        py.use_c = False
        c.consumed_mah = py.consumed_mah = 9.0
        calls = counted.answered["battery_step"]
        assert bits(c.step(0, [0.0] * 4, False)) == bits(py.step(0, [0.0] * 4, False)) and c.state.level == level, name
        assert counted.answered["battery_step"] == calls + 1  # the C answered it


_sensing = optional_extension("quadsitl.plant._sensing")


def _sensor_both_ways(sensor_cls, config_cls, cfg: dict, seed: int, monkeypatch):
    """Two sensors of one configuration and seed, the first on the C pieces (counted), the second on the Python."""
    from dataclasses import replace

    from quadsitl.plant import sensors

    counted = Counting(sensors._sensing)
    monkeypatch.setattr(sensors, "_sensing", counted)
    config = replace(config_cls(), **cfg)
    c, py = (sensor_cls(config, 1000.0, np.random.default_rng(seed), f"sensors.{sensor_cls.name}") for _ in range(2))
    py.use_c = False
    assert c.use_c
    return c, py, counted


@pytest.mark.skipif(_sensing is None, reason="the optional C pieces are not built here")
@pytest.mark.parametrize("cfg", [{}, {"accel_bias_walk_m_s2_sqrt_s": 0.0, "gyro_quantization_rad_s": 0.0},
                                 {"gyro_bias_walk_rad_s_sqrt_s": 0.0, "accel_noise_std_m_s2": 2.0}])
def test_c_imu_measurement_gives_the_python_samples_and_streams(cfg, monkeypatch):
    """Both ways from one seed: the same samples, biases and random streams, across the normals' block ends
    (where the C hands over to the Python's refill) and through hostile truth."""
    from quadsitl.plant.sensors import Imu, ImuConfig, Truth

    c, py, counted = _sensor_both_ways(Imu, ImuConfig, cfg, 4, monkeypatch)
    rng = np.random.default_rng(6)
    state = [0.0] * 13
    for i in range(4000):  # two 2048-normal blocks at 12 draws a sample: several block ends
        state = list(rng.normal(0.0, 1.0, 13).tolist())
        force = tuple(rng.normal(0.0, 10.0, 3).tolist())
        if i % 13 == 0:
            where = int(rng.integers(6))
            bad = HOSTILE[int(rng.integers(len(HOSTILE)))]
            if where < 3:
                force = tuple(bad if k == where else v for k, v in enumerate(force))
            else:
                state[7 + where] = bad
        truth = Truth(state if i % 2 else tuple(state), force)
        assert outcome(c.measure, i, truth) == outcome(py.measure, i, truth), (i, truth)
        assert bits(c.accel_bias) == bits(py.accel_bias) and bits(c.gyro_bias) == bits(py.gyro_bias), i
        assert c.normals.pos == py.normals.pos and c.normals.buf is not py.normals.buf, i
        if i % 100 == 0:  # both streams drew the same blocks
            assert bits(c.normals.buf) == bits(py.normals.buf), i
        if i % 500 == 0 or not all(math.isfinite(v) for v in (*c.accel_bias, *c.gyro_bias)):  # a fault's NaN
            for imu in (c, py):  # in a bias would otherwise stay
                imu.accel_bias[:] = imu.gyro_bias[:] = [0.0, 0.0, 0.0]
    assert counted.answered["imu_measure"] > 0.8 * counted.calls["imu_measure"], counted.answered


@pytest.mark.skipif(_sensing is None, reason="the optional C pieces are not built here")
@pytest.mark.parametrize("cfg", [{}, {"attitude_noise_std_rad": 0.0, "position_quantization_m": 0.0},
                                 {"attitude_noise_std_rad": 1e-14, "position_quantization_m": 0.01},
                                 {"velocity_noise_std_m_s": 0.3, "rate_noise_std_rad_s": 0.0}])
def test_c_odometry_measurement_gives_the_python_samples_and_streams(cfg, monkeypatch):
    """Odometry (motion capture) both ways from one seed: the same samples and random streams, across the
    normals' block ends and through hostile truth (the small-angle branch of the noise rotation too)."""
    from quadsitl.plant.sensors import Odometry, OdometryConfig, Truth

    c, py, counted = _sensor_both_ways(Odometry, OdometryConfig, cfg, 8, monkeypatch)
    rng = np.random.default_rng(9)
    for i in range(3000):  # 12 draws a sample: several 2048-normal block ends
        state = rng.normal(0.0, 3.0, 13).tolist()
        q = np.array(state[6:10])
        state[6:10] = (q / np.linalg.norm(q)).tolist()
        if i % 11 == 0:
            state[int(rng.integers(13))] = HOSTILE[int(rng.integers(len(HOSTILE)))]
        truth = Truth(state if i % 2 else tuple(state), None)
        assert outcome(c.measure, i, truth) == outcome(py.measure, i, truth), (i, truth)
        assert c.normals.pos == py.normals.pos, i
        if i % 100 == 0:
            assert bits(c.normals.buf) == bits(py.normals.buf), i
    assert counted.answered["odometry_measure"] > 0.8 * counted.calls["odometry_measure"], counted.answered
    state = [0.0] * 6 + [1.0, 0.0, 0.0, 0.0] + [0.0] * 3
    for pos in (sys.maxsize - 5, sys.maxsize, -1, len(c.normals.buf) - 11):  # past the block (or an overflow of pos + 12)
        assert _sensing.odometry_measure(c.normals.buf, pos, state, 0.001, 0.0, 0.001, 0.01, 0.005) is None, pos


_wire = optional_extension("quadsitl.plant._wire")


@pytest.mark.skipif(_wire is None, reason="the optional C pieces are not built here")
def test_c_ground_truth_message_is_the_python_encoders_bytes(monkeypatch):
    """HIL_STATE_QUATERNION of random and hostile true states: the same frame both ways, or the same error
    (round() of NaN or inf, struct's range of 'i' and 'f')."""
    from quadsitl.common.fastmav import FastPacker
    from quadsitl.common.geodesy import Home
    from quadsitl.plant import wire
    from quadsitl.plant.wire import WireEncoder

    counted = Counting(wire._wire)
    monkeypatch.setattr(wire, "_wire", counted)
    for home in (Home(), Home(-33.9, 151.2, 12.0)):
        c, py = WireEncoder(FastPacker(1, 51), home, use_c=True), WireEncoder(FastPacker(1, 51), home, use_c=False)
        assert c.use_c and not py.use_c
        rng = np.random.default_rng(12)
        for i in range(5000):
            state = rng.normal(0.0, 10.0 ** rng.uniform(-2, 4), 13).tolist()
            sf = tuple(rng.normal(0.0, 10.0 ** rng.uniform(-1, 5), 3).tolist())
            t = int(rng.integers(0, 2**40))
            if i % 5 == 0:
                extreme = [*HOSTILE, 1e38, 4e38, 3e5, 2.2e6, 1e15, -1e16]
                where = int(rng.integers(16))
                bad = extreme[int(rng.integers(len(extreme)))]
                if where < 13:
                    state[where] = bad
                else:
                    sf = tuple(bad if k == where - 13 else v for k, v in enumerate(sf))
            if i % 97 == 0:
                t = -1  # struct's 'Q' refuses it
            if i % 50 == 1:  # exact halves: round() goes to even (12.5 -> 12, 37.5 -> 38, -12.5 -> -12)
                state[3:6] = [0.125, 0.375, -0.125]
            assert outcome(c.ground_truth, t, state, sf) == outcome(py.ground_truth, t, state, sf), (i, t, state, sf)
            assert c.packer.seq == py.packer.seq
    assert counted.answered["state_quaternion_payload"] > 0.7 * counted.calls["state_quaternion_payload"]
