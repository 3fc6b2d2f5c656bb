"""Logs survive anything: non-finite and huge values, 2^16+ channels, torn and damaged captures, kill -9.

Captures (common/capture.py) become MCAP (tools/recorder.py, `quadsitl mcap`); metrics.json and the
figures are written from the same captures (tools/metrics.py, tools/figures.py). The process tests
kill -9 a part of a real `quadsitl fly` / `quadsitl up`, or `fly`/`up` itself, and rebuild the MCAP.
Every wait is a condition with a generous deadline, never a fixed sleep.
"""

from __future__ import annotations

import json
import math
import os
import random
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from quadsitl.common.capture import MAGIC, MAGIC_V1, CaptureReader, CaptureWriter
from quadsitl.common.mav import mavlink
from tests.procs import ROOT, free_port
from quadsitl.tools.recorder import McapRecorder

INF, NAN = math.inf, math.nan
ENV = {**os.environ, "QUADSITL_SPIN_S": "0"}  # no busy polling: the machine is shared


def quadsitl(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "quadsitl.tools.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, env=ENV)


def strict_messages(path: Path) -> list[tuple[str, int, dict]]:
    """Every message of a complete MCAP (summary, CRCs); its JSON must be strict (no NaN/Infinity)."""
    from mcap.reader import make_reader

    def refuse(name: str):
        raise ValueError(f"non-JSON constant {name}")

    out = []
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f, validate_crcs=True).iter_messages():
            if channel.message_encoding == "protobuf":  # Foxglove's channels (tests/test_fly.py decodes them)
                continue
            out.append((channel.topic, message.log_time, json.loads(message.data, parse_constant=refuse)))
    return out


def by_topic(messages) -> dict[str, list[tuple[int, dict]]]:
    topics: dict[str, list[tuple[int, dict]]] = {}
    for topic, t, m in messages:
        topics.setdefault(topic, []).append((t, m))
    return topics


def capture_records(path: Path, channel: str) -> list[int]:
    """Times of every record of one channel that a capture holds complete."""
    r = CaptureReader(path)
    times = [t for ch, t, _ in r.read() if ch.name == channel]
    r.close()
    return times


# --------------------------------------------------------------------------- values


def _mav():
    return mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def _hostile_capture(path: Path) -> None:
    """A capture with inf, -inf, NaN, 1e30 and extreme integers in MAVLink fields, arrays and float channels."""
    m = _mav()
    w = CaptureWriter(path)
    link = w.channel("gcs/fc_to_gcs")
    fl = w.channel("fc/internals", "floats", ("a", "b", "c", "d", "e"))
    w.raw(link, 1_000, m.attitude_encode(2**32 - 1, INF, -INF, NAN, 1e30, -1e30, 0.5).pack(m))
    w.raw(link, 2_000, m.hil_actuator_controls_encode(2**64 - 1, (INF, -INF, NAN, 1e30) + (0.25,) * 12, 1, 2**64 - 1).pack(m))
    w.raw(link, 3_000, m.timesync_encode(-(2**63), 2**63 - 1).pack(m))
    w.raw(link, 4_000, m.debug_vect_encode(b"gamma", 2**64 - 1, INF, NAN, -INF).pack(m))
    m1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    m1.WIRE_PROTOCOL_VERSION = "1.0"
    w.raw(link, 5_000, m1.vfr_hud_encode(INF, NAN, -32768, 65535, -INF, 1e30).pack(m1, force_mavlink1=True))
    w.floats(fl, 6_000, (INF, -INF, NAN, 1e308, 1e308))  # the two 1e308 sum to inf, but each is finite
    w.floats(fl, 7_000, (1.0, 2.0, 3.0, 4.0, 5.0))
    w.floats(fl, 2**63 - 1, (0.0, 0.0, 0.0, 0.0, 0.0))  # a stamp beyond MCAP's uint64 nanoseconds
    w.floats(fl, 2**70, (0.0, 0.0, 0.0, 0.0, 0.0))  # beyond int64: the writer clamps instead of raising
    w.close()


def test_non_finite_and_huge_values_become_null_or_stay_exact(tmp_path):
    cap = tmp_path / "fc.cap"
    _hostile_capture(cap)
    rec = McapRecorder(tmp_path / "run.mcap", [cap])
    rec.finish()
    assert rec.bad == 0 and rec.problems() == []
    topics = by_topic(strict_messages(tmp_path / "run.mcap"))
    att = topics["/gcs/fc_to_gcs/ATTITUDE"][0][1]
    assert att["time_boot_ms"] == 2**32 - 1
    assert (att["roll"], att["pitch"], att["yaw"]) == (None, None, None)
    assert att["rollspeed"] == pytest.approx(1e30, rel=1e-6) and att["pitchspeed"] == pytest.approx(-1e30, rel=1e-6)
    hac = topics["/gcs/fc_to_gcs/HIL_ACTUATOR_CONTROLS"][0][1]
    assert hac["controls"][:4] == [None, None, None, pytest.approx(1e30, rel=1e-6)] and hac["controls"][4] == 0.25
    assert hac["time_usec"] == hac["flags"] == 2**64 - 1
    ts = topics["/gcs/fc_to_gcs/TIMESYNC"][0][1]
    assert (ts["tc1"], ts["ts1"]) == (-(2**63), 2**63 - 1)
    dv = topics["/gcs/fc_to_gcs/DEBUG_VECT"][0][1]
    assert dv["name"] == "gamma" and (dv["x"], dv["y"], dv["z"]) == (None, None, None)
    hud = topics["/gcs/fc_to_gcs/VFR_HUD"][0][1]  # a MAVLink 1 frame: pymavlink's own decoder
    assert (hud["airspeed"], hud["groundspeed"], hud["alt"]) == (None, None, None) and hud["throttle"] == 65535
    internals = topics["/fc/internals"]
    assert internals[0][1] == {"a": None, "b": None, "c": None, "d": 1e308, "e": 1e308}
    assert internals[1][1] == {"a": 1.0, "b": 2.0, "c": 3.0, "d": 4.0, "e": 5.0}
    assert [t for t, _ in internals] == [6_000_000, 7_000_000, 2**64 - 1, 2**64 - 1]  # clamped, not lost
    # the schemas let a number be null
    from mcap.reader import make_reader

    with open(tmp_path / "run.mcap", "rb") as f:
        schemas = {s.name: json.loads(s.data) for s in make_reader(f).get_summary().schemas.values()
                   if s.encoding == "jsonschema"}
    assert schemas["mavlink.ATTITUDE"]["properties"]["roll"]["type"] == ["number", "null"]
    assert schemas["fc/internals"]["properties"]["a"]["type"] == ["number", "null"]


def test_a_message_written_from_its_template_is_the_text_the_json_encoder_writes():
    """tools/recorder.py writes an all-numeric, all-finite message from a template of its wire fields: the very
    text json writes from the decoded message (keys in wire order, arrays as lists, ints exact), for random
    finite values of every such type the dialect defines; and with non-finite fields, null where json writes null."""
    from quadsitl.common.fastmav import spec_of
    from quadsitl.tools.recorder import _JsonForm, _dumps, json_value

    rng = random.Random(3)
    checked = 0
    for mid, cls in sorted(mavlink.mavlink_map.items()):
        form = _JsonForm(spec_of(mid))
        if form.template is None:  # a char field: always the encoder's way
            assert any(t == "char" for t in cls.fieldtypes)
            continue
        for _ in range(3):
            flat = _random_fields(rng, cls.unpacker.format)
            payload = cls.unpacker.pack(*flat)
            decoded = form.spec.unpack(payload)._asdict()
            want = _dumps({k: (list(v) if isinstance(v, tuple) else v) for k, v in decoded.items()})
            assert form.text(payload) == want, cls.msgname
            checked += 1
    assert checked > 300
    # non-finite floats, in scalars and arrays: null where the encoder's way (json_value, then json) writes null
    m = _mav()
    for msg in (m.attitude_encode(1, NAN, 0.5, INF, 0.0, -0.0, 1e30),
                m.hil_actuator_controls_encode(2**64 - 1, [INF, -INF, NAN, 3e38, 3e38] + [0.25] * 11, 129, 2**64 - 1),
                m.odometry_encode(5, 1, 2, 1.0, 2.0, 3.0, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, 0.0, 0.0, 0.0,
                                  [NAN] + [0.0] * 20, [NAN] * 21, 0, 0, 0)):
        payload = msg.pack(m)[10:-2]
        form = _JsonForm(spec_of(msg.get_msgId()))
        decoded = form.spec.unpack(payload)._asdict()
        want = _dumps({k: json_value(v) for k, v in decoded.items()})
        assert form.text(payload) == want and "null" in want, msg.get_type()
    att = json.loads(_JsonForm(spec_of(mavlink.MAVLINK_MSG_ID_ATTITUDE)).text(
        m.attitude_encode(1, NAN, 0.5, INF, 0.0, -0.0, 1e30).pack(m)[10:-2]))
    assert att == {"time_boot_ms": 1, "roll": None, "pitch": 0.5, "yaw": None, "rollspeed": 0.0, "pitchspeed": -0.0,
                   "yawspeed": pytest.approx(1e30, rel=1e-6)}


def _random_fields(rng: random.Random, fmt: str) -> list:
    """Random finite values for a struct format's fields: floats in +/-1e6, ints over their whole range."""
    out = []
    count = ""
    for code in fmt.lstrip("<"):
        if code.isdigit():
            count += code
            continue
        for _ in range(int(count or 1)):
            if code in "fd":
                out.append(struct.unpack("<f", struct.pack("<f", rng.uniform(-1e6, 1e6)))[0] if code == "f"
                           else rng.uniform(-1e6, 1e6))
            else:
                size = struct.calcsize("<" + code)
                lo, hi = (0, 2 ** (8 * size) - 1) if code.isupper() else (-(2 ** (8 * size - 1)), 2 ** (8 * size - 1) - 1)
                out.append(rng.randint(lo, hi))
        count = ""
    return out


def test_metrics_and_figures_are_written_from_a_run_full_of_inf_and_nan(tmp_path):
    from quadsitl.tools.figures import make_figures
    from quadsitl.tools.metrics import Series, compute_metrics, read_metrics, write_metrics
    from quadsitl.fc.server import INTERNAL_FIELDS, LOOP_FIELDS
    from quadsitl.plant.server import TRUTH_FIELDS

    n = 400
    t = np.arange(n, dtype=np.int64) * 4000
    truth = np.zeros((n, len(TRUTH_FIELDS)))
    truth[:, TRUTH_FIELDS.index("q_w")] = 1.0
    truth[n // 2:, TRUTH_FIELDS.index("p_n")] = INF  # the run blew up half way
    truth[n // 3, TRUTH_FIELDS.index("gamma_x")] = NAN
    internals = np.zeros((n, len(INTERNAL_FIELDS)))
    internals[:, INTERNAL_FIELDS.index("phase")] = 4.0
    internals[:, INTERNAL_FIELDS.index("traj_t")] = np.arange(n) * 0.004 + 30.0
    internals[n // 4, INTERNAL_FIELDS.index("phase")] = NAN
    internals[:, INTERNAL_FIELDS.index("s_x")] = -INF
    loop = np.full((1, len(LOOP_FIELDS)), INF)
    m = compute_metrics(Series(t, TRUTH_FIELDS, truth), Series(t, INTERNAL_FIELDS, internals),
                        Series(t[:1], LOOP_FIELDS, loop), 1.0, 0.4)
    assert m["loop"]["ticks"] is None and m["diverged"]
    write_metrics(tmp_path / "metrics.json", m)

    def refuse(name: str):
        raise ValueError(name)

    back = json.loads((tmp_path / "metrics.json").read_text(), parse_constant=refuse)  # strict JSON
    assert back["tracking_max_m"]["horizontal"] is None and back["s_rms"]["x"] is None
    assert back["wall"]["loop"] and all(v is None for v in back["wall"]["loop"].values())
    assert back["disturbance"]["bound_L"] == 1.0
    again = read_metrics(tmp_path / "metrics.json")  # for readers doing arithmetic (a sweep's table): NaN
    assert math.isnan(again["tracking_max_m"]["horizontal"]) and again["disturbance"]["bound_L"] == 1.0
    files = make_figures(Series(t, TRUTH_FIELDS, truth), Series(t, INTERNAL_FIELDS, internals), tmp_path, "inf", 1.0)
    assert len(files) == 6 and all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in files)


def test_metrics_of_captures_cut_before_any_channel_was_declared(tmp_path):
    """A part killed before its first flush leaves only the magic: metrics still come out (empty)."""
    from quadsitl.tools.metrics import compute_metrics, load_floats, write_metrics

    for name in ("plant.cap", "fc.cap"):
        (tmp_path / name).write_bytes(MAGIC)
    m = compute_metrics(load_floats(tmp_path / "plant.cap", "plant/truth"), load_floats(tmp_path / "fc.cap", "fc/internals"),
                        load_floats(tmp_path / "fc.cap", "fc/loop"), 0.0, 0.4)
    write_metrics(tmp_path / "metrics.json", m)
    back = json.loads((tmp_path / "metrics.json").read_text())
    assert back["sim_seconds"] == 0.0 and back["final_error_m"] is None and back["phases_reached"] == []


# --------------------------------------------------------------------------- channels and formats


def test_more_than_65536_channels_declare_and_read_back(tmp_path):
    path = tmp_path / "bridge.cap"
    w = CaptureWriter(path)
    n = 70_000  # one per TCP client over a long run: past the old uint16 id
    ids = [w.channel(f"ground/tcp_127.0.0.1_{i}") for i in range(n)]
    assert ids == list(range(1, n + 1)) and w.channel("ground/tcp_127.0.0.1_5") == 6  # declared once
    for i in (0, 65_534, 65_535, 65_536, n - 1):
        w.raw(ids[i], i, f"client {i}".encode())
    w.close()
    r = CaptureReader(path)
    got = [(ch.id, ch.name, t, payload) for ch, t, payload in r.read()]
    assert r.error is None and r.tail_bytes == 0 and len(r.channels) == n
    assert got == [(i + 1, f"ground/tcp_127.0.0.1_{i}", i, f"client {i}".encode()) for i in (0, 65_534, 65_535, 65_536, n - 1)]


def test_old_qscap1_captures_still_read(tmp_path):
    path = tmp_path / "old.cap"
    head = struct.Struct("<IHq")
    decl = json.dumps({"id": 1, "name": "plant/truth", "kind": "floats", "fields": ["x", "y"]}).encode()
    body = struct.pack("<2d", 1.5, -INF)
    path.write_bytes(MAGIC_V1 + head.pack(len(decl), 0, 0) + decl + head.pack(len(body), 1, 42) + body)
    r = CaptureReader(path)
    recs = [(ch.name, t, r.floats(ch, p)) for ch, t, p in r.read()]
    assert recs == [("plant/truth", 42, (1.5, -INF))] and r.error is None
    rec = McapRecorder(tmp_path / "old.mcap", [path])
    rec.finish()
    assert [m for _, _, m in strict_messages(tmp_path / "old.mcap")] == [{"x": 1.5, "y": None}]


def _small_capture(path: Path) -> tuple[bytes, list[int]]:
    """A capture of declarations and records; returns its bytes and the end offset of every record."""
    w = CaptureWriter(path, flush_every=1)
    ends = [path.stat().st_size]
    a = w.channel("sim/plant_to_fc")
    ends.append(path.stat().st_size)
    for i in range(3):
        w.raw(a, i, b"\xfd" + bytes(range(i + 5)))
        ends.append(path.stat().st_size)
    f = w.channel("fc/internals", "floats", ("u", "v"))
    ends.append(path.stat().st_size)
    for i in range(3):
        w.floats(f, 10 + i, (i, INF))
        ends.append(path.stat().st_size)
    w.close()
    return path.read_bytes(), ends


def test_a_capture_cut_anywhere_reads_to_its_last_complete_record(tmp_path):
    data, ends = _small_capture(tmp_path / "full.cap")
    cut = tmp_path / "cut.cap"
    for size in range(len(data) + 1):
        cut.write_bytes(data[:size])
        r = CaptureReader(cut)
        n = sum(1 for _ in r.read())
        complete = sum(1 for e in ends[1:] if e <= size)  # records (declarations included) wholly present
        assert r.error is None and r.records == complete, size
        assert r.tail_bytes == (size - max([e for e in ends if e <= size], default=size) if size >= len(MAGIC) else 0)
        assert n == complete - (1 if complete >= 1 else 0) - (1 if complete >= 5 else 0)  # minus declarations
        r.close()


def test_a_half_written_declaration_is_skipped_and_reading_goes_on(tmp_path):
    data, ends = _small_capture(tmp_path / "full.cap")
    cut = tmp_path / "cut.cap"
    cut.write_bytes(data[: ends[4] + 10])  # mid-way through the floats channel's declaration
    r = CaptureReader(cut)
    assert [ch.name for ch, _, _ in r.read()] == ["sim/plant_to_fc"] * 3
    assert set(r.channels) == {1} and r.tail_bytes == 10 and r.error is None
    # the writer was only slow, not killed: the rest arrives and is read
    with open(cut, "ab") as f:
        f.write(data[ends[4] + 10:])
    assert [ch.name for ch, _, _ in r.read()] == ["fc/internals"] * 3 and r.error is None
    # a declaration that is no JSON (with a valid CRC) is skipped, the records after it still read
    w = CaptureWriter(tmp_path / "bad_decl.cap")
    w._write(0, 0, b'{"id": 1, "name": "x", "kin')
    a = w.channel("sim/plant_to_fc")
    w.raw(a, 1, b"x")
    w.close()
    r = CaptureReader(tmp_path / "bad_decl.cap")
    assert [(ch.name, t) for ch, t, _ in r.read()] == [("sim/plant_to_fc", 1)] and r.skipped_declarations == 1


@pytest.mark.parametrize("junk", [b"garbage after a valid prefix " * 40, bytes(4096), random.Random(9).randbytes(5000),
                                  b"\xff" * 24 + b"x" * 100], ids=["text", "zeros", "random", "huge-length"])
def test_garbage_after_a_valid_prefix_stops_reading_with_a_clear_message(tmp_path, junk):
    data, ends = _small_capture(tmp_path / "plant.cap")
    (tmp_path / "plant.cap").write_bytes(data + junk)
    r = CaptureReader(tmp_path / "plant.cap")
    assert len(list(r.read())) == 6
    assert r.error and "plant.cap" in r.error and f"at byte {len(data)}" in r.error
    assert list(r.read()) == []  # stays stopped: nothing after the damage is trusted
    res = quadsitl("mcap", str(tmp_path))
    assert res.returncode == 1 and "plant.cap" in res.stderr and f"at byte {len(data)}" in res.stderr, res.stderr
    assert "wrote" in res.stdout
    topics = by_topic(strict_messages(tmp_path / "flight.mcap"))
    assert len(topics["/fc/internals"]) == 3  # everything before the garbage


def test_a_file_that_is_no_capture_does_not_crash_quadsitl_mcap(tmp_path):
    (tmp_path / "fc.cap").write_bytes(b"this is not a capture at all")
    _small_capture(tmp_path / "plant.cap")
    res = quadsitl("mcap", str(tmp_path))
    assert res.returncode == 1 and "not a quadsitl capture" in res.stderr, res.stderr
    assert len(by_topic(strict_messages(tmp_path / "flight.mcap"))["/fc/internals"]) == 3


# --------------------------------------------------------------------------- kill -9


def _alive(pid: int) -> bool:
    """True while pid runs (a zombie has stopped)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def _children(pid: int) -> dict[str, int]:
    """The parts a `fly` or `up` process runs, by subcommand ('plant', 'fc', 'bridge')."""
    parts = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid and b"quadsitl.tools.cli" in argv:
            parts[argv[argv.index(b"quadsitl.tools.cli") + 1].decode()] = int(entry.name)
    return parts


def _wait(what: str, condition, timeout_s: float = 120.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    pytest.fail(f"timed out after {timeout_s:g} s waiting for {what}")


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


def _stop_group(proc: subprocess.Popen) -> None:
    """Test clean-up: whatever is left of the process group (started in its own session) goes."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(30)


def _start_fly(out: Path) -> subprocess.Popen:
    # the full paper-case1 (about 80 s of flight): it cannot land before the kill, which comes after a few seconds
    return subprocess.Popen([sys.executable, "-m", "quadsitl.tools.cli", "fly", "paper-case1", "--out", str(out), "--no-figures"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=ENV,
                            start_new_session=True)


def _flying(proc: subprocess.Popen, out: Path, roles: tuple[str, ...], caps: dict[str, int]) -> dict[str, int]:
    """Wait until every part runs and every capture holds that many bytes; the parts' pids."""
    parts = _wait(f"{roles} to start", lambda: (lambda c: c if set(roles) <= set(c) else None)(_children(proc.pid)))
    _wait(f"captures {caps} to fill", lambda: all(_size(out / c) > n for c, n in caps.items()) or proc.poll() is not None)
    assert proc.poll() is None, f"it ended before the kill:\n{proc.stdout.read()}"
    return parts


def _assert_log_kept(log: Path, part: str) -> None:
    """The part's log (its stderr) holds its lines up to the kill: complete INFO lines, nothing buffered away."""
    text = log.read_text()
    assert f" {part} INFO " in text and text.endswith("\n"), text


def _assert_mcap_matches_captures(mcap: Path, out: Path) -> dict[str, list]:
    """A strict MCAP holding every complete record of the truth and internals channels, to the last one."""
    topics = by_topic(strict_messages(mcap))
    for cap, channel in (("plant.cap", "plant/truth"), ("fc.cap", "fc/internals")):
        times = capture_records(out / cap, channel)
        got = topics.get(f"/{channel}", [])
        assert len(times) > 20 and len(got) == len(times), (channel, len(got), len(times))
        assert got[-1][0] == times[-1] * 1000  # up to the last flushed record
    return topics


@pytest.mark.parametrize("victim", ["plant", "fc"])
def test_kill_9_of_a_part_of_fly_leaves_a_readable_mcap(tmp_path, victim):
    out = tmp_path / "run"
    proc = _start_fly(out)
    try:
        parts = _flying(proc, out, ("plant", "fc"), {"plant.cap": 300_000, "fc.cap": 100_000})
        os.kill(parts[victim], signal.SIGKILL)
        text = proc.communicate(timeout=180)[0]
    finally:
        _stop_group(proc)
    assert proc.returncode == 1 and "a part failed" in text, text
    _assert_log_kept(out / f"{victim}.log", victim)
    _assert_mcap_matches_captures(out / "flight.mcap", out)  # fly's own, finished after the kill
    res = quadsitl("mcap", str(out), "--out", str(out / "rebuilt.mcap"))
    assert res.returncode == 0, res.stdout + res.stderr
    _assert_mcap_matches_captures(out / "rebuilt.mcap", out)
    json.loads((out / "metrics.json").read_text())  # metrics of the partial flight, strict JSON


def test_kill_9_of_fly_stops_its_parts_which_close_their_captures(tmp_path):
    out = tmp_path / "run"
    proc = _start_fly(out)
    try:
        parts = _flying(proc, out, ("plant", "fc"), {"plant.cap": 300_000, "fc.cap": 100_000})
        os.kill(proc.pid, signal.SIGKILL)  # fly only: its parts die with it (PR_SET_PDEATHSIG -> SIGTERM)
        proc.wait(30)
        _wait("the parts to stop after fly died", lambda: not any(_alive(p) for p in parts.values()), 60)
    finally:
        _stop_group(proc)
    for part in ("plant", "fc"):
        assert "SIGTERM" in (out / f"{part}.log").read_text()  # their last lines, logged on the way out
    res = quadsitl("mcap", str(out))
    assert res.returncode == 0 and "cut short" not in res.stderr, res.stdout + res.stderr  # closed, not torn
    _assert_mcap_matches_captures(out / "flight.mcap", out)


def _start_up(out: Path, gcs_port: int | None = None) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "quadsitl.tools.cli", "up", "--out", str(out), "--udp", f"127.0.0.1:{gcs_port or free_port()}",
         "--tcp", "127.0.0.1:0", "--vehicle-port", str(free_port())],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=ENV, start_new_session=True)


class _Gcs:
    """A UDP ground station on the bridge's endpoint: answers the bridge from where it hears it."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.bridge = None

    def hear_bridge(self) -> bool:
        try:
            _, self.bridge = self.sock.recvfrom(65536)
        except socket.timeout:
            return False
        return True

    def send_non_finite(self) -> None:
        m = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.sock.sendto(m.debug_vect_encode(b"hostile", 1, INF, -INF, NAN).pack(m), self.bridge)

    def close(self) -> None:
        self.sock.close()


def test_kill_9_of_the_fc_of_up_stops_the_others_and_leaves_a_readable_run_mcap(tmp_path):
    """With a ground station sending inf and NaN: what the bridge recorded is in run.mcap, as null."""
    out = tmp_path / "up"
    gcs = _Gcs()
    proc = _start_up(out, gcs.port)
    try:
        parts = _flying(proc, out, ("bridge", "plant", "fc"), {"plant.cap": 100_000, "fc.cap": 100_000, "bridge.cap": 2_000})
        _wait("telemetry from the bridge", gcs.hear_bridge, 60)
        for _ in range(5):
            gcs.send_non_finite()
        os.kill(parts["fc"], signal.SIGKILL)
        text = proc.communicate(timeout=120)[0]
        assert not any(_alive(p) for p in parts.values())  # up stopped the bridge and the plant
    finally:
        gcs.close()
        _stop_group(proc)
    assert proc.returncode == 1 and "wrote" in text and "run.mcap" in text, text
    _assert_log_kept(out / "fc.log", "fc")
    topics = _assert_mcap_matches_captures(out / "run.mcap", out)
    assert any(t.startswith("/ground/") for t in topics) and "/gcs/fc_to_gcs/HEARTBEAT" in topics
    hostile = [m for t, msgs in topics.items() if t.startswith("/ground/udp") and t.endswith("/DEBUG_VECT")
               for _, m in msgs]
    assert hostile and all((m["x"], m["y"], m["z"]) == (None, None, None) for m in hostile)
    res = quadsitl("mcap", str(out))
    assert res.returncode == 0, res.stdout + res.stderr
    _assert_mcap_matches_captures(out / "flight.mcap", out)


def test_up_flies_on_when_run_mcap_cannot_be_written_and_ctrl_c_keeps_the_captures(tmp_path):
    """run.mcap is written as the session goes; where it cannot be (a folder in its place), up says so and
    flies on, and Ctrl-C stops it cleanly with the captures kept and the reason said."""
    out = tmp_path / "up"
    (out / "run.mcap").mkdir(parents=True)
    proc = _start_up(out)
    try:
        _flying(proc, out, ("bridge", "plant", "fc"), {"plant.cap": 100_000, "fc.cap": 100_000, "bridge.cap": 2_000})
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C in a terminal: up and its parts hear it
        text = proc.communicate(timeout=120)[0]
    finally:
        _stop_group(proc)
    assert proc.returncode == 0, text
    assert "run.mcap cannot be written as it flies" in text and "could not write run.mcap" in text, text
    assert "Traceback" not in text, text
    for part in ("plant", "fc", "bridge"):
        assert sum(1 for _ in CaptureReader(out / f"{part}.cap").read()) > 10, part  # records, read back
        _assert_log_kept(out / f"{part}.log", part)


def test_kill_9_of_up_stops_its_parts_and_quadsitl_mcap_rebuilds_the_log(tmp_path):
    out = tmp_path / "up"
    proc = _start_up(out)
    try:
        parts = _flying(proc, out, ("bridge", "plant", "fc"), {"plant.cap": 100_000, "fc.cap": 100_000, "bridge.cap": 2_000})
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
        _wait("the parts to stop after up died", lambda: not any(_alive(p) for p in parts.values()), 60)
    finally:
        _stop_group(proc)
    res = quadsitl("mcap", str(out))
    assert res.returncode == 0 and "cut short" not in res.stderr, res.stdout + res.stderr
    topics = _assert_mcap_matches_captures(out / "flight.mcap", out)
    assert any(t.startswith("/ground/") for t in topics)


_WRITER = """
import math, sys
from quadsitl.common.capture import CaptureWriter
from quadsitl.common.mav import mavlink
m = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
w = CaptureWriter(sys.argv[1], flush_every=64)
link = w.channel("gcs/fc_to_gcs")
fl = w.channel("fc/internals", "floats", ("x", "y"))
i = 0
while True:
    i += 1
    w.raw(link, i, m.attitude_encode(i, math.inf, -math.inf, math.nan, 1e30, 0.0, 0.0).pack(m))
    w.floats(fl, i, (float(i), math.inf if i % 2 else math.nan))
"""


def test_kill_9_of_a_writer_of_inf_leaves_a_capture_quadsitl_mcap_turns_into_an_mcap(tmp_path):
    """A real kill -9 mid-write, of records full of non-finite values: the MCAP holds all flushed ones."""
    cap = tmp_path / "fc.cap"
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(cap)], cwd=ROOT, env=ENV)
    try:
        _wait("the writer to write", lambda: _size(cap) > 500_000 or proc.poll() is not None, 60)
    finally:
        proc.kill()
        proc.wait(30)
    assert proc.returncode == -signal.SIGKILL
    times = capture_records(cap, "fc/internals")
    res = quadsitl("mcap", str(tmp_path))
    assert res.returncode == 0, res.stdout + res.stderr
    topics = by_topic(strict_messages(tmp_path / "flight.mcap"))
    internals = topics["/fc/internals"]
    assert len(internals) == len(times) > 1000 and internals[-1][0] == times[-1] * 1000
    assert all(m["y"] is None and m["x"] == t / 1000 for t, m in internals)
    assert all(m["roll"] is None and m["yaw"] is None for _, m in topics["/gcs/fc_to_gcs/ATTITUDE"])
    assert len(topics["/gcs/fc_to_gcs/ATTITUDE"]) >= len(times) - 1


def test_a_tlog_on_a_full_disk_stops_itself_and_says_why():
    """/dev/full fails every write with ENOSPC: the bridge routing that records into the tlog must go on."""
    from quadsitl.common.tlog import FLUSH_S, TlogWriter

    t = [1.7e9]

    def clock():
        t[0] += FLUSH_S  # every write is due a flush
        return t[0]

    w = TlogWriter("/dev/full", clock=clock)
    for _ in range(3):
        w.write(b"\xfd\x09" + bytes(19))  # returns: never raises
    assert w.error is not None and "No space" in w.error and w.frames == 0
    w.close()


def test_a_capture_on_a_full_disk_stops_itself_and_the_part_goes_on(tmp_path):
    from quadsitl.common.capture import CaptureWriter

    w = CaptureWriter(tmp_path / "x.cap", flush_every=1)
    cid = w.channel("sim/plant_to_fc")
    w._f.close()
    w._f = open("/dev/full", "wb", buffering=1 << 16)  # every flush now fails with ENOSPC
    for _ in range(3):
        w.raw(cid, 1000, b"\xfd" * 30)  # returns: never raises
    assert w.error is not None and "No space" in w.error
    w.close()
