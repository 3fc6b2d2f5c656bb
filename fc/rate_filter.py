"""A second-order Butterworth low-pass for the body rates the controller sees (PX4's IMU_GYRO_CUTOFF).

The SMC's jerk error e4 is built from the Euler rates (j = G sec^2(theta) theta' ...), so gyro noise goes
straight into the switching function. PX4 filters the gyro before its rate loop with this filter
(math::LowPassFilter2p, a biquad from the bilinear transform); the estimator still integrates the raw
gyro, only the controller's rates are filtered. A cutoff of 0 turns it off.
"""

from __future__ import annotations

import math


class LowPass2p:
    """One channel of PX4's LowPassFilter2p at `sample_hz`, cutoff `cutoff_hz` (0: pass-through)."""

    def __init__(self, sample_hz: float, cutoff_hz: float) -> None:
        self.enabled = cutoff_hz > 0.0 and sample_hz > 0.0 and cutoff_hz < 0.5 * sample_hz
        self.d1 = self.d2 = 0.0
        self.started = False
        if not self.enabled:
            return
        ohm = math.tan(math.pi * cutoff_hz / sample_hz)
        c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
        self.b0 = ohm * ohm / c
        self.b1 = 2.0 * self.b0
        self.b2 = self.b0
        self.a1 = 2.0 * (ohm * ohm - 1.0) / c
        self.a2 = (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c

    def apply(self, x: float) -> float:
        if not self.enabled:
            return x
        if not self.started:  # start settled on the first sample, as PX4's reset(sample) does
            self.d1 = self.d2 = x / (self.b0 + self.b1 + self.b2)
            self.started = True
        d0 = x - self.d1 * self.a1 - self.d2 * self.a2
        if not math.isfinite(d0):  # a non-finite sample must not poison the filter for good
            self.started = False
            return x
        y = d0 * self.b0 + self.d1 * self.b1 + self.d2 * self.b2
        self.d2, self.d1 = self.d1, d0
        return y


class RateFilter:
    """Three channels, body FRD rates in rad/s."""

    def __init__(self, sample_hz: float, cutoff_hz: float) -> None:
        self.channels = [LowPass2p(sample_hz, cutoff_hz) for _ in range(3)]

    def apply(self, rates: tuple[float, float, float]) -> tuple[float, float, float]:
        a, b, c = self.channels
        return a.apply(rates[0]), b.apply(rates[1]), c.apply(rates[2])
