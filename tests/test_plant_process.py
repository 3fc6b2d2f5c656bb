"""`quadsitl plant` as a real process, driven over UDP by pymavlink as a stand-in fc."""

import os
import signal
import time

import pytest

from tests.procs import Part
from quadsitl.tools.standin import StandInFc


@pytest.fixture
def plant():
    part = Part("plant", "--link", "udpin:127.0.0.1:0", "--seed", "1")
    fc = StandInFc(part.port())
    fc.hello()
    yield part, fc
    fc.close()
    part.stop(signal.SIGKILL) if part.proc.poll() is None else None


def test_lockstep_no_time_passes_without_controls(plant):
    part, fc = plant
    first = fc.next_frame()
    assert first is not None and first.time_usec == 0
    # no answer: the plant must not advance (a few re-sent markers of the same frame are allowed)
    deadline = time.monotonic() + 0.5
    while time.monotonic() < deadline:
        for m in fc.receive(0.05):
            if hasattr(m, "time_usec") and m.get_type() == "HIL_STATE_QUATERNION":
                assert m.time_usec == 0
    fc.answer(0, [0.0] * 4, armed=False)
    nxt = fc.next_frame()
    assert nxt.time_usec == 4000


def test_accelerometer_reads_gravity_at_rest_and_full_controls_lift(plant):
    part, fc = plant
    zacc = []
    for _ in range(100):
        m = fc.next_frame()
        hs = fc.last.get("HIL_SENSOR")
        if hs is not None:
            zacc.append((hs.xacc, hs.yacc, hs.zacc))
        fc.answer(m.time_usec, [0.0] * 4, armed=True)
    assert len(zacc) >= 99
    mean = [sum(a[i] for a in zacc) / len(zacc) for i in range(3)]
    assert mean == pytest.approx([0.0, 0.0, -9.81], abs=0.05)
    start_alt = fc.last["HIL_STATE_QUATERNION"].alt
    assert fc.fly(250, [1.0] * 4) == 250  # 1 s at full speed
    hsq = fc.last["HIL_STATE_QUATERNION"]
    assert hsq.alt - start_alt > 3000  # mm: climbed more than 3 m
    assert hsq.vz < -300  # cm/s, climbing (NED down is positive)


def test_junk_bytes_and_bad_controls_do_not_stop_it(plant):
    part, fc = plant
    fc.fly(10, [0.0] * 4)
    rng = __import__("numpy").random.default_rng(0)
    for _ in range(50):
        fc.send(rng.integers(0, 256, size=int(rng.integers(1, 300)), dtype="uint8").tobytes())
    fc.send(b"\xfd\x09\x00\x00\x00\x01\x01\x00\x00\x00" + bytes(20))  # a header with a bad CRC
    m = fc.next_frame()
    fc.answer(m.time_usec, [float("nan"), 2.0, -1.0, 0.5])
    assert fc.fly(20, [0.1] * 4) == 20
    assert part.stop() == 0
    log = part.stderr
    assert "plant stopped at t=" in log
    bad = int(log.split("bad_packets=")[1].split(",")[0])
    assert bad >= 1
    assert "clamped_controls=1" in log
    assert "controls out of [0, 1] or not finite were clamped" in log


def test_sigterm_ends_cleanly_with_a_summary(plant):
    part, fc = plant
    fc.fly(5, [0.0] * 4)
    assert part.stop(signal.SIGTERM) == 0
    assert "SIGTERM received: stopping" in part.stderr
    assert "frames=" in part.stderr


def test_bad_config_names_the_key(tmp_path):
    bad = tmp_path / "s.yaml"
    bad.write_text("plant:\n  physics_rate_hz: 1000\n  frame_rate_hz: 300\n")
    part = Part("plant", "--scenario", str(bad), "--link", "udpin:127.0.0.1:0")
    assert part.proc.wait(20) == 2
    part._t.join(5)
    assert "frame_rate_hz: 300 Hz is not a whole number" in part.stderr


def test_realtime_motors_spin_down_when_controls_stop(tmp_path):
    sc = tmp_path / "rt.yaml"
    sc.write_text("plant:\n  realtime: {controls_timeout_s: 0.3}\n")
    part = Part("plant", "--link", "udpin:127.0.0.1:0", "--realtime", "--scenario", str(sc))
    fc = StandInFc(part.port())
    try:
        fc.hello()
        deadline = time.monotonic() + 1.5
        while time.monotonic() < deadline:  # full throttle: it climbs
            m = fc.next_frame(1.0)
            fc.answer(m.time_usec, [1.0] * 4)
        climbing = fc.last["HIL_STATE_QUATERNION"].vz
        deadline = time.monotonic() + 1.5
        while time.monotonic() < deadline:  # silence: it must spin down and fall
            fc.receive(0.05)
        falling = fc.last["HIL_STATE_QUATERNION"].vz
    finally:
        fc.close()
        part.stop()
    assert climbing < -100  # cm/s, NED: up
    assert falling > climbing + 300  # decelerating and falling under gravity
    assert "motors spin down" in part.stderr


def _cpu_seconds(pid):
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_silent_fc_costs_no_cpu_and_gets_a_clear_line(plant):
    part, fc = plant
    assert fc.next_frame() is not None  # frame 0 sent; the fc now stays silent
    before = _cpu_seconds(part.proc.pid)
    time.sleep(3.6)  # the plant warns every 3 s of silence
    used = _cpu_seconds(part.proc.pid) - before
    assert used < 0.5  # it blocks in select instead of spinning (a spin would use all 3.6 s)
    part.stop()
    assert "lockstep: no controls answering t=0.000 s" in part.stderr
