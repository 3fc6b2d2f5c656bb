"""Estimator: convergence, and delayed measurements fused at their own sample time."""

import math

import numpy as np
import pytest

from quadsitl.common.rotation import quat_from_euler
from quadsitl.fc.estimator import ALIGN_SAMPLES, Estimator, EstimatorConfig, GpsReading, ImuReading, PoseReading


def truth(t, accel):
    """A multirotor accelerating north from 3 m/s (nose down, so thrust gives the acceleration)."""
    return (3.0 * t + 0.5 * accel * t * t, 0.0, -5.0), (3.0 + accel * t, 0.0, 0.0), (accel, 0.0, 0.0)


def run(pose_delay_s, seconds=4.0, fuse_late=True, gps=False):
    # with a pose source: accelerating at 2 m/s^2, heading 30 deg. With GPS only the filter has no way
    # to see tilt while accelerating (nor heading without a magnetometer): steady flight north.
    accel = 0.0 if gps else 2.0
    yaw = 0.0 if gps else math.radians(30)
    q = quat_from_euler(0.0, -math.atan2(accel, 9.81), yaw)
    from quadsitl.common.rotation import rotate_ned_to_body
    est = Estimator(EstimatorConfig())
    rng = np.random.default_rng(1)
    pending = []
    errors = []
    for k in range(int(seconds * 250)):
        t_us = k * 4000
        t = t_us * 1e-6
        p, v, a = truth(t, accel)
        f = rotate_ned_to_body(q, (a[0], a[1], a[2] - 9.81))  # specific force R^T (a - g)
        est.on_imu(ImuReading(t_us, (f[0] + rng.normal(0, 0.05), f[1] + rng.normal(0, 0.05), f[2]), (0.0, 0.0, 0.0)))
        if k % (25 if gps else 2) == 0:  # pose at 125 Hz (or GPS at 10 Hz), delivered late
            vb = rotate_ned_to_body(q, v)
            m = (GpsReading(t_us, p, v) if gps else PoseReading(t_us, p, q, vb))
            pending.append((t_us + int(pose_delay_s * 1e6), m))
        while pending and pending[0][0] <= t_us:
            _, m = pending.pop(0)
            if not fuse_late:
                m = m._replace(time_us=t_us)  # pretend it is fresh: the naive estimator
            (est.on_gps if gps else est.on_pose)(m)
        e = est.estimate()
        if t > seconds - 1.0:
            errors.append(e.position_ned[0] - p[0])
    return np.array(errors)


def test_converges_without_delay():
    err = run(0.0)
    assert np.sqrt(np.mean(err**2)) < 0.003


def test_delayed_pose_is_fused_at_its_sample_time():
    late = run(0.02)  # 20 ms late, at 9-11 m/s
    naive = run(0.02, fuse_late=False)
    assert np.sqrt(np.mean(late**2)) < 0.005
    assert abs(np.mean(naive)) > 0.08  # treating it as fresh lags by about v * 20 ms
    assert np.sqrt(np.mean(late**2)) < 0.1 * np.sqrt(np.mean(naive**2))


def test_delayed_gps_fix_is_fused_at_its_sample_time():
    late = run(0.1, seconds=8.0, gps=True)
    naive = run(0.1, seconds=8.0, gps=True, fuse_late=False)
    assert np.sqrt(np.mean(late**2)) < 0.05
    assert np.sqrt(np.mean(late**2)) < 0.3 * np.sqrt(np.mean(naive**2))


def test_first_pose_initialises_position_and_attitude():
    est = Estimator(EstimatorConfig())
    assert not est.estimate().valid
    est.on_imu(ImuReading(0, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0)))
    q = quat_from_euler(0.1, -0.05, 2.0)
    est.on_pose(PoseReading(0, (3.0, 4.0, -1.0), q, (0.0, 0.0, 0.0)))
    e = est.estimate()
    assert e.valid and e.position_ned == pytest.approx((3.0, 4.0, -1.0)) and e.quat == pytest.approx(q)


def test_falls_back_to_gps_when_motion_capture_stops():
    est = Estimator(EstimatorConfig())
    q = (1.0, 0.0, 0.0, 0.0)
    est.on_imu(ImuReading(0, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0)))
    est.on_pose(PoseReading(0, (0.0, 0.0, -5.0), q, (0.0, 0.0, 0.0)))
    for k in range(1, 250 * 3):
        t = k * 4000
        est.on_imu(ImuReading(t, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0)))
        if k < 250 and k % 2 == 0:
            est.on_pose(PoseReading(t, (0.0, 0.0, -5.0), q, (0.0, 0.0, 0.0)))
        if k % 25 == 0:  # GPS says the vehicle is 2 m further north than the (stopped) pose did
            est.on_gps(GpsReading(t, (2.0, 0.0, -5.0), (0.0, 0.0, 0.0)))
        if k == 200:
            assert est.pose_fresh and abs(est.estimate().position_ned[0]) < 0.01  # GPS ignored while pose is fresh
    assert not est.pose_fresh
    assert est.estimate().position_ned[0] > 0.5  # and followed once the pose stopped


def test_gps_only_closed_loop_flies():
    from quadsitl.common.scenario import read_scenario
    from quadsitl.tools.inprocess import InProcessFlight

    sc = read_scenario("paper-case1", ["plant.sensors.odometry.enabled=false", "flight.trajectory.type=cubic",
                                       "flight.trajectory.duration_s=10", "flight.trajectory.to_ned_m=[10, 0, 0]"])
    flight = InProcessFlight.from_scenario(sc, 2)
    worst = [0.0]

    def record(f):
        if f.fc.last.setpoint.phase == "trajectory":
            s, r = f.plant.sim.state, f.fc.last.setpoint.ref
            worst[0] = max(worst[0], math.hypot(s[0] - r.pos[0], s[1] - r.pos[1]))

    flight.run(60.0, record)
    assert flight.fc.fc.commander.done
    assert worst[0] < 1.5  # GPS noise is 0.3 m, with a random-walk bias


def test_magnetometer_brings_the_heading_round_with_the_declination():
    from quadsitl.common.rotation import euler_from_quat, rotate_ned_to_body
    from quadsitl.fc.estimator import MagReading

    decl = math.radians(2.71)
    field = (0.48 * math.cos(math.radians(63)) * math.cos(decl), 0.48 * math.cos(math.radians(63)) * math.sin(decl),
             0.48 * math.sin(math.radians(63)))
    est = Estimator(EstimatorConfig(mag_declination_rad=decl))
    true_q = quat_from_euler(0.0, 0.0, math.radians(40))
    for k in range(250 * 30):
        est.on_imu(ImuReading(k * 4000, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0)))
        if k % 5 == 0:
            est.on_mag(MagReading(k * 4000, rotate_ned_to_body(true_q, field)))
    assert math.degrees(euler_from_quat(est.quat)[2]) == pytest.approx(40.0, abs=0.5)


def test_gps_aided_tilt_removes_an_attitude_error_the_accelerometer_cannot_see():
    """Hovering on GPS with a 3 deg roll error: only GPS-aided corrections can see it. Two of them: the
    specific force against the acceleration between fixes, and the horizontal accel bias the position
    filters learn (a tilt shows there as g times the angle), moved into the attitude."""
    from quadsitl.common.rotation import euler_from_quat

    def final_roll(**gains):
        est = Estimator(EstimatorConfig(**gains))
        for k in range(ALIGN_SAMPLES):  # levelled from gravity, on the ground
            est.on_imu(ImuReading(k * 4000, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0)))
        est.on_gps(GpsReading(k * 4000, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0)))
        est.quat = quat_from_euler(math.radians(3.0), 0.0, 0.3)
        for k in range(ALIGN_SAMPLES, 250 * 30):
            est.on_imu(ImuReading(k * 4000, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0)))
            if k % 25 == 0:
                est.on_gps(GpsReading(k * 4000, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0), 0.3))
        return abs(math.degrees(euler_from_quat(est.quat)[0]))

    off = dict(gps_tilt_gain=0.0, gps_bias_gain=0.0, gps_bias_tilt_gain=0.0)
    assert final_roll(**off) > 2.9  # without them the error stays
    assert final_roll(**{**off, "gps_tilt_gain": EstimatorConfig().gps_tilt_gain}) < 1.0
    assert final_roll(**{**off, "gps_bias_tilt_gain": EstimatorConfig().gps_bias_tilt_gain}) < 0.1
    assert final_roll() < 0.1


def test_rate_low_pass_is_a_butterworth_at_its_cutoff():
    """PX4's LowPassFilter2p: unity at DC, -3 dB at the cutoff, -12 dB per octave beyond; settled from the
    first sample; 0 Hz passes through; a NaN sample does not poison it."""
    import math

    from quadsitl.fc.rate_filter import LowPass2p, RateFilter

    def gain(freq_hz: float, fs: float = 250.0, fc: float = 20.0) -> float:
        f = LowPass2p(fs, fc)
        xs = [math.sin(2 * math.pi * freq_hz * k / fs) for k in range(4000)]
        ys = [f.apply(x) for x in xs]
        return max(abs(y) for y in ys[2000:])

    assert gain(0.5) == pytest.approx(1.0, abs=0.01)
    assert gain(20.0) == pytest.approx(1 / math.sqrt(2), abs=0.02)
    assert gain(60.0) < 0.15
    f = LowPass2p(250.0, 20.0)
    assert f.apply(0.7) == pytest.approx(0.7) and f.apply(0.7) == pytest.approx(0.7)
    assert math.isnan(f.apply(math.nan))  # a NaN is passed on, not kept in the filter's state
    assert f.apply(0.3) == pytest.approx(0.3)  # restarted, settled, on the next finite sample
    assert LowPass2p(250.0, 0.0).apply(1.5) == 1.5 and RateFilter(250.0, 0.0).apply((1.0, 2.0, 3.0)) == (1.0, 2.0, 3.0)


def test_the_estimator_is_designed_for_the_scenarios_imu_rate():
    from quadsitl.common.config import ConfigError
    from quadsitl.common.scenario import read_scenario
    from quadsitl.fc.core import make_flight_computer

    assert make_flight_computer(read_scenario("paper-case1")).estimator.dt == pytest.approx(1 / 250)
    fc = make_flight_computer(read_scenario("paper-case1", ["plant.sensors.imu.rate_hz=500"]))
    assert fc.params["EST_IMU_RATE"] == 500 and fc.estimator.dt == pytest.approx(1 / 500)
    ours = make_flight_computer(read_scenario("paper-case1", ["plant.sensors.imu.rate_hz=500", "fc.params.EST_IMU_RATE=400"]))
    assert ours.estimator.dt == pytest.approx(1 / 400)  # the fc's own setting wins
    with pytest.raises(ConfigError, match="plant.sensors.imu.rate_hz"):
        make_flight_computer(read_scenario("paper-case1", ["plant.sensors.imu.rate_hz=9000"]))
    with pytest.raises(ConfigError, match="IMU_GYRO_CUTOFF: 200 Hz is not below half the IMU rate"):
        make_flight_computer(read_scenario("paper-case1", ["fc.params.IMU_GYRO_CUTOFF=200"]))


def test_rate_observer_beats_the_gyro_noise_and_learns_an_unexplained_acceleration():
    """A body turning under a known torque (through a 25 ms motor lag) plus an unknown angular acceleration:
    the observer's rates are far less noisy than the gyro, without lag, and it learns the unknown part."""
    import math

    import numpy as np

    from quadsitl.fc.rate_observer import RateObserver

    rng = np.random.default_rng(2)
    j, tau_m, dt, sigma = (0.03, 0.03, 0.05), 0.025, 0.004, 0.0054
    obs = RateObserver(j, tau_m, gyro_noise_rad_s=sigma)
    w, torque, unknown = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], (0.08, -0.05, 0.0)
    err_obs, err_gyro = [], []
    for k in range(2500):  # 10 s
        cmd = (0.002 * math.sin(0.8 * k * dt), 0.001 * math.cos(1.3 * k * dt), 0.0)
        for i in range(3):  # the truth: the same lag, plus what the observer is not told
            torque[i] += (1.0 - math.exp(-dt / tau_m)) * (cmd[i] - torque[i])
            w[i] += (torque[i] / j[i] + unknown[i]) * dt
        gyro = tuple(x + rng.normal(0.0, sigma) for x in w)
        obs.torque_cmd = cmd  # what was commanded for the interval this sample ends
        est = obs.update(gyro, dt)
        if k > 1000:
            err_obs.append(est[0] - w[0])
            err_gyro.append(gyro[0] - w[0])
    assert np.std(err_obs) < 0.4 * np.std(err_gyro)
    assert abs(np.mean(err_obs)) < 0.2 * sigma  # no lag: the error has no steady part
    assert obs.accel[0] == pytest.approx(0.08, abs=0.03) and obs.accel[1] == pytest.approx(-0.05, abs=0.03)
    before = tuple(obs.rate)
    assert obs.update((math.nan, 0.0, 0.0), dt) == before  # a bad sample changes nothing


def test_case_one_with_the_estimator_is_within_its_floor_and_near_the_truth_fed_figure():
    """Issue 13's floor: paper-case1's steady RMS on this estimator <= 1.2 cm, within 1.25x of the same
    flight fed the true state (lockstep, seed 0: deterministic, whatever the machine's load)."""
    from quadsitl.tools.fly import flight_metrics

    estimated, _ = flight_metrics("paper-case1", [], 0)
    truth_fed, _ = flight_metrics("paper-case1", ["fc.params.EST_SOURCE=1"], 0)
    rms, rms_truth = estimated["tracking_rms_m"]["horizontal"], truth_fed["tracking_rms_m"]["horizontal"]
    assert rms <= 0.012 and rms <= 1.25 * rms_truth, (rms, rms_truth)


@pytest.mark.parametrize("name", ["fuse at arrival", "replay recomputed", "attitude interpolated", "bias in body axes"])
def test_each_estimator_suspect_still_plugs_into_the_estimator(name, caplog):
    """tools/estimator_suspects.py swaps estimator methods for variants (README's account of the steady
    error): each still fits the estimator's calls, so a short flight fuses every pose without a handler
    error (an exception there is caught, logged and counted, and would skew the figure unseen)."""
    from quadsitl.tools.estimator_suspects import fly_variant

    short = ["flight.trajectory.type=cubic", "flight.trajectory.duration_s=6", "flight.trajectory.to_ned_m=[5, 2, 0]",
             "flight.takeoff_duration_s=2", "flight.hold_before_s=0.5", "flight.hold_after_s=0.5",
             "flight.land_duration_s=2"]
    with caplog.at_level("WARNING"):
        cm = fly_variant(name, "paper-case1", [0], short, timeout_s=120.0)  # a 14 s flight: about 1 s
    assert math.isfinite(cm[0]) and cm[0] < 100.0, cm  # flown, not diverged (fusing at arrival costs cm)
    assert not [r for r in caplog.records if "raised" in r.getMessage()], caplog.text
