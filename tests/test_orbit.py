"""Issue 11, item 6: PX4's Orbit (DO_ORBIT) as a reference the SMC can track (fc/orbit.py), and flown."""

import math

import pytest

from quadsitl.common.mav import mavlink as M
from quadsitl.fc.orbit import Orbit, orbit_speed
from tests.station import Station


def test_the_circle_reference_is_consistent_and_smooth():
    o = Orbit.start((10.0, -5.0, -3.0), -4.0, 2.0, (10.0, -1.0, -3.0), 1.0, 0.5, 0, 0.0)  # counter-clockwise
    assert o.entry() == pytest.approx((10.0, -1.0, -3.0))
    h = 1e-5
    for t in (1.001, 1.7, 1.0 + o.ramp_s - 1e-3, 1.0 + o.ramp_s + 1e-3, 20.0):
        a, b = o.at(t - h), o.at(t + h)
        for lo, hi, d in ((a.pos, b.pos, o.at(t).vel), (a.vel, b.vel, o.at(t).acc), (a.acc, b.acc, o.at(t).jerk),
                          (a.jerk, b.jerk, o.at(t).snap)):
            assert [(y - x) / (2 * h) for x, y in zip(lo, hi)] == pytest.approx(list(d), abs=1e-4)
        r = o.at(t)
        assert math.dist(r.pos[:2], (10.0, -5.0)) == pytest.approx(4.0) and r.pos[2] == -3.0
    late = o.at(30.0)
    assert math.hypot(*late.vel[:2]) == pytest.approx(2.0)
    assert math.hypot(*late.acc[:2]) == pytest.approx(2.0 ** 2 / 4.0)  # centripetal v^2 / R
    start = o.at(1.0)
    assert start.vel == (0.0, 0.0, 0.0) and math.hypot(*start.acc[:2]) == pytest.approx(0.0, abs=1e-12)
    # counter-clockwise from the east side of the centre (theta = 90 deg): it first moves north
    assert o.at(1.5).vel[0] < 0.0 or o.omega_rad_s < 0.0
    assert orbit_speed(math.nan, 10.0, 5.0, 0.5) == 1.0 and orbit_speed(9.0, 2.0, 5.0, 0.5) == pytest.approx(1.0)


def test_do_orbit_flies_the_circle_facing_the_centre():
    st = Station()
    st.take_off()
    home = st.flight.fc.fc.home
    lat, lon, alt = home.to_geodetic(0.0, 6.0, -3.0)
    st.send(st.mav.command_int_encode(1, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_ORBIT, 0, 1, 5.0, 1.0, 0, 0,
                                      round(lat * 1e7), round(lon * 1e7), alt))
    st.run(0.2)
    ack = [m for m in st.heard if m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_DO_ORBIT]
    assert ack and ack[-1].result == M.MAV_RESULT_ACCEPTED
    st.run(25.0)  # to the circle, ramp up, and round
    assert st.commander.mode == "orbit" and st.mode() == 0x01030000  # PX4: POSCTL, sub-mode ORBIT
    radii, speeds, facing = [], [], []
    for _ in range(40):
        st.run(0.25)
        n, e = st.truth[0], st.truth[1] - 6.0
        radii.append(math.hypot(n, e))
        speeds.append(math.hypot(*st.truth[3:5]))
        from quadsitl.common.rotation import euler_from_quat
        yaw = euler_from_quat(st.truth[6:10])[2]
        facing.append(abs(math.remainder(yaw - math.atan2(-e, -n), math.tau)))
    assert max(abs(r - 5.0) for r in radii) < 0.15
    assert min(speeds) > 0.9 and max(speeds) < 1.1
    assert max(facing) < math.radians(5.0)
    assert abs(st.truth[2] + 3.0) < 0.1
