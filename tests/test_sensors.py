"""Sensor models: noise statistics, quantization, delay and delivery order, wire encoding."""


import numpy as np
import pytest

from quadsitl.common.fastmav import FastPacker, FastParser
from quadsitl.plant.config import build_plant_config
from quadsitl.plant.sensors import BaroSample, GpsSample, ImuSample, MagSample, OdometrySample, isa_altitude_m, isa_pressure_hpa
from quadsitl.plant.sim import Simulator
from quadsitl.common.vehicle import GRAVITY_M_S2, load_vehicle
from quadsitl.plant.wire import WireEncoder


def sim_with(sensors: dict, seed=3, **plant):
    cfg = build_plant_config({"sensors": sensors, **plant})
    return Simulator(load_vehicle("paper-plus"), cfg, seed)


def collect(sim, seconds):
    out = []
    for _ in range(int(seconds * sim.cfg.frame_rate_hz)):
        sim.advance_frame()
        out.append((sim.time_us, sim.deliveries()))
    return out


QUIET = {"accel_bias_walk_m_s2_sqrt_s": 0.0, "gyro_bias_walk_rad_s_sqrt_s": 0.0,
         "accel_quantization_m_s2": 0.0, "gyro_quantization_rad_s": 0.0}


def test_imu_at_rest_reads_minus_g_with_configured_noise():
    sim = sim_with({"imu": QUIET})
    imu = [s for _, ss in collect(sim, 20) for s in ss if isinstance(s, ImuSample)]
    assert len(imu) == 20 * 250 + 1  # samples at t = 0, 4 ms, ..., 20 s
    acc = np.array([s.accel_frd_m_s2 for s in imu])
    gyr = np.array([s.gyro_frd_rad_s for s in imu])
    assert acc.mean(axis=0) == pytest.approx([0.0, 0.0, -GRAVITY_M_S2], abs=0.005)
    assert acc.std(axis=0) == pytest.approx([0.063] * 3, rel=0.05)
    assert gyr.std(axis=0) == pytest.approx([0.0054] * 3, rel=0.05)
    # white: neighbouring samples uncorrelated
    assert abs(np.corrcoef(acc[:-1, 0], acc[1:, 0])[0, 1]) < 0.05


def test_imu_quantization_and_bias_walk():
    sim = sim_with({"imu": {"accel_quantization_m_s2": 0.01, "gyro_quantization_rad_s": 0.002,
                            "accel_bias_walk_m_s2_sqrt_s": 0.05}})
    imu = [s for _, ss in collect(sim, 40) for s in ss if isinstance(s, ImuSample)]
    acc = np.array([s.accel_frd_m_s2 for s in imu])
    gyr = np.array([s.gyro_frd_rad_s for s in imu])
    assert np.allclose(acc / 0.01, np.round(acc / 0.01), atol=1e-6)
    assert np.allclose(gyr / 0.002, np.round(gyr / 0.002), atol=1e-6)
    # a random walk wanders: the 1 s means drift apart by about 0.05 * sqrt(t)
    means = acc[:10000, 0].reshape(40, 250).mean(axis=1)
    assert np.std(np.diff(means)) > 0.02


def test_baro_mag_gps_read_the_true_state():
    sim = sim_with({}, initial={"position_ned_m": [0.0, 0.0, 0.0], "yaw_deg": 90.0})
    samples = [s for _, ss in collect(sim, 10) for s in ss]
    baro = [s for s in samples if isinstance(s, BaroSample)]
    mag = [s for s in samples if isinstance(s, MagSample)]
    gps = [s for s in samples if isinstance(s, GpsSample)]
    assert len(baro) == 501 and len(mag) == 501 and len(gps) == 100  # t = 0 .. 10 s; GPS 100 ms late
    assert np.mean([b.pressure_alt_m for b in baro]) == pytest.approx(488.0, abs=0.1)
    assert np.mean([b.abs_pressure_hpa for b in baro]) == pytest.approx(isa_pressure_hpa(488.0), abs=0.005)
    m = np.array([s.mag_frd_gauss for s in mag]).mean(axis=0)
    # heading east: north is on the left (-y body), east ahead (+x body)
    assert m == pytest.approx([0.0103, -0.2177, 0.4277], abs=0.002)
    assert np.mean([g.lat_deg for g in gps]) == pytest.approx(47.397742, abs=2e-5)


def test_isa_round_trip():
    for alt in (-100.0, 0.0, 488.0, 3000.0):
        assert isa_altitude_m(isa_pressure_hpa(alt)) == pytest.approx(alt, abs=1e-6)


def test_delayed_jittered_samples_arrive_in_order_with_true_times():
    sim = sim_with({"odometry": {"delay_s": 0.012, "delay_jitter_s": 0.008},
                    "imu": {"delay_s": 0.003, "delay_jitter_s": 0.004}})
    frame_us = 4000
    seen = {}
    for now_us, samples in collect(sim, 5):
        times = [s.time_us for s in samples]
        assert times == sorted(times)
        for s in samples:
            kind = type(s).__name__
            delay = {"OdometrySample": (12000, 20000), "ImuSample": (3000, 7000)}.get(kind, (0, 100000))
            age = now_us - s.time_us
            assert delay[0] <= age <= delay[1] + frame_us, (kind, age)
            assert s.time_us > seen.get(kind, -1)
            seen[kind] = s.time_us
    # every odometry sample arrives exactly once, at 100 Hz
    assert seen["OdometrySample"] >= 4.9e6


def test_odometry_noise_is_millimetre_grade():
    sim = sim_with({"odometry": {"position_quantization_m": 0.0}})
    odo = [s for _, ss in collect(sim, 10) for s in ss if isinstance(s, OdometrySample)]
    pos = np.array([o.position_ned_m for o in odo])
    assert pos.std(axis=0) == pytest.approx([0.001] * 3, rel=0.1)
    q = np.array([o.quat_wxyz for o in odo])
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)


def test_wire_encoding_round_trips_and_quantizes_gps():
    sim = sim_with({})
    enc = WireEncoder(FastPacker(1, 51), sim.cfg.home)
    rx = FastParser()
    got = {}
    for _, samples in collect(sim, 1):
        for mtype, data in enc.sensor_messages(samples):
            for m in rx.parse(data):
                got.setdefault(m.get_type(), []).append(m)
    hs = got["HIL_SENSOR"]
    assert {m.fields_updated for m in hs} == {0b111111, 0b111111 | 0b111000000 | 0x1A00}
    assert hs[0].zacc == pytest.approx(-9.81, abs=0.3)
    g = got["HIL_GPS"][0]
    assert isinstance(g.lat, int) and g.fix_type == 3
    assert abs(g.lat - 473977420) < 200
    assert got["ODOMETRY"][0].frame_id == 1 and got["ODOMETRY"][0].child_frame_id == 12


def test_a_frames_samples_go_out_grouped_by_time_with_the_frames_hil_sensor_first():
    """IMU, baro and mag samples of one time share a HIL_SENSOR (the last of each kind in it, its bits set), packed
    where a sample of another time or another kind comes; the frame's HIL_SENSOR (the first at its time, else a clock
    with no bits) leads, the rest keep their order; sequence numbers in packing order."""
    sim = sim_with({})
    enc = WireEncoder(FastPacker(1, 51), sim.cfg.home)
    one = {type(s): s for _, samples in collect(sim, 1) for s in samples}  # a sample of each kind, restamped below
    imu, baro, mag, gps, odo = (one[k] for k in (ImuSample, BaroSample, MagSample, GpsSample, OdometrySample))

    def at(sample, t):
        return sample._replace(time_us=t)

    later_imu = at(imu, 1000)._replace(accel_frd_m_s2=(1.0, 2.0, 3.0))
    seq = [at(imu, 1000), at(baro, 1000), at(mag, 1000), later_imu, at(odo, 1000), at(imu, 2000), at(baro, 2000),
           at(gps, 2000), at(mag, 3000), at(baro, 3000), at(odo, 3000), at(imu, 3000), at(mag, 4000), at(imu, 5000)]
    rx = FastParser(["HIL_SENSOR"])

    def read(tagged):
        out = []
        for kind, data in tagged:
            (m,) = rx.parse(data)
            assert m.get_type() == kind
            out.append((kind, m.time_usec, getattr(m, "fields_updated", None), getattr(m, "xacc", None), data[4]))
        return out

    IMU, MAG, BARO = 0b111111, 0b111000000, (1 << 9) | (1 << 11) | (1 << 12)
    want = [("HIL_SENSOR", 1000, IMU | MAG | BARO, 1.0), ("ODOMETRY", 1000, None, None), ("HIL_SENSOR", 2000, IMU | BARO, imu.accel_frd_m_s2[0]),
            ("HIL_GPS", 2000, None, None), ("HIL_SENSOR", 3000, MAG | BARO, 0.0), ("ODOMETRY", 3000, None, None),
            ("HIL_SENSOR", 3000, IMU, imu.accel_frd_m_s2[0]), ("HIL_SENSOR", 4000, MAG, 0.0),
            ("HIL_SENSOR", 5000, IMU, imu.accel_frd_m_s2[0])]
    got = read(enc.sensor_messages(seq))
    assert [g[:4] for g in got] == [(k, t, b, pytest.approx(x) if x is not None else None) for k, t, b, x in want]
    assert [g[4] for g in got] == [(got[0][4] + i) % 256 for i in range(len(got))]  # packed in this order
    framed = read(enc.frame_messages(seq, 3000))  # the frame at 3000: its first HIL_SENSOR there first, the rest in order
    assert [g[:3] for g in framed] == [got[4][:3]] + [g[:3] for g in got[:4] + got[5:]]
    clocked = read(enc.frame_messages(seq, 6000))  # nothing at the frame time: a clock with no bits, packed last
    assert clocked[0][:3] == ("HIL_SENSOR", 6000, 0) and [g[:3] for g in clocked[1:]] == [g[:3] for g in got]
    assert clocked[0][4] == (clocked[-1][4] + 1) % 256
    single = read(enc.frame_messages([at(imu, 7000)], 7000))  # the usual frame: one IMU sample at its time
    assert [g[:3] for g in single] == [("HIL_SENSOR", 7000, IMU)]


def test_rate_that_does_not_divide_physics_is_refused():
    from quadsitl.common.config import ConfigError

    with pytest.raises(ConfigError, match=r"sensors.imu.rate_hz: 300 Hz does not divide the physics rate 1000 Hz"):
        sim_with({"imu": {"rate_hz": 300}})


def test_noise_statistics_of_baro_mag_and_gps():
    sim = sim_with({"baro": {"quantization_hpa": 0.0}, "mag": {"quantization_gauss": 0.0, "bias_walk_gauss_sqrt_s": 0.0},
                    "gps": {"position_bias_walk_m_sqrt_s": 0.0}})
    samples = [s for _, ss in collect(sim, 40) for s in ss]
    p = np.array([s.abs_pressure_hpa for s in samples if isinstance(s, BaroSample)])
    assert p.std() == pytest.approx(0.01, rel=0.1)
    m = np.array([s.mag_frd_gauss for s in samples if isinstance(s, MagSample)])
    assert m.std(axis=0) == pytest.approx([0.0028] * 3, rel=0.1)
    from quadsitl.common.geodesy import Home

    g = [s for s in samples if isinstance(s, GpsSample)]
    ned = np.array([Home().to_ned(s.lat_deg, s.lon_deg, s.alt_m) for s in g])
    assert ned[:, 0].std() == pytest.approx(0.3, rel=0.15) and ned[:, 2].std() == pytest.approx(0.5, rel=0.15)
    assert np.array([s.vel_ned_m_s for s in g]).std(axis=0) == pytest.approx([0.05] * 3, rel=0.15)


@pytest.mark.parametrize("name", ["imu", "baro", "mag", "gps", "odometry"])
def test_each_sensor_is_delayed_in_order(name):
    sim = sim_with({name: {"delay_s": 0.02, "delay_jitter_s": 0.01}})
    kind = {"imu": ImuSample, "baro": BaroSample, "mag": MagSample, "gps": GpsSample, "odometry": OdometrySample}[name]
    last = -1
    ages = []
    for now_us, samples in collect(sim, 3):
        for s in samples:
            if isinstance(s, kind):
                assert s.time_us > last  # in time order, each with its own sample time
                last = s.time_us
                ages.append(now_us - s.time_us)
    assert ages and min(ages) >= 20000 and max(ages) <= 30000 + 4000  # delay + jitter, delivered at a frame
    assert max(ages) - min(ages) > 4000  # the jitter shows


@pytest.mark.parametrize("overrides", [
    [],  # paper-case1: motion capture 5 ms late, GPS 100 ms
    ["plant.sensors.odometry.delay_s=0.001", "plant.sensors.odometry.delay_jitter_s=0.006",
     "plant.sensors.gps.delay_jitter_s=0.05", "plant.sensors.baro.delay_s=0.003", "plant.sensors.mag.delay_s=0.02",
     "plant.timing.loop_jitter=0.3"],  # delays shorter and longer than a frame, jittered, frames jittered
    ["plant.failures=[{at_s: 1, sensor: odometry, mode: stuck}, {at_s: 1.5, sensor: gps, mode: intermittent}, "
     "{at_s: 2, sensor: odometry, mode: garbage}, {at_s: 2.5, sensor: odometry, mode: ok}, "
     "{at_s: 2.2, sensor: gps, mode: off}]"],
])
def test_samples_measured_after_the_frame_is_sent_are_the_ones_measured_at_once(overrides):
    """The plant measures the samples no delivery of this frame can need once the frame is sent (plant/sim.py
    sample_later, which plant/server.py calls after the send): the deliveries are the same, sample for sample,
    as with every sample measured when it is taken, through failures that change what a sensor reads."""
    from quadsitl.common.scenario import read_scenario
    from quadsitl.plant.app import build_simulator

    sc = read_scenario("paper-case1", ["plant.sensors.odometry.rate_hz=200", *overrides])
    later, at_once = build_simulator(None, sc, 4), build_simulator(None, sc, 4)
    at_once.defer_samples = False
    hover = [later.vehicle.hover_control * 1.02] * later.rotors.n  # climbing, so every reading changes
    deferred = 0
    for frame in range(800):
        for sim in (later, at_once):
            sim.command(hover, True)
            sim.advance_frame()
        deferred += len(later._later)
        assert repr(later.deliveries()) == repr(at_once.deliveries()), frame
        if frame % 3:  # as the server does; otherwise the next frame measures them first
            later.sample_later()
    assert deferred > 300  # most motion-capture and GPS samples were measured late


def test_odometry_packed_with_its_constant_tail_is_the_codecs_field_by_field_packing():
    """plant/wire.py packs ODOMETRY's sample fields and appends the constant rest (covariances unknown, frames,
    estimator type, quality): the same bytes, sequence numbers included, as packing every field, through NaN,
    infinities, signed zeros and values float32 cannot hold (the same error then)."""
    import math
    import random

    from quadsitl.common.geodesy import Home

    def outcome(fn, o):
        try:
            return fn(o)
        except Exception as exc:
            return type(exc).__name__

    from quadsitl.common.mav import mavlink
    from quadsitl.plant.wire import NAN_COV

    def field_by_field(o):  # every field through the codec's pack, as the plant packed ODOMETRY before
        return packer.pack("ODOMETRY", o.time_us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                           *o.position_ned_m, list(o.quat_wxyz), *o.velocity_frd_m_s, *o.rates_frd_rad_s, NAN_COV,
                           NAN_COV, 0, mavlink.MAV_ESTIMATOR_TYPE_MOCAP, 100)

    fast, packer = WireEncoder(FastPacker(1, 51), Home()), FastPacker(1, 51)
    rnd = random.Random(1)
    odd = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-40, 3.4e38, 1e300]
    for _ in range(5000):
        def v():
            return rnd.choice(odd) if rnd.random() < 0.05 else rnd.gauss(0.0, 100.0)
        o = OdometrySample(rnd.randrange(0, 2 ** 63), (v(), v(), v()), (v(), v(), v(), v()), (v(), v(), v()),
                           (v(), v(), v()))
        assert outcome(fast._odometry, o) == outcome(field_by_field, o), o


def test_hil_sensor_and_hil_actuator_controls_packed_at_once_are_the_codecs_bytes():
    """plant/wire.py packs HIL_SENSOR's payload and fc/wire.py HIL_ACTUATOR_CONTROLS's with pymavlink's struct
    directly: the same bytes, sequence numbers included, as FastPacker.pack, through NaN, infinities, signed
    zeros, values float32 cannot hold and out-of-range integers (the same error then), any number of controls."""
    import math
    import random

    from quadsitl.common.geodesy import Home
    from quadsitl.fc.wire import ARMED_MODE, actuator_controls

    def outcome(fn, *args):
        try:
            return fn(*args)
        except Exception as exc:
            return type(exc).__name__

    def by_name_sensor(t, imu, m, b):  # every field through the codec's pack, as the plant packed it before
        bits = (0b111111 if imu else 0) | (0b111000000 if m else 0) | (((1 << 9) | (1 << 11) | (1 << 12)) if b else 0)
        acc, gyr = (imu.accel_frd_m_s2, imu.gyro_frd_rad_s) if imu else ((0.0,) * 3, (0.0,) * 3)
        mag = m.mag_frd_gauss if m else (0.0,) * 3
        p, alt, temp = (b.abs_pressure_hpa, b.pressure_alt_m, b.temperature_c) if b else (0.0, 0.0, 0.0)
        return packer.pack("HIL_SENSOR", t, *acc, *gyr, *mag, p, 0.0, alt, temp, bits, 0)

    def by_name_controls(t, controls, armed, lockstep):
        c = list(controls) + [0.0] * (16 - len(controls))
        mode = ARMED_MODE if armed else 1
        return controls_packer.pack("HIL_ACTUATOR_CONTROLS", t, c, mode, 1 if lockstep else 0)

    rnd = random.Random(2)
    odd = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-40, 3.4e38, 3.5e38, 1e300, -1e300]

    def v():
        return rnd.choice(odd) if rnd.random() < 0.05 else rnd.gauss(0.0, 100.0)

    def t():
        return rnd.choice([-1, 2 ** 64, 2 ** 64 - 1]) if rnd.random() < 0.02 else rnd.randrange(0, 2 ** 63)

    fast, packer = WireEncoder(FastPacker(1, 51), Home()), FastPacker(1, 51)
    fast_packer, controls_packer = FastPacker(1, 1), FastPacker(1, 1)
    for _ in range(4000):
        imu = ImuSample(0, (v(), v(), v()), (v(), v(), v())) if rnd.random() < 0.9 else None
        m = MagSample(0, (v(), v(), v())) if rnd.random() < 0.3 else None
        b = BaroSample(0, v(), v(), v()) if rnd.random() < 0.3 else None
        when = t()
        assert outcome(fast._pack_hil_sensor, when, imu, m, b) == outcome(by_name_sensor, when, imu, m, b)
        controls = [v() for _ in range(rnd.choice([0, 1, 4, 4, 4, 8, 16, 17]))]
        args = (t(), controls, rnd.random() < 0.5, rnd.random() < 0.5)
        assert outcome(actuator_controls, fast_packer, *args) == outcome(by_name_controls, *args)
    assert fast.packer.seq == packer.seq and fast_packer.seq == controls_packer.seq  # as many frames, in step
