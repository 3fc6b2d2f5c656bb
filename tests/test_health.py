"""fc/health.py: what the fc receives, what its estimate is worth, and how SYS_STATUS says it."""

from quadsitl.common.fastmav import FastPacker
from quadsitl.common.mav import mavlink
from quadsitl.common.scenario import read_scenario
from quadsitl.fc.estimator import BaroReading, Estimator, EstimatorConfig, GpsReading, ImuReading, PoseReading
from quadsitl.fc.health import STUCK_US, TIMEOUT_US, Health
from quadsitl.fc.telemetry import Status, Telemetry, sys_status_bits
from tests.station import Station

M = mavlink
LEVEL = ((0.0, 0.0, -9.81), (0.0, 0.0, 0.0))


def imu(t: int) -> ImuReading:
    """A level IMU sample with a little noise (an exactly repeating one is stuck)."""
    return ImuReading(t, (0.0, 0.0, -9.81 + 1e-4 * (t // 4000 % 3)), (0.0, 0.0, 0.0))


def feed(est: Estimator, h: Health, source: str, reading) -> None:
    """What fc/wire.py does with a reading: into the estimator if health admits it; health hears if fused."""
    if h.admit(source, reading):
        before = est.fused[source]
        getattr(est, f"on_{source}")(reading)
        if est.fused[source] != before:
            h.fused(source)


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
    # the last pose arrived while the fc's clock read 988 ms (its tick before): invalid on the first tick past that
    assert r.position_invalid_since_us == 988_000 + TIMEOUT_US["pose"] + 4000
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
    from quadsitl.fc.core import TickResult
    from quadsitl.fc.flight import Setpoint
    from quadsitl.fc.trajectory import hold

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


def test_failure_injection_parameters_are_read_as_the_dialect_defines_them():
    import pytest

    from quadsitl.common.failure_injection import UNIT_MOTOR, UNIT_SENSOR, InjectionRefused, read_injection

    assert UNIT_SENSOR == {M.FAILURE_UNIT_SENSOR_MAG: "mag", M.FAILURE_UNIT_SENSOR_BARO: "baro",
                           M.FAILURE_UNIT_SENSOR_GPS: "gps", M.FAILURE_UNIT_SENSOR_VIO: "odometry"}
    assert UNIT_MOTOR == M.FAILURE_UNIT_SYSTEM_MOTOR
    assert read_injection(M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_OFF, 0, 4) == ("gps", "off")
    assert read_injection(M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_OFF, 3, 4).describe() == "motor 3 off"
    assert read_injection(M.FAILURE_UNIT_SENSOR_VIO, M.FAILURE_TYPE_INTERMITTENT, 1, 4) == ("odometry", "intermittent")
    for args, unsupported in (((M.FAILURE_UNIT_SENSOR_GYRO, 1, 0), True), ((6, M.FAILURE_TYPE_SLOW, 0), True),
                              ((101, M.FAILURE_TYPE_GARBAGE, 1), True), ((101, 1, 5), False),
                              ((float("inf"), 1, 0), False), ((4, 1.5, 0), False), ((4, 1, float("nan")), False)):
        with pytest.raises(InjectionRefused) as refused:
            read_injection(*args, 4)
        assert refused.value.unsupported == unsupported, args


def test_the_cached_report_is_the_one_evaluating_every_tick_would_give():
    """Health re-evaluates only when something can change; the reports must be those of a per-tick evaluation."""
    from quadsitl.tools.inprocess import InProcessFlight

    failures = ("plant.failures=[{at_s: 6, sensor: gps, mode: intermittent}, {at_s: 8, sensor: odometry, mode: off},"
                " {at_s: 11, sensor: odometry, mode: ok}, {at_s: 13, sensor: baro, mode: stuck},"
                " {at_s: 15, sensor: odometry, mode: garbage}]")

    def fly(every_tick: bool) -> list:
        flight = InProcessFlight.from_scenario(read_scenario("paper-case1", [failures]), seed=5)
        h = flight.fc.fc.health
        update, seen = h.update, []

        def watched(t_us):
            if every_tick:
                h._dirty = True
            seen.append(update(t_us)._replace(time_us=0))
            return seen[-1]

        h.update = watched
        while flight.plant.sim.time_s < 20.0:
            flight.exchange()
        return seen

    cached, every = fly(False), fly(True)
    assert len(cached) == len(every) > 4000
    assert cached == every
    assert len(set(every)) >= 4  # the failures did change what was reported


def test_what_keeps_the_vehicle_from_arming_is_said_within_a_second_once():
    st = Station("plant.sensors.odometry.enabled=false", "plant.sensors.gps.enabled=false")
    st.run(1.0)
    texts = st.texts()
    assert texts.count("Preflight Fail: no position source (GPS or vision)") == 1, texts
    assert not any("IMU" in t for t in texts)  # the IMU is there: only what is missing is named
    st.run(3.0)
    assert st.texts().count("Preflight Fail: no position source (GPS or vision)") == 1  # said once, not every tick
    healthy = Station()
    healthy.run(2.0)
    assert not any(t.startswith("Preflight Fail") for t in healthy.texts())
