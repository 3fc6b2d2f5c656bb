"""The paper's controller on the nonlinear quadrotor: altitude PD, yaw PD, sliding-mode x and y.

Pure: `PaperController.update(estimate, reference, yaw_ref)` -> collective thrust, body torque and
the internals worth logging. Steps, with h = -z_NED (the paper's altitude is up):

1. c1 from the altitude PD with reference feed-forward; u = m (c1 + g)/(cos phi cos theta) (eq. 17-18).
2. Horizontal errors rotated into the heading frame (f = forward, r = right), so any yaw works.
3. e3, e4 from the model's acceleration and jerk, not from differentiated position (eq. 21a-b).
   With u from eq. 17 and ZYX angles, the heading-frame acceleration is exactly
       a_f = -G tan(theta),   a_r = G tan(phi) / cos(theta),   G = c1 + g,
   (the paper's eq. 21a-b, written with its transposed rotation, puts the 1/cos on the other
   angle); jerk is its time derivative through the Euler rates; e3 = a - r'', e4 = jerk - r'''
   (eq. 28 omits r''' from e4: a slip for any trajectory whose jerk is not zero, the paper's own
   r''' = -6b included). When the heading turns (rate psi'), the heading frame rotates: the jerk of
   the NED acceleration seen in it is a' + psi' J a (J a quarter turn), and the snap asked for has
   2 psi' J a' - psi'^2 a taken off before the inverse below (the paper holds yaw still: both vanish).
4. The sliding-mode law gives the commanded snap per axis (eq. 32-47, with the reference's snap
   r'''' fed forward); the exact inverse of the model's snap gives the Euler-angle accelerations
   theta'', phi'' (for small angles theta'' = -snap_f/g and phi'' = snap_r/g: eq. 24-25 and 46
   with g kept, not normalised to 1).
5. A tilt limit (pi/6 by default, the paper's small-angle assumption) bounds the predicted total tilt.
6. Yaw PD (eq. 20) with wrapping, then the input change (eq. 13) to body torques.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from quadsitl.common.native import optional_extension, wanted
from quadsitl.common.rotation import euler_from_quat
from quadsitl.common.vehicle import GRAVITY_M_S2
from quadsitl.fc.attitude import body_torque, euler_rates
from quadsitl.fc.estimator import Estimate
from quadsitl.fc.pd import altitude_c1, collective_thrust, yaw_accel
from quadsitl.fc.smc import SlidingModeAxis, SmcOutput, Switching
from quadsitl.fc.trajectory import Reference

TILT_HORIZON_S = 0.25  # look-ahead of the tilt limit
_control = optional_extension("quadsitl.fc._control")
_SWITCH_CODE = {"sign": 0.0, "saturation": 1.0}  # fc/_control.c's codes; anything else is tanh (2)


@dataclass
class ControlGains:
    k1: float
    k2: float
    k3: float
    rho: float
    switching: Switching
    boundary: float
    alt_kp: float
    alt_kd: float
    yaw_kp: float
    yaw_kd: float
    tilt_max_rad: float
    max_angular_accel: float  # rad/s^2, per axis
    c1_min: float  # m/s^2, commanded vertical acceleration limits
    c1_max: float


class ControlOutput(NamedTuple):
    """The law's answer: what the mixer needs and the internals worth logging."""

    thrust_n: float
    torque_frd_nm: tuple[float, float, float]
    c1: float
    euler_accel_cmd: tuple[float, float, float]
    smc_f: SmcOutput
    smc_r: SmcOutput
    errors_f: tuple[float, float, float, float]
    errors_r: tuple[float, float, float, float]
    tilt_limited: bool
    euler: tuple[float, float, float]


def limit_tilt(
    roll: float, pitch: float, roll_rate: float, pitch_rate: float, roll_acc: float, pitch_acc: float,
    limit: float, horizon: float,
) -> tuple[float, float, bool]:
    """Bound the Euler accelerations so the *total* tilt predicted `horizon` ahead stays within limit.

    The tilt of the body z axis from vertical is acos(cos(phi) cos(theta)); when the predicted
    (phi, theta) would exceed it, the prediction is pulled back radially onto the limit (the tilt
    direction is kept) and the accelerations that reach it are commanded instead.
    """
    h2 = 0.5 * horizon * horizon
    rp = roll + roll_rate * horizon + roll_acc * h2
    pp = pitch + pitch_rate * horizon + pitch_acc * h2
    tilt = math.acos(max(-1.0, min(1.0, math.cos(rp) * math.cos(pp))))
    if tilt <= limit:
        return roll_acc, pitch_acc, False
    lo, hi = 0.0, 1.0  # the radial scale that puts the predicted tilt on the limit (rarely needed: bisect)
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if math.cos(rp * mid) * math.cos(pp * mid) >= math.cos(limit):
            lo = mid
        else:
            hi = mid
    scale = lo
    return (rp * scale - roll - roll_rate * horizon) / h2, (pp * scale - pitch - pitch_rate * horizon) / h2, True


def to_heading(cos_yaw: float, sin_yaw: float, north: float, east: float) -> tuple[float, float]:
    """An NED horizontal vector in the heading frame: (forward, right) = (c n + s e, -s n + c e)."""
    return cos_yaw * north + sin_yaw * east, cos_yaw * east - sin_yaw * north


class AttitudeGains(NamedTuple):
    kp: float  # 1/s^2, Euler angle error -> angular acceleration
    kd: float  # 1/s, rate error -> angular acceleration


NO_SMC = SmcOutput(0.0, 0.0, 0.0)
if _control is not None:
    _control.set_type("ControlOutput", ControlOutput)
    _control.set_type("SmcOutput", SmcOutput)


class PaperController:
    """The law, stateless between ticks; `update` runs fc/_control.c where it was built (same numbers)."""

    def __init__(self, mass_kg: float, inertia: list[float], gains: ControlGains, use_c: bool | None = None) -> None:
        self._mass_kg = mass_kg
        self._inertia = inertia
        self.use_c = wanted(_control) and (use_c is None or use_c)
        self.smc_f = SlidingModeAxis(gains.k1, gains.k2, gains.k3, gains.rho, gains.switching, gains.boundary)
        self.smc_r = SlidingModeAxis(gains.k1, gains.k2, gains.k3, gains.rho, gains.switching, gains.boundary)
        self.set_gains(gains)

    @property
    def mass_kg(self) -> float:
        return self._mass_kg

    @mass_kg.setter
    def mass_kg(self, value: float) -> None:
        self._mass_kg = value
        self._consts = self._c_consts()

    @property
    def inertia(self) -> list[float]:
        """The model's inertia [kg m^2], row-major 3x3; assign a new one (the C reads a copy)."""
        return self._inertia

    @inertia.setter
    def inertia(self, value: list[float]) -> None:
        self._inertia = value
        self._consts = self._c_consts()

    def set_gains(self, gains: ControlGains) -> None:
        """The one path by which gains change (start-up and parameter updates)."""
        self.gains = gains
        for axis in (self.smc_f, self.smc_r):
            axis.set_gains(gains.k1, gains.k2, gains.k3, gains.rho, gains.switching, gains.boundary)
        self._consts = self._c_consts()

    def _c_consts(self) -> tuple:
        """What fc/_control.c's paper_update reads: model, gains and both axes. Made again whenever gains, mass
        or inertia are set; () when any of them is not a float (an int keeps the Python's int results, a
        string its TypeError): the Python law answers those."""
        g = self.gains
        values = (self.mass_kg, g.alt_kp, g.alt_kd, g.c1_min, g.c1_max, g.yaw_kp, g.yaw_kd, g.tilt_max_rad,
                  g.max_angular_accel, *self.inertia, *(getattr(a, k) for a in (self.smc_f, self.smc_r)
                                                        for k in ("k1", "k2", "k3", "rho", "boundary")))
        if any(type(v) is not float for v in values) or len(self.inertia) != 9:
            return ()
        axes = tuple((a.k1, a.k2, a.k3, a.rho, a.boundary, _SWITCH_CODE.get(a.kind, 2.0)) for a in (self.smc_f, self.smc_r))
        return (self.mass_kg, GRAVITY_M_S2, TILT_HORIZON_S, g.alt_kp, g.alt_kd, g.c1_min, g.c1_max, g.yaw_kp, g.yaw_kd,
                g.tilt_max_rad, g.max_angular_accel, tuple(self.inertia), *axes)

    def update(self, est: Estimate, ref: Reference, yaw_ref: float, yaw_rate_ref: float = 0.0) -> ControlOutput:
        """Thrust, body torque and internals for this estimate and reference (C where built, else Python)."""
        if self.use_c and self._consts:
            out = _control.paper_update(self._consts, est.position_ned, est.velocity_ned, est.quat, est.rates_frd,
                                        ref.pos, ref.vel, ref.acc, ref.jerk, ref.snap, yaw_ref, yaw_rate_ref)
            if out is not None:  # None: an input where only the Python knows the answer (not finite, ...)
                return out
        return self.update_python(est, ref, yaw_ref, yaw_rate_ref)

    def update_python(self, est: Estimate, ref: Reference, yaw_ref: float, yaw_rate_ref: float = 0.0) -> ControlOutput:
        """The reference law (fc/_control.c does the same arithmetic in the same order)."""
        g = self.gains
        roll, pitch, yaw = euler_from_quat(est.quat)
        roll_rate, pitch_rate, yaw_rate = euler_rates(roll, pitch, est.rates_frd)  # phi', theta', psi'
        # 1. altitude (h up)
        c1 = altitude_c1(-est.position_ned[2], -est.velocity_ned[2], -ref.pos[2], -ref.vel[2], -ref.acc[2], g.alt_kp, g.alt_kd)
        c1 = min(max(c1, g.c1_min), g.c1_max)
        big_g = c1 + GRAVITY_M_S2  # G = c1 + g
        thrust = collective_thrust(self.mass_kg, c1, GRAVITY_M_S2, roll, pitch)
        # 2. heading frame (forward, right): e1, e2 the position and velocity errors; the reference's
        # acceleration, jerk and snap r'', r''', r''''
        cy, sy = math.cos(yaw), math.sin(yaw)
        e1_f, e1_r = to_heading(cy, sy, est.position_ned[0] - ref.pos[0], est.position_ned[1] - ref.pos[1])
        e2_f, e2_r = to_heading(cy, sy, est.velocity_ned[0] - ref.vel[0], est.velocity_ned[1] - ref.vel[1])
        ref_acc_f, ref_acc_r = to_heading(cy, sy, ref.acc[0], ref.acc[1])
        ref_jerk_f, ref_jerk_r = to_heading(cy, sy, ref.jerk[0], ref.jerk[1])
        ref_snap_f, ref_snap_r = to_heading(cy, sy, ref.snap[0], ref.snap[1])
        # 3. model acceleration and jerk (eq. 21a-b on the nonlinear model)
        tp, sec_p = math.tan(pitch), 1.0 / math.cos(pitch)
        tr, sec_r = math.tan(roll), 1.0 / math.cos(roll)
        sec_p2, sec_r2 = sec_p * sec_p, sec_r * sec_r
        acc_f = -big_g * tp
        acc_r = big_g * tr * sec_p
        jerk_f = -big_g * sec_p2 * pitch_rate
        jerk_r = big_g * (sec_r2 * sec_p * roll_rate + tr * sec_p * tp * pitch_rate)
        # the heading frame turns at psi': the jerk in it of the NED acceleration adds psi' J a (J: a quarter turn)
        jerk_ned_f, jerk_ned_r = jerk_f - yaw_rate * acc_r, jerk_r + yaw_rate * acc_f
        ef = (e1_f, e2_f, acc_f - ref_acc_f, jerk_ned_f - ref_jerk_f)  # e1..e4 (e4 with the reference's jerk)
        er = (e1_r, e2_r, acc_r - ref_acc_r, jerk_ned_r - ref_jerk_r)
        # 4. sliding mode, then the exact inverse of the model's snap
        out_f = self.smc_f.update(*ef, ref_snap_f)
        out_r = self.smc_r.update(*er, ref_snap_r)
        # the NED snap asked for, less what the turning frame adds (2 psi' J a' - psi'^2 a), is the model's a''
        snap_f = out_f.snap_cmd + 2.0 * yaw_rate * jerk_r + yaw_rate * yaw_rate * acc_f
        snap_r = out_r.snap_cmd - 2.0 * yaw_rate * jerk_f + yaw_rate * yaw_rate * acc_r
        amax = g.max_angular_accel
        pitch_acc = -(snap_f / big_g + 2.0 * sec_p2 * tp * pitch_rate * pitch_rate) / sec_p2  # theta''
        pitch_acc = min(max(pitch_acc, -amax), amax)
        n_r = (2.0 * sec_r2 * tr * sec_p * roll_rate * roll_rate + 2.0 * sec_r2 * sec_p * tp * roll_rate * pitch_rate
               + tr * sec_p * (tp * tp + sec_p2) * pitch_rate * pitch_rate)
        roll_acc = (snap_r / big_g - tr * sec_p * tp * pitch_acc - n_r) / (sec_r2 * sec_p)  # phi''
        roll_acc = min(max(roll_acc, -amax), amax)
        # 5. tilt limit on the total tilt
        roll_acc, pitch_acc, limited = limit_tilt(roll, pitch, roll_rate, pitch_rate, roll_acc, pitch_acc,
                                                  g.tilt_max_rad, TILT_HORIZON_S)
        roll_acc = min(max(roll_acc, -amax), amax)
        pitch_acc = min(max(pitch_acc, -amax), amax)
        # 6. yaw and the input change
        yaw_acc = yaw_accel(yaw, yaw_rate, yaw_ref, g.yaw_kd, g.yaw_kp, yaw_rate_ref)
        yaw_acc = min(max(yaw_acc, -amax), amax)
        torque = body_torque(roll, pitch, (roll_rate, pitch_rate, yaw_rate), (roll_acc, pitch_acc, yaw_acc), self.inertia)
        return ControlOutput(
            thrust, torque, c1, (roll_acc, pitch_acc, yaw_acc), out_f, out_r, ef, er, limited, (roll, pitch, yaw),
        )

    def attitude(self, est: Estimate, target, max_thrust_n: float, gains: AttitudeGains) -> ControlOutput:
        """Offboard attitude or rates (SET_ATTITUDE_TARGET): the position SMC and altitude PD are bypassed.

        An attitude is flown by a PD on the Euler angles (its rates, when given, are the feed-forward), the
        tilt held within TILT_MAX; body rates alone by a proportional rate loop (gain kd). Both end in the same
        input change (eq. 13) as the SMC; the thrust is the target's fraction of max_thrust_n.
        """
        g = self.gains
        roll, pitch, yaw = euler_from_quat(est.quat)
        roll_rate, pitch_rate, yaw_rate = euler_rates(roll, pitch, est.rates_frd)
        amax = g.max_angular_accel
        limited = False
        if target.quat is not None:
            roll_t, pitch_t, yaw_t = euler_from_quat(target.quat)
            tilt = math.acos(max(-1.0, min(1.0, math.cos(roll_t) * math.cos(pitch_t))))
            if tilt > g.tilt_max_rad:  # pulled back radially onto the limit, as the SMC's tilt limit does
                limited = True
                scale = g.tilt_max_rad / tilt
                roll_t, pitch_t = roll_t * scale, pitch_t * scale
            ff = euler_rates(roll_t, pitch_t, tuple(0.0 if r is None else r for r in target.rates_frd))
            accs = (gains.kp * (roll_t - roll) + gains.kd * (ff[0] - roll_rate),
                    gains.kp * (pitch_t - pitch) + gains.kd * (ff[1] - pitch_rate),
                    gains.kp * math.remainder(yaw_t - yaw, math.tau) + gains.kd * (ff[2] - yaw_rate))
        else:
            want = euler_rates(roll, pitch, target.rates_frd)
            accs = (gains.kd * (want[0] - roll_rate), gains.kd * (want[1] - pitch_rate), gains.kd * (want[2] - yaw_rate))
        accs = tuple(min(max(a, -amax), amax) for a in accs)
        torque = body_torque(roll, pitch, (roll_rate, pitch_rate, yaw_rate), accs, self.inertia)
        zero4 = (0.0, 0.0, 0.0, 0.0)
        return ControlOutput(target.thrust * max_thrust_n, torque, math.nan, accs, NO_SMC, NO_SMC, zero4, zero4,
                             limited, (roll, pitch, yaw))
