"""`px4-pid`: PX4's multicopter cascade, written from PX4-Autopilot's sources (v1.14/1.15), pure.

- Position P -> velocity setpoint (mc_pos_control PositionControl::_positionControl): vel_sp = v_ref +
  MPC_XY_P / MPC_Z_P * (p_ref - p); the correction's horizontal part is capped at MPC_XY_VEL_MAX and the
  vertical at MPC_Z_VEL_MAX_UP / _DN. (PX4 caps the feed-forward too, at its MPC_XY_VEL_MAX default of
  12 m/s; this table's 5 m/s is the limit of the fc's own moves and the paper's cubic reaches 6.2 m/s, so
  the reference's velocity is not capped here.)
- Velocity PID with feed-forward -> acceleration (_velocityControl): a_sp = a_ref + P e_v + I - D v',
  v' the velocity's derivative low-passed at MPC_VELD_LP; anti-windup as PX4: vertical integration stops
  at the thrust limits, horizontal integration is pulled back by 2 / P times the acceleration not produced,
  the vertical integral is held within g.
- Acceleration -> thrust vector (_accelerationControl, decoupled as MPC_ACC_DECOUPLE's default): body z from
  (-a_x, -a_y, g), tilt limited to MPC_TILTMAX_AIR; collective = (a_z hover / g - hover) / cos(tilt), within
  MPC_THR_MIN .. MPC_THR_MAX of the rotors' full thrust; hover is MPC_THR_HOVER (set from the fc's model).
- Attitude P on the quaternion error (mc_att_control AttitudeControl::update): the reduced (tilt-only)
  rotation first, yaw mixed in with MC_YAW_WEIGHT, rate setpoint 2 sign(q_e,w) q_e,xyz times MC_*_P (the yaw
  gain divided by the weight, as setProportionalGain does), plus the yaw rate's feed-forward, within MC_*RATE_MAX.
- Body-rate PID (mc_rate_control RateControl::update): torque = K (P e + I - D w') + FF w_sp, w' the rates'
  derivative low-passed at IMU_DGYRO_CUTOFF; the integral grows less for large errors (PX4's i_factor, 400 deg/s)
  and is held within MC_*R_INT_LIM.

Gains are PX4's defaults. They act on PX4's normalized torque, which its control allocation maps to the
vehicle's full differential thrust; the same map is applied here (`max_torque_frd_nm` of the fc's model),
which is how PX4's defaults scale to this vehicle. Not modelled: the horizontal thrust margin, yaw-rate
limiting by MPC_YAWRAUTO_MAX, the allocator's saturation feedback to the rate integrators.
"""

from __future__ import annotations

import math

from common.rotation import dcm_from_quat, dot, normalized, quat_conjugate, quat_multiply
from fc.controllers.geometry import bodyz_to_attitude, limit_tilt, quat_between
from fc.controllers.interface import ControllerModel, FlatReference, GainVerdict
from fc.estimator import Estimate

GRAVITY_M_S2 = 9.81


class _LowPass:
    """First-order low-pass of a 3-vector's time derivative (PX4 filters both derivatives)."""

    def __init__(self) -> None:
        self.prev: tuple | None = None
        self.value = (0.0, 0.0, 0.0)

    def update(self, x: tuple, dt_s: float, cutoff_hz: float) -> tuple:
        if self.prev is None or dt_s <= 0.0:
            self.prev = x
            return self.value
        raw = tuple((a - b) / dt_s for a, b in zip(x, self.prev))
        self.prev = x
        k = 1.0 if cutoff_hz <= 0.0 else dt_s / (dt_s + 1.0 / (2.0 * math.pi * cutoff_hz))
        self.value = tuple(v + k * (r - v) for v, r in zip(self.value, raw))
        return self.value


class Px4PidController:
    PARAMS = ()  # PX4's names, declared in fc/params.py (MPC_*, MC_*, IMU_DGYRO_CUTOFF)

    def __init__(self, model: ControllerModel, params) -> None:
        self.model = model
        self.reset()
        self.set_params(params)

    def reset(self) -> None:
        """Integrators and derivative filters from zero (the fc calls it when it arms, as PX4 resets them)."""
        self.vel_int = [0.0, 0.0, 0.0]  # m/s^2
        self.rate_int = [0.0, 0.0, 0.0]  # normalized torque
        self.vel_dot = _LowPass()
        self.ang_acc = _LowPass()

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
        vel_dot = self.vel_dot.update(vel, dt_s, self.veld_lp)
        vel_err = [vel_sp[i] - vel[i] for i in range(3)]
        acc_sp = [ref.acc[i] + self.vel_p[i] * vel_err[i] + self.vel_int[i] - self.vel_d[i] * vel_dot[i] for i in range(3)]
        # acceleration -> thrust vector (normalized), decoupled: the tilt from the horizontal acceleration alone
        body_z = limit_tilt(normalized((-acc_sp[0], -acc_sp[1], GRAVITY_M_S2)), self.tilt_max)
        thrust_ned_z = acc_sp[2] * (self.hover / GRAVITY_M_S2) - self.hover
        collective = min(thrust_ned_z, -self.thr_min) / body_z[2]
        collective = max(collective, -self.thr_max)
        thr_sp = (body_z[0] * collective, body_z[1] * collective, body_z[2] * collective)
        # anti-windup (PositionControl::_velocityControl)
        if (thr_sp[2] >= -self.thr_min and vel_err[2] >= 0.0) or (thr_sp[2] <= -self.thr_max and vel_err[2] <= 0.0):
            vel_err[2] = 0.0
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
        tau_max = self.model.max_torque_frd_nm
        torque_nm = tuple(min(max(torque[i], -1.0), 1.0) * tau_max[i] for i in range(3))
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
        ang_acc = self.ang_acc.update(rates, dt_s, self.dgyro_cutoff)
        out = []
        for i in range(3):
            e = rate_sp[i] - rates[i]
            out.append(self.rate_p[i] * e + self.rate_int[i] - self.rate_d[i] * ang_acc[i] + self.rate_ff[i] * rate_sp[i])
            i_factor = max(0.0, 1.0 - (e / math.radians(400.0)) ** 2)
            lim = self.rate_int_lim[i]
            self.rate_int[i] = min(max(self.rate_int[i] + i_factor * self.rate_i[i] * e * dt_s, -lim), lim)
        return tuple(out)
