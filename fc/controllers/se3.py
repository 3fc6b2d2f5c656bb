"""`se3`: the geometric tracking controller on SE(3) of Lee, Leok and McClamroch (CDC 2010, "Geometric
tracking control of a quadrotor UAV on SE(3)"), as RotorPy's SE3Control implements it, pure.

The paper is written in this project's frames (e3 points down, thrust is -f R e3), so its equations stand:

    F   = -kx e_x - kv e_v - m g e3 + m x''_d        e_x = x - x_d, e_v = v - v_d (NED)
    f   = -F . R e3                                   collective thrust, N
    b3d = -F / |F|,  b2d = b3d x b1d / |b3d x b1d|,  b1d = (cos psi_d, sin psi_d, 0),  Rd = [b2d x b3d, b2d, b3d]
    e_R = vee(Rd^T R - R^T Rd) / 2,  e_W = W - (0, 0, psi'_d)
    M   = J (-kR e_R - kW e_W) + W x J W              body torque, N m (RotorPy: gains per unit inertia)

RotorPy (rotorpy/controllers/quadrotor_control.py) scales the position gains by the mass and the attitude
gains by the inertia, so its defaults carry to any vehicle: kx = (6.5, 6.5, 15) 1/s^2, kv = (4, 4, 9) 1/s,
kR = 544 1/s^2, kW = 46.64 1/s (SE3_* parameters). Like RotorPy it omits Lee's Rd^T Wd' feed-forward and
takes the desired body rate as the yaw rate alone. One addition neither source has: a tilt limit
(SE3_TILT_MAX, 45 deg as PX4's MPC_TILTMAX_AIR). An autopilot is asked for steps a trajectory generator
would never make (an offboard position 50 m away), for which F is nearly horizontal and the vehicle would
roll past 90 deg; beyond the limit b3d is pulled back towards vertical (fc/controllers/geometry.py
limit_tilt) and F rescaled to keep its vertical part, so height comes first, as in PX4.
"""

from __future__ import annotations

import math

from quadsitl.common.rotation import cross, dcm_from_quat, normalized
from quadsitl.common.vehicle import GRAVITY_M_S2
from quadsitl.fc.controllers.geometry import limit_tilt
from quadsitl.fc.controllers.interface import ControllerModel, FlatReference, GainVerdict
from quadsitl.fc.estimator import Estimate


class Se3Controller:
    PARAMS = ()  # SE3_* in fc/params.py

    def __init__(self, model: ControllerModel, params) -> None:
        self.model = model
        self.set_params(params)

    def set_params(self, params) -> None:
        p = params
        self.kx = (p["SE3_KX_XY"], p["SE3_KX_XY"], p["SE3_KX_Z"])
        self.kv = (p["SE3_KV_XY"], p["SE3_KV_XY"], p["SE3_KV_Z"])
        self.kr, self.kw = p["SE3_KR"], p["SE3_KW"]
        self.tilt_max = math.radians(p["SE3_TILT_MAX"])
        self.cos_tilt_max = math.cos(self.tilt_max)

    def gain_check(self) -> GainVerdict:
        ok = all(g > 0.0 for g in (*self.kx, *self.kv, self.kr, self.kw))
        return GainVerdict(ok, f"se3: kx {self.kx[0]:g}/{self.kx[2]:g}, kv {self.kv[0]:g}/{self.kv[2]:g}, kR "
                               f"{self.kr:g}, kW {self.kw:g}: " + ("all positive (Lee et al.'s condition)" if ok
                                                                  else "every gain must be positive"))

    def update(self, est: Estimate, ref: FlatReference, dt_s: float) -> tuple:
        m = self.model.mass_kg
        ex = [est.position_ned[i] - ref.pos[i] for i in range(3)]
        ev = [est.velocity_ned[i] - ref.vel[i] for i in range(3)]
        f_des = tuple(m * (-self.kx[i] * ex[i] - self.kv[i] * ev[i] + ref.acc[i]) - (m * GRAVITY_M_S2 if i == 2 else 0.0)
                      for i in range(3))
        b3d = normalized((-f_des[0], -f_des[1], -f_des[2]))
        if b3d == (0.0, 0.0, 0.0):  # no force asked for (a free fall): keep level
            b3d = (0.0, 0.0, 1.0)
        if b3d[2] < self.cos_tilt_max:  # past the tilt limit: pulled back, the vertical force kept
            b3d = limit_tilt(b3d, self.tilt_max)
            lift = max(-f_des[2], 0.0) / b3d[2]
            f_des = (-lift * b3d[0], -lift * b3d[1], -lift * b3d[2])
        r = dcm_from_quat(est.quat)
        b3 = (r[0][2], r[1][2], r[2][2])
        thrust_n = -(f_des[0] * b3[0] + f_des[1] * b3[1] + f_des[2] * b3[2])
        b1d = (math.cos(ref.yaw_rad), math.sin(ref.yaw_rad), 0.0)
        b2d = normalized(cross(b3d, b1d))
        b1 = cross(b2d, b3d)
        rd = ((b1[0], b2d[0], b3d[0]), (b1[1], b2d[1], b3d[1]), (b1[2], b2d[2], b3d[2]))
        # S = (Rd^T R - R^T Rd) / 2, e_R = vee(S)
        a = [[sum(rd[k][i] * r[k][j] for k in range(3)) for j in range(3)] for i in range(3)]  # Rd^T R
        e_r = (0.5 * (a[2][1] - a[1][2]), 0.5 * (a[0][2] - a[2][0]), 0.5 * (a[1][0] - a[0][1]))
        w = est.rates_frd
        e_w = (w[0], w[1], w[2] - ref.yaw_rate_rad_s)
        j = self.model.inertia_kgm2
        acc = [-self.kr * e_r[i] - self.kw * e_w[i] for i in range(3)]
        jw = (j[0] * w[0] + j[1] * w[1] + j[2] * w[2], j[3] * w[0] + j[4] * w[1] + j[5] * w[2],
              j[6] * w[0] + j[7] * w[1] + j[8] * w[2])
        gyro = cross(w, jw)
        torque = tuple(j[3 * i] * acc[0] + j[3 * i + 1] * acc[1] + j[3 * i + 2] * acc[2] + gyro[i] for i in range(3))
        return thrust_n, torque, {"tilt_limited": 1.0 if b3d[2] <= self.cos_tilt_max + 1e-9 else 0.0}
