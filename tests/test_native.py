"""The optional C pieces (common/native.py) against their Python references: the same bits, or the same error.

fc/_control.c is the controller law and the thrust-priority mixer. Inputs are drawn from a seeded generator
over ordinary flight, hard saturation, near-vertical pitch, the tilt limit and every switching function, and
include what a hostile or broken estimate gives: NaN, +/-inf, 1e300, integers, lists. Where the Python raises,
the C path must raise the same (it hands such inputs to the Python).
"""

from __future__ import annotations

import math
import struct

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

    monkeypatch.setenv("QUADSITL_PURE_PYTHON", "1")
    assert native.optional_extension("quadsitl.fc._control") is None
    monkeypatch.setenv("QUADSITL_PURE_PYTHON", "0")
    assert native.pure_python() is False
    assert native.optional_extension("quadsitl.no_such_module") is None
