"""The paper's PD laws for altitude (eq. 17-18, with reference feed-forward) and yaw (eq. 20)."""

from __future__ import annotations

import math

from quadsitl.common.rotation import wrap_pi


def altitude_c1(h: float, h_dot: float, h_ref: float, h_dot_ref: float, h_ddot_ref: float, kp: float, kd: float) -> float:
    """c1 = h''_ref - kD (h' - h'_ref) - kP (h - h_ref): the commanded vertical acceleration (h up)."""
    return h_ddot_ref - kd * (h_dot - h_dot_ref) - kp * (h - h_ref)


def collective_thrust(mass_kg: float, c1: float, g: float, roll: float, pitch: float) -> float:
    """u = m (c1 + g) / (cos(phi) cos(theta))  (eq. 17), with the tilt kept below the singularity."""
    c = math.cos(roll) * math.cos(pitch)
    return mass_kg * (c1 + g) / max(c, 0.2)


def yaw_accel(psi: float, psi_dot: float, psi_ref: float, a1: float, a2: float, psi_dot_ref: float = 0.0) -> float:
    """tau~_psi = -a1 (psi' - psi'_ref) - a2 wrap(psi - psi_ref)  (eq. 20, with a rate reference: a turning
    heading, as in an orbit, is then followed without the steady lag a1 psi'_ref / a2), the shortest way round."""
    return -a1 * (psi_dot - psi_dot_ref) - a2 * wrap_pi(psi - psi_ref)
