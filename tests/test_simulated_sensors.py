"""Issue 10, item 3: GPS, baro and mag simulated from the plant's ground truth (fc/simsensors.py).

Our plant, in-process with a ground station, stands in for a plant without those sensors: its own GPS,
baro or mag switched off (or failed), its HIL_STATE_QUATERNION still sent. The SENS_EN_*SIM parameters
are PX4's names; 2 (auto) is ours.
"""

import math

import pytest

from quadsitl.common.mav import mavlink as M
from quadsitl.fc.params import ParameterStore
from quadsitl.fc.simsensors import DETECT_S, SimulatedSensors, SimulatedSensorsConfig
from quadsitl.common.geodesy import Origin
from tests.station import Station

NO_POSITION = ("plant.sensors.odometry.enabled=false", "plant.sensors.gps.enabled=false")
NO_AUX = (*NO_POSITION, "plant.sensors.baro.enabled=false", "plant.sensors.mag.enabled=false")
AUTO = ("fc.params.SENS_EN_GPSSIM=2", "fc.params.SENS_EN_BAROSIM=2", "fc.params.SENS_EN_MAGSIM=2")


def sensors_ok(st: Station, bit: int) -> bool:
    s = st.last("SYS_STATUS")
    return bool(s.onboard_control_sensors_present & bit and s.onboard_control_sensors_health & bit)


def test_off_by_default_and_the_log_and_a_text_say_which_parameter_simulates_it(caplog):
    st = Station(*NO_POSITION)
    with caplog.at_level("WARNING", logger="quadsitl.fc"):
        st.run(DETECT_S + 0.5)
    assert "Set SENS_EN_GPSSIM=1: GPS from ground truth" in st.texts()
    assert any("SENS_EN_GPSSIM=1 (or 2, auto) simulates" in r.getMessage() for r in caplog.records)
    assert not sensors_ok(st, M.MAV_SYS_STATUS_SENSOR_GPS)
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED


def test_auto_simulates_what_the_plant_does_not_send_and_the_vehicle_flies_on_it():
    st = Station(*NO_AUX, *AUTO)
    st.run(DETECT_S + 2.0)
    texts = st.texts()
    for text in ("GPS: none from the plant, simulated from truth", "Baro: none from the plant, simulated from truth",
                 "Mag: none from the plant, simulated from truth", "Home set from ground truth"):
        assert text in texts, texts
    for bit in (M.MAV_SYS_STATUS_SENSOR_GPS, M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE, M.MAV_SYS_STATUS_SENSOR_3D_MAG,
                M.MAV_SYS_STATUS_PREARM_CHECK):
        assert sensors_ok(st, bit), hex(bit)
    fix = st.last("GPS_RAW_INT")
    assert fix.fix_type == 3 and fix.eph == 30  # the plant's GPS model: 0.3 m
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert st.command(M.MAV_CMD_NAV_TAKEOFF, *(math.nan,) * 7) == M.MAV_RESULT_ACCEPTED  # to MIS_TAKEOFF_ALT, 2.5 m
    st.run(10.0)
    truth = st.truth
    assert -truth[2] == pytest.approx(2.5, abs=0.5)  # flown on the fc's own estimate of simulated sensors
    assert math.hypot(truth[0], truth[1]) < 1.0


def test_always_ignores_the_plants_own_and_counts_them():
    st = Station("fc.params.SENS_EN_BAROSIM=1")
    st.run(1.0)
    sim = st.flight.fc.decoder.sim
    assert "Baro simulated from ground truth (SENS_EN_BAROSIM)" in st.texts()
    assert sim.active["baro"] and sim.ignored["baro"] >= 40 and sim.produced["baro"] >= 40
    assert not sim.active["gps"] and not sim.active["mag"]  # only what was asked


def test_auto_hands_over_when_the_plants_own_appear():
    """Auto decides once, DETECT_S after the first truth: a sensor the plant has never sent is simulated, until
    the plant's own readings come (one that was sent and then failed is a failure, not simulated over)."""
    said = []
    sim, truth = _sim("SENS_EN_GPSSIM", 2, said)
    for k in range(round(DETECT_S * 250) + 30):
        truth.time_usec = k * 4000
        sim.step(k * 4000, truth)
    assert sim.active["gps"] and sim.produced["gps"] >= 1 and not sim.active["baro"]
    sim.plant_reading("gps")
    assert not sim.active["gps"] and said[-1] == (M.MAV_SEVERITY_INFO, "GPS: the plant's own now, simulation off")
    seen, _ = _sim("SENS_EN_GPSSIM", 2, [])
    seen.plant_reading("gps")  # the plant sent one before the decision
    for k in range(round(DETECT_S * 250) + 30):
        truth.time_usec = k * 4000
        seen.step(k * 4000, truth)
    assert not seen.active["gps"]


def _sim(param: str, mode: int, said: list, seed: int = 1) -> tuple:
    """A SimulatedSensors with one parameter set, home learnt from the truth, and the truth it samples."""
    params = ParameterStore({param: mode})
    origin = Origin()
    sim = SimulatedSensors(SimulatedSensorsConfig(), params, origin, seed, lambda *a: said.append(a), lambda m: True,
                           lambda m: origin.learn(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, (0.0, 0.0, 0.0), "truth"))
    return sim, _Truth()


def test_a_parameter_switched_mid_flight_starts_and_stops_the_simulation_every_time():
    """Each frame asks the parameters; a switch to 1 starts the sensor, to 0 stops it, back to 1 starts it again
    (each said once), and one stopped by the plant's own reading in mode 1 starts again on the next frame."""
    said = []
    sim, truth = _sim("SENS_EN_BAROSIM", 0, said)

    def frames(n: int, start: int) -> None:
        for k in range(start, start + n):
            truth.time_usec = k * 4000
            sim.step(k * 4000, truth)

    frames(10, 0)
    assert not sim.active["baro"] and said == []
    rounds = ((1, True, 1), (1, True, 1), (0, False, 2), (1, True, 3), (2, True, 3), (0, False, 4))
    for i, (mode, active, n_said) in enumerate(rounds):
        sim.params.set("SENS_EN_BAROSIM", mode)
        frames(5, 10 + 5 * i)
        assert sim.active["baro"] is active and len(said) == n_said, (mode, said)
    sim.params.set("SENS_EN_BAROSIM", 1)
    frames(1, 100)
    assert sim.active["baro"]
    sim.plant_reading("baro")  # stops it (the plant's own) ...
    assert not sim.active["baro"] and said[-1][1] == "Baro: the plant's own now, simulation off"
    frames(1, 101)  # ... and mode 1 (always) starts it again on the next frame, as before
    assert sim.active["baro"] and said[-1][1] == "Baro simulated from ground truth (SENS_EN_BAROSIM)"
    assert sim.active["gps"] is False and sim.active["mag"] is False


def test_a_plant_that_flags_a_sensor_but_sends_zeros_has_none():
    """Flag bits set, fields zero: not a reading (so it does not count as the plant's own either)."""
    from quadsitl.common.mav import codec
    from quadsitl.fc.core import make_flight_computer
    from quadsitl.fc.wire import SimDecoder
    from quadsitl.common.scenario import read_scenario

    fc = make_flight_computer(read_scenario("paper-case1", []))
    dec = SimDecoder(fc, fc.home)
    mav = codec(1, 51)
    bits = 0b111111 | 0b111000000 | 0b1101000000000
    for k in range(3):
        m = mav.hil_sensor_encode(k * 4000, 0, 0, -9.81, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, bits, 0)
        m.pack(mav)
        dec.handle(m)
    assert dec.empty_fields >= 4 and not dec.deferred


def test_the_simulated_readings_repeat_for_a_seed_and_differ_for_another():
    def readings(seed: int) -> list:
        sim, truth = _sim("SENS_EN_GPSSIM", 1, [], seed)
        out = []
        for k in range(500):
            truth.time_usec = k * 4000
            out += sim.step(k * 4000, truth)
        return out

    a, b, c = readings(1), readings(1), readings(2)
    assert len(a) >= 15 and a == b and a != c
    assert {type(r).__name__ for _, r in a} == {"GpsReading"}  # only what was asked


class _Truth:
    """A HIL_STATE_QUATERNION's fields: at rest, level, at PX4 SITL's home."""

    lat, lon, alt = 473977420, 85455940, 488000
    vx = vy = vz = 0
    attitude_quaternion = (1.0, 0.0, 0.0, 0.0)
    time_usec = 0


def test_the_parameters_are_refused_out_of_range():
    p = ParameterStore()
    with pytest.raises(Exception, match="SENS_EN_GPSSIM"):
        p.set("SENS_EN_GPSSIM", 3)


def test_a_truth_that_stopped_coming_is_not_sampled():
    """A plant that goes silent leaves its last HIL_STATE_QUATERNION behind: the simulated sensors go quiet
    too (health then sees them stale), instead of repeating that one truth as fresh readings."""
    sim, truth = _sim("SENS_EN_GPSSIM", 1, [])
    out = []
    for k in range(250):  # 1 s with the truth coming
        truth.time_usec = k * 4000
        out += sim.step(k * 4000, truth)
    assert len(out) >= 8
    later = []
    for k in range(250, 750):  # 2 s more, the truth stuck at t = 0.996 s
        later += sim.step(k * 4000, truth)
    # only what was queued or due from the last truth (a repeating truth would give 20 in 2 s)
    assert len(later) <= 2 and all(r.time_us <= truth.time_usec for _, r in later)
