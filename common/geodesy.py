"""Local NED <-> geodetic conversion about a home origin (the one place this conversion lives).

A local tangent plane on the WGS-84 ellipsoid, accurate to millimetres within a few kilometres of
home, which is the scale of SITL flights. Altitude is metres above mean sea level.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

from quadsitl.common.config import spec

_A = 6378137.0  # WGS-84 semi-major axis, m
_E2 = 6.69437999014e-3  # WGS-84 first eccentricity squared


@dataclass(frozen=True)
class Home:
    """Geodetic origin of local NED (default: PX4 SITL's, Zurich)."""

    lat_deg: float = spec(47.397742, unit="deg", ge=-89.0, le=89.0)
    lon_deg: float = spec(8.545594, unit="deg", ge=-180.0, le=180.0)
    alt_m: float = spec(488.0, unit="m AMSL", ge=-500.0, le=9000.0)

    @cached_property
    def _radii(self) -> tuple[float, float]:
        s = math.sin(math.radians(self.lat_deg))
        w = math.sqrt(1.0 - _E2 * s * s)
        r_north = _A * (1.0 - _E2) / (w * w * w)  # meridian radius of curvature
        r_east = _A / w * math.cos(math.radians(self.lat_deg))  # parallel radius
        return r_north, r_east

    def to_geodetic(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m AMSL) of a local NED position."""
        r_n, r_e = self._radii
        return (
            self.lat_deg + math.degrees(north_m / r_n),
            self.lon_deg + math.degrees(east_m / r_e),
            self.alt_m - down_m,
        )

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """Local NED position of a geodetic point."""
        r_n, r_e = self._radii
        return (
            math.radians(lat_deg - self.lat_deg) * r_n,
            math.radians(lon_deg - self.lon_deg) * r_e,
            self.alt_m - alt_m,
        )

    def at(self, north_m: float, east_m: float, down_m: float) -> "Home":
        """The Home at a local NED point of this one (same tangent-plane approximation)."""
        return Home(*self.to_geodetic(north_m, east_m, down_m))


def plausible_home(lat_deg: float, lon_deg: float, alt_m: float) -> bool:
    """A place the tangent plane works (not at a pole, on Earth, an altitude a quadrotor flies at)."""
    return -89.0 <= lat_deg <= 89.0 and -180.0 <= lon_deg <= 180.0 and -500.0 <= alt_m <= 9000.0


class Origin:
    """The geodetic origin of the fc's local NED, shared by reference by everything that converts.

    Fixed when configured (`fc.home`); otherwise learnt once, from the first good position fix, as PX4's
    EKF2 sets its origin: the fix maps to where the estimate already is (zero when it has no position yet),
    so a local frame that another source (motion capture) started keeps its coordinates. Until then the
    default Home stands in, so telemetry has somewhere to put the vehicle.
    """

    def __init__(self, home: Home | None = None, fixed: bool = False) -> None:
        self.home = home or Home()
        self.known = fixed
        self.source = "fc.home" if fixed else ""

    def learn(self, lat_deg: float, lon_deg: float, alt_m: float, at_ned: tuple[float, float, float],
              source: str) -> bool:
        """Take a fix at local NED `at_ned` as the origin's reference, once; True if it was taken."""
        if self.known or not plausible_home(lat_deg, lon_deg, alt_m):
            return False
        fix = Home(lat_deg, lon_deg, alt_m)
        self.home = fix.at(-at_ned[0], -at_ned[1], -at_ned[2])
        self.known, self.source = True, source
        return True

    @property
    def lat_deg(self) -> float:
        return self.home.lat_deg

    @property
    def lon_deg(self) -> float:
        return self.home.lon_deg

    @property
    def alt_m(self) -> float:
        return self.home.alt_m

    def to_geodetic(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        return self.home.to_geodetic(north_m, east_m, down_m)

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        return self.home.to_ned(lat_deg, lon_deg, alt_m)
