"""`quadsitl fuzz` (tools/fuzz.py): its input, its refusal of anything but loopback, and brief runs against
every target in the self-contained mode (`--start`): the ground link of `quadsitl up` (UDP and TCP), the sim
link toward the fc and toward the plant. Each run must leave 0 exits and 0 tracebacks; with only invalid
input, the hovering vehicle must stay within 0.5 m of its point with no mode, armed or parameter change
(issue 9's done-criterion, here for a few thousand packets; `quadsitl bench fuzz` sends 10^6).
"""

import json
import math
import random
import struct
import subprocess
import sys

from quadsitl.common.mav import codec, mavlink
from tests.procs import ROOT
from quadsitl.tools import fuzz
from quadsitl.tools.fuzz import GROUND_KINDS, SIM_KINDS, AnswerCounter, Generator, split_frames

SHORT_FLIGHT = ["--set", "flight.trajectory.type=cubic", "--set", "flight.trajectory.duration_s=10",
                "--set", "flight.trajectory.to_ned_m=[10, 3, 0]", "--set", "flight.takeoff_duration_s=3",
                "--set", "flight.hold_before_s=1", "--set", "flight.hold_after_s=1", "--set", "flight.land_duration_s=3"]


def run_fuzz(tmp_path, *args: str, timeout_s: float = 150.0) -> dict:
    """`quadsitl fuzz ... --json` as a process; its report, with the printed text under "stdout"."""
    out = tmp_path / "report.json"
    run = subprocess.run([sys.executable, "-m", "quadsitl.tools.cli", "fuzz", *args, "--json", str(out)], cwd=ROOT,
                         capture_output=True, text=True, timeout=timeout_s)
    assert out.exists(), f"no report (exit {run.returncode}):\n{run.stdout}\n{run.stderr}"
    report = json.loads(out.read_text())
    report["stdout"] = run.stdout + run.stderr
    assert "error" not in report, report["stdout"]
    return report


def assert_no_crash(r: dict) -> None:
    assert r["exits"] == 0, f"a part exited:\n{r['stdout']}"
    assert r["tracebacks"] == 0, "tracebacks in the run's logs:\n" + "\n".join(r["traceback_texts"]) + "\n" + r["stdout"]


# ------------------------------------------------------------------------------ the input itself

def test_same_seed_same_packets_and_every_kind_is_drawn():
    for link, kinds in (("ground", GROUND_KINDS), ("to_fc", SIM_KINDS), ("to_plant", SIM_KINDS)):
        a, b = Generator(7, link), Generator(7, link)
        drawn = set()
        for _ in range(3000):
            ka, pa = a.next()
            kb, pb = b.next()
            assert (ka, pa) == (kb, pb)
            drawn.add(ka)
        assert drawn == set(kinds), link


def test_valid_kinds_are_well_formed_mavlink_and_broken_kinds_are_not():
    """pymavlink (the reference decoder) accepts every frame of the valid kinds, with the right CRC_EXTRA,
    as MAVLink 2 (or 1 for mavlink1, signed for signed), and none of the bad-CRC or truncated ones."""
    gen = Generator(3, "ground")
    seen = {"interesting": set(), "random_msg": set()}
    for _ in range(4000):
        kind, packets = gen.next()
        for p in packets:
            if kind in ("random_msg", "interesting", "mavlink1", "signed", "mission", "other_target"):
                mav = codec(255, 0)
                msgs = [m for m in mav.parse_buffer(p) or []]
                assert len(msgs) == 1 and msgs[0].get_type() != "BAD_DATA", (kind, p.hex())
                assert (p[0] == 0xFE) == (kind == "mavlink1")
                assert bool(p[0] == 0xFD and p[2] & 1) == (kind == "signed")
                assert msgs[0].get_srcSystem() not in (1, 245)  # never the vehicle's or the monitor's id
                if kind in seen:
                    seen[kind].add(msgs[0].get_type())
            elif kind in ("bad_crc", "truncated"):
                mav = codec(255, 0)
                good = [m for m in mav.parse_buffer(p) or [] if m.get_type() != "BAD_DATA"]
                assert not good, (kind, p.hex())
    assert {"COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "SET_POSITION_TARGET_LOCAL_NED", "SET_MODE",
            "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_COUNT"} <= seen["interesting"]
    assert len(seen["random_msg"]) > 100  # random common-dialect messages


def test_extreme_values_reach_the_fields():
    gen = Generator(5, "ground")
    values = []
    for _ in range(3000):
        kind, packets = gen.next()
        if kind != "interesting":
            continue
        for m in codec(255, 0).parse_buffer(packets[0]) or []:
            if m.get_type() == "COMMAND_LONG":
                values.extend([m.param1, m.param2, m.param7])
    assert any(math.isnan(v) for v in values) and math.inf in values and -math.inf in values
    assert any(abs(v - 1e30) < 1e24 for v in values) and any(abs(v + 1e30) < 1e24 for v in values)
    sim = Generator(5, "to_fc")
    sim.now_us = 5_000_000
    stamps = set()
    for _ in range(3000):
        kind, packets = sim.next()
        if kind == "interesting":
            for m in codec(255, 0).parse_buffer(packets[0]) or []:
                if hasattr(m, "time_usec"):
                    stamps.add(m.time_usec)
    assert 2**64 - 1 in stamps and 0 in stamps and 5_000_000 in stamps and any(t > 10**12 for t in stamps)


def test_only_invalid_input_is_never_actionable():
    """What --only-invalid sends, decoded: nothing addressed to the fc that a correct fc may act on."""
    commands = set(fuzz.registered_commands())
    params = {name: (kind, lo, hi) for name, kind, lo, hi in fuzz._param_names()}
    gen = Generator(11, "ground", only_invalid=True)
    checked = 0
    for _ in range(5000):
        _, packets = gen.next()
        for p in packets:
            for m in codec(255, 0).parse_buffer(p) or []:
                kind = m.get_type()
                if kind == "BAD_DATA" or kind.startswith("UNKNOWN"):
                    continue
                ours = getattr(m, "target_system", 0) in (0, 1) and getattr(m, "target_component", 0) in (0, 1)
                if not ours:
                    continue
                checked += 1
                if kind in ("COMMAND_LONG", "COMMAND_INT"):
                    ps = [m.param1, m.param2, m.param3, m.param4] + (
                        [m.param5, m.param6, m.param7] if kind == "COMMAND_LONG" else [m.z])
                    assert m.command not in commands or (
                        m.command not in fuzz.PARAMLESS_COMMANDS
                        and all(math.isinf(v) or abs(v) >= 1e29 for v in ps)), m
                elif kind == "PARAM_SET":
                    name = m.param_id
                    if name in params:
                        k, lo, hi = params[name]
                        v = m.param_value
                        if k == "int" and m.param_type == mavlink.MAV_PARAM_TYPE_INT32:
                            v = struct.unpack("<i", struct.pack("<f", v))[0]
                        assert not (lo <= v <= hi), m
                elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                    assert m.type_mask == 0 and not any(math.isfinite(v) and abs(v) < 1e29 for v in (m.x, m.y, m.z))
                elif kind == "SET_MODE":
                    from quadsitl.fc.commander import MODE_OF_CUSTOM

                    assert not m.base_mode & 1 or m.custom_mode not in MODE_OF_CUSTOM
                elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
                    assert not math.isfinite(m.z) or abs(m.z) >= 1e29
                else:
                    raise AssertionError(f"unexpected actionable message {m}")
    assert checked > 1000


def test_answers_of_any_shape_never_raise():
    rng = random.Random(1)
    counter = AnswerCounter()
    gen = Generator(2, "to_fc")
    for i in range(3000):
        data = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 300))) if i % 2 else b"".join(gen.next()[1])
        counter.feed(data, stream=bool(i % 3))
        split_frames(data[: rng.randint(0, len(data))])
    counter.report()


def test_refuses_any_host_but_loopback(capsys):
    from quadsitl.tools.cli import main

    for argv in (["ground", "--udp", "192.168.1.10:14550"], ["ground", "--tcp", "10.0.0.1:5760"],
                 ["sim-plant", "--plant", "8.8.8.8:4560"], ["sim-fc", "--listen", "0.0.0.0:4560"],
                 ["ground", "--monitor", "tcp:example.com:5760", "--udp", "127.0.0.1:1"]):
        assert main(["fuzz", *argv, "--count", "1"]) == 2, argv
        assert "loopback" in capsys.readouterr().err
    assert fuzz.loopback_address("127.0.0.5:14550", "x") == ("127.0.0.5", 14550)
    assert fuzz.loopback_address("[::1]:14550", "x") == ("::1", 14550)


# ------------------------------------------------------------------------------ against the targets

def test_ground_only_invalid_input_leaves_the_hover_alone(tmp_path):
    r = run_fuzz(tmp_path, "ground", "--start", "--only-invalid", "--count", "5000", "--seconds", "4", "--seed", "1")
    assert r["packets"] >= 2000 and len(r["links"]) == 2, r["stdout"]
    assert r["answers"]["COMMAND_ACK"], r["stdout"]  # the fc heard it (and refused)
    assert "ACCEPTED" not in r["answers"]["COMMAND_ACK"], r["stdout"]
    assert_no_crash(r)
    d = r["drift"]
    assert d["samples"] >= 10, r["stdout"]
    assert d["max_horizontal_m"] < 0.5 and d["max_vertical_m"] < 0.5, r["stdout"]
    assert d["truth_max_horizontal_m"] < 0.5 and d["truth_max_vertical_m"] < 0.5, r["stdout"]  # the plant's truth
    assert not d["mode_changed"] and not d["armed_changed"], r["stdout"]
    assert d["params_changed"] == {} and d["params_missing_after"] == [], r["stdout"]


def test_ground_fuzz_of_every_kind_over_udp_and_tcp(tmp_path):
    r = run_fuzz(tmp_path, "ground", "--start", "--count", "5000", "--seconds", "4", "--seed", "2")
    assert set(r["sent"]) == set(GROUND_KINDS) and len(r["links"]) == 2, r["stdout"]
    assert r["answers"]["COMMAND_ACK"] and r["answers"]["PARAM_VALUE"], r["stdout"]
    assert_no_crash(r)


def test_sim_link_toward_the_fc(tmp_path):
    r = run_fuzz(tmp_path, "sim-fc", "--start", "--count", "4000", "--seconds", "5", "--seed", "3", *SHORT_FLIGHT)
    assert r["packets"] >= 1000 and r["plant_side"]["answers"] >= 100, r["stdout"]
    assert r["counters"]["fc"]["frames"] >= 100, r["stdout"]
    assert_no_crash(r)


def test_sim_link_toward_the_plant(tmp_path):
    r = run_fuzz(tmp_path, "sim-plant", "--start", "--count", "4000", "--seconds", "5", "--seed", "4", *SHORT_FLIGHT)
    assert r["packets"] >= 1000 and r["fc_side"]["frames"] >= 100, r["stdout"]
    assert r["counters"]["plant"]["frames"] >= 100, r["stdout"]
    assert_no_crash(r)


def test_sim_link_toward_the_fc_only_invalid_input_and_the_flight_still_lands(tmp_path):
    """Junk, bad CRCs and non-finite, stale samples between the frames: refused, and the flight is the same."""
    r = run_fuzz(tmp_path, "sim-fc", "--start", "--only-invalid", "--count", "4000", "--seconds", "5", "--seed", "5",
                 *SHORT_FLIGHT)
    assert_no_crash(r)
    assert r["flight_finished"], r["stdout"]
    assert r["plant_side"]["max_tilt_deg"] < 10.0, r["stdout"]
    assert r["counters"]["fc"]["refused_readings"] > 0, r["stdout"]  # it saw them, and said no
