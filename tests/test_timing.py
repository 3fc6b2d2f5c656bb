"""Injected timing faults, in simulation time: each changes what the fc sees the way it claims."""

import numpy as np

from quadsitl.common.scenario import read_scenario
from quadsitl.fc.scheduler import LockstepTicker
from quadsitl.plant.app import build_simulator
from tests.test_fly import SHORT
from quadsitl.tools.inprocess import InProcessFlight


def _fly(*overrides, seed=2):
    """A short in-process lockstep flight; the fc's tick times [us] and, per frame, the truth's
    horizontal distance from the reference while on the trajectory (NaN elsewhere)."""
    flight = InProcessFlight.from_scenario(read_scenario("paper-case1", [*SHORT, *overrides]), seed)
    ticks, track = [], []

    def record(f):
        r = f.fc.last
        if r is not None and r is not getattr(record, "prev", None):
            record.prev = r
            ticks.append(f.fc.decoder.clock_us)
        s = f.plant.sim.state
        on = r is not None and r.setpoint.phase == "trajectory"
        track.append(np.hypot(s[0] - r.setpoint.ref.pos[0], s[1] - r.setpoint.ref.pos[1]) if on else np.nan)

    flight.run(60.0, record)
    return flight, np.array(ticks), np.array(track)


def test_loop_jitter_moves_each_ticks_sample_time_and_keeps_one_tick_per_frame():
    plain, t0, _ = _fly()
    assert set(np.diff(t0)) == {4000}
    jittered, t1, _ = _fly("plant.timing.loop_jitter=0.3")
    d = np.diff(t1)
    assert set(d) <= {2000, 3000, 4000, 5000, 6000} and len(set(d)) >= 4  # +-0.3 of 4 ms, on the 1 ms grid
    offsets = t1 - 4000 * np.round(t1 / 4000)
    assert np.abs(offsets).max() <= 1000 and np.abs(offsets).mean() > 200  # about its nominal time, not drifting
    assert jittered.fc.fc.commander.done


def test_the_lockstep_ticker_ticks_once_per_jittered_frame():
    rng = np.random.default_rng(0)
    frames = np.arange(1, 2000) * 4000 + rng.integers(-1, 2, 1999) * 1000  # +-1 ms around 4 ms frames
    strict, tolerant = LockstepTicker(250.0, early_fraction=0.0), LockstepTicker(250.0)
    assert sum(tolerant.due(int(t)) for t in frames) == len(frames) and tolerant.skipped == 0
    assert sum(strict.due(int(t)) for t in frames) < len(frames)  # without it, early frames would lose ticks


def test_gaussian_jitter_is_clipped_below_half_a_period():
    _, t, _ = _fly("plant.timing.loop_jitter=0.25", "plant.timing.loop_jitter_distribution=gaussian")
    offsets = t - 4000 * np.round(t / 4000)
    assert np.abs(offsets).max() <= 2000 and len(set(np.diff(t))) >= 3


def test_latency_delays_the_controls_by_whole_physics_steps():
    for pure in (False, True):
        sim = build_simulator(None, read_scenario("paper-case1", ["plant.timing.latency_s=0.006"]), 0)
        if pure:
            sim.body.use_c = sim.rotors.use_c = False
        before = list(sim.commanded_rad_s)
        start = sim.step_index
        sim.command([0.5] * 4, True)
        sim.advance_frame()  # 4 steps: still the old command
        assert sim.commanded_rad_s == before and sim.step_index == start + 4
        sim.advance_frame()  # the new one took effect at step 6 of 8
        assert sim.commanded_rad_s != before
        assert sim.rotors.speed_rad_s[0] < 0.5 * sim.commanded_rad_s[0]  # it has spun up for 2 steps only


def test_latency_costs_tracking_and_missed_ticks_are_skipped_as_claimed():
    _, _, base = _fly()
    slow, _, late = _fly("plant.timing.latency_s=0.03", "plant.timing.latency_jitter_s=0.01")
    assert slow.fc.fc.commander.done
    def settled_rms(e):
        e = e[np.isfinite(e)]
        return float(np.sqrt(np.mean(e[len(e) // 2:] ** 2)))

    assert settled_rms(late) > 1.2 * settled_rms(base), (settled_rms(late), settled_rms(base))  # 30-40 ms costs
    missed, ticks, per_frame = _fly("fc.timing.missed_tick_probability=0.2")
    frames = len(per_frame)  # one entry per lockstep frame
    assert abs(missed.fc.missed.count / frames - 0.2) < 0.03
    assert len(ticks) == frames - missed.fc.missed.count  # the skipped ticks did not run
    assert missed.fc._skipped() == missed.fc.missed.count


def test_timing_faults_are_deterministic_for_a_seed():
    faults = ("plant.timing.loop_jitter=0.3", "plant.timing.latency_s=0.003", "plant.timing.latency_jitter_s=0.004",
              "fc.timing.missed_tick_probability=0.1")
    _, t_a, x_a = _fly(*faults, seed=5)
    _, t_b, x_b = _fly(*faults, seed=5)
    _, t_c, _ = _fly(*faults, seed=6)
    assert np.array_equal(t_a, t_b) and np.array_equal(x_a, x_b, equal_nan=True)
    assert not np.array_equal(t_a, t_c)


def test_a_run_that_never_lands_ends_anyway():
    """A diverged vehicle (here: 0.3 s of latency) is never detected as landed: the run still ends."""
    flight, _, _ = _fly("plant.timing.latency_s=0.3")
    plan = flight.fc.fc.commander.plan
    assert flight.fc.fc.commander.done and plan.gave_up
    assert flight.plant.sim.time_s < 60.0


def test_the_plants_cheap_uniform_draws_are_numpys_uniform_values():
    """plant/sim.py and plant/sensors.py draw their uniform jitters as span * random() (a symmetric one as
    2j * random() - j): each must be the value rng.uniform gives from the same stream, so seeded runs keep their
    results. Checked on the plant's own draws: the loop jitter of each frame and a sensor's delivery jitter."""
    import copy

    from quadsitl.plant.sensors import Truth

    sim = build_simulator(None, read_scenario("paper-case1", ["plant.timing.loop_jitter=0.3",
                                                              "plant.timing.loop_jitter_distribution=uniform"]), 2)
    n = sim.steps_per_frame
    for _ in range(300):
        r = copy.deepcopy(sim._timing_rng)
        frames, start = sim._frames + 1, sim.step_index
        steps = sim.frame_steps()
        assert steps == max(frames * n + int(round(r.uniform(-0.3, 0.3) * n)) - start, 1)
        sim.step_index += steps
    odo = next(s for s in sim.sensors if s.name == "odometry")
    assert odo.jitter_us > 0.0
    for k in range(300):
        odo.normals.buf, odo.normals.pos = [0.0] * odo.normals.BLOCK, 0  # the measurement draws nothing from rng
        r = copy.deepcopy(odo.rng)
        t = 4000 * (k + 1) + 10 ** 7
        odo.sample(t, Truth(sim.state, None))  # (4 ms apart, jitter under 4 ms: none held back for order)
        assert odo.queue[-1][0] == t + odo.delay_us + int(r.uniform(0.0, odo.jitter_us)), k
