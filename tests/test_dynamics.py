"""Rigid-body and rotor physics against closed-form answers."""

import math

import numpy as np
import pytest

from quadsitl.plant.dynamics import BodyInputs, RigidBody, RotorSet, initial_state
from quadsitl.common.vehicle import GRAVITY_M_S2, load_vehicle


@pytest.fixture
def vehicle():
    return load_vehicle("paper-plus")


def run(body, s, u, dt, n):
    for _ in range(n):
        s = body.step(s, u, dt)
    return s


def test_free_fall_matches_closed_form(vehicle):
    body = RigidBody(vehicle)
    s = run(body, initial_state((0.0, 0.0, -100.0)), BodyInputs(), 0.001, 1000)
    assert s[5] == pytest.approx(GRAVITY_M_S2 * 1.0, rel=1e-9)
    assert s[2] == pytest.approx(-100.0 + 0.5 * GRAVITY_M_S2, rel=1e-9)
    assert s[0] == s[1] == 0.0


def test_hover_is_an_equilibrium(vehicle):
    body = RigidBody(vehicle)
    rotors = RotorSet(vehicle, 0.001)
    w = vehicle.hover_control * vehicle.max_rotor_speed_rad_s
    rotors.speed_rad_s = [w] * 4
    thrust, moment = rotors.wrench()
    assert thrust == pytest.approx(vehicle.mass_kg * GRAVITY_M_S2, rel=1e-12)
    assert moment == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    s = run(body, initial_state((0.0, 0.0, -10.0)), BodyInputs(thrust, moment), 0.001, 5000)
    assert s[2] == pytest.approx(-10.0, abs=1e-9)
    assert max(abs(v) for v in s[3:6]) < 1e-9


def test_moment_gives_angular_acceleration_through_inertia():
    from dataclasses import replace

    base = load_vehicle("px4-quad-x")
    v = replace(base, inertia_products_kgm2=(0.002, -0.001, 0.0015))
    body = RigidBody(v)
    m = (0.01, -0.02, 0.005)
    d = body.derivative(initial_state((0.0, 0.0, -5.0)), BodyInputs(0.0, m))
    expected = np.linalg.solve(v.inertia_matrix, np.array(m))
    assert d[10:13] == pytest.approx(expected.tolist(), rel=1e-12)


def test_gyroscopic_coupling_is_w_cross_jw(vehicle):
    body = RigidBody(vehicle)
    s = initial_state((0.0, 0.0, -5.0))
    s[10:13] = [1.0, 2.0, 0.5]
    j = vehicle.inertia_matrix
    w = np.array(s[10:13])
    expected = np.linalg.solve(j, -np.cross(w, j @ w))
    assert body.derivative(s, BodyInputs())[10:13] == pytest.approx(expected.tolist(), rel=1e-12)


@pytest.mark.parametrize("roll, pitch", [(0.02, 0.0), (0.0, 0.03), (-0.015, 0.025)])
def test_small_angle_translation_agrees_with_eq7(vehicle, roll, pitch):
    """Eq. (7) in NED/FRD with h = -z: x'' = -u sin(theta)/m, y'' = u sin(phi)cos(theta)/m, h'' = u c c/m - g."""
    from quadsitl.common.rotation import quat_from_euler

    body = RigidBody(vehicle)
    u = 11.0
    s = initial_state((0.0, 0.0, -5.0))
    s[6:10] = quat_from_euler(roll, pitch, 0.0)
    d = body.derivative(s, BodyInputs(u))
    m = vehicle.mass_kg
    assert d[3] == pytest.approx(-u * math.sin(pitch) / m, abs=u / m * 1e-3)
    assert d[4] == pytest.approx(u * math.sin(roll) * math.cos(pitch) / m, abs=u / m * 1e-3)
    assert -d[5] == pytest.approx(u * math.cos(roll) * math.cos(pitch) / m - GRAVITY_M_S2, abs=1e-9)


def test_motor_lag_step_response_is_first_order(vehicle):
    dt = 0.001
    rotors = RotorSet(vehicle, dt)
    target = 800.0
    tau = vehicle.motor_time_constant_up_s
    n = int(round(tau / dt))
    for _ in range(n):
        rotors.advance([target] * 4)
    assert rotors.speed_rad_s[0] == pytest.approx(target * (1 - math.exp(-n * dt / tau)), rel=1e-9)
    for _ in range(20 * n):
        rotors.advance([target] * 4)
    assert rotors.speed_rad_s[0] == pytest.approx(target, rel=1e-6)
    # slowing down uses the down constant
    tau_d = vehicle.motor_time_constant_down_s
    start = rotors.speed_rad_s[0]
    n_d = int(round(tau_d / dt))
    for _ in range(n_d):
        rotors.advance([0.0] * 4)
    assert rotors.speed_rad_s[0] == pytest.approx(start * math.exp(-n_d * dt / tau_d), rel=1e-9)


def test_rotor_commands_respect_limits(vehicle):
    rotors = RotorSet(vehicle, 0.001)
    cmd = rotors.command_speeds([1.0, 0.5, 0.0, 0.25], armed=True)
    assert cmd == pytest.approx([1100.0, 550.0, 0.0, 275.0])
    assert rotors.command_speeds([1.0] * 4, armed=False) == [0.0] * 4


def test_ground_contact_rests_without_sinking_and_lifts_off(vehicle):
    body = RigidBody(vehicle)
    weight = vehicle.mass_kg * GRAVITY_M_S2
    s = initial_state((1.0, 2.0, 0.0), yaw_rad=0.7)
    s = run(body, s, BodyInputs(0.5 * weight), 0.001, 2000)
    assert s[2] == 0.0 and s[3:6] == [0.0, 0.0, 0.0]
    assert (s[0], s[1]) == (1.0, 2.0)
    assert math.atan2(2 * s[6] * s[9], 1 - 2 * s[9] ** 2) == pytest.approx(0.7)
    # dropped from 1 m: lands, never below the floor, never bounces back up
    s = initial_state((0.0, 0.0, -1.0))
    lowest = -1.0
    for i in range(2000):
        s = body.step(s, BodyInputs(0.0), 0.001)
        assert s[2] <= 0.0
        if i > 600:
            assert s[2] == 0.0 and s[5] == 0.0
        lowest = max(lowest, s[2])
    # thrust above weight lifts it
    s = run(body, s, BodyInputs(1.2 * weight), 0.001, 500)
    assert s[2] < -0.05 and s[5] < 0.0


def test_quaternion_stays_unit_under_tumbling(vehicle):
    body = RigidBody(vehicle)
    s = initial_state((0.0, 0.0, -1000.0))
    s[10:13] = [3.0, -2.0, 5.0]
    s = run(body, s, BodyInputs(5.0, (0.01, 0.02, -0.01)), 0.001, 10000)
    assert math.sqrt(sum(v * v for v in s[6:10])) == pytest.approx(1.0, abs=1e-12)


def test_yaw_reaction_torque_direction(vehicle):
    """A CCW rotor (seen from above) yaws the body clockwise: +z moment in FRD."""
    rotors = RotorSet(vehicle, 0.001)
    rotors.speed_rad_s = [800.0, 0.0, 800.0, 0.0]  # rotors 1 and 3 are CCW on paper-plus
    _, m = rotors.wrench()
    assert m[2] > 0.0 and m[0] == pytest.approx(0.0) and m[1] == pytest.approx(0.0)


def test_c_step_is_bit_identical_to_the_python_step():
    from quadsitl.plant import dynamics

    if dynamics._rk4 is None:
        pytest.skip("the optional C step is not built here")
    v = load_vehicle("px4-quad-x")
    py, c = RigidBody(v), RigidBody(v)
    py.use_c = False
    rng = np.random.default_rng(0)
    s = initial_state((0.0, 0.0, -50.0))
    s[3:6] = [1.0, -2.0, 0.5]
    s[10:13] = [0.3, -0.2, 0.7]
    a = list(s)
    b = list(s)
    for _ in range(5000):
        u = BodyInputs(float(rng.uniform(5, 30)), tuple(rng.normal(0, 0.05, 3).tolist()),
                       tuple(rng.normal(0, 1, 3).tolist()), tuple(rng.normal(0, 3, 3).tolist()))
        a = py.step(a, u, 0.001)
        b = c.step(b, u, 0.001)
        assert a == b
        assert py.specific_force_frd(a, u) == c.specific_force_frd(b, u)
    rp, rc = RotorSet(v, 0.001), RotorSet(v, 0.001)
    rp.use_c = False
    for _ in range(2000):
        cmd = rng.uniform(0, 1100, 4).tolist()
        assert rp.advance(cmd) == rc.advance(cmd)
        assert rp.speed_rad_s == rc.speed_rad_s


NO_SENSORS = {name: {"enabled": False} for name in ("imu", "baro", "mag", "gps", "odometry")}


HELD = [{"type": "paper_random", "bound_L": 1.0, "offset": 0.3, "hold_s": 0.05, "axes": "xy"}]  # held 50 steps


@pytest.mark.parametrize("extra", [
    {"disturbances": [*HELD, {"type": "force_sine", "amplitude": [0.5, 0.2, 0.0], "frequency_hz": 0.7, "start_s": 2.0},
                      {"type": "wind", "mean_ned_m_s": [2.0, 0.0, 0.0], "turbulence_w20_m_s": 5.0, "start_s": 4.0}]},
    # a held disturbance only: runs of several steps, cut by delayed controls, samples and the disturbance's changes
    {"disturbances": HELD, "timing": {"loop_jitter": 0.3, "latency_s": 0.003, "latency_jitter_s": 0.004}},
    {"disturbances": HELD, "timing": {"loop_jitter": 0.2}, "sensors": {"imu": {"rate_hz": 125.0}, "gps": {"enabled": False}}},
    {"sensors": NO_SENSORS, "timing": {"latency_s": 0.002}},  # no sample ever due: runs end with the frame
], ids=["every-step-disturbances", "latency-jitter", "slow-imu", "no-sensors"])
def test_c_frame_integration_matches_the_python_frame_loop(extra):
    """Simulator frames through C `integrate` equal the per-step Python loop, floor contact included, and
    so does the specific force `integrate` computes at the end of each run (the IMU's and the truth's)."""
    from quadsitl.plant import dynamics
    from quadsitl.plant.config import build_plant_config
    from quadsitl.plant.sim import Simulator

    if dynamics._rk4 is None:
        pytest.skip("the optional C step is not built here")
    cfg = build_plant_config(extra)
    sims = [Simulator(load_vehicle("px4-quad-x"), cfg, 9) for _ in range(2)]
    sims[0].body.use_c = sims[0].rotors.use_c = False
    rng = np.random.default_rng(1)
    highest = 0.0
    for k in range(1500):  # on the floor, lifting off, flying, landing again
        u = 0.2 if k < 100 or k > 1000 else float(rng.uniform(0.70, 0.85))
        controls = [u + float(rng.normal(0, 0.02)) for _ in range(4)]
        for sim in sims:
            sim.command(controls, True)  # (at once, or after the latency)
            sim.advance_frame()
        assert sims[0].state == sims[1].state and sims[0].step_index == sims[1].step_index
        assert sims[0].rotors.speed_rad_s == sims[1].rotors.speed_rad_s
        assert sims[0].deliveries() == sims[1].deliveries()
        # the specific force `integrate` hands back (cached for the step) is RigidBody.specific_force_frd's there
        assert sims[1].specific_force_frd() == sims[0].specific_force_frd() == sims[0].body.specific_force_frd(
            sims[0].state, sims[0].last_inputs)
        highest = max(highest, -sims[1].state[2])
    assert highest > 2.0  # it flew
    assert sims[1].state[2] == 0.0  # and came down onto the floor


def test_the_c_specific_force_is_the_pythons_or_none_where_it_holds_a_nan():
    """`integrate`'s specific force, on hostile states and inputs (NaN, infinities, huge values, the floor):
    bit for bit RigidBody.specific_force_frd at the state reached under the last step's inputs, or None
    where that holds a NaN (whose sign the compiler's order of a sum may pick otherwise); then the
    simulator's cached value is left for the Python to compute."""
    import math
    import struct

    from quadsitl.plant import dynamics
    from quadsitl.common.vehicle import GRAVITY_M_S2

    if dynamics._rk4 is None:
        pytest.skip("the optional C step is not built here")
    v = load_vehicle("px4-quad-x")
    body, rotors = RigidBody(v), RotorSet(v, 0.001)
    rng = np.random.default_rng(11)
    odd = [math.nan, -math.nan, math.inf, -math.inf, 1e300, -1e300, -0.0, 0.0]
    bits = struct.Struct("<3d").pack
    given = refused = 0
    for _ in range(20_000):
        s = initial_state((0.0, 0.0, float(rng.choice([-20.0, 0.0]))))
        s[3:13] = rng.normal(0, 1, 10).tolist()
        q = np.array(s[6:10]) / np.linalg.norm(s[6:10])
        s[6:10] = q.tolist()
        if rng.random() < 0.3:
            s[2] = s[5] = 0.0  # on the floor, still: resting or lifting off
        for i in rng.choice(13, size=int(rng.integers(0, 3)), replace=False):
            s[int(i)] = float(rng.choice(odd))
        f = tuple(float(x) for x in rng.normal(0, 2, 3))
        w = tuple(float(x) for x in rng.normal(0, 3, 3))
        dm = tuple(float(x) for x in rng.normal(0, 0.05, 3))
        cmd = rng.uniform(0, 1100, 4).tolist()
        speeds = rng.uniform(0, 1100, 4).tolist()
        state, _, thrust, moment, sf = dynamics._rk4.integrate(
            list(s), speeds, cmd, int(rng.integers(1, 4)), 0.001, rotors._decay_up, rotors._decay_down, rotors._kf,
            rotors._arm_x, rotors._arm_y, rotors._arm_z, *dm, *f, *w, body._drag, body._inv_m, GRAVITY_M_S2,
            body._j, body._jinv)
        reference = body.specific_force_frd(state, BodyInputs(thrust, moment, f, w))
        if sf is None:
            refused += 1
            assert any(math.isnan(x) for x in reference), (s, reference)
        else:
            given += 1
            assert bits(*sf) == bits(*reference), (s, sf, reference)
    assert given > 10_000 and refused > 500  # both answers were met
