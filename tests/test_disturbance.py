"""Disturbances: the paper's bound, where gamma enters, physical forces and wind, determinism."""

import numpy as np
import pytest

from quadsitl.plant.config import build_plant_config
from quadsitl.plant.disturbance import Disturbances, build_disturbance
from quadsitl.plant.sim import Simulator
from quadsitl.common.vehicle import GRAVITY_M_S2, load_vehicle


def make(entries, seed=5, dt=0.001):
    cfgs = tuple(build_disturbance(e, f"d[{i}]") for i, e in enumerate(entries))
    return Disturbances(cfgs, dt, np.random.SeedSequence(seed))


def test_paper_random_respects_bound_and_holds():
    d = make([{"type": "paper_random", "bound_L": 1.0, "offset": 0.6, "hold_s": 0.5, "axes": "xy"}])
    g = np.array([d.at(k).gamma_m_s4 for k in range(100_000)])
    assert np.abs(g).max() <= 1.0
    assert g.min() >= 0.2 - 1e-12  # offset 0.6 minus the random span 0.4
    assert g.mean(axis=0) == pytest.approx([0.6, 0.6], abs=0.05)
    # held for 0.5 s = 500 steps: changes only on hold boundaries
    changes = np.nonzero(np.diff(g[:, 0]))[0] + 1
    assert set(changes % 500) == {0}
    assert len(changes) > 150
    assert not np.array_equal(g[:, 0], g[:, 1])  # independent draws per axis


def test_same_seed_same_signal_other_seed_other_signal():
    spec = [{"type": "paper_random", "bound_L": 1.0, "offset": 0.0, "hold_s": 0.1},
            {"type": "wind", "turbulence_w20_m_s": 7.7}]
    da, db, dc = make(spec, 1), make(spec, 1), make(spec, 2)
    a = [da.at(k) for k in range(5000)]
    b = [db.at(k) for k in range(5000)]
    c = [dc.at(k) for k in range(5000)]
    assert a == b
    assert a != c


def test_gamma_enters_as_chain_input_angular_acceleration():
    """y'''' = g phi'' and x'''' = -g theta'': gamma/g about roll for y, -gamma/g about pitch for x."""
    cfg = build_plant_config({"initial": {"position_ned_m": [0, 0, -10]},
                              "disturbances": [{"type": "paper_random", "bound_L": 0.8, "offset": 0.8, "axes": "xy"}]})
    sim = Simulator(load_vehicle("paper-plus"), cfg, 0)
    w = sim.vehicle.hover_control
    sim.set_controls([w] * 4, True)
    sim.rotors.speed_rad_s = [w * sim.vehicle.max_rotor_speed_rad_s] * 4
    sim.advance_frame()  # 4 ms: omega = alpha t
    t = sim.time_s
    assert sim.state[10] == pytest.approx(0.8 / GRAVITY_M_S2 * t, rel=1e-3)
    assert sim.state[11] == pytest.approx(-0.8 / GRAVITY_M_S2 * t, rel=1e-3)
    assert sim.last_disturbance.gamma_m_s4 == (0.8, 0.8)


def test_force_step_accelerates_by_f_over_m():
    cfg = build_plant_config({"initial": {"position_ned_m": [0, 0, -50]},
                              "disturbances": [{"type": "force_step", "value": [2.0, 0.0, 0.0], "start_s": 0.0}]})
    sim = Simulator(load_vehicle("paper-plus"), cfg, 0)
    for _ in range(250):
        sim.advance_frame()
    assert sim.state[3] == pytest.approx(2.0 / 1.0 * 1.0, rel=1e-9)  # m = 1 kg, 1 s


def test_sine_and_window():
    d = make([{"type": "torque_sine", "amplitude": [0.0, 0.1, 0.0], "frequency_hz": 2.0, "start_s": 1.0, "end_s": 2.0}])
    assert d.at(500).torque_frd_nm == (0.0, 0.0, 0.0)
    assert d.at(1125).torque_frd_nm[1] == pytest.approx(0.1)
    assert d.at(2500).torque_frd_nm == (0.0, 0.0, 0.0)


def test_dryden_turbulence_has_the_model_intensity():
    d = make([{"type": "wind", "mean_ned_m_s": [3.0, 0.0, 0.0], "turbulence_w20_m_s": 15.4, "altitude_m": 10.0}], dt=0.01)
    w = np.array([d.at(k).wind_ned_m_s for k in range(200_000)])
    assert w[:, 0].mean() == pytest.approx(3.0, abs=0.3)
    h_ft = 10.0 / 0.3048
    sigma_w = 0.1 * 15.4
    sigma_u = sigma_w / (0.177 + 0.000823 * h_ft) ** 0.4
    assert w[:, 0].std() == pytest.approx(sigma_u, rel=0.25)
    assert w[:, 2].std() == pytest.approx(sigma_w, rel=0.25)


def test_bad_disturbance_entries_are_refused_by_key():
    from quadsitl.common.config import ConfigError

    with pytest.raises(ConfigError, match=r"d\[0\].type: unknown disturbance 'gust'"):
        make([{"type": "gust"}])
    with pytest.raises(ConfigError, match=r"offset: \|offset\| 2.0 exceeds bound_L 1.0"):
        make([{"type": "paper_random", "bound_L": 1.0, "offset": 2.0}])
    with pytest.raises(ConfigError, match=r"d\[0\].bound_L: missing key"):
        make([{"type": "paper_random"}])
    with pytest.raises(ConfigError, match=r"d\[0\].end_s: must be after start_s"):
        make([{"type": "force_step", "value": [1, 0, 0], "start_s": 2.0, "end_s": 1.0}])


def test_the_plant_tracks_the_bound_actually_applied_per_step():
    cfg = build_plant_config({"initial": {"position_ned_m": [0, 0, -50]},
                              "disturbances": [{"type": "paper_random", "bound_L": 1.0, "offset": 0.2, "hold_s": 0.001}]})
    sim = Simulator(load_vehicle("paper-plus"), cfg, 4)
    seen = 0.0
    for _ in range(500):
        sim.advance_frame()
        seen = max(seen, abs(sim.last_disturbance.gamma_m_s4[0]))
    fresh = Simulator(load_vehicle("paper-plus"), cfg, 4).disturbances  # the same seed, stepped alone
    every_step = max(abs(fresh.at(k).gamma_m_s4[0]) for k in range(500 * 4))
    assert sim.max_abs_gamma == every_step <= 1.0  # values held less than a frame still count
    assert seen < every_step  # sampling once per frame would have missed the largest


@pytest.mark.parametrize("entries", [
    [{"type": "paper_random", "bound_L": 1.0, "offset": 0.2, "hold_s": 0.3, "start_s": 0.0123, "end_s": 2.0007}],
    [{"type": "paper_random", "bound_L": 1.0, "hold_s": 0.0007, "axes": "x"}],  # shorter than a step
    [{"type": "paper_random", "bound_L": 0.5, "hold_s": 0.25, "start_s": 0.5},
     {"type": "paper_random", "bound_L": 0.7, "offset": -0.1, "hold_s": 0.1, "end_s": 1.3331}],
])
def test_held_random_values_are_the_ones_evaluated_step_by_step(entries):
    """Only random disturbances: `at` reuses its sample over the steps it is known to hold. The same seed
    with that reuse cleared before every call (each step evaluated afresh) gives the same samples, in
    order, back and forth, and over the ends of the windows and holds; a held sample is the same object."""
    held, fresh = make(entries, seed=9), make(entries, seed=9)
    assert held.only_random
    steps = list(range(3000)) + [2999, 1500, 12, 0, 2000, 2007, 2008, 5000, 4999, 20_000]
    previous = None
    for k in steps:
        fresh._held = (0, 0)
        a, b = held.at(k), fresh.at(k)
        assert a == b, k
        if previous is not None and a == previous[1]:
            assert a is previous[1]  # the plant's "a new value" test is by identity
        previous = (k, a)
    assert held._held[1] > held._held[0]


def test_a_look_ahead_that_overflows_falls_back_to_step_by_step():
    """A hold so short that int(t / hold_s) overflows once the window opens (hold_s may be any positive
    number): before the window, every step is (0, 0), as step-by-step evaluation gives it."""
    d = make([{"type": "paper_random", "bound_L": 1.0, "hold_s": 5e-324, "start_s": 1000.0}])
    assert all(d.at(k).gamma_m_s4 == (0.0, 0.0) for k in range(2000))


@pytest.mark.parametrize("entries", [
    [],
    [{"type": "paper_random", "bound_L": 1.0, "offset": 0.2, "hold_s": 0.3, "start_s": 0.0123, "end_s": 2.0007}],
    [{"type": "paper_random", "bound_L": 1.0, "hold_s": 0.0007, "axes": "x"}],  # shorter than a step
    [{"type": "paper_random", "bound_L": 1.0, "hold_s": 0.1},
     {"type": "force_sine", "amplitude": [0.5, 0.2, 0.0], "frequency_hz": 0.7, "start_s": 0.5}],
    [{"type": "wind", "mean_ned_m_s": [2.0, 0.0, 0.0], "turbulence_w20_m_s": 5.0, "start_s": 0.4}],
])
def test_same_until_promises_only_what_at_would_return_unasked(entries):
    """`same_until(k)` after `at(k)` (the plant skips asking for the steps before it): every step before it
    gives at(k)'s very sample and changes nothing; a run that asks only from there on meets the same
    samples as one asking every step (winds, whose turbulence advances per call, are asked every step)."""
    every, skipping = make(entries, seed=4), make(entries, seed=4)
    probe = make(entries, seed=4)
    k, asked = 0, 0
    while k < 3000:
        d = skipping.at(k)
        asked += 1
        until = skipping.same_until(k)
        assert until > k
        for j in range(k, min(until, 3000)):
            assert every.at(j) == d, j
        k = until
    # at() for the steps after k and before same_until(k) (the ones skipped) is d itself and changes nothing
    for k in (0, 17, 1234, 2999):
        d = probe.at(k)
        state = (probe._held, probe._last)
        for j in range(k + 1, min(probe.same_until(k), k + 50)):
            assert probe.at(j) is d and (probe._held, probe._last) == state
    if entries and all(e["type"] == "paper_random" and e["hold_s"] >= 0.1 for e in entries):
        assert asked < 100  # held values: asked once per hold, not per step
    if any(e["type"] in ("wind", "force_sine") for e in entries):
        assert asked == 3000
