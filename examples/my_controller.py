"""A user's controller, outside the package: a PD on position with the reference's acceleration fed
forward, and a PD on roll and pitch (small angles). Fly it with

    quadsitl fly paper-case1 --set fc.controller=examples.my_controller:MyController

from the folder that holds `examples/` (or name the file: `--set fc.controller=path/to/my_controller.py:MyController`).
The interface (fc/controllers/interface.py): `__init__(model, params)`, `update(estimate, reference, dt_s)` ->
(collective thrust N, body torque FRD N m[, internals]); `PARAMS` declares the class's own parameters, which
the fc adds to its table (settable with `--set fc.params.MY_POS_KP=...` or over MAVLink).
"""

from __future__ import annotations

import math

from quadsitl.common.vehicle import GRAVITY_M_S2 as G
from quadsitl.fc.params import Param


class MyController:
    PARAMS = (
        Param("MY_POS_KP", "float", 4.0, 0.0, 100.0, "1/s^2", "position error -> acceleration"),
        Param("MY_POS_KD", "float", 3.0, 0.0, 100.0, "1/s", "velocity error -> acceleration"),
        Param("MY_ATT_KP", "float", 150.0, 0.0, 5000.0, "1/s^2", "angle error -> angular acceleration"),
        Param("MY_ATT_KD", "float", 24.0, 0.0, 500.0, "1/s", "rate error -> angular acceleration"),
    )

    def __init__(self, model, params) -> None:
        self.mass_kg = model.mass_kg
        self.inertia_diag = (model.inertia_kgm2[0], model.inertia_kgm2[4], model.inertia_kgm2[8])
        self.set_params(params)

    def set_params(self, params) -> None:
        self.kp, self.kd = params["MY_POS_KP"], params["MY_POS_KD"]
        self.att_kp, self.att_kd = params["MY_ATT_KP"], params["MY_ATT_KD"]

    def update(self, estimate, reference, dt_s):
        # the acceleration wanted, NED
        a = [reference.acc[i] + self.kp * (reference.pos[i] - estimate.position_ned[i])
             + self.kd * (reference.vel[i] - estimate.velocity_ned[i]) for i in range(3)]
        # in the heading frame (forward, right), then the tilt that makes it: a_f = -G tan(pitch), a_r = G tan(roll)
        w, x, y, z = estimate.quat
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        c, s = math.cos(yaw), math.sin(yaw)
        a_f, a_r = c * a[0] + s * a[1], -s * a[0] + c * a[1]
        lift = max(G - a[2], 0.5 * G)  # the vertical specific force wanted (up)
        pitch_d, roll_d = math.atan2(-a_f, lift), math.atan2(a_r, lift)
        thrust_n = self.mass_kg * lift / max(math.cos(roll) * math.cos(pitch), 0.5)
        p, q, r = estimate.rates_frd
        yaw_err = math.remainder(reference.yaw_rad - yaw, math.tau)
        acc = (self.att_kp * (roll_d - roll) - self.att_kd * p,
               self.att_kp * (pitch_d - pitch) - self.att_kd * q,
               0.1 * self.att_kp * yaw_err + 0.5 * self.att_kd * (reference.yaw_rate_rad_s - r))
        torque = tuple(j * u for j, u in zip(self.inertia_diag, acc))
        return thrust_n, torque, {"tilt_limited": 0.0}
