"""The fc's pure control math: SMC on the bare chain, gain check, mixer, eq. (13), yaw wrap, tilt limit."""

import math

import numpy as np
import pytest

from quadsitl.common.rotation import euler_from_quat, quat_from_euler
from quadsitl.fc.attitude import body_torque, euler_rates
from quadsitl.fc.controller import limit_tilt
from quadsitl.fc.gains import check_sliding_gains, pole_placement
from quadsitl.fc.mixer import Mixer
from quadsitl.fc.params import ParameterStore
from quadsitl.fc.pd import yaw_accel
from quadsitl.fc.smc import SlidingModeAxis
from quadsitl.fc.trajectory import Cubic
from quadsitl.plant.dynamics import BodyInputs, RigidBody, initial_state
from quadsitl.common.config import ConfigError
from quadsitl.common.scenario import read_scenario
from quadsitl.common.vehicle import load_vehicle


def fly_chain(rho, gamma, seconds=20.0, dt=1e-3, kind="sign"):
    """y'''' = u + gamma(t) with the paper's law tracking the paper's cubic; returns t, s, e1."""
    k1, k2, k3 = pole_placement((-1.0, -1.5, -2.0))
    smc = SlidingModeAxis(k1, k2, k3, rho, kind, 0.05)
    ref = Cubic.paper()
    y = [0.3, 0.0, 0.0, 0.0]  # start 30 cm off the reference
    ts, ss, es = [], [], []
    for i in range(int(seconds / dt)):
        t = i * dt
        r, rd, rdd, rddd = ref.at(t)
        e = (y[0] - r, y[1] - rd, y[2] - rdd, y[3] - rddd)
        out = smc.update(*e)
        snap = out.snap_cmd + gamma(t)
        y = [y[0] + y[1] * dt, y[1] + y[2] * dt, y[2] + y[3] * dt, y[3] + snap * dt]
        ts.append(t)
        ss.append(out.s)
        es.append(e[0])
    return np.array(ts), np.array(ss), np.array(es)


def test_smc_reaches_the_surface_in_finite_time_when_rho_exceeds_L():
    L = 1.0
    rng = np.random.default_rng(0)
    held = rng.uniform(-0.4, 0.4, size=100)
    gamma = lambda t: 0.6 + held[int(t)]  # noqa: E731 - the paper's biased random signal, |gamma| <= L
    t, s, e = fly_chain(1.2, gamma)
    s0 = abs(s[0])
    reach_bound = s0 / (1.2 - L)  # V' <= -|s| (rho - L) gives |s| -> 0 by this time at the latest
    reached = np.nonzero(np.abs(s) < 0.01)[0]
    assert reached.size and t[reached[0]] <= reach_bound
    after = t > reach_bound
    assert np.max(np.abs(s[after])) < 0.01  # and stays in the discrete sliding band
    assert abs(e[-1]) < 0.01  # then the tracking error decays on s = 0


def test_smc_cannot_hold_the_surface_when_rho_is_below_a_biased_disturbance():
    t, s, e = fly_chain(0.4, lambda t: 0.7)
    assert np.all(np.abs(s[t > 5.0]) > 0.5)  # never reaches s = 0
    assert abs(s[-1]) > abs(s[len(s) // 2]) + 2.0  # s grows by (0.7 - 0.4) per second
    assert abs(e[-1]) > 1.0


def test_table_one_gains_are_not_hurwitz_and_defaults_are():
    check = check_sliding_gains(0.8, 0.8, 0.8)
    assert not check.hurwitz
    roots = sorted(check.roots, key=lambda r: r.real)
    assert roots[0].real == pytest.approx(-0.899, abs=1e-3)
    assert roots[1].real == pytest.approx(0.050, abs=1e-3) and abs(roots[1].imag) == pytest.approx(0.942, abs=1e-3)
    assert "NOT Hurwitz" in check.describe() and "s^3 + 0.8 s^2 + 0.8 s + 0.8" in check.describe()
    g = ParameterStore().controller_gains()
    default = check_sliding_gains(g.k1, g.k2, g.k3)
    assert default.hurwitz and all(r.real < 0 for r in default.roots)


def test_parameter_store_refuses_bad_values():
    from quadsitl.common.config import ConfigError

    p = ParameterStore()
    for name, value, msg in [("SMC_RHO", float("nan"), "finite"), ("SMC_RHO", -1.0, "outside"),
                             ("NOPE", 1.0, "unknown parameter"), ("SMC_SWITCH", 1.5, "integer")]:
        with pytest.raises(ConfigError, match=msg):
            p.set(name, value)
    assert p["SMC_RHO"] == 1.2
    with pytest.raises(ConfigError, match=r"fc.params.SMC_K1: .*outside"):
        ParameterStore({"SMC_K1": 1e9})


def test_live_gain_change_reruns_the_gain_check():
    from quadsitl.common.config import ConfigError
    from quadsitl.common.scenario import read_scenario
    from quadsitl.fc.core import make_flight_computer

    fc = make_flight_computer(read_scenario("paper-case1"))
    assert fc.gain_check.hurwitz
    for k in ("SMC_K1", "SMC_K2", "SMC_K3"):
        check = fc.set_param(k, 0.8)
    assert not check.hurwitz and not fc.gain_check.hurwitz
    assert fc.controller.law.gains.k1 == 0.8 and fc.controller.law.smc_f.k3 == 0.8  # reached the controller
    with pytest.raises(ConfigError, match="SMC_RHO"):
        fc.set_param("SMC_RHO", float("inf"))
    assert fc.controller.law.gains.rho == 1.2


@pytest.mark.parametrize("vehicle", ["paper-plus", "px4-quad-x"])
def test_mixer_round_trip_and_thrust_priority(vehicle):
    v = load_vehicle(vehicle)
    mixer = Mixer(v)
    a = v.allocation_matrix()
    want = (11.0, (0.05, -0.08, 0.01))
    out = mixer.mix(*want)
    got = a @ np.array(mixer.thrust_of(out.controls))
    assert got == pytest.approx([want[0], *want[1]], abs=1e-9)
    assert out.torque_scale_rp == 1.0 and out.torque_scale_yaw == 1.0
    # an impossible roll demand: thrust is kept, torque scaled, every control within [0, 1]
    big = mixer.mix(11.0, (50.0, 0.0, 0.0))
    assert all(0.0 <= u <= 1.0 for u in big.controls)
    assert big.thrust_n == pytest.approx(11.0, rel=1e-9)
    assert big.torque_scale_rp < 1.0
    # yaw is the first to give way
    yaw = mixer.mix(11.0, (0.0, 0.0, 5.0))
    assert yaw.torque_scale_yaw < 1.0 and yaw.thrust_n == pytest.approx(11.0, rel=1e-9)


@pytest.mark.parametrize("vehicle", ["paper-plus", "px4-quad-x"])
def test_mixer_modes_under_saturation(vehicle):
    """Near full thrust a roll demand the rotors cannot add on top: thrust priority keeps the collective and
    cuts the roll torque; PX4's airmode off (MIX_MODE 1) lowers the collective and gives the roll torque."""
    from quadsitl.fc.mixer import REDUCE_THRUST, THRUST_PRIORITY

    v = load_vehicle(vehicle)
    mixer = Mixer(v)
    a = v.allocation_matrix()
    arm = max(abs(r.position_frd_m[1]) for r in v.rotors)
    full = mixer.f_max * mixer.n
    ask_t, ask_roll = 0.9 * full, 0.5 * mixer.f_max * arm  # feasible only with less collective
    produced = {}
    for mode in (THRUST_PRIORITY, REDUCE_THRUST):
        out = mixer.mix(ask_t, (ask_roll, 0.0, 0.0), mode)
        assert all(0.0 <= u <= 1.0 for u in out.controls)
        produced[mode] = a @ np.array(mixer.thrust_of(out.controls))
    keep, lower = produced[THRUST_PRIORITY], produced[REDUCE_THRUST]
    assert keep[0] == pytest.approx(ask_t, rel=1e-9) and keep[1] < 0.95 * ask_roll  # thrust kept, roll cut
    assert lower[1] == pytest.approx(ask_roll, rel=1e-6) and lower[0] < ask_t - 0.1  # roll kept, thrust lowered
    assert lower[2] == pytest.approx(0.0, abs=1e-9) and lower[3] == pytest.approx(0.0, abs=1e-9)
    # airmode off never raises the collective: at low thrust a big roll demand is cut, not lifted
    low = mixer.mix(0.05 * full, (ask_roll, 0.0, 0.0), REDUCE_THRUST)
    got = a @ np.array(mixer.thrust_of(low.controls))
    assert got[0] <= 0.05 * full + 1e-9 and got[1] < ask_roll and low.torque_scale_rp < 1.0
    # unsaturated, the two modes are the same mix
    easy = (11.0, (0.05, -0.08, 0.01))
    assert mixer.mix(*easy, REDUCE_THRUST).controls == pytest.approx(mixer.mix(*easy).controls, abs=1e-12)
    # yaw gets room above full thrust, then the collective gives way (PX4's mixYaw)
    yaw = mixer.mix(0.95 * full, (0.0, 0.0, 0.5), REDUCE_THRUST)
    got = a @ np.array(mixer.thrust_of(yaw.controls))
    assert got[3] > 0.0 and got[0] < 0.95 * full and all(u <= 1.0 for u in yaw.controls)


def test_mix_mode_parameter_reaches_the_mixer():
    from quadsitl.fc.core import make_flight_computer

    fc = make_flight_computer(read_scenario("paper-case1", ["fc.params.MIX_MODE=1"]))
    assert fc.params["MIX_MODE"] == 1
    with pytest.raises(ConfigError, match="MIX_MODE"):
        make_flight_computer(read_scenario("paper-case1", ["fc.params.MIX_MODE=2"]))


def test_input_change_eq13_gives_the_commanded_euler_accelerations():
    v = load_vehicle("px4-quad-x")
    body = RigidBody(v)
    j = [float(x) for x in v.inertia_matrix.ravel()]
    roll, pitch, yaw = 0.3, -0.2, 1.0
    s = initial_state((0.0, 0.0, -10.0))
    s[6:10] = quat_from_euler(roll, pitch, yaw)
    s[10:13] = [0.4, -0.7, 0.9]
    eta_dot = euler_rates(roll, pitch, tuple(s[10:13]))
    cmd = (1.5, -2.0, 0.7)
    tau = body_torque(roll, pitch, eta_dot, cmd, j)
    u = BodyInputs(0.0, tau)
    # eta'' numerically from the rigid body itself
    h = 1e-5

    def eta_dot_at(state):
        r, p, _ = euler_from_quat(tuple(state[6:10]))
        return np.array(euler_rates(r, p, tuple(state[10:13])))

    ahead = body.step(list(s), u, h)
    behind = body.step(list(s), u, -h)
    eta_ddot = (eta_dot_at(ahead) - eta_dot_at(behind)) / (2 * h)
    assert eta_ddot == pytest.approx(cmd, abs=1e-4)


def test_yaw_pd_wraps_the_short_way():
    assert yaw_accel(math.radians(179), 0.0, math.radians(-179), 8.0, 16.0) > 0.0  # turn +2 deg, not -358
    assert yaw_accel(math.radians(-179), 0.0, math.radians(179), 8.0, 16.0) < 0.0
    assert abs(yaw_accel(math.pi, 0.0, -math.pi, 8.0, 16.0)) < 1e-9


def test_tilt_limit_bounds_the_predicted_total_tilt():
    lim = math.pi / 6
    h = 0.25
    for state in [(0.4, 0.3, 0.5, 0.2, 30.0, 20.0), (-0.4, 0.0, -1.0, 0.0, -30.0, 0.0), (0.3, -0.3, 0.0, 0.0, 5.0, -5.0)]:
        r, p, rr, pr, ra, pa = state
        ra2, pa2, limited = limit_tilt(r, p, rr, pr, ra, pa, lim, h)
        rp, pp = r + rr * h + 0.5 * ra2 * h * h, p + pr * h + 0.5 * pa2 * h * h
        assert limited
        assert math.acos(math.cos(rp) * math.cos(pp)) == pytest.approx(lim, abs=1e-6)
        # the tilt direction is kept
        r0, p0 = r + rr * h + 0.5 * ra * h * h, p + pr * h + 0.5 * pa * h * h
        assert math.atan2(rp, pp) == pytest.approx(math.atan2(r0, p0), abs=1e-9)
    assert limit_tilt(0.0, 0.0, 0.0, 0.0, 1.0, -1.0, lim, h) == (1.0, -1.0, False)


def test_switching_functions():
    from quadsitl.fc.smc import switch

    assert [switch(s, "sign", 0.1) for s in (-2.0, 0.0, 3.0)] == [-1.0, 0.0, 1.0]
    assert [switch(s, "saturation", 0.1) for s in (-2.0, 0.05, 3.0)] == [-1.0, pytest.approx(0.5), 1.0]
    assert switch(0.1, "tanh", 0.1) == pytest.approx(math.tanh(1.0))
    axis = SlidingModeAxis(3.0, 6.5, 4.5, 1.2, "saturation", 0.5)
    out = axis.update(0.1, 0.0, 0.0, 0.0)
    assert out.s == pytest.approx(0.3) and out.switching == pytest.approx(-1.2 * 0.6)


def test_thrust_effectiveness_learns_the_models_error_and_ignores_what_it_cannot_judge():
    from quadsitl.fc.thrust_effectiveness import ThrustEffectiveness

    rng = np.random.default_rng(5)
    hte = ThrustEffectiveness()
    true_r = 1.2 / 0.9  # a model 20 % heavier than the vehicle, with 10 % less thrust per rotor speed
    for _ in range(1000):  # 4 s at 250 Hz, hover with the accelerometer's noise
        predicted = 9.81 + rng.normal(0.0, 0.5)
        hte.update(true_r * predicted + rng.normal(0.0, 0.07), predicted, 0.004)
    assert hte.r == pytest.approx(true_r, abs=0.005)
    r = hte.r
    hte.update(50.0, 0.2, 0.004)  # almost no thrust asked (on the ground, or falling): not judged
    hte.update(float("nan"), 9.81, 0.004)
    hte.update(9.81, 9.81, 0.0)
    assert hte.r == r
    for _ in range(2000):
        hte.update(40.0, 9.81, 0.004)  # nonsense readings cannot drive it past a factor 2
    assert hte.r == 2.0
