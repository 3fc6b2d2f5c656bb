"""Our plant as PX4's simulator: `quadsitl plant` flown in lockstep by a stand-in fc that follows PX4's
rules (tests/px4_fc.py), over TCP (PX4 connects to the simulator as a client) and over UDP.

The flight is judged from the plant's own ground truth (HIL_STATE_QUATERNION, which the stand-in only
records), and from the plant's stop line: every frame answered, none stale or in the future.
"""

from __future__ import annotations

import math
import re
import socket

import pytest

from quadsitl.common.mav import codec, mavlink
from quadsitl.common.scenario import read_scenario
from tests.procs import Part
from tests.px4_fc import FLAG_LOCKSTEP, MODE_ARMED, Px4RulesFc

SEED = 3
# paper-case1 (its vehicle, disturbance and sensors) with a short plan: take off to 2 m in 3 s, hover 2 s,
# a 1.1 m horizontal cubic move in 6 s, hover 4 s, land in 3 s: about 20 s; the plant runs 24 s, then stops
SHORT = [
    "flight.altitude_m=2", "flight.takeoff_duration_s=3", "flight.hold_before_s=2",
    "flight.trajectory.type=cubic", "flight.trajectory.to_ned_m=[1, 0.5, 0]", "flight.trajectory.duration_s=6",
    "flight.hold_after_s=4", "flight.land_duration_s=3",
]
DURATION_S = 24.0
STOP_LINE = re.compile(r"plant stopped at t=([\d.]+) s: (.*)")


def sets(extra=()):
    return [*SHORT, *extra]


def fly(transport: str, extra=(), stand_in=Px4RulesFc, quiet_s: float = 3.0):
    """Start `quadsitl plant` in lockstep, fly the plan with the stand-in; (stand-in, why it ended, stop line)."""
    scheme = {"tcp": "tcpin", "udp": "udpin"}[transport]
    args = ["plant", "--link", f"{scheme}:127.0.0.1:0", "--lockstep", "--scenario", "paper-case1",
            "--seed", str(SEED), "--duration", str(DURATION_S)]
    for s in sets(extra):
        args += ["--set", s]
    part = Part(*args)
    fc = stand_in(read_scenario("paper-case1", sets(extra)))
    try:
        if transport == "tcp":
            fc.connect_tcp("127.0.0.1", part.port("tcpin"))
        else:
            fc.connect_udp("127.0.0.1", part.port("udpin"))
        why = fc.fly(max_sim_s=DURATION_S + 1.0, wall_timeout_s=90.0, quiet_s=quiet_s)
    finally:
        fc.close()
        part.stop(timeout=15)
    lines = STOP_LINE.findall(part.stderr)
    stop = {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", lines[-1][1])} if lines else {}
    return fc, why, stop, part.stderr


@pytest.fixture(scope="module")
def flights():
    """One flight per transport, shared by the checks below (each takes a few seconds)."""
    return {t: fly(t) for t in ("tcp", "udp")}


def truth_at(fc: Px4RulesFc) -> dict[int, tuple]:
    return {s.time_us: s for s in fc.truth}


def window(fc: Px4RulesFc, phase: str, last_s: float):
    """(truth, reference) position pairs at the ticks of the last `last_s` of a phase."""
    ticks = [t for t in fc.ticks if t.phase == phase]
    assert ticks, f"the plan never reached {phase}"
    end = ticks[-1].time_us
    truth = truth_at(fc)
    return [(truth[t.time_us].position_ned_m, t.ref_ned_m) for t in ticks
            if t.time_us >= end - last_s * 1e6 and t.time_us in truth]


def rms(pairs) -> float:
    return math.sqrt(sum(math.dist(p, r) ** 2 for p, r in pairs) / len(pairs))


@pytest.mark.parametrize("transport", ["tcp", "udp"])
def test_our_plant_flown_by_px4_rules_takes_off_hovers_moves_and_lands(flights, transport):
    fc, why, stop, log = flights[transport]
    assert why in ("closed", "quiet"), f"{why}; plant log:\n{log[-3000:]}"
    assert fc.fc.commander.done and not fc.fc.commander.plan.gave_up and fc.fc.commander.failsafe is None
    phases = [t.phase for t in fc.ticks]
    for p in ("spinup", "takeoff", "hold_before", "trajectory", "hold_after", "land", "landed"):
        assert p in phases
    # took off: the plant's truth (HIL_STATE_QUATERNION, about where it started) reached 2 m
    top = -min(s.position_ned_m[2] for s in fc.truth)
    assert 1.9 < top < 2.2
    # hovered: the last second of each hold within a few cm of the reference, by the plant's truth
    before, after = window(fc, "hold_before", 1.0), window(fc, "hold_after", 1.0)
    assert rms(before) < 0.03 and max(math.dist(p, r) for p, r in before) < 0.05
    assert rms(after) < 0.03 and max(math.dist(p, r) for p, r in after) < 0.05
    # the move: the hover after it is about (1, 0.5) m from the start, as the plan says
    p, _ = after[-1]
    assert math.dist(p[:2], (1.0, 0.5)) < 0.05
    # landed: on the floor, at rest, disarmed, motors at zero
    last = fc.truth[-1]
    assert last.position_ned_m[2] == pytest.approx(0.0, abs=0.02)
    assert math.hypot(*last.velocity_ned_m_s) < 0.05
    assert not fc.armed and fc.ticks[-1].phase == "landed"


@pytest.mark.parametrize("transport", ["tcp", "udp"])
def test_every_frame_answered_in_lockstep_none_stale_or_early(flights, transport):
    fc, why, stop, log = flights[transport]
    assert stop, f"no stop line in the plant's log:\n{log[-3000:]}"
    frames = int(round(DURATION_S * 250))
    assert stop["frames"] == frames and stop["controls"] == frames, log[-2000:]
    assert stop["stale_controls"] == 0 and stop["future_controls"] == 0
    assert stop["bad_packets"] == 0 and stop["clamped_controls"] == 0
    # the stand-in answered each HIL_SENSOR id 0 once, with its time, and nothing else moved its clock
    c = fc.counts
    assert c.answers == c.hil_sensor == frames and c.clock_back == 0 and c.bad_data == 0
    assert fc.answered == sorted(set(fc.answered)) and fc.answered[-1] == fc.clock_us
    assert c.ticks == frames and c.skipped_ticks == 0  # 250 Hz frames, 250 Hz steps
    assert c.truth == frames  # recorded, never flown on
    assert c.gps > 0 and c.odometry > 0 and c.baro > 0 and c.mag > 0 and not c.refused


def test_deterministic_for_a_seed_whatever_the_transport(flights):
    tcp, udp = flights["tcp"][0], flights["udp"][0]
    assert tcp.truth == udp.truth
    assert tcp.ticks == udp.ticks


def test_frames_faster_than_the_imu_are_each_answered():
    """Frames at 500 Hz, IMU at 250 Hz: an fc answering HIL_SENSOR times, as PX4 does, needs one
    HIL_SENSOR (id 0) per frame, stamped at the frame time."""
    fc, why, stop, log = fly("udp", ["plant.frame_rate_hz=500"])
    assert why in ("closed", "quiet"), f"{why} at t={fc.clock_us} us; plant log:\n{log[-3000:]}"
    assert fc.fc.commander.done
    assert stop["frames"] == stop["controls"] == int(round(DURATION_S * 500))
    assert stop["stale_controls"] == 0 and stop["future_controls"] == 0
    assert fc.counts.ticks == int(round(DURATION_S * 250))  # the control step stays at 250 Hz


class LosesOneFrame(Px4RulesFc):
    """Loses the datagram of one frame, as UDP may: the plant must show that frame again."""

    LOST = 100

    def __init__(self, *a, **k) -> None:
        super().__init__(*a, **k)
        self.datagrams = 0
        self.lost: bytes | None = None

    def _read(self) -> list[bytes]:
        out = []
        for data in super()._read():
            self.datagrams += 1
            if self.datagrams == self.LOST and self.lost is None:
                self.lost = data
                continue
            out.append(data)
        return out


def test_a_lost_frame_is_sent_again_with_its_hil_sensor():
    """The plant re-sends a frame that waits too long; a PX4-style fc can answer it only if the re-sent
    frame carries its HIL_SENSOR (HIL_STATE_QUATERNION alone moves no PX4 clock)."""
    fc, why, stop, log = fly("udp", stand_in=LosesOneFrame, quiet_s=8.0)
    assert fc.lost is not None
    assert why in ("closed", "quiet"), f"{why} at t={fc.clock_us} us; plant log:\n{log[-3000:]}"
    assert "lockstep: no controls answering" in log  # it waited, then showed the frame again
    assert fc.fc.commander.done
    assert stop["frames"] == stop["controls"] == int(round(DURATION_S * 250))
    assert stop["stale_controls"] == 0 and stop["future_controls"] == 0


# ---------------------------------------------------------------------- the stand-in's own rules


@pytest.fixture
def wired():
    """A stand-in whose UDP answers go to a socket of the test's (no plant)."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(1.0)
    fc = Px4RulesFc(read_scenario("paper-case1", SHORT))
    fc.connect_udp("127.0.0.1", sink.getsockname()[1])
    rx = codec(1, 51)
    hello = [m for m in rx.parse_buffer(sink.recv(4096) + sink.recv(4096)) or []]
    yield fc, sink, rx, hello
    fc.close()
    sink.close()


def _plant_msgs():
    return codec(1, 51)


def _answers(sink, rx) -> list:
    sink.settimeout(0.2)
    out = []
    try:
        while True:
            out.extend(m for m in rx.parse_buffer(sink.recv(4096)) or [] if m.get_type() == "HIL_ACTUATOR_CONTROLS")
    except socket.timeout:
        return out


def _hil_sensor(p, t_us, sensor_id=0, bits=0b111111):
    return p.hil_sensor_encode(t_us, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 950.0, 0.0, 540.0, 15.0,
                               bits, sensor_id).pack(p)


def _truth(p, t_us):
    return p.hil_state_quaternion_encode(t_us, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 473977420, 85455940,
                                         488000, 0, 0, 0, 0, 0, 0, 0, -1000).pack(p)


def test_stand_in_says_hello_as_px4_does(wired):
    fc, sink, rx, hello = wired
    hb = [m for m in hello if m.get_type() == "HEARTBEAT"]
    cmd = [m for m in hello if m.get_type() == "COMMAND_LONG"]
    assert hb and hb[0].get_srcSystem() == 1 and hb[0].get_srcComponent() == 1
    assert hb[0].autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert cmd and cmd[0].command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    assert cmd[0].param1 == mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION and cmd[0].param2 == 5000


def test_stand_in_clock_and_answers_follow_hil_sensor_id_0_only(wired):
    fc, sink, rx, _ = wired
    p = _plant_msgs()
    fc.feed(_truth(p, 7_000_000))  # ground truth: recorded, moves no clock, gets no answer
    assert fc.clock_us == -1 and fc.counts.truth == 1 and not _answers(sink, rx)
    fc.feed(_hil_sensor(p, 4000, sensor_id=1))  # another instance: no clock, no answer
    assert fc.clock_us == -1 and not _answers(sink, rx)
    fc.feed(_hil_sensor(p, 8000) + _truth(p, 12_000) + _hil_sensor(p, 12_000, bits=0))  # bits do not matter
    got = _answers(sink, rx)
    assert [m.time_usec for m in got] == [8000, 12_000] and fc.clock_us == 12_000
    for m in got:
        assert m.flags & FLAG_LOCKSTEP and m.mode & 1 and not m.mode & MODE_ARMED  # not armed yet
        assert m.get_srcSystem() == 1 and m.get_srcComponent() == 1
        assert all(c == 0.0 for c in m.controls)
    assert fc.fc.truth_msg is None  # never handed to the flight computer


def test_stand_in_stamps_readings_with_its_clock_not_theirs(wired):
    fc, sink, rx, _ = wired
    p = _plant_msgs()
    fc.feed(_hil_sensor(p, 400_000, bits=0b1101111111111))  # IMU, mag and baro of instance 0
    assert (fc.counts.imu, fc.counts.mag, fc.counts.baro) == (1, 1, 1)
    est = fc.fc.estimator
    seen = []
    est.on_gps = lambda r: seen.append(("gps", r.time_us))  # what the stand-in hands the estimator
    est.on_pose = lambda r: seen.append(("pose", r.time_us))
    fc.fc.health.admit = lambda source, reading: True  # admit everything: only the stamps are checked
    fc.feed(p.hil_gps_encode(999_999_999, 3, 473977420, 85455940, 488000, 80, 120, 0, 0, 0, 0, 65535, 12).pack(p))
    fc.feed(p.odometry_encode(999_999_999, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, 0.0, 0.0, 0.0,
                              [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [math.nan] + [0.0] * 20,
                              [math.nan] + [0.0] * 20, 0, mavlink.MAV_ESTIMATOR_TYPE_MOCAP, 100).pack(p))
    fc.feed(p.odometry_encode(400_000, mavlink.MAV_FRAME_LOCAL_ENU, mavlink.MAV_FRAME_BODY_FRD, 0.0, 0.0, 0.0,
                              [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [math.nan] + [0.0] * 20,
                              [math.nan] + [0.0] * 20, 0, mavlink.MAV_ESTIMATOR_TYPE_MOCAP, 100).pack(p))
    assert seen == [("gps", 400_000 - fc.gps_delay_us), ("pose", 400_000 - fc.ev_delay_us)]
    assert fc.counts.refused["odometry_frame"] == 1  # ENU: not fused by this stand-in
