"""The circle of PX4's Orbit mode (MAV_CMD_DO_ORBIT) as a reference with continuous r, r', r'', r''', pure.

On the circle of centre c and radius R the angle is theta(t); the reference is

    r = c + R u,   r' = R w u_p,   r'' = R w' u_p - R w^2 u,   r''' = R w'' u_p - 3 R w w' u - R w^3 u_p

with u = (cos theta, sin theta) in (north, east), u_p = (-sin theta, cos theta) and w = theta'. The angular
speed ramps from 0 to its final value w_f = v / R (sign: clockwise seen from above is positive, as PX4 takes
the radius' sign) by the quintic smoothstep w = w_f (10 s^3 - 15 s^4 + 6 s^5), s = (t - t0) / T_ramp, so the
tangential acceleration and jerk start and end at zero and the SMC meets no step; T_ramp keeps the peak
tangential acceleration 15/8 v / T and jerk 10/sqrt(3) v / T^2 within the limits. The speed is held within
sqrt(a R) so that the centripetal v^2 / R stays within the same limit. The snap is fed forward:

    r'''' = R (w''' - 6 w^2 w') u_p + R (w^4 - 4 w w'' - 3 w'^2) u.

The height is the centre's.

Yaw (param3, ORBIT_YAW_BEHAVIOUR): 0 front to the centre, 1 the heading at the start, 2 and 4 as it is,
3 front along the tangent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from quadsitl.fc.trajectory import Reference

YAW_TO_CENTRE, YAW_INITIAL, YAW_UNCONTROLLED, YAW_TANGENT, YAW_RC = 0, 1, 2, 3, 4
MIN_RADIUS_M, MAX_RADIUS_M = 1.0, 1000.0


def orbit_speed(speed_m_s: float, radius_m: float, max_speed: float, max_accel: float) -> float:
    """The tangential speed flown: asked (NaN: 1 m/s, PX4's default), within MPC_XY_VEL_MAX and sqrt(a R)."""
    v = 1.0 if math.isnan(speed_m_s) else abs(speed_m_s)
    return min(v, max_speed, math.sqrt(max_accel * abs(radius_m)))


@dataclass(frozen=True)
class Orbit:
    centre_ned: tuple[float, float, float]
    radius_m: float  # > 0
    omega_rad_s: float  # final angular speed, signed: > 0 clockwise seen from above (north to east)
    theta0_rad: float  # angle of the entry point
    t0_s: float
    ramp_s: float
    yaw_behaviour: int
    yaw0_rad: float

    @classmethod
    def start(cls, centre, radius_m: float, speed_m_s: float, entry_ned, t0_s: float, max_accel: float,
              yaw_behaviour: int, yaw0_rad: float, max_jerk: float = math.inf) -> "Orbit":
        """An orbit entered at the circle point nearest `entry_ned` (where the vehicle arrives), ramping up."""
        r = abs(radius_m)
        theta0 = math.atan2(entry_ned[1] - centre[1], entry_ned[0] - centre[0])
        omega = math.copysign(speed_m_s / r, radius_m)
        ramp = max(15.0 / 8.0 * speed_m_s / max_accel, math.sqrt(10.0 / math.sqrt(3.0) * speed_m_s / max_jerk), 0.5)
        return cls(tuple(centre), r, omega, theta0, t0_s, ramp, yaw_behaviour, yaw0_rad)

    def entry(self) -> tuple[float, float, float]:
        c, r = self.centre_ned, self.radius_m
        return (c[0] + r * math.cos(self.theta0_rad), c[1] + r * math.sin(self.theta0_rad), c[2])

    def _angle(self, t: float) -> tuple[float, float, float, float, float]:
        """theta, w, w', w'', w''' at t (the ramp, then constant speed)."""
        tau = max(t - self.t0_s, 0.0)
        wf, T = self.omega_rad_s, self.ramp_s
        if tau < T:
            s = tau / T
            theta = self.theta0_rad + wf * T * (2.5 * s ** 4 - 3.0 * s ** 5 + s ** 6)
            return (theta, wf * (10.0 * s ** 3 - 15.0 * s ** 4 + 6.0 * s ** 5),
                    wf * (30.0 * s * s - 60.0 * s ** 3 + 30.0 * s ** 4) / T,
                    wf * (60.0 * s - 180.0 * s * s + 120.0 * s ** 3) / (T * T),
                    wf * (60.0 - 360.0 * s + 360.0 * s * s) / T ** 3)
        theta = self.theta0_rad + wf * (0.5 * T + (tau - T))
        return theta, wf, 0.0, 0.0, 0.0

    def at(self, t: float) -> Reference:
        theta, w, w1, w2, w3 = self._angle(t)
        c, r = self.centre_ned, self.radius_m
        cu, su = math.cos(theta), math.sin(theta)
        u, up = (cu, su), (-su, cu)
        pos = (c[0] + r * cu, c[1] + r * su, c[2])
        vel = (r * w * up[0], r * w * up[1], 0.0)
        acc = (r * w1 * up[0] - r * w * w * u[0], r * w1 * up[1] - r * w * w * u[1], 0.0)
        jerk = tuple(r * w2 * up[i] - 3 * r * w * w1 * u[i] - r * w ** 3 * up[i] for i in range(2)) + (0.0,)
        snap = tuple(r * (w3 - 6 * w * w * w1) * up[i] + r * (w ** 4 - 4 * w * w2 - 3 * w1 * w1) * u[i]
                     for i in range(2)) + (0.0,)
        return Reference(pos, vel, acc, jerk, snap)  # type: ignore[arg-type]

    def yaw_rate(self, t: float) -> float:
        """The heading's rate of turn for `yaw` (the yaw PD's feed-forward): theta' facing the centre or the
        tangent, 0 otherwise."""
        return self._angle(t)[1] if self.yaw_behaviour in (YAW_TO_CENTRE, YAW_TANGENT) else 0.0

    def yaw(self, t: float, current_rad: float) -> float:
        theta = self._angle(t)[0]
        if self.yaw_behaviour == YAW_TO_CENTRE:
            return math.remainder(theta + math.pi, math.tau)
        if self.yaw_behaviour == YAW_INITIAL:
            return self.yaw0_rad
        if self.yaw_behaviour == YAW_TANGENT:
            return math.remainder(theta + math.copysign(0.5 * math.pi, self.omega_rad_s), math.tau)
        return current_rad
