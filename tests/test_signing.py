"""MAVLink 2 signing on the ground links (common/signing.py, enforced by gcs_bridge).

Pure checks of the signature code against pymavlink's own signing, then the real `quadsitl bridge`
between a small stand-in vehicle socket and pymavlink ground stations that sign with
`setup_signing` (UDP and TCP), then `quadsitl up` with its real fc, and MAVProxy's `signing` module.
Waits are bounded and ordered: a ground station's datagrams reach the bridge in the order sent, so a
signed marker that arrives at the vehicle proves that everything sent before it was handled.
"""

import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter


from quadsitl.common.mav import codec, mavlink  # sets MAVLINK20 before pymavlink.mavutil is imported
from quadsitl.common.signing import (BAD_SIGNATURE, OK, REPLAYED, UNSIGNED, Signing, key_from_passphrase,
                            read_key_file, unix_to_timestamp)
from pymavlink import mavutil
from tests.procs import ROOT, MavProxy, Part, free_port

PASS = "quadsitl-test-passphrase"
KEY = key_from_passphrase(PASS)
OTHER = key_from_passphrase("not-the-passphrase")
MARK = 31010  # a command the stand-in vehicle acknowledges; its param1 says which kind was sent
UNSIGNED_KIND, WRONG_KIND, GENUINE_KIND, MARK_KIND, LATE_KIND = 1.0, 2.0, 4.0, 9.0, 5.0


def signer(key: bytes, link_id: int, system: int = 255, component: int = 190, timestamp: int | None = None):
    """A pymavlink encoder that signs what it packs."""
    mav = codec(system, component)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = unix_to_timestamp(time.time()) if timestamp is None else timestamp
    return mav


def command(mav, cmd: int, kind: float, index: float = 0.0) -> bytes:
    return mav.command_long_encode(1, 1, cmd, 0, kind, index, 0, 0, 0, 0, 0).pack(mav)


# ---------------------------------------------------------------------------------------- pure


def test_the_key_is_the_passphrase_sha256_as_mavproxy_derives_it(tmp_path):
    from MAVProxy.modules.mavproxy_signing import SigningModule

    f = tmp_path / "key"
    f.write_text(PASS + "\n")
    assert read_key_file(f) == KEY == SigningModule.passphrase_to_key(None, PASS)


def test_a_key_holders_wild_timestamps_never_make_our_signature_unpackable():
    from quadsitl.common.signing import MAX_TIMESTAMP, frame_timestamp

    hb = codec(1, 1).heartbeat_encode(2, 12, 0, 0, 3).pack(codec(1, 1))
    s = Signing(KEY)
    s.set_key(KEY, initial_timestamp=2**60)  # SETUP_SIGNING's field is 64 bits; the frame's is 48
    assert frame_timestamp(s.sign(hb, 1)) <= MAX_TIMESTAMP
    s = Signing(KEY)
    assert s.check(command(signer(KEY, 0, timestamp=MAX_TIMESTAMP), 400, 1.0)) == OK
    wall = unix_to_timestamp(time.time())
    stamps = [frame_timestamp(s.sign(hb, 1)) for _ in range(3)]
    assert stamps == sorted(set(stamps)) and all(t <= wall + 2 * 86_400 * 100_000 for t in stamps)


def test_two_stations_alike_on_two_links_are_two_streams():
    s = Signing(KEY)
    frame = command(signer(KEY, link_id=0), 400, 1.0)  # both are 255/190 on link id 0, as QGroundControl
    assert s.check(frame, "udp:127.0.0.1:14550") == OK
    assert s.check(frame, "tcp:127.0.0.1:40000") == OK  # another link: not a replay of the first
    assert s.check(frame, "udp:127.0.0.1:14550") == REPLAYED


def test_signatures_agree_with_pymavlink_both_ways():
    s = Signing(KEY)
    gcs = signer(KEY, link_id=3)
    frame = command(gcs, 400, 1.0)
    assert s.check(frame) == OK
    assert s.check(frame) == REPLAYED  # the same frame again
    assert Signing(OTHER).check(command(gcs, 400, 1.0)) == BAD_SIGNATURE
    assert s.check(command(codec(255, 190), 400, 1.0)) == UNSIGNED
    # what we sign, pymavlink verifies (its own check, with the key) and decodes
    hb = codec(1, 1).heartbeat_encode(2, 12, 0, 0, 3).pack(codec(1, 1))
    rx = codec(255, 190)
    rx.signing.secret_key = KEY
    got = rx.parse_buffer(s.sign(hb, 7))
    assert len(got) == 1 and got[0].get_type() == "HEARTBEAT" and got[0]._signed and got[0]._link_id == 7
    rx.signing.secret_key = OTHER
    assert [m.get_type() for m in rx.parse_buffer(s.sign(hb, 7))] == ["BAD_DATA"]


def test_a_forged_high_timestamp_does_not_block_genuine_frames():
    now = unix_to_timestamp(time.time())
    forged = command(signer(OTHER, link_id=3, timestamp=now + 10**10), 400, 1.0)
    genuine = [command(signer(KEY, link_id=3, timestamp=now + i), 400, 1.0) for i in (1, 2)]
    s = Signing(KEY)
    assert s.check(forged) == BAD_SIGNATURE
    assert [s.check(g) for g in genuine] == [OK, OK]
    # pymavlink's own check records the forged timestamp first and then refuses the genuine frame
    rx = codec(1, 1)
    rx.signing.secret_key = KEY
    assert [m.get_type() for m in rx.parse_buffer(forged) + rx.parse_buffer(genuine[0])] == ["BAD_DATA", "BAD_DATA"]


def test_timestamps_go_forward_per_stream_and_new_streams_within_a_minute():
    now = unix_to_timestamp(time.time())
    s = Signing(KEY)
    a = signer(KEY, link_id=1, timestamp=now)
    first, second = command(a, 400, 1.0), command(a, 400, 1.0)
    assert s.check(second) == OK
    assert s.check(first) == REPLAYED  # older than the stream's last
    assert s.check(command(signer(KEY, link_id=2, timestamp=now - 61 * 100_000), 400, 1.0)) == REPLAYED
    assert s.check(command(signer(KEY, link_id=4, timestamp=now - 30 * 100_000), 400, 1.0)) == OK
    assert s.check(command(signer(KEY, link_id=1, system=254, timestamp=now - 1), 400, 1.0)) == OK  # its own stream


# ---------------------------------------------------------------------------------------- bridge


class StandInVehicle(threading.Thread):
    """The fc's side of the bridge: heartbeats as system 1, acknowledges every COMMAND_LONG, and
    records every message that reaches it."""

    def __init__(self, bridge_port: int) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.addr = ("127.0.0.1", bridge_port)
        self.tx, self.rx = codec(1, 1), codec(1, 1)
        self.commands: list[tuple[int, float, float, int, bool]] = []  # command, p1, p2, source system, signed
        self.ids: Counter = Counter()
        self.custom_mode = 0
        self.done = threading.Event()

    def heartbeat(self) -> None:
        self.sock.sendto(self.tx.heartbeat_encode(2, 12, 1, self.custom_mode, 3).pack(self.tx), self.addr)

    def run(self) -> None:
        next_hb = 0.0
        while not self.done.is_set():
            if time.monotonic() >= next_hb:
                self.heartbeat()
                next_hb = time.monotonic() + 0.3
            if not select.select([self.sock], [], [], 0.05)[0]:
                continue
            data = self.sock.recv(65536)
            for m in self.rx.parse_buffer(data) or []:
                self.ids[m.get_msgId()] += 1
                if m.get_type() == "COMMAND_LONG":
                    self.commands.append((m.command, m.param1, m.param2, m.get_srcSystem(),
                                          bool(m._header.incompat_flags & 1)))
                    ack = self.tx.command_ack_encode(m.command, 0, 0, 0, m.get_srcSystem(), m.get_srcComponent())
                    self.sock.sendto(ack.pack(self.tx), self.addr)

    def kinds(self, cmd: int = MARK) -> Counter:
        return Counter(c[1] for c in self.commands if c[0] == cmd)

    def wait_for(self, what: str, predicate, gcs=None, timeout_s: float = 20.0) -> None:
        end = time.monotonic() + timeout_s
        while not predicate():
            assert time.monotonic() < end, f"the vehicle never saw {what}; it saw {self.commands[-5:]}"
            if gcs is not None:
                gcs.drain(0.01)
            else:
                time.sleep(0.01)

    def close(self) -> None:
        self.done.set()
        self.join(5)
        self.sock.close()


class SignedGround:
    """A pymavlink ground station (mavutil connection) that signs with `setup_signing`."""

    def __init__(self, device: str, key: bytes, link_id: int, system: int = 255) -> None:
        self.conn = mavutil.mavlink_connection(device, source_system=system, source_component=190,
                                               dialect="common")
        self.conn.setup_signing(key, sign_outgoing=True, link_id=link_id)
        self.port = self.conn.port.getsockname()[1]
        self.got: list = []

    def drain(self, seconds: float = 0.0) -> list:
        """Messages that arrive (and verify) within `seconds`."""
        end = time.monotonic() + seconds
        out = []
        while True:
            m = self.conn.recv_match(blocking=True, timeout=max(0.0, min(0.05, end - time.monotonic())))
            if m is not None and m.get_type() != "BAD_DATA":
                out.append(m)
            if m is None and time.monotonic() >= end:
                break
        self.got.extend(out)
        return out

    def wait(self, what: str, predicate, timeout_s: float = 20.0):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for m in self.drain(0.05):
                if predicate(m):
                    return m
        raise AssertionError(f"no {what} arrived in {timeout_s} s")

    def send(self, frame: bytes) -> None:
        self.conn.write(frame)

    def signed(self, cmd: int, kind: float, index: float = 0.0) -> bytes:
        return command(self.conn.mav, cmd, kind, index)

    def close(self) -> None:
        self.conn.close()


def start_bridge(tmp_path, *udp_ports: int):
    keyfile = tmp_path / "key.txt"
    keyfile.write_text(PASS + "\n")
    bridge = Part("bridge", "--vehicle", "udpin:127.0.0.1:0", *sum((["--udp", f"127.0.0.1:{p}"] for p in udp_ports), []),
                  "--tcp", "127.0.0.1:0", "--signing-key", str(keyfile), "--capture", str(tmp_path / "bridge.cap"),
                  "--tlog", str(tmp_path / "ground.tlog"))
    assert "signing on" in bridge.first_line, bridge.first_line + bridge.stderr
    vehicle_port = int(re.search(r"vehicle udpin:127\.0\.0\.1:(\d+)", bridge.first_line).group(1))
    tcp_port = int(re.search(r"tcp 127\.0\.0\.1:(\d+)", bridge.first_line).group(1))
    return bridge, vehicle_port, tcp_port


def link_counts(log: str, name: str) -> dict[str, int]:
    """The bridge's close line for one link ('link NAME: rx 1, tx 2, ..., replayed 0, ...') as a dict."""
    line = next(ln for ln in log.splitlines() if f"link {name}: rx" in ln)
    items = line.split(f"link {name}: ", 1)[1].split(", ")
    return {k.replace(" ", "_"): int(v) for k, v in (item.rsplit(" ", 1) for item in items)}


def test_bridge_refuses_every_unsigned_wrongly_signed_and_replayed_command(tmp_path):
    gcs = SignedGround("udpin:127.0.0.1:0", KEY, link_id=1)
    bridge, vehicle_port, tcp_port = start_bridge(tmp_path, gcs.port)
    vehicle = StandInVehicle(vehicle_port)
    vehicle.start()
    tcp = None
    rounds, per_round = 10, 20
    total = rounds * per_round
    try:
        hb = gcs.wait("vehicle heartbeat", lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1)
        assert hb._signed and hb._link_id == 1  # signed by the bridge, verified by pymavlink with the key
        plain, wrong = codec(255, 190), signer(OTHER, link_id=1)
        n = 0
        for r in range(rounds):
            genuine = [gcs.signed(MARK, GENUINE_KIND, n + i) for i in range(per_round)]
            for f in genuine:
                gcs.send(f)
            for i in range(per_round):
                gcs.send(command(plain, MARK, UNSIGNED_KIND, n + i))
                gcs.send(command(wrong, MARK, WRONG_KIND, n + i))
            for f in genuine:
                gcs.send(f)  # replayed, byte for byte
            n += per_round
            gcs.send(gcs.signed(MARK, MARK_KIND, r))
            vehicle.wait_for(f"marker {r}", lambda: vehicle.kinds()[MARK_KIND] == r + 1, gcs)
        # a forged frame (another key) with a far-future timestamp on the station's own stream...
        gcs.send(command(signer(OTHER, link_id=1, timestamp=gcs.conn.mav.signing.timestamp + 10**10), MARK, WRONG_KIND))
        # ...and a correctly signed one from a new stream two minutes old
        gcs.send(command(signer(KEY, link_id=9, timestamp=unix_to_timestamp(time.time()) - 120 * 100_000), MARK,
                         UNSIGNED_KIND))
        gcs.send(gcs.signed(MARK, LATE_KIND))  # still accepted: the forged timestamp changed nothing
        vehicle.wait_for("the genuine command after the forged one", lambda: vehicle.kinds()[LATE_KIND] == 1, gcs)
        expected_acks = total + rounds + 1  # every command the vehicle saw is acknowledged, signed by the bridge
        end = time.monotonic() + 20
        while sum(m.get_type() == "COMMAND_ACK" for m in gcs.got) < expected_acks and time.monotonic() < end:
            gcs.drain(0.05)
        acks = [m for m in gcs.got if m.get_type() == "COMMAND_ACK"]

        # TCP: a signed client is served, an unsigned one is not
        tcp = SignedGround(f"tcp:127.0.0.1:{tcp_port}", KEY, link_id=2, system=254)
        tcp_hb = tcp.wait("vehicle heartbeat over tcp", lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1)
        assert tcp_hb._signed and tcp_hb._link_id != 1  # each ground link its own link id
        tcp.send(command(codec(254, 190), MARK, UNSIGNED_KIND, 1000))
        tcp.send(tcp.signed(MARK, MARK_KIND, 1000))
        tcp.wait("the COMMAND_ACK over tcp", lambda m: m.get_type() == "COMMAND_ACK" and m.target_system == 254)
        vehicle.wait_for("the tcp marker", lambda: any(c[2] == 1000 and c[1] == MARK_KIND for c in vehicle.commands))
    finally:
        vehicle.close()
        gcs.close()
        if tcp is not None:
            tcp.close()
        assert bridge.stop() == 0
    seen = vehicle.kinds()
    genuine_seen = [c[2] for c in vehicle.commands if c[1] == GENUINE_KIND]
    udp = link_counts(bridge.stderr, f"udp:127.0.0.1:{gcs.port}")
    tcp_counts = next(link_counts(bridge.stderr, name) for name in re.findall(r"link (tcp:[\d.]+:\d+): rx", bridge.stderr))
    print(f"\nsigning, udp link: sent {total} unsigned, {total} wrongly signed, {total} replayed, {total} signed; "
          f"the vehicle saw unsigned {seen[UNSIGNED_KIND]}, wrongly signed {seen[WRONG_KIND]}, "
          f"signed {len(genuine_seen)} ({len(set(genuine_seen))} distinct); the station got {len(acks)} signed acks; "
          f"bridge counted unsigned {udp['unsigned']}, bad signature {udp['bad_signature']}, replayed {udp['replayed']}")
    assert seen[UNSIGNED_KIND] == 0 and seen[WRONG_KIND] == 0  # 100 % refused
    assert sorted(genuine_seen) == list(range(total))  # every signed one once: every replay refused
    assert all(c[4] for c in vehicle.commands)  # forwarded as signed, byte for byte
    assert udp["unsigned"] == total and udp["bad_signature"] == total + 1 and udp["replayed"] == total + 1
    assert tcp_counts["unsigned"] == 1
    assert len(acks) == expected_acks  # every accepted command answered, signed (the station verified each)
    assert mavlink.MAVLINK_MSG_ID_SETUP_SIGNING not in vehicle.ids


def test_setup_signing_rotates_the_key_only_when_signed_with_the_current_one(tmp_path):
    gcs = SignedGround("udpin:127.0.0.1:0", KEY, link_id=1)
    bridge, vehicle_port, _ = start_bridge(tmp_path, gcs.port)
    vehicle = StandInVehicle(vehicle_port)
    vehicle.start()
    new_key, attacker_key = key_from_passphrase("rotated-passphrase"), key_from_passphrase("attacker")
    try:
        gcs.wait("vehicle heartbeat", lambda m: m.get_type() == "HEARTBEAT")
        # an unsigned SETUP_SIGNING, and one signed with the attacker's own key: both refused
        plain = codec(255, 190)
        gcs.send(plain.setup_signing_encode(1, 1, list(attacker_key), 0).pack(plain))
        att = signer(attacker_key, link_id=1)
        gcs.send(att.setup_signing_encode(1, 1, list(attacker_key), 0).pack(att))
        gcs.send(command(att, MARK, WRONG_KIND))
        gcs.send(gcs.signed(MARK, MARK_KIND, 0))
        vehicle.wait_for("marker 0", lambda: vehicle.kinds()[MARK_KIND] == 1, gcs)
        # the rotation, signed with the current key, as MAVProxy's `signing setup` sends it
        stamp = gcs.conn.mav.signing.timestamp
        gcs.conn.mav.setup_signing_send(1, 1, list(new_key), stamp)
        gcs.conn.setup_signing(new_key, sign_outgoing=True, link_id=1, initial_timestamp=gcs.conn.mav.signing.timestamp)
        hb = gcs.wait("a heartbeat signed with the new key", lambda m: m.get_type() == "HEARTBEAT")
        assert hb._signed
        gcs.send(command(signer(KEY, link_id=1, timestamp=gcs.conn.mav.signing.timestamp + 5), MARK, WRONG_KIND))
        gcs.send(gcs.signed(MARK, MARK_KIND, 1))
        vehicle.wait_for("marker 1 (new key)", lambda: vehicle.kinds()[MARK_KIND] == 2, gcs)
    finally:
        vehicle.close()
        gcs.close()
        assert bridge.stop() == 0
    assert vehicle.kinds()[WRONG_KIND] == 0  # neither the attacker's key nor the old one after rotation
    assert mavlink.MAVLINK_MSG_ID_SETUP_SIGNING not in vehicle.ids  # never forwarded to the fc
    counts = link_counts(bridge.stderr, f"udp:127.0.0.1:{gcs.port}")
    assert counts["setup_signing"] == 3 and counts["unsigned"] == 1 and counts["bad_signature"] == 3
    assert bridge.stderr.count("signing key changed by a signed SETUP_SIGNING") == 1
    capture = (tmp_path / "bridge.cap").read_bytes()
    tlog = (tmp_path / "ground.tlog").read_bytes()
    for k in (new_key, attacker_key):  # no key in the capture, the tlog or the log
        assert k not in capture and k not in tlog and k.hex() not in bridge.stderr
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "ground.tlog"), dialect="common")
    kinds = set()
    while (m := log.recv_match()) is not None:
        kinds.add(m.get_type())
    assert "SETUP_SIGNING" not in kinds and "HEARTBEAT" in kinds  # the session, without the keys' messages


def test_up_with_a_signing_key_obeys_only_signed_ground_messages(tmp_path):
    keyfile = tmp_path / "key.txt"
    keyfile.write_text(PASS + "\n")
    gcs = SignedGround("udpin:127.0.0.1:0", KEY, link_id=1)
    out = tmp_path / "up"
    proc = subprocess.Popen([sys.executable, "-m", "quadsitl.tools.cli", "up", "--out", str(out), "--udp", f"127.0.0.1:{gcs.port}",
                             "--tcp", f"127.0.0.1:{free_port(socket.SOCK_STREAM)}", "--vehicle-port", str(free_port()),
                             "--signing-key", str(keyfile)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert "(signed)" in line, line + proc.stderr.read()
        hb = gcs.wait("the fc's heartbeat", lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1, 30.0)
        assert hb._signed
        def alt_kp(what: str):
            gcs.send(gcs.conn.mav.param_request_read_encode(1, 1, b"ALT_KP", -1).pack(gcs.conn.mav))
            return gcs.wait(what, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "ALT_KP")

        before = alt_kp("ALT_KP")
        plain = codec(255, 190)
        gcs.send(plain.param_set_encode(1, 1, b"ALT_KP", 0.0, mavlink.MAV_PARAM_TYPE_REAL32).pack(plain))
        gcs.send(command(plain, 31999, 0.0))  # unknown: would be answered UNSUPPORTED if it got through
        gcs.send(gcs.signed(31998, 0.0))
        ack = gcs.wait("the signed command's ACK", lambda m: m.get_type() == "COMMAND_ACK" and m.command == 31998)
        assert ack._signed and ack.result == mavlink.MAV_RESULT_UNSUPPORTED
        after = alt_kp("ALT_KP again")
    finally:
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(30)
        gcs.close()
    assert rc == 0
    assert after.param_value == before.param_value != 0.0  # the unsigned PARAM_SET changed nothing
    assert not any(m.get_type() == "COMMAND_ACK" and m.command == 31999 for m in gcs.got)
    counts = link_counts((out / "bridge.log").read_text(), f"udp:127.0.0.1:{gcs.port}")
    assert counts["unsigned"] == 2


def test_mavproxy_signing_module_talks_to_a_signed_vehicle_and_rotates_the_key(tmp_path):
    from quadsitl.fc.params import PARAMS

    gcs_port = free_port()
    bridge_keyfile = tmp_path / "key.txt"
    bridge_keyfile.write_text(PASS + "\n")
    tcp_port = free_port(socket.SOCK_STREAM)
    out = tmp_path / "up"
    up = subprocess.Popen([sys.executable, "-m", "quadsitl.tools.cli", "up", "--out", str(out), "--udp", f"127.0.0.1:{gcs_port}",
                           "--tcp", f"127.0.0.1:{tcp_port}", "--vehicle-port", str(free_port()),
                           "--signing-key", str(bridge_keyfile)],
                          cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert "(signed)" in up.stdout.readline()
    mp = MavProxy(f"tcp:127.0.0.1:{tcp_port}", tmp_path, "param,signing,cmdlong,misc",
                  f"signing key {PASS}; set param_ftp 0")
    try:
        mp.expect("Setup signing key")
        mp.expect("Detected vehicle 1:1")
        assert f"Received {len(PARAMS)} parameters" in mp.expect("Received ")  # its requests were signed and obeyed
        mp.say("signing setup rotated-by-mavproxy")  # SETUP_SIGNING signed with the current key, then the new key
        mp.expect("Setup signing key")
        mp.say("param set MIS_TAKEOFF_ALT 7.5")  # signed with the new key, answered with the new key
        for _ in range(20):  # MAVProxy may answer a fetch from before its set is acknowledged: ask again
            mp.say("param fetch MIS_TAKEOFF_ALT")
            if "= 7.5" in mp.expect("MIS_TAKEOFF_ALT = "):
                break
        else:
            raise AssertionError("MIS_TAKEOFF_ALT never became 7.5:\n" + "\n".join(mp.seen[-20:]))
    finally:
        mp.close()
        up.send_signal(signal.SIGINT)
        up.wait(30)
    log = (out / "bridge.log").read_text()
    assert log.count("signing key changed by a signed SETUP_SIGNING") == 1
    assert key_from_passphrase("rotated-by-mavproxy").hex() not in log
    mavproxy_link = link_counts(log, re.search(r"link (tcp:[\d.]+:\d+): rx", log).group(1))
    assert mavproxy_link["setup_signing"] == 1 and mavproxy_link["bad_signature"] == 0 and mavproxy_link["replayed"] == 0
