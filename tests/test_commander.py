"""Modes, arming, offboard setpoints, missions and failsafes: a ground station's MAVLink bytes into the
fc's ground link, plant and fc in lockstep in one process (deterministic: no sleeps, no wall clock)."""

import math

import pytest

from quadsitl.common.mav import mavlink
from quadsitl.fc.commander import PX4_AUTO_LAND, PX4_AUTO_LOITER, PX4_AUTO_MISSION, PX4_AUTO_TAKEOFF, PX4_OFFBOARD, PX4_POSCTL
from tests.station import NAN7, RATE, Station  # noqa: F401 (RATE: re-exported for other test modules)

def test_arm_take_off_to_mis_takeoff_alt_and_land_then_disarm():
    st = Station("fc.params.MIS_TAKEOFF_ALT=4.0")
    st.run(1.0)
    assert st.command(mavlink.MAV_CMD_NAV_TAKEOFF, *NAN7) == mavlink.MAV_RESULT_DENIED  # disarmed
    assert st.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    st.run(1.1)
    assert st.last("HEARTBEAT").base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert st.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert st.command(mavlink.MAV_CMD_NAV_TAKEOFF, *NAN7) == mavlink.MAV_RESULT_ACCEPTED
    st.run(1.1)
    assert st.mode() == PX4_AUTO_TAKEOFF
    assert st.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_TAKEOFF
    assert st.run(15.0, until=lambda: st.commander.mode == "hold")
    st.run(3.0)
    assert st.mode() == PX4_AUTO_LOITER
    assert st.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    assert abs(-st.truth[2] - 4.0) < 0.1 and math.hypot(st.truth[0], st.truth[1]) < 0.1
    # disarming in the air is refused without force, and said why
    assert st.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_DENIED
    assert any("not landed" in t for t in st.texts())
    assert st.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
    st.run(1.1)
    assert st.mode() == PX4_AUTO_LAND
    assert st.run(30.0, until=lambda: not st.commander.armed)  # landed, then disarmed after COM_DISARM_LAND
    assert st.truth[2] == 0.0
    st.run(0.1)
    assert "Disarmed: landed" in st.texts()
    st.run(1.1)
    assert not st.last("HEARTBEAT").base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_disarms_itself_when_armed_on_the_ground_without_taking_off():
    st = Station("fc.params.COM_DISARM_PRFLT=3")
    st.run(1.0)
    st.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert st.commander.armed
    assert st.run(4.0, until=lambda: not st.commander.armed)
    assert any("no takeoff" in t for t in st.texts())


def test_offboard_needs_a_setpoint_stream_then_shapes_a_bare_position_step():
    st = Station()
    st.take_off()
    here = st.commander.ref.pos
    # PX4's rule: no offboard before setpoints stream
    assert st.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    st.start_offboard((1, 0x09F8, here[0] + 8.0, here[1], here[2], 0, 0, 0, 0, 0, 0, 0.0, 0.0))
    start = len(st.refs)
    st.run(20.0)
    assert st.mode() == PX4_OFFBOARD
    refs = st.refs[start:]
    p = st.commander.params
    assert max(math.hypot(r.vel[0], r.vel[1]) for r in refs) <= p["MPC_XY_VEL_MAX"] + 1e-9
    assert max(math.hypot(r.acc[0], r.acc[1]) for r in refs) <= p["MPC_ACC_HOR"] * 1.001
    steps = [math.dist(a.pos, b.pos) for a, b in zip(refs, refs[1:])]
    assert max(steps) < p["MPC_XY_VEL_MAX"] / RATE * 1.01  # no jump: the step became a move
    assert abs(st.truth[0] - (here[0] + 8.0)) < 0.05


def test_offboard_velocity_and_full_trajectory_points_reach_the_smc_as_given():
    st = Station()
    st.take_off()
    here = st.commander.ref.pos
    st.start_offboard((1, 0x09C7, 0, 0, 0, 0.0, 1.0, 0.0, 0, 0, 0, 0.0, 0.0))  # 1 m/s east
    st.run(8.0)
    assert abs(st.commander.ref.vel[1] - 1.0) < 1e-9
    assert abs(st.last("LOCAL_POSITION_NED").vy - 1.0) < 0.1
    # a trajectory point: position, velocity and acceleration pass straight through as r, r', r''
    point = (here[0] + 1.0, st.commander.ref.pos[1], here[2], 0.2, 0.0, 0.0, 0.05, 0.0, 0.0)
    st.stream = (1, 0x0000 | 0x0800, *point, 0.3, 0.0)
    st.run(0.2)
    r = st.commander.ref  # (as the float32 the wire carries)
    assert r.pos + r.vel + r.acc == pytest.approx(point, abs=1e-5)
    assert st.commander.yaw == pytest.approx(0.3)


def test_bad_setpoints_are_refused_counted_and_do_not_move_the_vehicle():
    st = Station()
    st.take_off()
    here = st.commander.ref.pos
    st.start_offboard((1, 0x09F8, here[0], here[1], here[2], 0, 0, 0, 0, 0, 0, 0.0, 0.0))
    for bad in ((math.nan, 0.0, -3.0), (math.inf, 0.0, -3.0), (1e6, 0.0, -3.0), (0.0, 0.0, 50.0)):
        st.send(st.mav.set_position_target_local_ned_encode(0, 1, 1, 1, 0x09F8, *bad, 0, 0, 0, 0, 0, 0, 0.0, 0.0))
        st.run(0.3)
    ground = st.flight.fc.ground
    assert ground.setpoints_refused == 4
    assert any(t.startswith("setpoint refused") for t in st.texts())
    assert math.dist(st.commander.ref.pos, here) < 1e-5 and st.commander.mode == "offboard"
    st.run(2.0)
    assert math.dist(st.truth[:3], here) < 0.1


def test_offboard_loss_takes_com_obl_rc_act():
    st = Station("fc.params.COM_OBL_RC_ACT=4", "fc.params.COM_OF_LOSS_T=0.5")  # 4: land
    st.take_off()
    here = st.commander.ref.pos
    st.start_offboard((1, 0x09F8, *here, 0, 0, 0, 0, 0, 0, 0.0, 0.0))
    st.run(2.0)
    st.stream = None
    assert st.run(1.0, until=lambda: st.commander.mode == "land")
    assert any("Offboard lost" in t for t in st.texts())
    assert st.run(30.0, until=lambda: not st.commander.armed)


def test_set_mode_message_do_set_mode_and_unknown_modes():
    st = Station()
    st.take_off()
    before = len(st.heard)
    st.send(st.mav.set_mode_encode(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_POSCTL))
    st.run(1.2)
    assert st.mode() == PX4_POSCTL
    assert not [m for m in st.heard[before:] if m.get_type() == "COMMAND_ACK"]  # SET_MODE: no ACK, the heartbeat says
    st.send(st.mav.set_mode_encode(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0x00010000))  # manual
    st.run(1.2)
    assert st.mode() == PX4_POSCTL and any("not available" in t for t in st.texts())
    assert st.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3) == mavlink.MAV_RESULT_ACCEPTED
    st.run(1.2)
    assert st.mode() == PX4_AUTO_LOITER
    assert st.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 4) == mavlink.MAV_RESULT_DENIED  # no mission


def test_reposition_and_return_to_launch():
    st = Station("fc.params.RTL_RETURN_ALT=6")
    st.take_off()
    home = st.flight.fc.fc.home
    lat, lon, _ = home.to_geodetic(6.0, -4.0, 0.0)
    st.send(st.mav.command_int_encode(1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_DO_REPOSITION,
                                      0, 0, -1, 0, 0, math.nan, round(lat * 1e7), round(lon * 1e7), 3.0))
    st.run(0.2)
    assert st.last("COMMAND_ACK").result == mavlink.MAV_RESULT_ACCEPTED
    st.run(20.0)
    assert math.dist(st.truth[:3], (6.0, -4.0, -3.0)) < 0.1
    assert st.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == mavlink.MAV_RESULT_ACCEPTED
    st.run(3.0)
    assert st.commander.ref.pos[2] < -3.5  # climbs to RTL_RETURN_ALT first
    assert st.run(60.0, until=lambda: not st.commander.armed)
    assert math.hypot(st.truth[0], st.truth[1]) < 0.1 and st.truth[2] == 0.0


def test_data_link_loss_lands_when_nav_dll_act_says_so():
    st = Station("fc.params.NAV_DLL_ACT=3", "fc.params.COM_DL_LOSS_T=5")
    gcs_heartbeat = st.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    st.send(gcs_heartbeat)
    st.take_off()
    st.send(gcs_heartbeat)
    st.run(4.0)
    assert st.commander.mode == "hold"
    assert st.run(2.0, until=lambda: st.commander.mode == "land")
    assert any("Data link lost" in t for t in st.texts())


def _upload(st: Station, items) -> list:
    st.heard.clear()
    st.send(st.mav.mission_count_encode(1, 1, len(items), 0))
    for _ in range(len(items) + 1):
        st.run(0.1)
        request = st.last("MISSION_REQUEST_INT")
        ack = st.last("MISSION_ACK")
        if ack is not None:
            return [ack]
        st.heard.clear()
        st.send(items[request.seq])
    st.run(0.1)
    return [m for m in st.heard if m.get_type() == "MISSION_ACK"]


def _item(st, seq, command, n, e, alt, hold=0.0):
    home = st.flight.fc.fc.home
    lat, lon, _ = home.to_geodetic(n, e, 0.0)
    x, y = (round(lat * 1e7), round(lon * 1e7)) if command != mavlink.MAV_CMD_NAV_TAKEOFF else (0, 0)
    return st.mav.mission_item_int_encode(1, 1, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, 0, 1,
                                          hold, 0, 0, math.nan, x, y, alt, 0)


def test_mission_upload_download_and_flight():
    st = Station()
    st.run(1.0)
    items = [_item(st, 0, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 3.0), _item(st, 1, mavlink.MAV_CMD_NAV_WAYPOINT, 5, 3, 3.0, 1.0),
             _item(st, 2, mavlink.MAV_CMD_NAV_LAND, 5, 3, 0.0)]
    acks = _upload(st, items)
    assert [a.type for a in acks] == [mavlink.MAV_MISSION_ACCEPTED]
    # download: what went up comes back
    st.heard.clear()
    st.send(st.mav.mission_request_list_encode(1, 1, 0))
    st.run(0.1)
    assert st.last("MISSION_COUNT").count == 3
    for seq in range(3):
        st.send(st.mav.mission_request_int_encode(1, 1, seq, 0))
        st.run(0.05)
        got = st.last("MISSION_ITEM_INT")
        assert (got.seq, got.command, got.x, got.y, got.z) == (seq, items[seq].command, items[seq].x, items[seq].y, items[seq].z)
    st.send(st.mav.mission_ack_encode(1, 1, 0, 0))
    # fly it: arm in mission mode
    assert st.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 4) == mavlink.MAV_RESULT_ACCEPTED
    assert st.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    st.run(1.2)
    assert st.mode() == PX4_AUTO_MISSION
    assert st.run(90.0, until=lambda: not st.commander.armed)
    reached = [m.seq for m in st.heard if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == [0, 1, 2]
    assert {m.seq for m in st.heard if m.get_type() == "MISSION_CURRENT"} >= {0, 1, 2}
    assert math.dist(st.truth[:2], (5.0, 3.0)) < 0.15 and st.truth[2] == 0.0


def test_bad_mission_items_end_the_upload_with_the_reason():
    st = Station()
    st.run(0.5)
    bad = st.mav.mission_item_int_encode(1, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT,
                                         0, 1, math.inf, 0, 0, 0, 473977420, 85455940, 5.0, 0)
    assert [a.type for a in _upload(st, [bad])] == [mavlink.MAV_MISSION_INVALID_PARAM1]
    odd = st.mav.mission_item_int_encode(1, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 177,  # DO_JUMP: not flown
                                         0, 1, 0, 0, 0, 0, 0, 0, 0.0, 0)
    assert [a.type for a in _upload(st, [odd])] == [mavlink.MAV_MISSION_UNSUPPORTED]
    st.send(st.mav.mission_count_encode(1, 1, 2, mavlink.MAV_MISSION_TYPE_FENCE))
    st.run(0.1)
    assert st.last("MISSION_ACK").type == mavlink.MAV_MISSION_UNSUPPORTED
    assert st.flight.fc.ground.missions.items == []
    far = st.mav.mission_item_int_encode(1, 1, 0, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_CMD_NAV_WAYPOINT,
                                         0, 1, 0, 0, 0, 0, 300_000, 0, -5.0, 0)  # x in 1e-4 m: 30 m, fine
    assert [a.type for a in _upload(st, [far])] == [mavlink.MAV_MISSION_ACCEPTED]
    far = st.mav.mission_item_int_encode(1, 1, 0, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_CMD_NAV_WAYPOINT,
                                         0, 1, 0, 0, 0, 0, 2_000_000_000, 0, -5.0, 0)  # 200 km
    assert [a.type for a in _upload(st, [far])] == [mavlink.MAV_MISSION_INVALID_PARAM5_X]
    huge = st.mav.mission_item_encode(1, 1, 0, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_CMD_NAV_WAYPOINT,
                                      0, 1, 0, 0, 0, 0, 1e30, 0, -5.0, 0)  # legacy float item
    assert [a.type for a in _upload(st, [huge])] == [mavlink.MAV_MISSION_INVALID_PARAM5_X]
    assert [m.x for m in st.flight.fc.ground.missions.items] == [300_000]  # refusals left the mission alone
    default_hold = st.mav.mission_item_int_encode(1, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                  mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, math.nan, math.nan, math.nan,
                                                  math.nan, 473977420, 85455940, 5.0, 0)  # NaN: PX4's "default"
    assert [a.type for a in _upload(st, [default_hold])] == [mavlink.MAV_MISSION_ACCEPTED]
    st.heard.clear()
    st.send(st.mav.mission_request_int_encode(1, 1, 0, 0))  # the download packs what was stored
    st.run(0.1)
    assert st.last("MISSION_ITEM_INT").x == 473977420


def test_offboard_velocity_from_the_ground_lifts_off_and_is_not_disarmed_as_landed():
    st = Station("fc.params.COM_DISARM_PRFLT=3")
    st.run(1.0)
    st.start_offboard((1, 0x09C7, 0, 0, 0, 0.0, 0.0, -0.5, 0, 0, 0, 0.0, 0.0))  # climb at 0.5 m/s
    assert st.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    st.run(6.0)
    assert st.commander.armed and not st.commander.landed
    assert st.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    assert -st.truth[2] > 2.0


def test_land_while_moving_brakes_first_and_never_backtracks():
    st = Station()
    st.take_off()
    here = st.commander.ref.pos
    st.start_offboard((1, 0x09C7, 0, 0, 0, 2.0, 0.0, 0.0, 0, 0, 0, 0.0, 0.0))  # 2 m/s north
    st.run(6.0)
    start = len(st.refs)
    assert st.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
    assert st.run(40.0, until=lambda: not st.commander.armed)
    north = [r.pos[0] for r in st.refs[start:]]
    assert all(b >= a - 1e-9 for a, b in zip(north, north[1:]))  # braking only: no turn back
    stop = north[-1]  # 2 m/s to rest within MPC_JERK_AUTO: tau = sqrt(10/sqrt(3) 2 / 4) = 1.7 s, v tau / 2 = 1.7 m
    assert 1.5 < stop - north[0] < 1.8
    assert abs(st.truth[0] - stop) < 0.3 and north[-1] > here[0] + 10.0
    assert st.truth[2] == 0.0


def test_a_slow_high_take_off_is_not_mistaken_for_a_landing():
    st = Station("fc.params.MIS_TAKEOFF_ALT=100")
    st.run(1.0)
    st.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    st.command(mavlink.MAV_CMD_NAV_TAKEOFF, *NAN7)
    st.run(5.0)
    assert st.commander.armed and st.commander.mode == "takeoff" and -st.truth[2] > 0.3
    assert not any("Landing detected" in t for t in st.texts())


def test_rearming_after_a_landing_or_a_forced_disarm_and_quick_command_changes():
    st = Station()
    st.take_off()
    assert st.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == mavlink.MAV_RESULT_ACCEPTED  # in the air
    st.run(3.0)
    assert st.truth[2] == 0.0 and st.commander.mode == "hold"
    # arm, disarm, arm inside MAVSDK's 1.5 s resend window: three commands, all run
    assert st.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert st.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_ACCEPTED
    assert st.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert st.commander.armed
    assert st.command(mavlink.MAV_CMD_NAV_TAKEOFF, *NAN7) == mavlink.MAV_RESULT_ACCEPTED
    assert st.run(15.0, until=lambda: st.commander.mode == "hold")
    st.command(mavlink.MAV_CMD_NAV_LAND)
    assert st.run(30.0, until=lambda: not st.commander.armed)
    st.run(1.1)
    assert st.mode() == PX4_AUTO_LOITER  # the landing's mode does not block the next arming
    assert st.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED


def test_mission_set_current_replans_the_leg_in_flight():
    st = Station()
    st.run(1.0)
    items = [_item(st, 0, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 3.0)] + [
        _item(st, k, mavlink.MAV_CMD_NAV_WAYPOINT, 4.0 * k, 0, 3.0) for k in range(1, 5)]
    assert [a.type for a in _upload(st, items)] == [mavlink.MAV_MISSION_ACCEPTED]
    st.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 4)
    st.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert st.run(30.0, until=lambda: st.commander.mission.current == 1)
    st.run(1.0)
    st.send(st.mav.mission_set_current_encode(1, 1, 3))
    assert st.run(60.0, until=lambda: st.commander.mission.finished)
    reached = [m.seq for m in st.heard if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == [0, 3, 4]
    assert abs(st.truth[0] - 16.0) < 0.2


def _do(st, seq, command, *params):
    p = (list(params) + [0.0] * 4)[:4]
    return st.mav.mission_item_int_encode(1, 1, seq, mavlink.MAV_FRAME_MISSION, command, 0, 1, *p, 0, 0, 0.0, 0)


def test_missions_as_px4_takes_them_speed_payload_items_and_loiter():
    """MAVSDK's plans: a DO_CHANGE_SPEED before a leg (its speed, within MPC_XY_VEL_MAX), gimbal and camera items
    (flown past, with a note), NaN params meaning the default, LOITER_TIME holding its time."""
    st = Station()
    st.run(1.0)
    takeoff = _item(st, 0, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 3.0)
    takeoff.param1 = takeoff.param2 = takeoff.param3 = math.nan  # MAVSDK's own take-off item
    items = [takeoff, _do(st, 1, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1.0, 1.0, -1.0),
             _do(st, 2, mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, -30.0, 0.0, math.nan, math.nan),
             _item(st, 3, mavlink.MAV_CMD_NAV_WAYPOINT, 12, 0, 3.0),
             _do(st, 4, mavlink.MAV_CMD_IMAGE_START_CAPTURE, 0, 0, 1),
             _item(st, 5, mavlink.MAV_CMD_NAV_LOITER_TIME, 12, 4, 3.0, 3.0),
             _do(st, 6, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1.0, math.nan, -1.0),  # NaN speed: no change
             _item(st, 7, mavlink.MAV_CMD_NAV_LAND, 12, 4, 0.0)]
    acks = _upload(st, items)
    assert [a.type for a in acks] == [mavlink.MAV_MISSION_ACCEPTED]
    assert "Mission: 2 items flown past (camera, gimbal)" in st.texts()
    assert st.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 4) == mavlink.MAV_RESULT_ACCEPTED
    assert st.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    speeds, at_loiter = [], []
    for _ in range(120 * 10):
        st.run(0.1)
        v = st.truth[3:5]
        speeds.append(math.hypot(*v))
        if math.dist(st.truth[:2], (12.0, 4.0)) < 0.3 and abs(st.truth[2] + 3.0) < 0.3:
            at_loiter.append(st.t)
        if not st.commander.armed:
            break
    reached = [m.seq for m in st.heard if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == list(range(8)), reached
    assert max(speeds) < 1.15, max(speeds)  # the leg flew at DO_CHANGE_SPEED's 1 m/s, not MPC_XY_VEL_MAX (5)
    assert max(speeds) > 0.9
    assert at_loiter and at_loiter[-1] - at_loiter[0] >= 3.0  # held its 3 s
    assert math.dist(st.truth[:2], (12.0, 4.0)) < 0.2 and st.truth[2] == 0.0


def test_a_new_mission_uploaded_in_flight_replaces_the_running_one():
    st = Station()
    st.run(1.0)
    first = [_item(st, 0, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 3.0), _item(st, 1, mavlink.MAV_CMD_NAV_WAYPOINT, 30, 0, 3.0)]
    assert [a.type for a in _upload(st, first)] == [mavlink.MAV_MISSION_ACCEPTED]
    assert st.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 4) == mavlink.MAV_RESULT_ACCEPTED
    assert st.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    st.run(8.0)
    assert st.truth[0] > 1.0  # on its way north
    second = [_item(st, 0, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 5, 3.0), _item(st, 1, mavlink.MAV_CMD_NAV_LAND, 0, 5, 0.0)]
    assert [a.type for a in _upload(st, second)] == [mavlink.MAV_MISSION_ACCEPTED]
    assert "Mission updated: flying the new one" in st.texts()
    assert st.run(60.0, until=lambda: not st.commander.armed)
    assert math.dist(st.truth[:2], (0.0, 5.0)) < 0.2 and st.truth[2] == 0.0


def test_hold_after_a_setpoint_far_ahead_stops_near_the_vehicle():
    """Issue 11, item 4: a position + velocity setpoint 50 m ahead puts the reference far from the vehicle; Hold
    (and Land) then brake from the vehicle's own state, as PX4's do, not from the reference (22 m on before)."""
    for switch, acc in (("hold", 3.0), ("land", 3.0), ("hold", 0.5), ("land", 0.5)):
        st = Station(f"fc.params.MPC_ACC_HOR={acc}")  # PX4's default (and ours), and a gentle one
        st.take_off()
        st.start_offboard((mavlink.MAV_FRAME_LOCAL_NED, 0x1C0 | 0x800, 50.0, 0.0, -2.5, 5.0, 0.0, 0.0, 0, 0, 0, 0.0, 0))
        st.run(2.0)
        st.stream = None
        where = tuple(st.truth[:2])
        speed = math.hypot(*st.truth[3:5])
        if switch == "hold":
            assert st.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3) == mavlink.MAV_RESULT_ACCEPTED  # AUTO.LOITER
        else:
            assert st.command(mavlink.MAV_CMD_NAV_LAND, *NAN7) == mavlink.MAV_RESULT_ACCEPTED
        st.run(15.0)
        stop = math.dist(st.truth[:2], where)
        assert speed > 3.0 and math.hypot(*st.truth[3:5]) < 0.1
        # the issue's 5 m at PX4's 3 m/s^2; at 0.5 the smooth stop takes tau = 15/8 v / a, v tau / 2 on
        limit = 5.0 if acc == 3.0 else speed * (15.0 / 8.0 * speed / acc) / 2.0 + 1.5
        assert stop < limit, (switch, acc, speed, stop)
