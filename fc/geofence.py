"""Geofence and rally points from the MAVLink mission protocol's FENCE and RALLY types, pure.

A fence is what QGroundControl and MAVSDK upload as MISSION_ITEM_INTs of type FENCE: polygons (each vertex an
item, param1 the polygon's vertex count, all its vertices in a row) and circles (param1 the radius), each an
inclusion (the vehicle must stay inside; with several inclusions, inside one of them) or an exclusion (it must
stay out), plus an optional return point (kept, not flown to). PX4's GF_MAX_HOR_DIST and GF_MAX_VER_DIST
(0: off) bound the distance from home and the height above it. Rally points (RALLY, NAV_RALLY_POINT) are
places Return may go to instead of home (fc/commander.py: the nearest, as PX4's RTL_TYPE 0).

`Fence.breach(north, east, up)` says what a position violates, in words, or "" when it is inside; the commander
checks the estimated position each tick and acts by GF_ACTION.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from quadsitl.common.mav import mavlink

POLYGON_IN, POLYGON_OUT = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE_IN, CIRCLE_OUT = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
RETURN_POINT = mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT
RALLY_POINT = mavlink.MAV_CMD_NAV_RALLY_POINT
MAX_VERTICES = 100
MAX_RANGE_M = 10_000.0

Point = tuple[float, float]


class Fence(NamedTuple):
    inclusions: tuple[tuple[Point, ...], ...] = ()  # polygons, NED (north, east) m
    exclusions: tuple[tuple[Point, ...], ...] = ()
    circles_in: tuple[tuple[float, float, float], ...] = ()  # (north, east, radius) m
    circles_out: tuple[tuple[float, float, float], ...] = ()
    return_point: tuple[float, float, float] | None = None

    @property
    def empty(self) -> bool:
        return not (self.inclusions or self.exclusions or self.circles_in or self.circles_out)

    def breach(self, north: float, east: float) -> str:
        """What (north, east) violates, or "" (inside every rule)."""
        if self.inclusions or self.circles_in:
            inside = any(contains(p, north, east) for p in self.inclusions) or any(
                math.hypot(north - n, east - e) <= r for n, e, r in self.circles_in)
            if not inside:
                return "outside the fence"
        if any(contains(p, north, east) for p in self.exclusions) or any(
                math.hypot(north - n, east - e) < r for n, e, r in self.circles_out):
            return "in an exclusion zone"
        return ""


def contains(polygon: tuple[Point, ...], x: float, y: float) -> bool:
    """Even-odd rule: is (x, y) inside the polygon (a point on an edge may count either way)."""
    inside = False
    n = len(polygon)
    for i in range(n):
        (x1, y1), (x2, y2) = polygon[i], polygon[(i + 1) % n]
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def _ned(msg, home) -> tuple[float, float, float]:
    """An item's position in local NED (global frames by home, LOCAL_NED as is), or ValueError."""
    if msg.frame == mavlink.MAV_FRAME_LOCAL_NED:
        n, e, d = msg.x * 1e-4, msg.y * 1e-4, msg.z
    elif msg.frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                       mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        lat, lon = msg.x * 1e-7, msg.y * 1e-7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise ValueError(mavlink.MAV_MISSION_INVALID_PARAM5_X, f"position {lat}, {lon} not on Earth")
        relative = msg.frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        z = msg.z if math.isfinite(msg.z) else 0.0
        n, e, d = home.to_ned(lat, lon, z + home.alt_m if relative else z)
        if not relative and not math.isfinite(msg.z):
            d = 0.0
    else:
        raise ValueError(mavlink.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {msg.frame} not supported")
    if math.hypot(n, e) > MAX_RANGE_M:
        raise ValueError(mavlink.MAV_MISSION_INVALID_PARAM5_X, f"{math.hypot(n, e):.0f} m from home")
    return n, e, d


def fence_from_items(items: list, home) -> Fence:
    """The Fence a complete FENCE upload describes, or ValueError(MAV_MISSION_RESULT, reason)."""
    inclusions, exclusions, circles_in, circles_out = [], [], [], []
    ret = None
    i = 0
    while i < len(items):
        m = items[i]
        if m.command in (POLYGON_IN, POLYGON_OUT):
            count = m.param1
            if not (math.isfinite(count) and count == int(count) and 3 <= count <= MAX_VERTICES):
                raise ValueError(mavlink.MAV_MISSION_INVALID_PARAM1, f"item {m.seq}: polygon of {count} vertices")
            count = int(count)
            vertices = items[i:i + count]
            if len(vertices) < count or any(v.command != m.command or v.param1 != m.param1 for v in vertices):
                raise ValueError(mavlink.MAV_MISSION_INVALID_SEQUENCE, f"item {m.seq}: polygon's vertices not in a row")
            polygon = tuple(_ned(v, home)[:2] for v in vertices)
            (inclusions if m.command == POLYGON_IN else exclusions).append(polygon)
            i += count
            continue
        if m.command in (CIRCLE_IN, CIRCLE_OUT):
            if not (math.isfinite(m.param1) and 0.0 < m.param1 <= MAX_RANGE_M):
                raise ValueError(mavlink.MAV_MISSION_INVALID_PARAM1, f"item {m.seq}: circle radius {m.param1}")
            n, e, _ = _ned(m, home)
            (circles_in if m.command == CIRCLE_IN else circles_out).append((n, e, float(m.param1)))
        elif m.command == RETURN_POINT:
            ret = _ned(m, home)
        else:
            raise ValueError(mavlink.MAV_MISSION_UNSUPPORTED, f"item {m.seq}: command {m.command} is not a fence item")
        i += 1
    return Fence(tuple(inclusions), tuple(exclusions), tuple(circles_in), tuple(circles_out), ret)


def rally_from_items(items: list, home) -> tuple[tuple[float, float, float], ...]:
    """The rally points (local NED; altitude relative to home) of a RALLY upload, or ValueError."""
    points = []
    for m in items:
        if m.command != RALLY_POINT:
            raise ValueError(mavlink.MAV_MISSION_UNSUPPORTED, f"item {m.seq}: command {m.command} is not a rally point")
        n, e, d = _ned(m, home)
        if not -1000.0 <= -d <= 1000.0:
            raise ValueError(mavlink.MAV_MISSION_INVALID_PARAM7, f"item {m.seq}: altitude {-d:.0f} m")
        points.append((n, e, d))
    return tuple(points)
