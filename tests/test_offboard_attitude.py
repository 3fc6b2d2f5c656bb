"""Issue 11, item 5: offboard attitude and rates (SET_ATTITUDE_TARGET) bypass the position SMC, PX4's way."""

import math

import pytest

from quadsitl.common.mav import mavlink
from quadsitl.common.rotation import euler_from_quat, quat_from_euler
from quadsitl.fc.commander import PX4_OFFBOARD
from quadsitl.fc.setpoints import attitude_target
from tests.station import Station

IGNORE_RATES, IGNORE_ATTITUDE = 0b111, 128


def hover_thrust(st: Station) -> float:
    fc = st.flight.fc.fc
    return fc.vehicle.mass_kg * 9.81 / (fc.mixer.f_max * fc.mixer.n)


def attitude_msg(st, roll, pitch, yaw, thrust, rates=(0.0, 0.0, 0.0), mask=IGNORE_RATES):
    return st.mav.set_attitude_target_encode(0, 1, 1, mask, list(quat_from_euler(roll, pitch, yaw)), *rates, thrust)


def test_an_attitude_is_flown_then_rates_then_losing_the_stream_stops_where_the_vehicle_is():
    st = Station()
    st.take_off()
    u = hover_thrust(st)
    yaw0 = euler_from_quat(st.truth[6:10])[2]
    pitch = math.radians(-4.0)  # nose down: forward (north at yaw 0) acceleration
    st.stream = attitude_msg(st, 0.0, pitch, yaw0, u / math.cos(pitch))
    st.run(0.5)
    assert st.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mavlink.MAV_RESULT_ACCEPTED
    st.run(3.0)
    assert st.mode() == PX4_OFFBOARD
    r, p, _ = euler_from_quat(st.truth[6:10])
    assert math.degrees(p) == pytest.approx(-4.0, abs=0.5) and abs(math.degrees(r)) < 0.5
    assert st.truth[3] > 1.0  # accelerating north at g tan(4 deg) = 0.69 m/s^2 for 3 s
    assert abs(st.truth[2] + 2.5) < 0.6  # the thrust holds the height roughly (no altitude loop here)
    # body rates only: a yaw rate, level
    st.stream = st.mav.set_attitude_target_encode(0, 1, 1, IGNORE_ATTITUDE, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.5, u)
    yaw_before = euler_from_quat(st.truth[6:10])[2]
    st.run(2.0)
    turned = math.remainder(euler_from_quat(st.truth[6:10])[2] - yaw_before, math.tau)
    assert turned == pytest.approx(1.0, abs=0.15)
    # the stream stops: COM_OBL_RC_ACT 0 holds, braking from the vehicle's own state (not a reference far off)
    st.stream = None
    assert st.run(5.0, until=lambda: st.commander.mode != "offboard")  # after COM_OF_LOSS_T
    speed = math.hypot(*st.truth[3:5])
    where = tuple(st.truth[:2])
    st.run(12.0)
    stop = math.dist(st.truth[:2], where)
    assert math.hypot(*st.truth[3:5]) < 0.25
    # from the vehicle's own speed (about 4 m/s) within MPC_ACC_HOR 3 m/s^2 and MPC_JERK_AUTO 4 m/s^3: v tau / 2 with
    # tau = max(15/8 v / a, sqrt(10/sqrt(3) v / j)), plus what the SMC needs to turn an acceleration round (it
    # was still accelerating: rates alone hold the tilt it had)
    tau = max(15.0 / 8.0 * speed / 3.0, math.sqrt(10.0 / math.sqrt(3.0) * speed / 4.0))
    assert speed > 3.0 and stop < 1.3 * speed * tau / 2.0 + 1.0, (speed, stop)


def test_bad_attitude_targets_are_refused_with_the_reason():
    for mask, q, rates, thrust, why in (
            (IGNORE_RATES, (1, 0, 0, 0), (0, 0, 0), math.nan, "thrust"),
            (IGNORE_RATES, (1, 0, 0, 0), (0, 0, 0), 1.5, "thrust"),
            (IGNORE_RATES, (2, 0, 0, 0), (0, 0, 0), 0.5, "unit quaternion"),
            (IGNORE_RATES, (math.nan, 0, 0, 0), (0, 0, 0), 0.5, "unit quaternion"),
            (IGNORE_ATTITUDE, (1, 0, 0, 0), (0, math.inf, 0), 0.5, "body rate"),
            (IGNORE_ATTITUDE | 1, (1, 0, 0, 0), (0, 0, 0), 0.5, "neither"),
            (IGNORE_RATES | 64, (1, 0, 0, 0), (0, 0, 0), 0.5, "thrust ignored")):
        with pytest.raises(ValueError, match=why):
            attitude_target(mask, q, rates, thrust)
    t = attitude_target(0, (1, 0, 0, 0), (0.1, 0.0, 0.0), 0.4)
    assert t.quat == (1.0, 0.0, 0.0, 0.0) and t.rates_frd == (0.1, 0.0, 0.0) and t.thrust == 0.4


def test_a_refused_attitude_target_is_answered_and_the_vehicle_flies_on():
    st = Station()
    st.take_off()
    st.send(st.mav.set_attitude_target_encode(0, 1, 1, IGNORE_RATES, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, math.nan))
    st.run(0.2)
    assert any(t.startswith("setpoint refused: thrust") for t in st.texts())
    assert st.commander.mode == "hold" and abs(st.truth[2] + 2.5) < 0.1
