"""fc/health.py: what the fc receives, what its estimate is worth, and how SYS_STATUS says it."""

from common.fastmav import FastPacker
from common.mav import mavlink
from fc.estimator import BaroReading, Estimator, EstimatorConfig, GpsReading, ImuReading, PoseReading
from fc.health import STUCK_US, TIMEOUT_US, Health, check_failure_command
from fc.telemetry import Status, Telemetry, sys_status_bits
from tests.station import Station

M = mavlink
LEVEL = ((0.0, 0.0, -9.81), (0.0, 0.0, 0.0))


def imu(t: int) -> ImuReading:
    """A level IMU sample with a little noise (an exactly repeating one is stuck)."""
    return ImuReading(t, (0.0, 0.0, -9.81 + 1e-4 * (t // 4000 % 3)), (0.0, 0.0, 0.0))


def feed(est: Estimator, h: Health, source: str, reading) -> None:
    """What fc/wire.py does with a reading: into the estimator if health admits it."""
    if h.admit(source, reading):
        getattr(est, f"on_{source}")(reading)


def watched() -> tuple[Estimator, Health, list]:
    est = Estimator(EstimatorConfig())
    events: list = []
    return est, Health(est, events), events


def test_sources_are_present_once_seen_and_healthy_while_fresh():
    est, h, events = watched()
    r = h.update(0)
    assert r.present == frozenset() and not r.position_valid and r.position_invalid_since_us == 0
    for k in range(250):  # 1 s of IMU, pose at 100 Hz, baro at 50 Hz
        t = k * 4000
        feed(est, h, "imu", imu(t))
        if k % 5 == 0:
            feed(est, h, "baro", BaroReading(t, 488.0 + 1e-3 * k))
        if k % 2 == 0:
            feed(est, h, "pose", PoseReading(t, (0.0, 0.0, -0.001 * k), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
        r = h.update(t)
    assert r.present == {"imu", "baro", "pose"} and r.healthy == {"imu", "baro", "pose"}
    assert r.attitude_valid and r.altitude_valid and r.position_valid and r.position_invalid_since_us == -1
    # the pose stops: position invalid after its timeout, altitude still valid on the barometer
    t0 = t
    for k in range(1, 100):
        t = t0 + k * 4000
        feed(est, h, "imu", imu(t))
        if k % 5 == 0:
            feed(est, h, "baro", BaroReading(t, 488.0))
        r = h.update(t)
    assert "pose" in r.present and "pose" not in r.healthy
    assert not r.position_valid and r.altitude_valid
    assert r.position_invalid_since_us == 992_000 + TIMEOUT_US["pose"] + 4000  # the first tick past it
    assert (4, "Vision position lost: no data for 300 ms") in events
    assert not any("regained" in text for _, text in events)  # starting up is not a recovery


def test_implausible_and_stuck_readings_are_refused_not_fused():
    est, h, events = watched()
    feed(est, h, "imu", imu(0))
    feed(est, h, "pose", PoseReading(0, (1.0, 2.0, -3.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    feed(est, h, "pose", PoseReading(4000, (5e5, 2.0, -3.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))  # garbage
    feed(est, h, "gps", GpsReading(4000, (0.0, 0.0, -5.0), (0.0, 0.0, 300.0)))  # 300 m/s down
    feed(est, h, "baro", BaroReading(4000, 1e5))
    assert h.refused() == {"imu": 0, "baro": 1, "mag": 0, "gps": 1, "pose": 1}
    assert est.pose_count == 1  # only the first pose reached the estimator
    # a baro that repeats itself exactly is stuck after STUCK_US
    n = 0
    for k in range(1, 60):
        t = k * 20_000
        feed(est, h, "imu", imu(t))
        feed(est, h, "baro", BaroReading(t, 490.0))
        n += 1
        h.update(t)
    assert h.refused()["baro"] == 1 + (n - STUCK_US // 20_000)
    assert h.sources["baro"].why == "stuck"
    assert any(text == "Barometer stuck: ignored" for _, text in events)


def test_plant_silent_clears_health_and_stops_position_telemetry():
    est, h, events = watched()
    for k in range(50):
        feed(est, h, "imu", imu(k * 4000))
        feed(est, h, "pose", PoseReading(k * 4000, (0.0, 0.0, -1.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
        h.update(k * 4000)
    assert h.report.position_valid
    h.plant_silent(True, 196_000)  # the realtime server: no frame for its timeout (the clock stands still)
    r = h.report
    assert r.silent and not (r.position_valid or r.altitude_valid or r.attitude_valid) and r.healthy == frozenset()
    assert (2, "Simulator silent: no sensor data") in events
    present, _, health = sys_status_bits(r)
    assert present & M.MAV_SYS_STATUS_SENSOR_VISION_POSITION and health == 0
    from fc.core import TickResult
    from fc.flight import Setpoint
    from fc.trajectory import hold

    tick = TickResult([0.0] * 4, False, Setpoint("ready", False, hold((0.0, 0.0, -1.0)), 0.0, -1.0), None,
                      est.estimate(), r)
    tel = Telemetry(FastPacker(1, 1))
    assert tel.build("LOCAL_POSITION_NED", 196_000, est.estimate(), tick, Status()) == []
    assert tel.build("GLOBAL_POSITION_INT", 196_000, est.estimate(), tick, Status()) == []
    h.plant_silent(False, 196_000)
    assert h.report.position_valid and (6, "Simulator data back") in events


def test_sys_status_without_gps_configured_does_not_claim_gps():
    st = Station("plant.sensors.gps.enabled=false")
    st.run(2.0)
    s = st.last("SYS_STATUS")
    present, health = s.onboard_control_sensors_present, s.onboard_control_sensors_health
    assert not present & M.MAV_SYS_STATUS_SENSOR_GPS and not health & M.MAV_SYS_STATUS_SENSOR_GPS
    for bit in (M.MAV_SYS_STATUS_SENSOR_3D_GYRO, M.MAV_SYS_STATUS_SENSOR_3D_ACCEL, M.MAV_SYS_STATUS_SENSOR_3D_MAG,
                M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE, M.MAV_SYS_STATUS_SENSOR_VISION_POSITION,
                M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL, M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL,
                M.MAV_SYS_STATUS_AHRS, M.MAV_SYS_STATUS_PREARM_CHECK):
        assert present & bit and health & bit, hex(bit)
    assert st.last("GPS_RAW_INT").fix_type == M.GPS_FIX_TYPE_NO_FIX


def test_prearm_bit_follows_what_arming_needs():
    st = Station("plant.sensors.odometry.enabled=false", "plant.sensors.gps.enabled=false")
    st.run(2.0)
    s = st.last("SYS_STATUS")
    assert not s.onboard_control_sensors_health & (M.MAV_SYS_STATUS_PREARM_CHECK | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL)
    assert st.last("LOCAL_POSITION_NED") is None
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED


def test_failure_command_checks():
    assert check_failure_command(4, 1, 0, False, 4) == ("denied", "Failure injection disabled")
    assert check_failure_command(4, 1, 0, True, 4) == ("accepted", "Failure injected: gps off")
    assert check_failure_command(101, 1, 3, True, 4) == ("accepted", "Failure injected: motor 3 off")
    assert check_failure_command(101, 1, 0, True, 4)[0] == "accepted"
    assert check_failure_command(0, 1, 0, True, 4)[0] == "unsupported"  # gyro: not over MAVLink here
    assert check_failure_command(6, 5, 0, True, 4)[0] == "unsupported"  # SLOW
    assert check_failure_command(101, 3, 1, True, 4)[0] == "unsupported"
    assert check_failure_command(101, 1, 5, True, 4)[0] == "denied"
    assert check_failure_command(float("inf"), 1, 0, True, 4)[0] == "denied"
