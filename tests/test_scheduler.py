"""Tick scheduling: lockstep crossings and the realtime deadline ticker's no-drift, skip-not-burst rule."""

import pytest

from quadsitl.fc.scheduler import DeadlineTicker, LockstepTicker, LoopStats


def test_lockstep_ticks_when_the_clock_crosses_the_next_tick():
    t = LockstepTicker(100.0)  # 10 ms
    due = [t.due(us) for us in range(0, 50_000, 4_000)]  # frames every 4 ms: each tick on the frame nearest it
    assert due == [True, False, True, False, True, False, False, True, False, True, False, False, True]
    assert t.skipped == 0
    t2 = LockstepTicker(250.0)
    assert t2.due(0) and t2.due(20_000)  # a 20 ms gap crosses 5 ticks: one runs, four are skipped
    assert t2.skipped == 4


def test_deadlines_do_not_drift_and_overruns_skip_instead_of_bursting():
    d = DeadlineTicker(250.0, start_s=100.0)
    for k in range(1000):
        assert d.deadline_s == pytest.approx(100.0 + k * 0.004)
        d.after_tick(d.deadline_s + 0.0001)  # each tick finishes a little late: no drift accumulates
    assert d.skipped == 0
    start = d.deadline_s
    d.after_tick(start + 0.0105)  # a 10.5 ms overrun: the ticks due at +4 and +8 ms are skipped
    assert d.skipped == 2
    assert d.deadline_s == pytest.approx(start + 3 * 0.004)
    assert d.deadline_s > start + 0.0105  # the next deadline is in the future: no burst


def test_loop_stats_percentiles():
    s = LoopStats()
    for i in range(1000):
        s.add((i % 100) * 1e-6, 20e-6)
    summary = s.summary()
    assert summary["ticks"] == 1000
    assert summary["period_error_p50_us"] == pytest.approx(49.5, abs=1)
    assert summary["period_error_max_us"] == pytest.approx(99.0)
    assert summary["compute_p99_us"] == pytest.approx(20.0)


def test_loop_stats_percentiles_are_numpys_over_the_last_window():
    """The summary's percentiles are np.percentile's of the last `window` ticks of each series (kept as
    doubles and read as one array), through the trims of the stored history; no ticks: zeros."""
    import numpy as np

    assert LoopStats().summary()["compute_p99_us"] == 0.0
    s = LoopStats(window=300)
    rng = np.random.default_rng(5)
    errors, computes = [], []
    for n in range(1, 1400):
        e, c = float(rng.normal() * 1e-4), float(rng.exponential(2e-5))
        s.add(e, c)
        errors.append(abs(e))
        computes.append(c)
        if n in (1, 2, 299, 300, 301, 600, 601, 777, 1399):
            got = s.summary()
            p_err = np.percentile(errors[-300:], (50, 99)) * 1e6
            p_comp = np.percentile(computes[-300:], (50, 99)) * 1e6
            assert (got["period_error_p50_us"], got["period_error_p99_us"]) == (float(p_err[0]), float(p_err[1]))
            assert (got["compute_p50_us"], got["compute_p99_us"]) == (float(p_comp[0]), float(p_comp[1]))
            assert got["period_error_max_us"] == max(errors) * 1e6 and got["ticks"] == n
