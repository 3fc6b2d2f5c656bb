"""Fixed-rate tick scheduling and its statistics.

- `LockstepTicker`: the fc's clock is the frame time it last received; a tick runs each time that
  clock reaches the next tick time (several ticks crossed at once run once and count as skipped).
- `DeadlineTicker`: realtime, on a monotonic clock passed in by the caller. Tick k is due at
  t0 + k * period; it never drifts (deadlines are absolute), and after an overrun the lost ticks
  are skipped and counted instead of being run in a burst.
- `LoopStats`: period error p50/p99/max, missed deadlines, compute time.
- `MissedTicks`: the injected overruns of a timing-fault scenario.
"""

from __future__ import annotations

import math
import random
from array import array
from dataclasses import dataclass, field

import numpy as np


@dataclass
class LoopStats:
    """Percentiles over the last `window` ticks (about 10 s at 250 Hz); maxima over the whole run."""

    window: int = 2500
    period_error_s: array = field(default_factory=lambda: array("d"))  # doubles: summary reads them at once
    compute_s: array = field(default_factory=lambda: array("d"))
    ticks: int = 0
    skipped: int = 0
    max_period_error_s: float = 0.0
    max_compute_s: float = 0.0

    def __post_init__(self) -> None:
        if self.window < 1:
            raise ValueError(f"LoopStats.window {self.window}: must be at least 1")

    def add(self, period_error_s: float, compute_s: float) -> None:
        self.ticks += 1
        err = abs(period_error_s)
        self.period_error_s.append(err)
        self.compute_s.append(compute_s)
        if err > self.max_period_error_s:
            self.max_period_error_s = err
        if compute_s > self.max_compute_s:
            self.max_compute_s = compute_s
        if len(self.period_error_s) > 2 * self.window:
            del self.period_error_s[: self.window]
            del self.compute_s[: self.window]

    def summary(self) -> dict[str, float]:
        n = min(len(self.period_error_s), self.window)
        both = np.zeros((2, 1))
        if n:  # the two windows as one (2, n) array (slices of the arrays: copies, so adding can go on)
            both = np.frombuffer(self.period_error_s[-n:] + self.compute_s[-n:]).reshape(2, n)
        (p_err, p_comp) = np.percentile(both, (50, 99), axis=1).T
        return {
            "ticks": self.ticks,
            "missed_deadlines": self.skipped,
            "period_error_p50_us": float(p_err[0] * 1e6),
            "period_error_p99_us": float(p_err[1] * 1e6),
            "period_error_max_us": self.max_period_error_s * 1e6,
            "compute_p50_us": float(p_comp[0] * 1e6),
            "compute_p99_us": float(p_comp[1] * 1e6),
            "compute_max_us": self.max_compute_s * 1e6,
        }


class LockstepTicker:
    def __init__(self, rate_hz: float, early_fraction: float = 0.5) -> None:
        self.period_us = int(round(1e6 / rate_hz))
        self.early_us = int(self.period_us * early_fraction)  # how early a frame may come and still tick
        self.next_tick_us: int | None = None
        self.skipped = 0

    def due(self, clock_us: int) -> bool:
        """True once per crossing of the next tick time by the received clock.

        A frame up to `early_fraction` of a period early still counts: the tick runs on the frame nearest its
        time. Frames at the tick rate (as `fly` sets them) tick once each, also when the plant jitters their
        sample times (plant.timing.loop_jitter, at most 0.49 of a period).
        """
        if self.next_tick_us is None:
            self.next_tick_us = clock_us
        early = self.early_us
        if clock_us < self.next_tick_us - early:
            return False
        crossed = (clock_us + early - self.next_tick_us) // self.period_us
        self.skipped += crossed
        self.next_tick_us += (crossed + 1) * self.period_us
        return True


class DeadlineTicker:
    def __init__(self, rate_hz: float, start_s: float) -> None:
        self.period_s = 1.0 / rate_hz
        self.t0 = start_s
        self.k = 0
        self.skipped = 0

    @property
    def deadline_s(self) -> float:
        return self.t0 + self.k * self.period_s

    def after_tick(self, now_s: float) -> None:
        """Advance to the next deadline; skip (and count) any that already passed."""
        self.k += 1
        late = now_s - self.deadline_s
        if late > 0.0:
            lost = int(math.floor(late / self.period_s)) + 1
            self.k += lost
            self.skipped += lost


class MissedTicks:
    """Injected overruns (fc.timing.missed_tick_probability): each due tick is dropped with probability p,
    seeded with the run's seed, so a lockstep run misses the same ticks twice."""

    def __init__(self, probability: float, seed: int) -> None:
        self.probability = probability
        self._rng = random.Random(seed * 1_000_003 + 17)
        self.count = 0  # ticks dropped so far

    def drops(self) -> bool:
        """True when this due tick is to be skipped (the previous controls stand)."""
        if self.probability and self._rng.random() < self.probability:
            self.count += 1
            return True
        return False
