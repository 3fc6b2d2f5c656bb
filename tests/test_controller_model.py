"""The controller's core derivation, checked by finite differences on the nonlinear model.

PaperController.update works in the heading frame (forward, right) that turns with the yaw. There the
model's horizontal acceleration is a = (-G tan(theta), G tan(phi) sec(theta)), G = c1 + g held over the
tick. The controller writes a, its jerk and the Euler accelerations that give the snap the SMC asks for
in closed form (eq. 21a-b and their derivatives, plus the turning-frame terms). Here the same model is
flown forward and back in time along phi(t), theta(t), psi(t) with the controller's own Euler
accelerations (yaw acceleration 0: the derivation treats the yaw rate as constant over the tick), the
NED acceleration R(psi) a is differentiated numerically, and the result, seen in the heading frame at
t = 0, must be the controller's acceleration, jerk and commanded snap. Breaking any term of the
derivation (checked by removing the yd J a jerk term, the 2 yd J a' snap term, or the tan(phi) tan(theta)
coupling of the roll acceleration) makes these tests fail.
"""

import math

import numpy as np
import pytest

from quadsitl.common.rotation import quat_from_euler
from quadsitl.fc.attitude import euler_rates
from quadsitl.fc.controller import GRAVITY_M_S2, PaperController
from quadsitl.fc.estimator import Estimate
from quadsitl.fc.params import ParameterStore
from quadsitl.fc.trajectory import Reference

GRAVITY = GRAVITY_M_S2  # the g the controller models


def heading_to_ned(psi: float, v: tuple[float, float]) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def ned_to_heading(psi: float, v: np.ndarray) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1]])


CASES = [  # roll, pitch, yaw [rad], body rates FRD [rad/s]
    (0.21, -0.17, 0.7, (0.3, -0.4, 0.25)),
    (-0.3, 0.25, -2.4, (-0.2, 0.5, -0.6)),
    (0.05, 0.4, 3.0, (0.6, 0.1, 0.9)),
]


@pytest.mark.parametrize("roll,pitch,yaw,rates", CASES)
def test_acceleration_jerk_and_snap_inverse_match_the_nonlinear_model(roll, pitch, yaw, rates):
    params = ParameterStore({"ANG_ACC_MAX": 500.0, "TILT_MAX": 1.2})  # no clamp, no tilt limit: the bare inverse
    ctl = PaperController(1.0, [0.03, 0.0, 0.0, 0.0, 0.03, 0.0, 0.0, 0.0, 0.05], params.controller_gains())
    est = Estimate(0, (0.3, -0.2, -2.0), (0.4, 0.1, 0.05), tuple(quat_from_euler(roll, pitch, yaw)), rates, True)
    ref = Reference((0.1, 0.2, -2.1), (0.5, -0.3, 0.0), (0.4, -0.6, 0.1), (0.2, 0.3, 0.0), (-0.5, 0.7, 0.0))
    out = ctl.update(est, ref, yaw)
    assert not out.tilt_limited
    phi0, theta0, psi0 = out.euler
    assert (phi0, theta0, psi0) == pytest.approx((roll, pitch, yaw), abs=1e-12)
    rd, pd, yd = euler_rates(phi0, theta0, rates)
    roll_acc, pitch_acc, _ = out.euler_accel_cmd
    big_g = out.c1 + GRAVITY

    def accel_ned(t: float) -> np.ndarray:
        phi = phi0 + rd * t + 0.5 * roll_acc * t * t
        theta = theta0 + pd * t + 0.5 * pitch_acc * t * t
        psi = psi0 + yd * t
        a_h = (-big_g * math.tan(theta), big_g * math.tan(phi) / math.cos(theta))
        return heading_to_ned(psi, a_h)

    h = 1e-3
    a = [accel_ned(k * h) for k in (-2, -1, 0, 1, 2)]
    jerk = (a[0] - 8 * a[1] + 8 * a[3] - a[4]) / (12 * h)  # fourth-order central differences
    snap = (-a[0] + 16 * a[1] - 30 * a[2] + 16 * a[3] - a[4]) / (12 * h * h)
    # the controller's acceleration and jerk (its errors e3, e4 plus the reference it took off), heading frame
    ref_acc = ned_to_heading(psi0, np.array(ref.acc[:2]))
    ref_jerk = ned_to_heading(psi0, np.array(ref.jerk[:2]))
    model_acc = np.array([out.errors_f[2], out.errors_r[2]]) + ref_acc
    model_jerk = np.array([out.errors_f[3], out.errors_r[3]]) + ref_jerk
    assert model_acc == pytest.approx(ned_to_heading(psi0, a[2]), rel=1e-12, abs=1e-12)
    assert model_jerk == pytest.approx(ned_to_heading(psi0, jerk), rel=1e-7, abs=1e-8)
    # the Euler accelerations it commands give the model the snap the SMC asked for
    asked = np.array([out.smc_f.snap_cmd, out.smc_r.snap_cmd])
    assert abs(asked).max() > 0.1  # a real demand, not a trivial zero
    assert asked == pytest.approx(ned_to_heading(psi0, snap), rel=1e-5, abs=1e-5)


def test_the_check_is_sensitive_to_a_wrong_inverse():
    """The same comparison, with the roll acceleration off by 2 %: the snap no longer matches."""
    roll, pitch, yaw, rates = CASES[0]
    params = ParameterStore({"ANG_ACC_MAX": 500.0, "TILT_MAX": 1.2})
    ctl = PaperController(1.0, [0.03, 0.0, 0.0, 0.0, 0.03, 0.0, 0.0, 0.0, 0.05], params.controller_gains())
    est = Estimate(0, (0.3, -0.2, -2.0), (0.4, 0.1, 0.05), tuple(quat_from_euler(roll, pitch, yaw)), rates, True)
    ref = Reference((0.1, 0.2, -2.1), (0.5, -0.3, 0.0), (0.4, -0.6, 0.1), (0.2, 0.3, 0.0), (-0.5, 0.7, 0.0))
    out = ctl.update(est, ref, yaw)
    rd, pd, yd = euler_rates(roll, pitch, rates)
    roll_acc, pitch_acc, _ = out.euler_accel_cmd
    roll_acc *= 1.02
    big_g = out.c1 + GRAVITY

    def accel_ned(t):
        phi, theta = roll + rd * t + 0.5 * roll_acc * t * t, pitch + pd * t + 0.5 * pitch_acc * t * t
        return heading_to_ned(yaw + yd * t, (-big_g * math.tan(theta), big_g * math.tan(phi) / math.cos(theta)))

    h = 1e-3
    a = [accel_ned(k * h) for k in (-2, -1, 0, 1, 2)]
    snap = ned_to_heading(yaw, (-a[0] + 16 * a[1] - 30 * a[2] + 16 * a[3] - a[4]) / (12 * h * h))
    asked = np.array([out.smc_f.snap_cmd, out.smc_r.snap_cmd])
    assert not np.allclose(asked, snap, rtol=1e-5, atol=1e-5)
