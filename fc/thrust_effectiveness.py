"""How much specific force the vehicle really makes per unit the fc's model predicts: PX4's hover-thrust
estimation, in the form the paper's model needs.

The collective of eq. 17, u = m (c1 + g) / (cos(phi) cos(theta)), is right only if the model's mass and
thrust coefficient are. When they are not (fc.model), the vehicle accelerates by r times what the
model says, the altitude PD (no integral) settles off its reference, and the horizontal model of
eq. 21 (a = G tan(theta), ...) uses a G the vehicle does not have. PX4 learns its hover thrust in
flight (mc_hover_thrust_estimator, MPC_USE_HTE = 1, a one-state Kalman filter on the vertical
acceleration); here the one state is r itself, measured by the accelerometer's specific force along
body -z against the thrust the model says it produced, divided by the model's mass. The fc divides
the collective it asks for by r, so what the vehicle makes is what the model meant.

Learnt only while airborne, with the predicted specific force between 0.5 g and 2 g (not on the
ground, where the floor carries the weight, nor in a free fall or a punch-out).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from quadsitl.common.vehicle import GRAVITY_M_S2

R_MIN, R_MAX = 0.5, 2.0  # a model off by more than a factor 2 is not a model: r stays within this


@dataclass
class ThrustEffectiveness:
    """r = specific force measured / specific force the model predicts, learnt by a scalar Kalman filter."""

    accel_noise_m_s2: float = 0.3  # per sample: the accelerometer's noise plus what the model leaves out (motor lag)
    drift_per_sqrt_s: float = 0.005  # how fast r may change (battery sag, a payload): settles in about 0.4 s at 250 Hz
    r: float = 1.0
    variance: float = 0.1**2
    samples: int = 0

    def update(self, measured_m_s2: float, predicted_m_s2: float, dt_s: float) -> float:
        """One accelerometer sample (specific force along body -z) against the model's prediction; the new r."""
        if not (math.isfinite(measured_m_s2) and math.isfinite(predicted_m_s2) and dt_s > 0.0):
            return self.r
        if not 0.5 * GRAVITY_M_S2 <= predicted_m_s2 <= 2.0 * GRAVITY_M_S2:
            return self.r
        p = self.variance + self.drift_per_sqrt_s**2 * dt_s
        h = predicted_m_s2
        gain = p * h / (h * h * p + self.accel_noise_m_s2**2)
        self.r = min(max(self.r + gain * (measured_m_s2 - self.r * h), R_MIN), R_MAX)
        self.variance = (1.0 - gain * h) * p
        self.samples += 1
        return self.r

    def reset(self) -> None:
        self.r, self.variance, self.samples = 1.0, 0.1**2, 0
