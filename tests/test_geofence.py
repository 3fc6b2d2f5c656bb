"""Issue 11, item 2: geofences and rally points by the mission protocol (types FENCE and RALLY), enforced and
used as PX4 does (GF_ACTION, RTL_TYPE 0). In-process, lockstep."""

import math

import pytest

from quadsitl.common.mav import mavlink as M
from quadsitl.fc.geofence import Fence, contains
from tests.station import NAN7, Station

FENCE, RALLY = M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY


def upload(st: Station, items, mission_type: int) -> int:
    """Upload `items` (MISSION_ITEM_INT of that type) as a ground station does; the final MISSION_ACK's result."""
    st.heard.clear()
    st.send(st.mav.mission_count_encode(1, 1, len(items), mission_type))
    for _ in range(len(items) + 2):
        st.run(0.05)
        ack = st.last("MISSION_ACK")
        if ack is not None:
            return ack.type
        req = st.last("MISSION_REQUEST_INT")
        assert req.mission_type == mission_type
        st.heard.clear()
        st.send(items[req.seq])
    raise AssertionError("no MISSION_ACK")


def item(st, seq, command, n, e, param1, mission_type, alt=0.0):
    lat, lon, _ = st.flight.fc.fc.home.to_geodetic(n, e, 0.0)
    return st.mav.mission_item_int_encode(1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, 0, 1, param1, 0, 0, 0,
                                          round(lat * 1e7), round(lon * 1e7), alt, mission_type)


def square(st, half: float, command=M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, start=0):
    corners = ((half, half), (half, -half), (-half, -half), (-half, half))
    return [item(st, start + i, command, n, e, 4, FENCE) for i, (n, e) in enumerate(corners)]


def test_polygon_and_circle_rules():
    sq = ((10.0, 10.0), (10.0, -10.0), (-10.0, -10.0), (-10.0, 10.0))
    assert contains(sq, 0.0, 0.0) and not contains(sq, 11.0, 0.0)
    f = Fence(inclusions=(sq,), circles_out=((5.0, 5.0, 2.0),))
    assert f.breach(0.0, 0.0) == ""
    assert f.breach(12.0, 0.0) == "outside the fence"
    assert f.breach(5.5, 5.0) == "in an exclusion zone"
    assert Fence().empty and Fence().breach(1e4, 1e4) == ""


def test_fence_upload_download_and_bad_fences():
    st = Station()
    st.run(0.5)
    items = square(st, 20.0) + [item(st, 4, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 5, 5, 3.0, FENCE)]
    assert upload(st, items, FENCE) == M.MAV_MISSION_ACCEPTED
    fence = st.commander.fence
    assert len(fence.inclusions) == 1 and fence.circles_out[0][2] == 3.0
    st.send(st.mav.mission_request_list_encode(1, 1, FENCE))
    st.run(0.05)
    assert st.last("MISSION_COUNT").count == 5 and st.last("MISSION_COUNT").mission_type == FENCE
    st.send(st.mav.mission_request_int_encode(1, 1, 4, FENCE))
    st.run(0.05)
    got = st.last("MISSION_ITEM_INT")
    assert got.command == M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION and got.mission_type == FENCE and got.param1 == 3.0
    assert st.flight.fc.ground.missions.items == []  # the mission is another type: untouched
    short = square(st, 20.0)[:3]  # a 4-vertex polygon cut short
    assert upload(st, short, FENCE) == M.MAV_MISSION_INVALID_SEQUENCE
    bad = [item(st, 0, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0, 0, math.nan, FENCE)]
    assert upload(st, bad, FENCE) == M.MAV_MISSION_INVALID_PARAM1
    assert st.commander.fence == fence  # a refused upload keeps the fence there was
    st.send(st.mav.mission_clear_all_encode(1, 1, FENCE))
    st.run(0.05)
    assert st.commander.fence.empty


@pytest.mark.parametrize("action, mode", [(2, "hold"), (3, "return"), (5, "land")])
def test_a_breach_is_said_and_acted_on(action, mode):
    st = Station(f"fc.params.GF_ACTION={action}")
    st.take_off()
    assert upload(st, square(st, 8.0), FENCE) == M.MAV_MISSION_ACCEPTED
    lat, lon, _ = st.flight.fc.fc.home.to_geodetic(30.0, 0.0, 0.0)
    assert st.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, lat, lon, math.nan) == M.MAV_RESULT_ACCEPTED
    assert st.run(30.0, until=lambda: any(t.startswith("Geofence: outside the fence") for t in st.texts()))
    assert st.commander.mode == mode
    st.run(20.0)
    # it did not fly on to 30 m: it stopped from 5 m/s (MPC_XY_VEL_MAX) within 3 m/s^2, v (15/8 v / a) / 2 = 7.8 m
    assert st.truth[0] < 8.0 + 7.8 + 1.0


def test_max_distance_and_height_limits():
    st = Station("fc.params.GF_MAX_VER_DIST=4", "fc.params.GF_ACTION=2")
    st.take_off()
    lat, lon, alt = st.flight.fc.fc.home.to_geodetic(0.0, 0.0, -20.0)
    assert st.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, lat, lon, alt) == M.MAV_RESULT_ACCEPTED
    assert st.run(20.0, until=lambda: "Geofence: over 4 m high: Hold" in st.texts())
    st.run(10.0)
    # held, not flown on to 20 m: a climb at 2.7 m/s still accelerating stops within MPC_JERK_AUTO in about 4.7 m
    assert -st.truth[2] < 4.0 + 5.5 and abs(st.truth[5]) < 0.05


def test_return_goes_to_the_nearest_rally_point():
    st = Station("fc.params.RTL_RETURN_ALT=4")
    st.run(0.5)
    rally = [item(st, 0, M.MAV_CMD_NAV_RALLY_POINT, 25, 0, 0, RALLY, 4.0), item(st, 1, M.MAV_CMD_NAV_RALLY_POINT, -40, 0, 0, RALLY, 4.0)]
    assert upload(st, rally, RALLY) == M.MAV_MISSION_ACCEPTED
    assert len(st.commander.rally) == 2
    st.take_off()
    lat, lon, _ = st.flight.fc.fc.home.to_geodetic(18.0, 0.0, 0.0)
    assert st.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, lat, lon, math.nan) == M.MAV_RESULT_ACCEPTED
    st.run(25.0)
    assert st.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, *NAN7) == M.MAV_RESULT_ACCEPTED
    assert st.run(60.0, until=lambda: not st.commander.armed)
    assert math.dist(st.truth[:2], (25.0, 0.0)) < 0.5  # the rally point 7 m on, not home 18 m back


def test_arming_outside_the_fence_is_denied_with_the_reason():
    st = Station()
    st.run(0.5)
    shifted = [item(st, i, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, n, e, 4, FENCE)
               for i, (n, e) in enumerate(((60, 10), (60, -10), (40, -10), (40, 10)))]  # 40..60 m north: not here
    assert upload(st, shifted, FENCE) == M.MAV_MISSION_ACCEPTED
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_DENIED
    assert "Arming denied: outside the fence" in st.texts() and not st.commander.armed
    st.send(st.mav.mission_clear_all_encode(1, 1, FENCE))
    st.run(0.1)
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
