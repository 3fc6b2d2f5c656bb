"""`px4-pid`: PX4's multicopter cascade, written from PX4-Autopilot's sources (v1.14/1.15), pure.

- Position P -> velocity setpoint (mc_pos_control PositionControl::_positionControl): vel_sp = v_ref +
  MPC_XY_P / MPC_Z_P * (p_ref - p); the correction's horizontal part is capped at MPC_XY_VEL_MAX and the
  vertical at MPC_Z_VEL_MAX_UP / _DN. (PX4 caps the feed-forward too, at its MPC_XY_VEL_MAX default of
  12 m/s; this table's 5 m/s is the limit of the fc's own moves and the paper's cubic reaches 6.2 m/s, so
  the reference's velocity is not capped here.)
- Velocity PID with feed-forward -> acceleration (_velocityControl): a_sp = a_ref + P e_v + I - D v',
  v' the velocity's derivative low-passed at MPC_VELD_LP.
- Acceleration -> thrust vector (_accelerationControl, decoupled as MPC_ACC_DECOUPLE's default): body z from
  (-a_x, -a_y, g), tilt limited to MPC_TILTMAX_AIR; collective = (a_z hover / g - hover) / cos(tilt), at least
  MPC_THR_MIN; then saturated at MPC_THR_MAX with the vertical first, MPC_THR_XY_MARG of horizontal thrust kept;
  hover is MPC_THR_HOVER (set from the fc's model). The vertical integral stops when the asked-for thrust is
  past a limit (before the saturation), the horizontal one is pulled back by 2 / P times the acceleration not
  produced, and the vertical integral is held within g.
- Attitude P on the quaternion error (mc_att_control AttitudeControl::update): the reduced (tilt-only)
  rotation first, yaw mixed in with MC_YAW_WEIGHT, rate setpoint 2 sign(q_e,w) q_e,xyz times MC_*_P (the yaw
  gain divided by the weight, as setProportionalGain does), plus the yaw rate's feed-forward, within MC_*RATE_MAX.
- Body-rate PID (mc_rate_control RateControl::update): torque = K (P e + I - D w') + FF w_sp, w' the rates'
  derivative through a 2-pole low-pass at IMU_DGYRO_CUTOFF (20 Hz); the integral grows less for large errors
  (PX4's i_factor, 400 deg/s) and is held within MC_*R_INT_LIM.

Gains are PX4's defaults. They act on PX4's normalized torque, whose unit its control allocation sets from
the airframe's geometry (px4_unit_torques: the normalized pseudo-inverse of the fc's allocation matrix);
the same unit is used here, which is how PX4's defaults scale to this vehicle. Not modelled: the horizontal thrust margin, yaw-rate
limiting by MPC_YAWRAUTO_MAX, the allocator's saturation feedback to the rate integrators.
"""

from __future__ import annotations

import math

import numpy as np

from quadsitl.common.rotation import dcm_from_quat, dot, normalized, quat_conjugate, quat_multiply
from quadsitl.common.vehicle import GRAVITY_M_S2
from quadsitl.fc.controllers.geometry import bodyz_to_attitude, limit_tilt, quat_between
from quadsitl.fc.controllers.interface import ControllerModel, FlatReference, GainVerdict
from quadsitl.fc.estimator import Estimate
from quadsitl.fc.rate_filter import LowPass2p


class _Derivative:
    """A 3-vector's time derivative, low-passed: `lowpass(sample_hz, cutoff_hz)` makes the filter per axis
    (PX4 filters the velocity's derivative at MPC_VELD_LP, the rates' with IMU_DGYRO_CUTOFF's 2-pole filter)."""

    def __init__(self, filters: list) -> None:
        self.prev: tuple | None = None
        self.filters = filters
        self.value = (0.0, 0.0, 0.0)

    def update(self, x: tuple, dt_s: float) -> tuple:
        if self.prev is None or dt_s <= 0.0:
            self.prev = x
            return self.value
        raw = [(a - b) / dt_s for a, b in zip(x, self.prev)]
        self.prev = x
        self.value = tuple(f.apply(r) if f is not None else r for f, r in zip(self.filters, raw))
        return self.value


class _FirstOrder:
    """PX4's AlphaFilter at a fixed sample rate."""

    def __init__(self, sample_hz: float, cutoff_hz: float) -> None:
        dt = 1.0 / sample_hz
        self.k = dt / (dt + 1.0 / (2.0 * math.pi * cutoff_hz))
        self.y = 0.0

    def apply(self, x: float) -> float:
        self.y += self.k * (x - self.y)
        return self.y


def px4_unit_torques(allocation, rotor_max_thrust_n: float) -> tuple[float, float, float]:
    """The body torque (N m, per axis) of PX4's normalized torque command 1 on this airframe.

    PX4's control allocation (ControlAllocationPseudoInverse::normalizeControlAllocationMatrix) scales the
    pseudo-inverse's roll and pitch columns by sqrt(sum of squares / (rotors using the axis / 2)) and the yaw
    column by its largest entry, in units of each rotor's full thrust; a unit command then makes 1 / scale.
    """
    e = np.asarray(allocation, dtype=float) * rotor_max_thrust_n  # rotor commands 0..1 -> wrench
    mix = np.linalg.pinv(e)  # n x 4
    out = []
    for axis in (1, 2, 3):
        col = mix[:, axis]
        used = int(np.count_nonzero(np.abs(col) > 1e-9))
        if used == 0:
            out.append(0.0)
            continue
        scale = math.sqrt(float(np.sum(col * col)) / (used / 2.0)) if axis < 3 else float(np.max(np.abs(col)))
        out.append(1.0 / scale)
    return tuple(out)


class Px4PidController:
    PARAMS = ()  # PX4's names, declared in fc/params.py (MPC_*, MC_*, IMU_DGYRO_CUTOFF)

    def __init__(self, model: ControllerModel, params) -> None:
        self.model = model
        self.unit_torque_nm = px4_unit_torques(model.allocation, model.rotor_max_thrust_n)
        self.set_params(params)
        self.reset()

    def reset(self) -> None:
        """Integrators and derivative filters from zero (the fc calls it when it arms, as PX4 resets them)."""
        self.vel_int = [0.0, 0.0, 0.0]  # m/s^2
        self.rate_int = [0.0, 0.0, 0.0]  # normalized torque
        hz = self.loop_hz
        self.vel_dot = _Derivative([_FirstOrder(hz, self.veld_lp) if self.veld_lp > 0 else None for _ in range(3)])
        cut = self.dgyro_cutoff if 0.0 < self.dgyro_cutoff < 0.5 * hz else 0.0
        self.ang_acc = _Derivative([LowPass2p(hz, cut) if cut else None for _ in range(3)])

    def set_params(self, params) -> None:
        p = params
        self.pos_p = (p["MPC_XY_P"], p["MPC_XY_P"], p["MPC_Z_P"])
        self.vel_p = (p["MPC_XY_VEL_P_ACC"], p["MPC_XY_VEL_P_ACC"], p["MPC_Z_VEL_P_ACC"])
        self.vel_i = (p["MPC_XY_VEL_I_ACC"], p["MPC_XY_VEL_I_ACC"], p["MPC_Z_VEL_I_ACC"])
        self.vel_d = (p["MPC_XY_VEL_D_ACC"], p["MPC_XY_VEL_D_ACC"], p["MPC_Z_VEL_D_ACC"])
        self.lim_xy, self.lim_up, self.lim_down = p["MPC_XY_VEL_MAX"], p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"]
        self.tilt_max = math.radians(p["MPC_TILTMAX_AIR"])
        self.thr_min, self.thr_max, self.hover = p["MPC_THR_MIN"], p["MPC_THR_MAX"], p["MPC_THR_HOVER"]
        self.veld_lp = p["MPC_VELD_LP"]
        yaw_w = min(max(p["MC_YAW_WEIGHT"], 0.0), 1.0)
        self.yaw_w = yaw_w
        self.att_p = (p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"] / yaw_w if yaw_w > 1e-4 else p["MC_YAW_P"])
        k = (p["MC_ROLLRATE_K"], p["MC_PITCHRATE_K"], p["MC_YAWRATE_K"])
        self.rate_p = tuple(a * b for a, b in zip(k, (p["MC_ROLLRATE_P"], p["MC_PITCHRATE_P"], p["MC_YAWRATE_P"])))
        self.rate_i = tuple(a * b for a, b in zip(k, (p["MC_ROLLRATE_I"], p["MC_PITCHRATE_I"], p["MC_YAWRATE_I"])))
        self.rate_d = tuple(a * b for a, b in zip(k, (p["MC_ROLLRATE_D"], p["MC_PITCHRATE_D"], p["MC_YAWRATE_D"])))
        self.rate_ff = (p["MC_ROLLRATE_FF"], p["MC_PITCHRATE_FF"], p["MC_YAWRATE_FF"])
        self.rate_int_lim = (p["MC_RR_INT_LIM"], p["MC_PR_INT_LIM"], p["MC_YR_INT_LIM"])
        self.rate_max = tuple(math.radians(p[n]) for n in ("MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX", "MC_YAWRATE_MAX"))
        self.dgyro_cutoff = p["IMU_DGYRO_CUTOFF"]
        self.thr_xy_marg = p["MPC_THR_XY_MARG"]
        self.loop_hz = p["LOOP_RATE"]

    def gain_check(self) -> GainVerdict:
        ok = all(g > 0.0 for g in (*self.pos_p, *self.vel_p, *self.att_p, *self.rate_p))
        return GainVerdict(ok, f"px4-pid: position P {self.pos_p[0]:g}/{self.pos_p[2]:g}, velocity P "
                               f"{self.vel_p[0]:g}/{self.vel_p[2]:g}, attitude P {self.att_p[0]:g}, rate P "
                               f"{self.rate_p[0]:g}: " + ("P gains positive" if ok else "a P gain is not positive"))

    def update(self, est: Estimate, ref: FlatReference, dt_s: float) -> tuple:
        pos, vel = est.position_ned, est.velocity_ned
        # position P, the correction capped
        corr = [self.pos_p[i] * (ref.pos[i] - pos[i]) for i in range(3)]
        h = math.hypot(corr[0], corr[1])
        if h > self.lim_xy:
            corr[0], corr[1] = corr[0] * self.lim_xy / h, corr[1] * self.lim_xy / h
        corr[2] = min(max(corr[2], -self.lim_up), self.lim_down)
        vel_sp = [ref.vel[i] + corr[i] for i in range(3)]
        # velocity PID with the reference's acceleration fed forward
        vel_dot = self.vel_dot.update(vel, dt_s)
        vel_err = [vel_sp[i] - vel[i] for i in range(3)]
        acc_sp = [ref.acc[i] + self.vel_p[i] * vel_err[i] + self.vel_int[i] - self.vel_d[i] * vel_dot[i] for i in range(3)]
        # acceleration -> thrust vector (normalized), decoupled: the tilt from the horizontal acceleration alone
        body_z = limit_tilt(normalized((-acc_sp[0], -acc_sp[1], GRAVITY_M_S2)), self.tilt_max)
        thrust_ned_z = acc_sp[2] * (self.hover / GRAVITY_M_S2) - self.hover
        collective = min(thrust_ned_z / body_z[2], -self.thr_min)
        thr_sp = [body_z[0] * collective, body_z[1] * collective, body_z[2] * collective]
        # vertical anti-windup on the thrust asked for, then saturation with the vertical first (_velocityControl)
        if (thr_sp[2] >= -self.thr_min and vel_err[2] >= 0.0) or (thr_sp[2] <= -self.thr_max and vel_err[2] <= 0.0):
            vel_err[2] = 0.0
        xy = math.hypot(thr_sp[0], thr_sp[1])
        z_max_sq = self.thr_max ** 2 - min(xy, self.thr_xy_marg) ** 2
        thr_sp[2] = max(thr_sp[2], -math.sqrt(max(z_max_sq, 0.0)))
        xy_max = math.sqrt(max(self.thr_max ** 2 - thr_sp[2] ** 2, 0.0))
        if xy > xy_max:
            thr_sp[0], thr_sp[1] = thr_sp[0] / xy * xy_max, thr_sp[1] / xy * xy_max
        # horizontal tracking anti-windup: the integral unsaturates the output
        produced = (thr_sp[0] * GRAVITY_M_S2 / self.hover, thr_sp[1] * GRAVITY_M_S2 / self.hover)
        if acc_sp[0] ** 2 + acc_sp[1] ** 2 > produced[0] ** 2 + produced[1] ** 2 and self.vel_p[0] > 0.0:
            arw = 2.0 / self.vel_p[0]
            vel_err[0] -= arw * (acc_sp[0] - produced[0])
            vel_err[1] -= arw * (acc_sp[1] - produced[1])
        for i in range(3):
            self.vel_int[i] += vel_err[i] * self.vel_i[i] * dt_s
        self.vel_int[2] = math.copysign(min(abs(self.vel_int[2]), GRAVITY_M_S2), self.vel_int[2])
        # attitude setpoint from the thrust vector and the heading
        q_sp = bodyz_to_attitude(normalized((-thr_sp[0], -thr_sp[1], -thr_sp[2])), ref.yaw_rad)
        thrust_n = math.sqrt(dot(thr_sp, thr_sp)) * self.model.max_thrust_n
        rate_sp = self._attitude(est.quat, q_sp, ref.yaw_rate_rad_s)
        torque = self._rates(est.rates_frd, rate_sp, dt_s)
        unit = self.unit_torque_nm
        torque_nm = tuple(min(max(torque[i], -1.0), 1.0) * unit[i] for i in range(3))
        tilted = body_z[2] < math.cos(self.tilt_max) + 1e-9
        return thrust_n, torque_nm, {"tilt_limited": 1.0 if tilted else 0.0}

    def _attitude(self, q: tuple, qd: tuple, yaw_rate_sp: float) -> tuple:
        """AttitudeControl::update: the body-rate setpoint from the attitude error (rad/s)."""
        r, rd = dcm_from_quat(q), dcm_from_quat(qd)
        e_z, e_z_d = (r[0][2], r[1][2], r[2][2]), (rd[0][2], rd[1][2], rd[2][2])
        qd_red = quat_between(e_z, e_z_d)
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            qd_red = qd  # a tilt error near 180 deg: fly the full attitude
        else:
            qd_red = quat_multiply(qd_red, q)
        q_mix = quat_multiply(quat_conjugate(qd_red), qd)
        if q_mix[0] < 0.0:
            q_mix = tuple(-v for v in q_mix)
        w0, w3 = min(max(q_mix[0], -1.0), 1.0), min(max(q_mix[3], -1.0), 1.0)
        qd = quat_multiply(qd_red, (math.cos(self.yaw_w * math.acos(w0)), 0.0, 0.0, math.sin(self.yaw_w * math.asin(w3))))
        qe = quat_multiply(quat_conjugate(q), qd)
        sgn = 1.0 if qe[0] >= 0.0 else -1.0
        rate_sp = [2.0 * sgn * qe[i + 1] * self.att_p[i] for i in range(3)]
        # the yaw rate's feed-forward about world down, in body axes: R^T e_z
        for i in range(3):
            rate_sp[i] += r[2][i] * yaw_rate_sp
        return tuple(min(max(rate_sp[i], -self.rate_max[i]), self.rate_max[i]) for i in range(3))

    def _rates(self, rates: tuple, rate_sp: tuple, dt_s: float) -> tuple:
        """RateControl::update: normalized body torque from the rate error."""
        ang_acc = self.ang_acc.update(rates, dt_s)
        out = []
        for i in range(3):
            e = rate_sp[i] - rates[i]
            out.append(self.rate_p[i] * e + self.rate_int[i] - self.rate_d[i] * ang_acc[i] + self.rate_ff[i] * rate_sp[i])
            i_factor = max(0.0, 1.0 - (e / math.radians(400.0)) ** 2)
            lim = self.rate_int_lim[i]
            self.rate_int[i] = min(max(self.rate_int[i] + i_factor * self.rate_i[i] * e * dt_s, -lim), lim)
        return tuple(out)
