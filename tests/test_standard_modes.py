"""Issue 11, item 6: MAVLink's standard modes protocol (AVAILABLE_MODES, CURRENT_MODE, DO_SET_STANDARD_MODE), as
PX4 1.15 answers it and QGroundControl 4.4+ reads it; in-process, on the fc's ground link."""

from quadsitl.common.mav import mavlink as M
from quadsitl.fc.commander import PX4_AUTO_LAND, PX4_AUTO_LOITER, PX4_AUTO_TAKEOFF, PX4_POSCTL
from tests.station import Station


def test_available_modes_all_and_one_and_out_of_range():
    st = Station()
    st.run(1.0)
    start = len(st.heard)
    assert st.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AVAILABLE_MODES, 0) == M.MAV_RESULT_ACCEPTED
    modes = [m for m in st.heard[start:] if m.get_type() == "AVAILABLE_MODES"]
    assert [m.mode_index for m in modes] == list(range(1, len(modes) + 1)) and len(modes) == 8
    assert all(m.number_modes == 8 for m in modes)
    by_custom = {m.custom_mode: m for m in modes}
    assert by_custom[PX4_POSCTL].standard_mode == M.MAV_STANDARD_MODE_POSITION_HOLD
    assert by_custom[PX4_AUTO_TAKEOFF].standard_mode == M.MAV_STANDARD_MODE_TAKEOFF
    assert by_custom[PX4_AUTO_LAND].standard_mode == M.MAV_STANDARD_MODE_LAND
    hold = by_custom[PX4_AUTO_LOITER]  # not a standard mode: named
    assert hold.standard_mode == M.MAV_STANDARD_MODE_NON_STANDARD and hold.mode_name == "Hold"
    assert by_custom[0x01030000].properties & M.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE  # Orbit: by DO_ORBIT only
    start = len(st.heard)
    assert st.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AVAILABLE_MODES, 3) == M.MAV_RESULT_ACCEPTED
    one = [m for m in st.heard[start:] if m.get_type() == "AVAILABLE_MODES"]
    assert [(m.mode_index, m.custom_mode) for m in one] == [(3, modes[2].custom_mode)]
    for bad in (9, -1, 2.5, float("nan")):
        assert st.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AVAILABLE_MODES, bad) == M.MAV_RESULT_DENIED


def test_current_mode_on_change_and_intended_across_a_failsafe():
    st = Station("fc.params.COM_OF_LOSS_T=0.5", "fc.params.COM_OBL_RC_ACT=4")  # offboard lost: Land
    st.take_off()
    st.run(0.1)
    current = [m for m in st.heard if m.get_type() == "CURRENT_MODE"]
    assert any(m.custom_mode == PX4_AUTO_TAKEOFF and m.standard_mode == M.MAV_STANDARD_MODE_TAKEOFF for m in current)
    assert current[-1].custom_mode == PX4_AUTO_LOITER == current[-1].intended_custom_mode  # take-off's own end
    st.start_offboard((1, 0x09F8, 0.0, 0.0, -2.5, 0, 0, 0, 0, 0, 0, 0.0, 0.0))
    st.stream = None  # the setpoints stop: the failsafe lands it
    assert st.run(3.0, until=lambda: st.commander.mode == "land")
    st.run(0.1)
    last = [m for m in st.heard if m.get_type() == "CURRENT_MODE"][-1]
    assert last.custom_mode == PX4_AUTO_LAND and last.intended_custom_mode == 0x00060000  # Offboard was asked for
    assert st.command(M.MAV_CMD_DO_SET_STANDARD_MODE, M.MAV_STANDARD_MODE_POSITION_HOLD) == M.MAV_RESULT_ACCEPTED
    st.run(0.1)
    last = [m for m in st.heard if m.get_type() == "CURRENT_MODE"][-1]
    assert last.custom_mode == PX4_POSCTL == last.intended_custom_mode
    assert st.command(M.MAV_CMD_DO_SET_STANDARD_MODE, M.MAV_STANDARD_MODE_CRUISE) == M.MAV_RESULT_DENIED  # none here
    assert any("standard mode 3.0 not available" in t for t in st.texts())
