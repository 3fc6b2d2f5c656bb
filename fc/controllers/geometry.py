"""Thrust-direction geometry the controllers share (PX4's ControlMath and matrix::Quatf), pure."""

from __future__ import annotations

import math

from quadsitl.common.rotation import cross, dot, normalized, quat_from_dcm


def quat_between(src: tuple, dst: tuple) -> tuple:
    """The shortest rotation taking unit vector src to dst (matrix::Quatf(src, dst))."""
    cr = cross(src, dst)
    d = dot(src, dst)
    if dot(cr, cr) < 1e-12 and d < 0.0:  # opposite: any perpendicular axis
        a = [abs(v) for v in src]
        axis = (1.0, 0.0, 0.0) if a[0] <= a[1] and a[0] <= a[2] else ((0.0, 1.0, 0.0) if a[1] <= a[2] else (0.0, 0.0, 1.0))
        cr = cross(src, axis)
        q = (0.0, *cr)
    else:
        q = (d + math.sqrt(dot(src, src) * dot(dst, dst)), *cr)
    n = math.sqrt(sum(v * v for v in q))
    return tuple(v / n for v in q)


def bodyz_to_attitude(body_z: tuple, yaw_rad: float) -> tuple:
    """The attitude whose body z is body_z (NED, unit) with the given heading (ControlMath::bodyzToAttitude)."""
    y_c = (-math.sin(yaw_rad), math.cos(yaw_rad), 0.0)
    body_x = cross(y_c, body_z)
    if body_z[2] < 0.0:
        body_x = (-body_x[0], -body_x[1], -body_x[2])
    if abs(body_z[2]) < 1e-6:
        body_x = (0.0, 0.0, 1.0)
    body_x = normalized(body_x)
    body_y = cross(body_z, body_x)
    return quat_from_dcm(((body_x[0], body_y[0], body_z[0]), (body_x[1], body_y[1], body_z[1]),
                          (body_x[2], body_y[2], body_z[2])))


def limit_tilt(body_z: tuple, tilt_max_rad: float) -> tuple:
    """body_z pulled towards straight down until its angle from it is at most tilt_max (ControlMath::limitTilt)."""
    cos_tilt = max(-1.0, min(1.0, body_z[2]))
    angle = math.acos(cos_tilt)
    if angle <= tilt_max_rad:
        return body_z
    r = normalized((body_z[0], body_z[1], 0.0))  # body_z less its part along down
    if r == (0.0, 0.0, 0.0):  # straight up: any direction (PX4 takes x)
        r = (1.0, 0.0, 0.0)
    c, s = math.cos(tilt_max_rad), math.sin(tilt_max_rad)
    return (s * r[0], s * r[1], c)
