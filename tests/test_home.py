"""Issue 10, item 5: the fc's home (the origin of its local NED) comes from the vehicle, not from the scenario.

PX4's EKF2 sets its origin from the first good GPS fix, mapped to where the estimate already is; our fc
does the same with GPS or HIL_STATE_QUATERNION, unless `fc.home` fixes it. `plant.home` configures our
plant only.
"""

import math

import pytest

from quadsitl.common.config import ConfigError
from quadsitl.common.geodesy import Home, Origin
from quadsitl.common.mav import mavlink as M
from quadsitl.common.scenario import read_scenario
from quadsitl.fc.core import make_flight_computer
from tests.station import Station

ELSEWHERE = ("plant.home.lat_deg=-33.8568", "plant.home.lon_deg=151.2153", "plant.home.alt_m=12.0")


def test_the_first_fix_maps_to_where_the_estimate_is_and_is_taken_once():
    o = Origin()
    assert not o.known and o.home == Home()  # PX4 SITL's default stands in until a fix
    assert o.learn(-33.8568, 151.2153, 12.0, (2.0, -1.0, -0.5), "GPS")
    assert o.known and o.source == "GPS"
    n, e, d = o.to_ned(-33.8568, 151.2153, 12.0)
    assert (n, e, d) == pytest.approx((2.0, -1.0, -0.5), abs=1e-6)  # a frame motion capture started keeps its coordinates
    assert not o.learn(10.0, 10.0, 100.0, (0.0, 0.0, 0.0), "GPS")  # once
    assert o.to_ned(-33.8568, 151.2153, 12.0) == pytest.approx((2.0, -1.0, -0.5), abs=1e-6)


def test_a_fix_that_is_no_place_to_fly_is_not_taken():
    o = Origin()
    for lat, lon, alt in ((90.0, 0.0, 0.0), (0.0, 181.0, 0.0), (0.0, 0.0, 1e6), (math.nan, 0.0, 0.0), (0.0, 0.0, -math.inf)):
        assert not o.learn(lat, lon, alt, (0.0, 0.0, 0.0), "GPS"), (lat, lon, alt)
    assert not o.known


def test_fc_home_fixes_the_origin_and_names_a_bad_key():
    fc = make_flight_computer(read_scenario("paper-case1", ["fc.home={lat_deg: 10.0, lon_deg: 20.0, alt_m: 100.0}"]))
    assert fc.home.known and fc.home.source == "fc.home" and fc.home.home == Home(10.0, 20.0, 100.0)
    assert not fc.home.learn(1.0, 2.0, 3.0, (0.0, 0.0, 0.0), "GPS")
    assert not make_flight_computer(read_scenario("paper-case1", list(ELSEWHERE))).home.known  # plant.home: the plant's
    with pytest.raises(ConfigError, match=r"fc\.home\.lat_deg: must be <= 89"):
        make_flight_computer(read_scenario("paper-case1", ["fc.home={lat_deg: 95.0}"]))


def test_home_position_is_where_the_plant_put_the_vehicle():
    """Our plant at another home: the fc learns it from the plant's ground truth, says so, and reports it."""
    st = Station(*ELSEWHERE)
    st.run(1.0)
    assert any(t.startswith("Home set from ground truth") for t in st.texts()), st.texts()
    st.send(st.mav.command_long_encode(1, 1, M.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0))
    st.run(0.2)
    home = st.last("HOME_POSITION")
    assert home.latitude * 1e-7 == pytest.approx(-33.8568, abs=2e-7)  # to the wire's degE7 (about 1 cm)
    assert home.longitude * 1e-7 == pytest.approx(151.2153, abs=2e-7)
    assert home.altitude * 1e-3 == pytest.approx(12.0, abs=0.01)
    pos = st.last("GLOBAL_POSITION_INT")
    assert pos.lat * 1e-7 == pytest.approx(-33.8568, abs=1e-6) and pos.relative_alt == pytest.approx(0, abs=20)


def test_home_position_is_where_it_armed():
    """PX4's HOME_POSITION is the arming spot (local x, y, z and lat/lon/alt), not the frame origin."""
    st = Station("plant.initial.position_ned_m=[3.0, -2.0, 0.0]")
    st.run(1.0)
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    st.send(st.mav.command_long_encode(1, 1, M.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0))
    st.run(0.2)
    home = st.last("HOME_POSITION")
    assert (home.x, home.y) == pytest.approx((3.0, -2.0), abs=0.02)
    lat, lon, _ = Home().to_geodetic(3.0, -2.0, 0.0)
    assert home.latitude * 1e-7 == pytest.approx(lat, abs=3e-7) and home.longitude * 1e-7 == pytest.approx(lon, abs=3e-7)

