"""Body rates for the controller from the gyro and the torque the fc itself commanded: low noise, no lag.

A low-pass on the gyro (fc/rate_filter.py) trades noise for lag; neither is free for the SMC, whose
jerk error e4 is built from the rates. The fc knows what it asked the rotors for, though, so it can
predict the rates' change between two gyro samples and let the gyro correct the prediction: per body
axis a Kalman filter with state (rate, unexplained angular acceleration), predicted with

    w' = J^-1 (tau - w x J w) + b,     tau: the commanded torque through the motors' first-order lag,

and corrected by each gyro sample (less the estimator's bias). b takes up what the model leaves out:
the paper's disturbance (an angular acceleration gamma / g), model errors, a motor's lag that is not
the model's. Rate noise is the gyro's, filtered through how little the rates can change unexplained.
Chosen with EST_RATE_OBS = 1 (0: the gyro, low-passed at IMU_GYRO_CUTOFF when that is set); the paper scenarios fly it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from quadsitl.common.native import optional_extension, wanted

_estimation = optional_extension("quadsitl.fc._estimation")  # the filter step in C (fc/_estimation.c, same numbers)


@dataclass
class RateObserver:
    """Three decoupled 2-state filters (rate, unexplained acceleration) with the rigid body's coupling."""

    inertia_diag: tuple[float, float, float]  # the fc's model, kg m^2
    motor_time_constant_s: float  # the fc's model of the motors' lag (0: none)
    gyro_noise_rad_s: float = 0.0054  # per sample
    accel_walk: float = 0.05  # how fast the unexplained angular acceleration may change, rad/s^2 per sqrt(s)
    torque_cmd: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the newest tick's commanded body torque, N m
    torque: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # through the motor lag
    rate: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    accel: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    p: list[list[float]] = field(default_factory=lambda: [[1.0, 0.0, 0.0, 1.0] for _ in range(3)])  # P11 P12 P21 P22
    started: bool = False
    use_c: bool = field(default_factory=lambda: wanted(_estimation))  # False: the Python reference below

    def update(self, gyro: tuple[float, float, float], dt_s: float) -> tuple[float, float, float]:
        """One gyro sample (rad/s, bias removed) dt_s after the previous one; the rates to fly on."""
        if self.use_c and self.started and 0.0 < dt_s < 0.1:
            out = _estimation.observe(self.torque, self.torque_cmd, self.rate, self.accel, self.p, self.inertia_diag,
                                      self.motor_time_constant_s, gyro, dt_s, self.accel_walk, self.gyro_noise_rad_s)
            if out is not None:  # None: nothing changed; an input only the Python answers (not finite, ...)
                return out
        return self.update_python(gyro, dt_s)

    def update_python(self, gyro: tuple[float, float, float], dt_s: float) -> tuple[float, float, float]:
        """The reference step (fc/_estimation.c's observe does the same arithmetic in the same order)."""
        if not all(math.isfinite(g) for g in gyro):
            return tuple(self.rate)
        if not self.started or not (0.0 < dt_s < 0.1):
            self.rate = list(gyro)
            self.accel = [0.0, 0.0, 0.0]
            self.started = True
            return tuple(self.rate)
        tau = self.torque
        if self.motor_time_constant_s > 0.0:
            k = 1.0 - math.exp(-dt_s / self.motor_time_constant_s)
            for i in range(3):
                tau[i] += k * (self.torque_cmd[i] - tau[i])
        else:
            tau[:] = self.torque_cmd
        jx, jy, jz = self.inertia_diag
        wx, wy, wz = self.rate
        # J w' = tau - w x (J w)
        model = ((tau[0] - (wy * jz * wz - wz * jy * wy)) / jx,
                 (tau[1] - (wz * jx * wx - wx * jz * wz)) / jy,
                 (tau[2] - (wx * jy * wy - wy * jx * wx)) / jz)
        q = self.accel_walk * self.accel_walk * dt_s
        r = self.gyro_noise_rad_s * self.gyro_noise_rad_s
        for i in range(3):
            w = self.rate[i] + (model[i] + self.accel[i]) * dt_s
            p11, p12, p21, p22 = self.p[i]
            # P <- F P F^T + Q, F = [[1, dt], [0, 1]], Q = diag(0, q) (the rate moves only through the accelerations)
            p11, p12, p21, p22 = (p11 + dt_s * (p21 + p12) + dt_s * dt_s * p22, p12 + dt_s * p22,
                                  p21 + dt_s * p22, p22 + q)
            s = p11 + r
            k1, k2 = p11 / s, p21 / s
            innovation = gyro[i] - w
            self.rate[i] = w + k1 * innovation
            self.accel[i] += k2 * innovation
            self.p[i] = [(1.0 - k1) * p11, (1.0 - k1) * p12, p21 - k2 * p11, p22 - k2 * p12]
        return tuple(self.rate)
