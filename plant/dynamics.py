"""6-DOF rigid-body quadrotor dynamics: NED world, FRD body, quaternion attitude, RK4 steps.

Pure math: `RigidBody.step(state, inputs, dt)` returns the next state and reads nothing but its
arguments. The state is a flat list of floats (scalar Python arithmetic beats numpy on 13-vectors
by a wide margin, and the physics step is the plant's hot path):

    [p_n, p_e, p_d (m, NED), v_n, v_e, v_d (m/s, NED), qw, qx, qy, qz (body FRD -> NED),
     w_x, w_y, w_z (rad/s, body FRD)]

Forces: gravity +g along NED down; rotor thrust along body -z; isotropic linear drag on the
air-relative velocity; an external NED force. Moments: rotor moments (from `rotor_wrench`), an
external body moment, and gyroscopic coupling w x Jw. Ground: a flat rigid floor at p_d = 0 (the
home altitude). A vehicle on the floor whose net vertical force does not lift it rests there: level,
at rest, holding its heading (no sinking, no bouncing); it lifts off as soon as thrust exceeds weight.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from quadsitl.common.vehicle import GRAVITY_M_S2, Vehicle

from quadsitl.common.native import optional_extension, wanted

_rk4 = optional_extension("quadsitl.plant._rk4")  # the C build of the same step; the Python step below is the reference

STATE_SIZE = 13
IX_POS, IX_VEL, IX_QUAT, IX_RATE = 0, 3, 6, 10


def initial_state(position_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0), yaw_rad: float = 0.0) -> list[float]:
    """A vehicle at rest, level, with the given heading."""
    return [
        position_ned_m[0], position_ned_m[1], position_ned_m[2],
        0.0, 0.0, 0.0,
        math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad),
        0.0, 0.0, 0.0,
    ]


class BodyInputs(NamedTuple):
    """Everything that acts on the body over one physics step (held constant across the step)."""

    thrust_n: float = 0.0  # total rotor thrust along body -z
    moment_frd_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rotor + external moments
    force_ned_n: tuple[float, float, float] = (0.0, 0.0, 0.0)  # external force (not gravity, not drag)
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # air velocity, for drag


class RigidBody:
    """Integrates the vehicle's rigid-body equations with a classical RK4 step."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.mass_kg = vehicle.mass_kg
        self._inv_m = 1.0 / vehicle.mass_kg
        self._drag = vehicle.linear_drag_n_per_m_s
        j = vehicle.inertia_matrix
        self._j = [float(v) for v in j.ravel()]
        self._jinv = [float(v) for v in np.linalg.inv(j).ravel()]
        self.use_c = wanted(_rk4)

    def _c_step(self, s: list[float], u: BodyInputs, dt: float) -> list[float]:
        """The same RK4 step in C (plant/_rk4.c): same operations in the same order, same result."""
        c = self._drag
        inv_m = self._inv_m
        w = u.wind_ned_m_s
        f = u.force_ned_n
        m = u.moment_frd_nm
        return _rk4.rk4(
            s, dt, (f[0] + c * w[0]) * inv_m, (f[1] + c * w[1]) * inv_m, GRAVITY_M_S2 + (f[2] + c * w[2]) * inv_m,
            u.thrust_n * inv_m, c * inv_m, m[0], m[1], m[2], *self._j, *self._jinv,
        )

    def _accel(self, s: list[float], u: BodyInputs) -> tuple[float, float, float]:
        """Translational acceleration in flight (NED, m/s^2)."""
        if not self.use_c:
            return self._stage_fn(u)(*s[3:13])[:3]
        c, inv_m, w, f = self._drag, self._inv_m, u.wind_ned_m_s, u.force_ned_n
        return _rk4.accel(s, (f[0] + c * w[0]) * inv_m, (f[1] + c * w[1]) * inv_m,
                          GRAVITY_M_S2 + (f[2] + c * w[2]) * inv_m, u.thrust_n * inv_m, c * inv_m)

    def derivative(self, s: list[float], u: BodyInputs) -> list[float]:
        """d(state)/dt of free flight."""
        return [s[3], s[4], s[5], *self._stage_fn(u)(*s[3:13])]

    def _stage_fn(self, u: BodyInputs):
        """The free-flight derivative of (v, q, w) under inputs u, as a closure over scalars."""
        thrust = u.thrust_n
        mx0, my0, mz0 = u.moment_frd_nm
        fx, fy, fz = u.force_ned_n
        c = self._drag
        inv_m = self._inv_m
        # constant parts of the translational acceleration
        cx = (fx + c * u.wind_ned_m_s[0]) * inv_m
        cy = (fy + c * u.wind_ned_m_s[1]) * inv_m
        cz = GRAVITY_M_S2 + (fz + c * u.wind_ned_m_s[2]) * inv_m
        ct = thrust * inv_m
        cd = c * inv_m
        j0, j1, j2, j3, j4, j5, j6, j7, j8 = self._j
        i0, i1, i2, i3, i4, i5, i6, i7, i8 = self._jinv

        def stage(vx, vy, vz, qw, qx, qy, qz, wx, wy, wz):
            hx = j0 * wx + j1 * wy + j2 * wz
            hy = j3 * wx + j4 * wy + j5 * wz
            hz = j6 * wx + j7 * wy + j8 * wz
            mx = mx0 - (wy * hz - wz * hy)
            my = my0 - (wz * hx - wx * hz)
            mz = mz0 - (wx * hy - wy * hx)
            return (
                cx - ct * 2.0 * (qx * qz + qw * qy) - cd * vx,
                cy - ct * 2.0 * (qy * qz - qw * qx) - cd * vy,
                cz - ct * (1.0 - 2.0 * (qx * qx + qy * qy)) - cd * vz,
                0.5 * (-qx * wx - qy * wy - qz * wz),
                0.5 * (qw * wx + qy * wz - qz * wy),
                0.5 * (qw * wy - qx * wz + qz * wx),
                0.5 * (qw * wz + qx * wy - qy * wx),
                i0 * mx + i1 * my + i2 * mz,
                i3 * mx + i4 * my + i5 * mz,
                i6 * mx + i7 * my + i8 * mz,
            )

        return stage

    def resting(self, s: list[float], u: BodyInputs) -> bool:
        """True while the vehicle sits on the floor and its forces press it down (or just hold it)."""
        if s[2] < 0.0 or s[5] < 0.0:
            return False
        r33 = 1.0 - 2.0 * (s[7] * s[7] + s[8] * s[8])
        down_accel = GRAVITY_M_S2 + (-u.thrust_n * r33 + u.force_ned_n[2] - self._drag * (s[5] - u.wind_ned_m_s[2])) * self._inv_m
        return down_accel >= 0.0

    def step(self, s: list[float], u: BodyInputs, dt: float) -> list[float]:
        """State after dt seconds: RK4 in flight, the floor's constraint on the ground.

        Written out over scalars (position does not enter the derivatives, so only the 10
        velocity/attitude/rate states go through the stages): the physics step is the plant's hot
        path and this form is about twice as fast as a generic list-based RK4.
        """
        if self.resting(s, u):
            return _rest_on_floor(s)
        if self.use_c:
            n = self._c_step(s, u, dt)
            if n[2] > 0.0:
                return _rest_on_floor(n)
            return n
        stage = self._stage_fn(u)
        px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = s
        h = 0.5 * dt
        a1 = stage(vx, vy, vz, qw, qx, qy, qz, wx, wy, wz)
        v2 = (vx + h * a1[0], vy + h * a1[1], vz + h * a1[2])
        a2 = stage(v2[0], v2[1], v2[2], qw + h * a1[3], qx + h * a1[4], qy + h * a1[5], qz + h * a1[6],
                   wx + h * a1[7], wy + h * a1[8], wz + h * a1[9])
        v3 = (vx + h * a2[0], vy + h * a2[1], vz + h * a2[2])
        a3 = stage(v3[0], v3[1], v3[2], qw + h * a2[3], qx + h * a2[4], qy + h * a2[5], qz + h * a2[6],
                   wx + h * a2[7], wy + h * a2[8], wz + h * a2[9])
        v4 = (vx + dt * a3[0], vy + dt * a3[1], vz + dt * a3[2])
        a4 = stage(v4[0], v4[1], v4[2], qw + dt * a3[3], qx + dt * a3[4], qy + dt * a3[5], qz + dt * a3[6],
                   wx + dt * a3[7], wy + dt * a3[8], wz + dt * a3[9])
        w6 = dt / 6.0
        nqw = qw + w6 * (a1[3] + 2.0 * (a2[3] + a3[3]) + a4[3])
        nqx = qx + w6 * (a1[4] + 2.0 * (a2[4] + a3[4]) + a4[4])
        nqy = qy + w6 * (a1[5] + 2.0 * (a2[5] + a3[5]) + a4[5])
        nqz = qz + w6 * (a1[6] + 2.0 * (a2[6] + a3[6]) + a4[6])
        qn = 1.0 / math.sqrt(nqw * nqw + nqx * nqx + nqy * nqy + nqz * nqz)
        n = [
            px + w6 * (vx + 2.0 * (v2[0] + v3[0]) + v4[0]),
            py + w6 * (vy + 2.0 * (v2[1] + v3[1]) + v4[1]),
            pz + w6 * (vz + 2.0 * (v2[2] + v3[2]) + v4[2]),
            vx + w6 * (a1[0] + 2.0 * (a2[0] + a3[0]) + a4[0]),
            vy + w6 * (a1[1] + 2.0 * (a2[1] + a3[1]) + a4[1]),
            vz + w6 * (a1[2] + 2.0 * (a2[2] + a3[2]) + a4[2]),
            nqw * qn, nqx * qn, nqy * qn, nqz * qn,
            wx + w6 * (a1[7] + 2.0 * (a2[7] + a3[7]) + a4[7]),
            wy + w6 * (a1[8] + 2.0 * (a2[8] + a3[8]) + a4[8]),
            wz + w6 * (a1[9] + 2.0 * (a2[9] + a3[9]) + a4[9]),
        ]
        if n[2] > 0.0:  # touched down during the step: an inelastic, sticky contact
            return _rest_on_floor(n)
        return n

    def specific_force_frd(self, s: list[float], u: BodyInputs) -> tuple[float, float, float]:
        """What an ideal accelerometer reads: (acceleration - gravity) in body FRD, m/s^2."""
        qw, qx, qy, qz = s[6], s[7], s[8], s[9]
        if self.resting(s, u):
            an, ae, ad = 0.0, 0.0, 0.0
        else:
            an, ae, ad = self._accel(s, u)
        ad -= GRAVITY_M_S2
        # R^T (a - g)
        return (
            (1 - 2 * (qy * qy + qz * qz)) * an + 2 * (qx * qy + qw * qz) * ae + 2 * (qx * qz - qw * qy) * ad,
            2 * (qx * qy - qw * qz) * an + (1 - 2 * (qx * qx + qz * qz)) * ae + 2 * (qy * qz + qw * qx) * ad,
            2 * (qx * qz + qw * qy) * an + 2 * (qy * qz - qw * qx) * ae + (1 - 2 * (qx * qx + qy * qy)) * ad,
        )


def _rest_on_floor(s: list[float]) -> list[float]:
    """The state of a vehicle resting on the floor: level, still, heading kept."""
    qw, qz = s[6], s[9]
    yaw_half = math.atan2(2.0 * (qw * qz + s[7] * s[8]), 1.0 - 2.0 * (s[8] * s[8] + qz * qz)) * 0.5
    return [s[0], s[1], 0.0, 0.0, 0.0, 0.0, math.cos(yaw_half), 0.0, 0.0, math.sin(yaw_half), 0.0, 0.0, 0.0]


class RotorSet:
    """Rotor speeds with first-order motor lag and speed limits, and the wrench they produce.

    The lag is integrated exactly over each step (w -> w_cmd with time constant tau_up or tau_down),
    so it is stable at any physics rate.
    """

    def __init__(self, vehicle: Vehicle, dt: float) -> None:
        self.n = len(vehicle.rotors)
        self.speed_rad_s = [0.0] * self.n
        self._w_max = vehicle.max_rotor_speed_rad_s
        self._w_min = vehicle.min_rotor_speed_rad_s
        self._kf = vehicle.thrust_coefficient_n_per_rad2_s2
        self._decay_up = math.exp(-dt / vehicle.motor_time_constant_up_s)
        self._decay_down = math.exp(-dt / vehicle.motor_time_constant_down_s)
        ratio = vehicle.torque_coefficient_nm_per_rad2_s2 / vehicle.thrust_coefficient_n_per_rad2_s2
        # per-rotor moment arms for a thrust f along -z at (x, y): M = (-y f, x f, spin k_m/k_f f)
        self._arm_x = [-r.position_frd_m[1] for r in vehicle.rotors]
        self._arm_y = [r.position_frd_m[0] for r in vehicle.rotors]
        self._arm_z = [r.spin_sign * ratio for r in vehicle.rotors]
        self.use_c = wanted(_rk4)

    def command_speeds(self, controls: list[float], armed: bool) -> list[float]:
        """Commanded speeds of PX4 controls in [0, 1] (already clamped): w = u * w_max, floored at w_min."""
        if not armed:
            return [0.0] * self.n
        w_max, w_min = self._w_max, self._w_min
        return [max(w_min, u * w_max) for u in controls]

    def advance(self, commanded_rad_s: list[float]) -> tuple[float, tuple[float, float, float]]:
        """Move every rotor speed one step toward its command; returns the new wrench (see `wrench`)."""
        if self.use_c:
            self.speed_rad_s, wrench = _rk4.rotors(
                self.speed_rad_s, commanded_rad_s, self._decay_up, self._decay_down, self._kf,
                self._arm_x, self._arm_y, self._arm_z,
            )
            return wrench
        up, down = self._decay_up, self._decay_down
        kf = self._kf
        speeds = []
        thrust = mx = my = mz = 0.0
        for w, c, ax, ay, az in zip(self.speed_rad_s, commanded_rad_s, self._arm_x, self._arm_y, self._arm_z):
            w = c + (w - c) * (up if c > w else down)
            speeds.append(w)
            f = kf * w * w
            thrust += f
            mx += ax * f
            my += ay * f
            mz += az * f
        self.speed_rad_s = speeds
        return thrust, (mx, my, mz)

    def wrench(self) -> tuple[float, tuple[float, float, float]]:
        """(total thrust N, body moment N m) of the current rotor speeds."""
        kf = self._kf
        thrust = mx = my = mz = 0.0
        for w, ax, ay, az in zip(self.speed_rad_s, self._arm_x, self._arm_y, self._arm_z):
            f = kf * w * w
            thrust += f
            mx += ax * f
            my += ay * f
            mz += az * f
        return thrust, (mx, my, mz)
