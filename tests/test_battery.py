"""The simulated battery (fc/battery.py): drained by the rotors' power, reported as PX4 reports it, and PX4's
battery failsafes (COM_LOW_BAT_ACT)."""

import math

import pytest

from quadsitl.common.mav import mavlink as M
from quadsitl.fc.battery import Battery, CRITICAL, EMERGENCY, LOW, OK
from quadsitl.fc.params import ParameterStore
from quadsitl.common.vehicle import load_vehicle
from tests.station import Station


def test_the_rotors_power_drains_it_and_an_idle_vehicle_barely():
    params = ParameterStore()
    b = Battery(params, load_vehicle("paper-plus", "vehicle"))
    for k in range(250 * 60):  # a minute on the ground, disarmed
        b.step(k * 4000, [0.0] * 4, False)
    idle = b.state
    assert idle.remaining > 0.998 and idle.level == OK and idle.current_a < 1.0  # 5 W of electronics
    w_hover = math.sqrt(9.81 / 4 / 5.84e-6)  # paper-plus: 1 kg on four rotors
    u = w_hover / 1100.0
    for k in range(250 * 60, 250 * 120):  # a minute of hover
        b.step(k * 4000, [u] * 4, True)
    s = b.state
    shaft_w = 4 * 3.504e-7 * w_hover ** 3
    assert math.isclose(s.current_a * s.voltage_v, shaft_w / 0.75 + 5.0, rel_tol=1e-6)
    assert 0.85 < s.remaining < 0.95  # about 500 W from 74 Wh: ~9 % a minute
    assert 4 * 3.6 < s.voltage_v < 4 * 4.05 and s.level == OK


def test_levels_and_the_battery_failsafe_return_then_land():
    st = Station("fc.params.SIM_BAT_DRAIN=120", "fc.params.SIM_BAT_MIN_PCT=0", "fc.params.COM_LOW_BAT_ACT=3")
    st.run(1.0)
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert st.command(M.MAV_CMD_NAV_TAKEOFF, *(math.nan,) * 7) == M.MAV_RESULT_ACCEPTED
    st.run(5.0)
    assert st.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, *st.flight.fc.fc.home.to_geodetic(20.0, 0.0, -2.5)[:2],
                      math.nan) in (M.MAV_RESULT_ACCEPTED,)
    b = st.last("BATTERY_STATUS")
    assert b.charge_state == M.MAV_BATTERY_CHARGE_STATE_OK and 90 <= b.battery_remaining <= 99
    assert st.run(120.0, until=lambda: "Critical battery level: switching to Return" in st.texts())
    assert "Low battery level: Return advised" in st.texts()
    st.run(1.0)
    assert st.last("BATTERY_STATUS").charge_state == M.MAV_BATTERY_CHARGE_STATE_CRITICAL
    assert st.commander.mode == "return"
    assert st.run(60.0, until=lambda: "Emergency battery level: switching to Land" in st.texts())
    assert st.run(60.0, until=lambda: not st.commander.armed)
    sys_status = st.last("SYS_STATUS")
    assert sys_status.onboard_control_sensors_present & M.MAV_SYS_STATUS_SENSOR_BATTERY
    assert not sys_status.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_BATTERY
    assert sys_status.battery_remaining <= 5


def test_levels_follow_the_thresholds():
    params = ParameterStore({"SIM_BAT_DRAIN": 100.0, "SIM_BAT_MIN_PCT": 0.0})
    b = Battery(params, load_vehicle("paper-plus", "vehicle"))
    seen = []
    for k in range(250 * 101):
        level = b.step(k * 4000, [0.5] * 4, True).level
        if not seen or seen[-1] != level:
            seen.append(level)
    assert seen == [OK, LOW, CRITICAL, EMERGENCY] and b.state.remaining == 0.0


def test_highres_imu_at_the_interval_asked_and_flight_information():
    """MAVSDK's Telemetry.imu() asks for HIGHRES_IMU (105) by SET_MESSAGE_INTERVAL; FLIGHT_INFORMATION (264) is
    requested once. Both are answered as PX4 answers them."""
    st = Station()
    st.run(0.5)
    assert st.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 105, 20_000) == M.MAV_RESULT_ACCEPTED
    st.heard.clear()
    st.run(1.0)
    imu = [m for m in st.heard if m.get_type() == "HIGHRES_IMU"]
    assert 45 <= len(imu) <= 55
    last = imu[-1]
    assert abs(last.zacc + 9.81) < 0.5 and abs(last.xgyro) < 0.1 and last.fields_updated & 0b111111 == 0b111111
    assert st.command(M.MAV_CMD_REQUEST_MESSAGE, 264) == M.MAV_RESULT_ACCEPTED
    assert st.last("FLIGHT_INFORMATION").arming_time_utc == 0
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    st.run(0.5)
    assert st.command(M.MAV_CMD_REQUEST_MESSAGE, 264) == M.MAV_RESULT_ACCEPTED
    assert st.last("FLIGHT_INFORMATION").arming_time_utc > 1.6e15  # microseconds since 1970: after 2020


def test_time_remaining_at_the_present_draw():
    params = ParameterStore()
    b = Battery(params, load_vehicle("paper-plus", "vehicle"))
    b.step(0, [0.6] * 4, True)
    s = b.step(4000, [0.6] * 4, True)
    assert s.time_remaining_s == pytest.approx((5000.0 - s.consumed_mah) * 3.6 / s.current_a)
    assert 60.0 < s.time_remaining_s < 3600.0


def test_the_drain_left_for_after_the_send_is_the_drain_of_the_tick():
    """fc/server.py steps with drain_later and drains once the controls are sent (finish_tick): the battery and
    its level changes are those of a step that drains at once; a forgotten finish_tick is done by the next step."""
    from quadsitl.common.scenario import read_scenario
    from quadsitl.fc.core import make_flight_computer

    sc = read_scenario("paper-case1", ["fc.params.BAT1_CAPACITY=100", "fc.params.BAT_SIM_IDLE_W=500"])  # empty in 12 s
    at_once, later = make_flight_computer(sc), make_flight_computer(sc)
    levels = set()
    for k in range(250 * 12):
        t_us = 4000 * k
        a = at_once.step(t_us)
        b = later.step(t_us, drain_later=True)
        assert a.controls == b.controls and a.armed == b.armed
        if k % 7:  # as the server does; otherwise the next step drains it first
            later.finish_tick()
            later.finish_tick()  # a second call drains nothing more
            assert at_once.battery.state == later.battery.state, k
        assert at_once.commander.events == later.commander.events, k
        levels.add(at_once.battery.state.level)
    assert levels == {OK, LOW, CRITICAL, EMERGENCY}, levels
    assert any("Emergency battery level" in text for _, text in later.commander.events)
