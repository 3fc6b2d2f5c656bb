"""Injected failures and the fc's failsafes, in lockstep in one process (deterministic: no wall clock).

Each test flies a hover through a ground station on the fc's in-memory ground link, injects a failure
(a scenario `plant.failures` entry, or MAV_CMD_INJECT_FAILURE sent to the fc and forwarded to the
plant), and checks the STATUSTEXT, the SYS_STATUS bits, the heartbeat's mode and where the vehicle ends.
"""

import math

import numpy as np
import pytest

from quadsitl.common.fastmav import FastPacker, FastParser
from quadsitl.common.mav import mavlink
from quadsitl.common.scenario import read_scenario
from quadsitl.fc.commander import PX4_AUTO_LAND, PX4_AUTO_LOITER
from quadsitl.plant.app import build_simulator
from quadsitl.plant.wire import BARO_BITS, MAG_BITS, WireEncoder
from tests.station import Station

M = mavlink
GPS_BIT = M.MAV_SYS_STATUS_SENSOR_GPS
VISION_BIT = M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
BARO_BIT = M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
XY_BIT = M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
Z_BIT = M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
NO_MOCAP = "plant.sensors.odometry.enabled=false"


def hover(*overrides: str) -> tuple[Station, tuple[float, float, float]]:
    """Take off to MIS_TAKEOFF_ALT (2.5 m) and hold; returns the station and the true hover point."""
    st = Station(*overrides)
    st.take_off()
    st.run(2.0)
    assert st.commander.mode == "hold"
    return st, tuple(st.truth[:3])


def sys_status(st: Station):
    return st.last("SYS_STATUS")


def texts_after(st: Station, start: int) -> list[str]:
    return [m.text for m in st.heard[start:] if m.get_type() == "STATUSTEXT"]


def landed_and_disarmed(st: Station, seconds: float = 40.0) -> bool:
    return st.run(seconds, until=lambda: not st.commander.armed)


def inject(st: Station, unit: int, kind: int, instance: int = 0) -> int:
    return st.command(M.MAV_CMD_INJECT_FAILURE, unit, kind, instance)


def test_gps_off_without_mocap_in_a_hover_takes_the_position_loss_failsafe_and_lands_there():
    st, here = hover(NO_MOCAP, "plant.failures=[{at_s: 10, sensor: gps, mode: off}]")
    assert st.t < 10.0
    s = sys_status(st)
    assert s.onboard_control_sensors_present & GPS_BIT and s.onboard_control_sensors_health & GPS_BIT
    assert not s.onboard_control_sensors_present & VISION_BIT  # never seen
    assert s.onboard_control_sensors_health & XY_BIT
    start = len(st.heard)
    assert st.run(10.0, until=lambda: st.commander.mode == "land")
    t_failsafe = st.t
    # GPS times out 0.5 s after its last fix (sampled up to 0.1 s before it arrives), then COM_POS_FS_DELAY = 1 s
    assert 11.3 <= t_failsafe <= 11.7, t_failsafe
    texts = texts_after(st, start)
    assert any(t.startswith("GPS lost") for t in texts), texts
    assert "Position lost: switching to Land" in texts
    assert st.commander.failsafe == "land"
    st.run(1.2)
    assert st.mode() == PX4_AUTO_LAND
    s = sys_status(st)
    assert s.onboard_control_sensors_present & GPS_BIT and not s.onboard_control_sensors_health & GPS_BIT
    assert not s.onboard_control_sensors_health & XY_BIT and s.onboard_control_sensors_health & Z_BIT  # baro altitude
    assert not s.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    since = len(st.heard)
    st.run(1.0)
    kinds = {m.get_type() for m in st.heard[since:]}
    assert "LOCAL_POSITION_NED" not in kinds and "GLOBAL_POSITION_INT" not in kinds  # not sent as if fresh
    assert "ALTITUDE" in kinds and "ATTITUDE" in kinds
    assert st.last("GPS_RAW_INT").fix_type == M.GPS_FIX_TYPE_NO_FIX
    assert landed_and_disarmed(st)
    assert st.truth[2] == 0.0
    drift = math.hypot(st.truth[0] - here[0], st.truth[1] - here[1])
    # dead reckoning on the IMU for the 1.5 s of the delay and the 4 s of the descent, with the tilt a
    # GPS-only estimate had (a 1 deg tilt error alone is 0.17 m/s^2: 2.6 m in 5.5 s); it measured 1.7 m
    assert drift < 2.5, drift
    # arming is refused without a position estimate
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED


def test_mocap_off_with_gps_on_falls_back_to_gps_without_a_failsafe():
    st, here = hover("fc.params.SYS_FAILURE_EN=1")
    s = sys_status(st)
    assert s.onboard_control_sensors_health & VISION_BIT and s.onboard_control_sensors_health & GPS_BIT
    start = len(st.heard)
    assert inject(st, M.FAILURE_UNIT_SENSOR_VIO, M.FAILURE_TYPE_OFF) == M.MAV_RESULT_ACCEPTED
    worst = 0.0
    for _ in range(40):
        st.run(0.25)
        worst = max(worst, math.dist(st.truth[:3], here))
    texts = texts_after(st, start)
    assert "Failure injected: vision off" in texts
    assert any(t.startswith("Vision position lost") for t in texts), texts
    assert not any("Position lost" in t or "Altitude lost" in t for t in texts)
    assert st.commander.mode == "hold" and st.commander.failsafe is None and st.mode() == PX4_AUTO_LOITER
    s = sys_status(st)
    assert s.onboard_control_sensors_present & VISION_BIT and not s.onboard_control_sensors_health & VISION_BIT
    assert s.onboard_control_sensors_health & GPS_BIT and s.onboard_control_sensors_health & XY_BIT
    assert st.last("LOCAL_POSITION_NED") is not None
    assert worst < 1.5, worst  # GPS: 0.3 m noise with a random-walk bias
    # and back: the vision bit returns, nothing else changes
    assert inject(st, M.FAILURE_UNIT_SENSOR_VIO, M.FAILURE_TYPE_OK) == M.MAV_RESULT_ACCEPTED
    st.run(2.5)
    assert sys_status(st).onboard_control_sensors_health & VISION_BIT
    assert "Vision position regained" in texts_after(st, start)


def test_mocap_and_gps_off_mid_flight_land_instead_of_drifting():
    st, here = hover("plant.failures=[{at_s: 10, sensor: odometry, mode: off}, {at_s: 10, sensor: gps, mode: off}]")
    start = len(st.heard)
    assert st.run(10.0, until=lambda: st.commander.mode == "land")
    assert 11.2 <= st.t <= 11.7, st.t
    texts = texts_after(st, start)
    assert "Position lost: switching to Land" in texts, texts
    assert any(t.startswith("Vision position lost") for t in texts) and any(t.startswith("GPS lost") for t in texts)
    st.run(1.2)
    assert st.mode() == PX4_AUTO_LAND
    s = sys_status(st)
    assert not s.onboard_control_sensors_health & (VISION_BIT | GPS_BIT | XY_BIT)
    assert s.onboard_control_sensors_health & Z_BIT
    assert landed_and_disarmed(st)
    assert st.truth[2] == 0.0
    assert math.hypot(st.truth[0] - here[0], st.truth[1] - here[1]) < 1.0


def test_baro_off_clears_its_bit_and_nothing_else_with_mocap_on():
    st, here = hover("fc.params.SYS_FAILURE_EN=1")
    assert sys_status(st).onboard_control_sensors_health & BARO_BIT
    start = len(st.heard)
    assert inject(st, M.FAILURE_UNIT_SENSOR_BARO, M.FAILURE_TYPE_OFF) == M.MAV_RESULT_ACCEPTED
    st.run(3.0)
    s = sys_status(st)
    assert s.onboard_control_sensors_present & BARO_BIT and not s.onboard_control_sensors_health & BARO_BIT
    assert s.onboard_control_sensors_health & (XY_BIT | Z_BIT) == XY_BIT | Z_BIT
    assert any(t.startswith("Barometer lost") for t in texts_after(st, start))
    assert st.commander.mode == "hold" and math.dist(st.truth[:3], here) < 0.1


def test_mocap_gps_and_baro_off_take_a_blind_descent_that_ends_on_the_floor():
    fail = "plant.failures=[{at_s: 10, sensor: odometry, mode: off}, {at_s: 10, sensor: gps, mode: off}, " \
           "{at_s: 10, sensor: baro, mode: off}]"
    st, here = hover(fail)
    start = len(st.heard)
    assert st.run(10.0, until=lambda: st.commander.mode == "descend")
    assert 11.4 <= st.t <= 11.7, st.t  # GPS (its vertical velocity aids the altitude) times out last, at 0.5 s
    assert "Altitude lost: Descend (blind)" in texts_after(st, start)
    st.run(1.2)
    assert st.mode() == PX4_AUTO_LAND  # PX4 shows Descend as AUTO_LAND
    s = sys_status(st)
    assert not s.onboard_control_sensors_health & (XY_BIT | Z_BIT | BARO_BIT)
    sink = []
    assert st.run(30.0, until=lambda: sink.append(st.truth[5]) or not st.commander.armed)
    assert st.truth[2] == 0.0
    assert max(sink) < 1.5, max(sink)  # a safe rate: about MPC_LAND_SPEED (0.7 m/s) on the IMU alone
    assert math.hypot(st.truth[0] - here[0], st.truth[1] - here[1]) < 1.5


def test_imu_off_in_the_air_terminates_the_flight():
    st, here = hover("plant.failures=[{at_s: 10, sensor: imu, mode: off}]")
    start = len(st.heard)
    assert st.run(8.0, until=lambda: not st.commander.armed)
    assert 10.1 <= st.t <= 10.2, st.t  # the 100 ms IMU timeout
    st.run(0.2)
    texts = [(m.severity, m.text) for m in st.heard[start:] if m.get_type() == "STATUSTEXT"]
    assert (M.MAV_SEVERITY_CRITICAL, "IMU lost: no attitude: flight termination") in texts, texts
    assert any(sev == M.MAV_SEVERITY_CRITICAL and t.startswith("IMU lost: no data") for sev, t in texts)
    st.run(3.0)
    s = sys_status(st)
    assert not s.onboard_control_sensors_health & (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_AHRS)
    assert st.last("ATTITUDE").time_boot_ms < 10_200  # no attitude sent as if fresh
    assert st.truth[2] == 0.0  # fell to the floor, motors off


def test_a_motor_off_in_a_hover_is_recorded_and_reported():
    st, here = hover("fc.params.SYS_FAILURE_EN=1")
    start = len(st.heard)
    assert inject(st, M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_OFF, 2) == M.MAV_RESULT_ACCEPTED
    assert st.flight.plant.sim.failures.motor_off == [False, True, False, False]
    tilt = []

    def record():
        q = st.truth[6:10]
        tilt.append(math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2))))))
        return False

    st.run(5.0, until=record)
    assert st.flight.plant.sim.rotors.speed_rad_s[1] < 1.0  # the rotor spun down
    texts = texts_after(st, start)
    assert "Failure injected: motor 2 off" in texts
    # a plus quadrotor cannot hold attitude on three rotors: it tips over and falls, and the fc says so
    assert max(tilt) > 60.0
    assert any(t.startswith("Critical failure: attitude") for t in texts), texts
    # PX4 with flight termination off (CBRK_FLIGHTTERM, its default) only warns: it stays armed, on the floor
    assert st.commander.armed and st.truth[2] > -0.5


def test_failure_injection_is_gated_and_answers_unsupported():
    st = Station()  # SYS_FAILURE_EN = 0, PX4's default
    st.run(1.0)
    assert inject(st, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_OFF) == M.MAV_RESULT_DENIED
    assert "Failure injection disabled" in st.texts()
    assert st.flight.fc.ground.sim_outbox == [] and st.flight.plant.sim.failures.applied == []
    assert st.flight.fc.fc.set_param("SYS_FAILURE_EN", 1)
    assert inject(st, M.FAILURE_UNIT_SENSOR_AIRSPEED, M.FAILURE_TYPE_OFF) == M.MAV_RESULT_UNSUPPORTED
    assert inject(st, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_WRONG) == M.MAV_RESULT_UNSUPPORTED
    assert inject(st, M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_STUCK, 1) == M.MAV_RESULT_UNSUPPORTED
    assert inject(st, M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_OFF, 9) == M.MAV_RESULT_DENIED
    assert st.command(M.MAV_CMD_INJECT_FAILURE, math.nan, 1, 0) == M.MAV_RESULT_DENIED
    assert inject(st, M.FAILURE_UNIT_SENSOR_MAG, M.FAILURE_TYPE_GARBAGE) == M.MAV_RESULT_ACCEPTED
    st.run(0.1)
    assert [(u, m) for _, u, m in st.flight.plant.sim.failures.applied] == [("mag", "garbage")]
    st.run(1.0)
    s = sys_status(st)
    assert not s.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_3D_MAG
    assert st.flight.fc.fc.health.refused()["mag"] + st.flight.fc.decoder.refused > 0  # refused, not fused


def test_stuck_mocap_is_detected_and_the_fc_falls_back_to_gps():
    st, here = hover("fc.params.SYS_FAILURE_EN=1")
    start = len(st.heard)
    assert inject(st, M.FAILURE_UNIT_SENSOR_VIO, M.FAILURE_TYPE_STUCK) == M.MAV_RESULT_ACCEPTED
    st.run(6.0)
    texts = texts_after(st, start)
    assert any(t.startswith("Vision position stuck") for t in texts), texts
    assert st.commander.mode == "hold" and st.commander.failsafe is None
    assert not sys_status(st).onboard_control_sensors_health & VISION_BIT
    assert math.dist(st.truth[:3], here) < 1.5


def test_intermittent_gps_is_seeded_bursts_in_the_plant():
    sc = read_scenario("paper-case1", ["plant.failures=[{at_s: 1, sensor: gps, mode: intermittent}]"])

    def fixes(seed):
        sim = build_simulator(None, sc, seed)
        times = []
        while sim.time_s < 11.0:
            sim.advance_frame()
            times += [s.time_us for s in sim.deliveries() if type(s).__name__ == "GpsSample"]
        return np.array(times)

    a = fixes(5)
    assert np.array_equal(a, fixes(5))  # seeded
    gaps = np.diff(a[a > 1_200_000])
    assert gaps.max() >= 200_000 and (gaps == 100_000).sum() > 10  # off bursts and on bursts
    assert 20 < len(a) - 10 < 90  # about half of the 100 fixes after 1 s


def test_baro_and_mag_off_leave_their_hil_sensor_bits_clear():
    sc = read_scenario("paper-case1", ["plant.failures=[{at_s: 0.5, sensor: baro, mode: off}, "
                                       "{at_s: 0.5, sensor: mag, mode: off}]"])
    sim = build_simulator(None, sc, 1)
    enc = WireEncoder(FastPacker(1, 51), sim.cfg.home)
    bits_before, bits_after = 0, 0
    parser = FastParser(["HIL_SENSOR"])
    while sim.time_s < 1.0:
        sim.advance_frame()
        for kind, data in enc.sensor_messages(sim.deliveries()):
            if kind == "HIL_SENSOR":
                (m,) = parser.parse(data)
                if m.time_usec < 500_000:
                    bits_before |= m.fields_updated
                elif m.time_usec > 501_000:
                    bits_after |= m.fields_updated
    assert bits_before & BARO_BITS == BARO_BITS and bits_before & MAG_BITS == MAG_BITS
    assert bits_after & (BARO_BITS | MAG_BITS) == 0 and bits_after & 0b111111 == 0b111111


def test_same_seed_same_failure_same_flight():
    def fly():
        st, _ = hover(NO_MOCAP, "fc.params.SYS_FAILURE_EN=1")
        inject(st, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_OFF)
        landed_and_disarmed(st)
        return list(st.truth), st.texts(), st.t

    first, second = fly(), fly()
    assert first == second
    assert "Position lost: switching to Land" in first[1]


def test_plant_failure_keys_are_validated():
    from quadsitl.common.config import ConfigError

    for bad, words in (
        ("[{at_s: 1, sensor: sonar, mode: off}]", "plant.failures[0].sensor: unknown sensor"),
        ("[{at_s: 1, motor: 2, mode: stuck}]", "plant.failures[0].mode: a motor can be"),
        ("[{at_s: 1, motor: 5, mode: off}]", "plant.failures[0].motor: 5, but the vehicle has 4"),
        ("[{at_s: -1, sensor: gps, mode: off}]", "plant.failures[0].at_s"),
        ("[{at_s: 1, sensor: gps, mode: off, why: x}]", "plant.failures[0].why: unknown key"),
        ("[{at_s: 1, mode: off}]", "plant.failures[0]: needs exactly one of sensor and motor"),
        ("{at_s: 1}", "plant.failures: must be a list"),
    ):
        with pytest.raises(ConfigError, match=words.replace("[", r"\[").replace("]", r"\]")):
            build_simulator(None, read_scenario("paper-case1", [f"plant.failures={bad}"]), 0)


def test_without_a_ground_link_failsafe_texts_go_to_the_log(caplog):
    """`quadsitl fly` has no ground link: what a ground station would read must be in the fc's log."""
    import logging

    from quadsitl.common.scenario import read_scenario
    from quadsitl.tools.inprocess import InProcessFlight

    sc = read_scenario("paper-case1", ["plant.sensors.gps.enabled=false",
                                       "plant.failures=[{at_s: 12, sensor: odometry, mode: off}]"])
    flight = InProcessFlight.from_scenario(sc, seed=2)
    with caplog.at_level(logging.INFO, logger="quadsitl.fc"):
        while flight.plant.sim.time_s < 16.0:
            flight.exchange()
    lines = [(r.levelno, r.getMessage()) for r in caplog.records]
    assert (logging.WARNING, "Position lost: switching to Land") in lines
    assert flight.fc.fc.commander.events == []  # drained, not piling up
