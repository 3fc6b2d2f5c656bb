"""Hostile input on both of the fc's links is data, never a crash: refused with the protocol's answer,
counted, logged rate-limited; one bad sim-link stamp or outlier moves neither the clock nor the estimate.

Plant and fc in lockstep in one process (tests/station.py), so every case is deterministic.
"""

import logging
import math

from quadsitl.common.mav import PLANT_COMPONENT, PLANT_SYSTEM, codec, mavlink
from quadsitl.fc.estimator import Estimator, EstimatorConfig, Gate, ImuReading, PoseReading
from tests.station import Station

EXTREMES = (math.nan, math.inf, -math.inf, 1e30, -1e30, -1.0, 3.5, 2.0**31)
PLANT = codec(PLANT_SYSTEM, PLANT_COMPONENT)


def _hovering(*overrides: str) -> Station:
    st = Station(*overrides)
    st.take_off()
    st.run(1.0)
    return st


def _inject(st: Station, *msgs) -> None:
    """Datagrams on the sim link as if the plant sent them, read with the next frame."""
    for m in msgs:
        st.flight.plant.link.send(m.pack(PLANT))


def _acks(st: Station, start: int) -> list:
    return [m for m in st.heard[start:] if m.get_type() == "COMMAND_ACK"]


def test_requests_with_extreme_parameters_are_refused_with_an_answer_and_the_fc_flies_on():
    st = _hovering()
    here = tuple(st.truth[:3])
    for cmd in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL):
        for v in EXTREMES:
            start = len(st.heard)
            st.send(st.mav.command_long_encode(1, 1, cmd, 0, v, v, 0, 0, 0, 0, 0))
            st.send(st.mav.command_int_encode(1, 1, 0, cmd, 0, 0, v, v, 0, 0, 0, 0, 0))
            st.run(0.05)
            assert [a.result for a in _acks(st, start)] == [mavlink.MAV_RESULT_DENIED] * 2, (cmd, v)
    # a valid request still works afterwards, every time it is asked (MAVSDK asks twice in 60 ms)
    for _ in range(2):
        start = len(st.heard)
        st.send(st.mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                           mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
        st.run(0.05)
        assert [a.result for a in _acks(st, start)] == [mavlink.MAV_RESULT_ACCEPTED]
        assert any(m.get_type() == "AUTOPILOT_VERSION" for m in st.heard[start:])
    assert st.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 20_000) \
        == mavlink.MAV_RESULT_ACCEPTED
    assert any("param1 not a message id" in t for t in st.texts())
    assert st.flight.fc.counters.handler_errors == 0
    st.run(1.0)
    assert math.dist(st.truth[:3], here) < 0.1 and st.commander.mode == "hold"


def test_every_registered_command_answers_extreme_values_once_and_never_raises():
    st = _hovering()
    commands = sorted(st.flight.fc.commands.handlers)
    for cmd in commands:
        if cmd in (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            continue  # these act whatever their other parameters say; their refusals are tested elsewhere
        for v in (math.nan, math.inf, -math.inf, 1e30, -1e30):
            start = len(st.heard)
            st.send(st.mav.command_long_encode(1, 1, cmd, 0, v, v, v, v, v, v, v))
            st.send(st.mav.command_int_encode(1, 1, mavlink.MAV_FRAME_GLOBAL_INT, cmd, 0, 0, v, v, v, v,
                                              2**31 - 1, -(2**31), v))
            st.run(0.05)
            acks = [a for a in _acks(st, start) if a.command == cmd]
            assert len(acks) == 2, (cmd, v, acks)
            assert all(a.result != mavlink.MAV_RESULT_FAILED for a in acks), (cmd, v)
    assert st.flight.fc.commands.failed == 0 and st.flight.fc.counters.handler_errors == 0
    assert st.commander.armed


def test_refusals_are_logged_rate_limited_and_ground_text_goes_in_as_repr(caplog):
    st = _hovering()
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="quadsitl.fc"):
        for i in range(2000):
            st.send(st.mav.param_set_encode(1, 1, b"\x1b[2J\nFORGED", 1.0, mavlink.MAV_PARAM_TYPE_REAL32))
            if i % 10 == 0:
                st.run(0.004)
        st.run(0.5)
    lines = [r.getMessage() for r in caplog.records]
    assert 3 <= len(lines) <= 10, lines  # 1, 2, 3, 10, 100, 1000 of 2000 refusals
    assert all("\n" not in line and "\x1b" not in line for line in lines)
    assert "(param_unknown #1000)" in lines[-1]
    assert st.flight.fc.params.refused == 2000


def test_a_ground_flood_is_handled_within_the_tick_budget_and_the_rest_dropped_and_counted():
    st = _hovering()
    here = tuple(st.truth[:3])
    junk = st.mav.param_request_read_encode(1, 1, b"NOPE", -1).pack(st.mav)
    for _ in range(250):  # 1 s: 300 datagrams a tick, far over the budget
        for _ in range(300):
            st.flight.ground.send(junk)
        st.run(0.004)
    c = st.flight.fc.counters
    assert c.gcs_dropped > 250 * 200
    st.run(1.0)
    assert math.dist(st.truth[:3], here) < 0.1
    assert st.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) \
        == mavlink.MAV_RESULT_ACCEPTED  # once the flood stops, the ground is answered at once


def _now_us(st: Station) -> int:
    return st.flight.plant.sim.time_us


def test_one_future_stamp_moves_neither_the_clock_nor_the_estimator():
    st = _hovering()
    here = tuple(st.truth[:3])
    dec = st.flight.fc.decoder
    far = _now_us(st) + 10**9  # 1000 s ahead
    _inject(st,
            PLANT.hil_sensor_encode(far, 0, 0, -9.81, 0, 0, 0, 0.2, 0, 0.4, 1000, 0, 0, 20, 0x1FFF, 0),
            PLANT.odometry_encode(far, 1, mavlink.MAV_FRAME_BODY_FRD, 0, 0, -3, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [math.nan] * 21,
                                  [math.nan] * 21),
            PLANT.hil_state_quaternion_encode(13 * 10**12, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    st.run(0.1)
    assert abs(dec.clock_us - _now_us(st)) < 10_000  # the clock follows the plant, not the stamp
    assert dec.refusals["frame_time"] == 1  # the HIL_SENSOR: a frame from the future, answered, not believed
    assert dec.refusals["odometry_time"] == 1 and dec.refusals["hil_state_quaternion_time"] == 1
    # a frame only 0.1 s ahead is as wrong in lockstep (frames are 4 ms apart): it moves nothing either
    _inject(st, PLANT.hil_sensor_encode(_now_us(st) + 100_000, 0, 0, -9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0, 20, 0b111111, 0))
    st.run(0.1)
    assert abs(dec.clock_us - _now_us(st)) < 10_000 and dec.refusals["frame_time"] == 2 and dec.restarts == 0
    st.run(5.0)
    est = st.flight.fc.fc.state()
    assert math.dist(est.position_ned, st.truth[:3]) < 0.02
    assert math.dist(st.truth[:3], here) < 0.1
    assert st.flight.fc.fc.estimator.time_us <= _now_us(st)


def test_absurd_sim_values_are_refused_and_counted():
    st = _hovering()
    here = tuple(st.truth[:3])
    t = _now_us(st)
    dec = st.flight.fc.decoder
    refused_before = dict(st.flight.fc.fc.health.refused())
    _inject(st,
            PLANT.odometry_encode(t, 1, mavlink.MAV_FRAME_BODY_FRD, 1e30, 0, -3, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0.0] * 21, [0.0] * 21),
            PLANT.hil_sensor_encode(t, 1e30, 0, -9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0, 20, 0b111111, 0),
            PLANT.hil_sensor_encode(t, 0, 0, 0, 0, 0, 0, math.nan, math.nan, math.nan, 0, 0, math.nan, 20,
                                    0b111000000 | 1 << 11, 0),
            PLANT.hil_gps_encode(t, 3, 2**31 - 1, 0, 0, 100, 100, 0, 0, 0, 0, 0, 10))
    st.run(0.1)
    refused = st.flight.fc.fc.health.refused()
    for source in ("pose", "imu", "mag", "baro"):  # fc/health.py judges values
        assert refused[source] == refused_before[source] + 1, (source, refused)
    assert dec.refusals["hil_gps_position"] == 1  # a fix off the globe is not even a fix
    st.run(3.0)
    assert math.dist(st.truth[:3], here) < 0.1
    assert math.dist(st.flight.fc.fc.state().position_ned, st.truth[:3]) < 0.02


def test_a_pose_outlier_is_gated_and_leaves_no_offset():
    st = _hovering()
    here = tuple(st.truth[:3])
    t = _now_us(st) - 5_000
    n, e, d = st.flight.fc.fc.state().position_ned
    _inject(st, PLANT.odometry_encode(t, 1, mavlink.MAV_FRAME_BODY_FRD, n + 5.0, e, d, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0.0] * 21, [0.0] * 21))
    st.run(5.0)
    assert st.flight.fc.fc.estimator.rejected["pose"] >= 1
    assert math.dist(st.flight.fc.fc.state().position_ned, st.truth[:3]) < 0.02
    assert math.dist(st.truth[:3], here) < 0.1


def test_a_plant_restart_is_followed_once_frames_confirm_it():
    st = _hovering()
    fc, dec = st.flight.fc, st.flight.fc.decoder

    def frame(t_us: int) -> None:  # the restarted plant's frames, and nothing else, as after a restart
        _inject(st, PLANT.hil_sensor_encode(t_us, 0, 0, -9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0, 20, 0b111111, 0))
        fc._dispatch(fc.sim_link.recv_one(), fc.answerer(lambda t: True))

    before = dec.clock_us
    for i in range(4):  # answered (the plant must not wait), not believed
        frame(1000 + 4000 * i)
    assert dec.restarts == 0 and dec.refusals["frame_time"] == 4 and dec.clock_us == before
    frame(17_000)
    assert dec.restarts == 1 and dec.clock_us == 17_000  # the fifth in a row: a restarted plant, followed
    answers = [m for m in st.flight.plant.parser.parse(b"".join(st.flight.plant.link.recv()))
               if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
    assert [m.time_usec for m in answers] == [1000, 5000, 9000, 13000, 17000]


def test_gate_rejects_outliers_and_garbage_but_resets_on_a_consistent_jump():
    est = Estimator(EstimatorConfig())
    t = 0

    def step(pose_ned, n=1):
        nonlocal t
        for _ in range(n):
            t += 4000
            est.on_imu(ImuReading(t, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0)))
            if t % 12_000 == 0:
                est.on_pose(PoseReading(t, pose_ned() if callable(pose_ned) else pose_ned, (1.0, 0.0, 0.0, 0.0),
                                        (0.0, 0.0, 0.0)))

    step((0.0, 0.0, -3.0), 250)
    assert math.dist(est.estimate().position_ned, (0.0, 0.0, -3.0)) < 1e-3
    k = [0]

    def garbage():  # inside the sensor's range, never twice alike: never resets anything
        k[0] += 1
        return (50.0 * math.sin(k[0] * 1.7), 50.0 * math.cos(k[0] * 2.3), -3.0)

    step(garbage, 1000)
    assert est.resets["pose"] == 0 and est.rejected["pose"] > 300
    assert not est.pose_fresh  # a source that only sends garbage is not a source
    step((0.0, 0.0, -3.0), 50)
    assert math.dist(est.estimate().position_ned, (0.0, 0.0, -3.0)) < 1e-2
    step((3.0, 0.0, -3.0), 400)  # the motion-capture origin moved: after 1 s of agreement, reset
    assert est.resets["pose"] == 1
    assert math.dist(est.estimate().position_ned, (3.0, 0.0, -3.0)) < 1e-2
    g = Gate(1.0, 1.0)
    assert g.test(math.nan, 0, (math.nan,)) == Gate.REJECT  # NaN innovation never passes


def test_a_dead_plant_in_realtime_is_said_and_position_telemetry_stops():
    import signal
    import subprocess
    import sys

    from tests.procs import ROOT, Part
    from tests.test_services import Ground

    ground = Ground()
    plant = Part("plant", "--link", "udpin:127.0.0.1:0", "--scenario", "paper-case1", "--realtime")
    fc = subprocess.Popen(
        [sys.executable, "-m", "quadsitl.tools.cli", "fc", "--scenario", "paper-case1", "--realtime", "--sim-link",
         f"udpout:127.0.0.1:{plant.port()}", "--gcs-link", f"udpout:127.0.0.1:{ground.port}"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        got = ground.receive(20.0, want=lambda ms: any(m.get_type() == "LOCAL_POSITION_NED" for m in ms))
        assert any(m.get_type() == "LOCAL_POSITION_NED" for m in got)
        plant.proc.send_signal(signal.SIGKILL)
        plant.proc.wait(10)
        said = ground.receive(10.0, want=lambda ms: any(m.get_type() == "STATUSTEXT" and "Simulator silent" in m.text
                                                        for m in ms))
        assert any(m.get_type() == "STATUSTEXT" and "Simulator silent" in m.text for m in said)
        after = ground.receive(3.0, want=lambda ms: sum(m.get_type() == "SYS_STATUS" for m in ms) >= 2)
        assert not any(m.get_type() == "LOCAL_POSITION_NED" for m in after)  # no pretending
        status = [m for m in after if m.get_type() == "SYS_STATUS"][-1]
        assert not status.onboard_control_sensors_health & (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
                                                            | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL)
        assert any(m.get_type() == "HEARTBEAT" for m in after)  # the fc itself is alive and says so
    finally:
        fc.terminate()
        fc.wait(10)
        plant.stop()


def test_a_bug_in_a_handler_is_counted_logged_once_with_its_traceback_and_the_loop_goes_on(caplog):
    st = _hovering()
    here = tuple(st.truth[:3])
    fc = st.flight.fc
    build, handle = fc.telemetry.build, fc.ground.handle

    def broken_build(name, *args, **kwargs):
        if name == "VFR_HUD":
            raise ValueError("a stand-in bug")
        return build(name, *args, **kwargs)

    def broken_handle(m, t_us):
        if m.get_type() == "PARAM_REQUEST_READ":
            raise KeyError("a stand-in bug")
        return handle(m, t_us)

    fc.telemetry.build, fc.ground.handle = broken_build, broken_handle
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="quadsitl.fc"):
        for _ in range(20):
            st.send(st.mav.param_request_read_encode(1, 1, b"ALT_KP", -1))
            st.run(0.05)
    tracebacks = [r for r in caplog.records if r.exc_info]
    assert len(tracebacks) == 2  # one per kind, not one per occurrence
    assert fc.counters.handler_errors >= 20 + 4  # every PARAM_REQUEST_READ and every VFR_HUD due (4 Hz)
    assert any(m.get_type() == "ATTITUDE" for m in st.heard[-50:])  # the other streams go on
    assert math.dist(st.truth[:3], here) < 0.1


def test_the_plant_clamps_each_control_into_0_1_and_counts_what_it_clamped():
    """HIL_ACTUATOR_CONTROLS as any fc may send them: in range (kept as sent, -0.0 and the ends included),
    NaN, +/-inf, 1e30, negative, and fewer values than rotors (the missing ones are 0)."""
    from quadsitl.plant.sim import clamp_controls

    inf, nan = math.inf, math.nan
    cases = [
        ([0.0, 0.5, 1.0, -0.0, 0.7], ([0.0, 0.5, 1.0, -0.0], 0)),
        ([nan, 0.5, 0.5, 0.5], ([0.0, 0.5, 0.5, 0.5], 1)),
        ([inf, -inf, 1e30, -1e-300], ([1.0, 0.0, 1.0, 0.0], 4)),
        ([1.0000001, 0.2], ([1.0, 0.2, 0.0, 0.0], 1)),
        ([], ([0.0, 0.0, 0.0, 0.0], 0)),
    ]
    for raw, (want, bad) in cases:
        got, n_bad = clamp_controls(list(raw), 4)
        assert type(got) is list and n_bad == bad, raw
        assert [math.copysign(1.0, v) for v in got] == [math.copysign(1.0, v) for v in want] and got == want, raw
