"""Peers are pinned: no stranger's datagram takes a link away from the part it serves.

Links first (common/transport.py, real loopback sockets, a fake clock for silences), then the real
processes: a stranger next to a lockstep plant and its fc, next to a bridge endpoint and its ground
station, and at the fc's own ground socket; and `quadsitl up` naming the part that stopped.
Checks rest on ordering (datagrams to one socket are read in the order they arrive, so an answer to
something sent after the stranger's datagrams proves those were handled) and on counters.
"""

import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time


from quadsitl.common.mav import FC_COMPONENT, FC_SYSTEM, codec, mavlink
from quadsitl.common.transport import Link
from tests.procs import ROOT, Part
from tests.test_signing import KEY, StandInVehicle, free_port, link_counts, signer
from quadsitl.tools.standin import StandInFc

QUICK = ["flight.trajectory.type=cubic", "flight.trajectory.duration_s=4", "flight.trajectory.to_ned_m=[0.5, 0, 0]",
         "flight.takeoff_duration_s=2", "flight.hold_before_s=0.5", "flight.hold_after_s=0.5",
         "flight.land_duration_s=2", "flight.arm_delay_s=0.2", "flight.altitude_m=2"]


def udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def addr(s: socket.socket) -> tuple[str, int]:
    return s.getsockname()


def recv_all(link: Link, timeout_s: float = 2.0) -> list[bytes]:
    """What a link hands over once something is readable (bounded wait)."""
    link.wait_readable(timeout_s)
    return link.recv()


def pending(s: socket.socket) -> list[bytes]:
    out = []
    s.setblocking(False)
    while True:
        try:
            out.append(s.recv(65536))
        except BlockingIOError:
            return out


def heartbeat(system: int = FC_SYSTEM, component: int = FC_COMPONENT) -> bytes:
    mav = codec(system, component)
    return mav.heartbeat_encode(2, 12, 0, 0, 0).pack(mav)


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


# ---------------------------------------------------------------------------------------- links


def test_udpin_pins_its_first_sender_and_counts_the_others():
    link = Link("udpin:127.0.0.1:0")
    first, stranger = udp_socket(), udp_socket()
    try:
        first.sendto(b"one", ("127.0.0.1", link.local_port))
        assert recv_all(link) == [b"one"] and link.peer == addr(first)
        stranger.sendto(b"two", ("127.0.0.1", link.local_port))
        first.sendto(b"three", ("127.0.0.1", link.local_port))
        assert recv_all(link) == [b"three"]  # the stranger's is dropped, the peer's still comes
        assert link.foreign_datagrams == 1 and link.peer == addr(first)
        stranger.sendto(b"four", ("127.0.0.1", link.local_port))
        first.sendto(b"five", ("127.0.0.1", link.local_port))
        assert recv_all(link) == [b"five"] and link.foreign_datagrams == 2  # recv_one skips it the same way
        link.send(b"answer")
        assert select.select([first], [], [], 2.0)[0] and pending(first) == [b"answer"] and pending(stranger) == []
    finally:
        link.close()
        first.close()
        stranger.close()


def test_udpin_pins_only_a_sender_that_passes_the_claim_or_the_configured_peer():
    fc, stranger = udp_socket(), udp_socket()
    link = Link("udpin:127.0.0.1:0", claim=lambda data: data.startswith(b"fc"))
    given = Link("udpin:127.0.0.1:0", peer=addr(fc))
    try:
        stranger.sendto(b"junk first", ("127.0.0.1", link.local_port))
        fc.sendto(b"fc hello", ("127.0.0.1", link.local_port))
        assert recv_all(link) == [b"fc hello"] and link.peer == addr(fc) and link.foreign_datagrams == 1
        assert given.peer == addr(fc) and not given.heard
        stranger.sendto(b"fc lookalike", ("127.0.0.1", given.local_port))
        fc.sendto(b"fc hello", ("127.0.0.1", given.local_port))
        assert recv_all(given) == [b"fc hello"] and given.heard and given.foreign_datagrams == 1
    finally:
        for x in (link, given, fc, stranger):
            x.close()


def test_udpout_hears_only_its_own_address():
    server, stranger = udp_socket(), udp_socket()
    link = Link(f"udpout:127.0.0.1:{addr(server)[1]}")
    try:
        link.send(b"hello")
        assert select.select([server], [], [], 2.0)[0]
        _, link_addr = server.recvfrom(100)
        stranger.sendto(b"obey me", link_addr)
        server.sendto(b"reply", link_addr)
        assert recv_all(link) == [b"reply"] and link.foreign_datagrams == 1
    finally:
        for x in (link, server, stranger):
            x.close()


def test_answer_sender_keeps_its_station_until_it_has_been_silent():
    clock = FakeClock()
    configured, station, stranger = udp_socket(), udp_socket(), udp_socket()
    link = Link(f"udpout:127.0.0.1:{addr(configured)[1]}", answer_sender=True, quiet_s=5.0, clock=clock)
    port = ("127.0.0.1", link.local_port)
    try:
        station.sendto(b"hi", port)  # a station answering from another port than the configured one
        assert recv_all(link) == [b"hi"] and link.peer == addr(station)
        clock.t += 4.9
        stranger.sendto(b"take over", port)
        station.sendto(b"still here", port)
        assert recv_all(link) == [b"still here"] and link.peer == addr(station) and link.foreign_datagrams == 1
        clock.t += 5.1  # the station has been silent longer than quiet_s: the next sender is answered
        stranger.sendto(b"new station", port)
        assert recv_all(link) == [b"new station"] and link.peer == addr(stranger)
        configured.sendto(b"the configured address", port)  # always heard, and wins its place back
        assert recv_all(link) == [b"the configured address"] and link.peer == addr(configured)
    finally:
        for x in (link, configured, station, stranger):
            x.close()


def test_tcpin_serves_one_client_and_takes_the_next_only_after_it_closes():
    link = Link("tcpin:127.0.0.1:0")
    first = socket.create_connection(("127.0.0.1", link.local_port), timeout=5)
    try:
        first.sendall(b"one")
        assert recv_all(link) in ([], [b"one"])  # accepted (its bytes may come with the next read)
        second = socket.create_connection(("127.0.0.1", link.local_port), timeout=5)
        deadline = time.monotonic() + 5
        while link.refused_connections == 0 and time.monotonic() < deadline:
            recv_all(link, 0.1)
        assert link.refused_connections == 1 and second.recv(10) == b""  # closed at once
        link.send(b"to the first")
        assert first.recv(100) == b"to the first"
        first.close()
        third = socket.create_connection(("127.0.0.1", link.local_port), timeout=5)
        third.sendall(b"three")
        got = []
        while b"three" not in b"".join(got) and time.monotonic() < deadline + 5:
            got += recv_all(link, 0.1)
        assert b"three" in b"".join(got) and link.connections == 2 and link.refused_connections == 1
        third.close()
        second.close()
    finally:
        link.close()


# ---------------------------------------------------------------------------------------- plant


def plant_summary(stderr: str) -> dict[str, int]:
    line = next(ln for ln in stderr.splitlines() if "plant stopped at t=" in ln)
    return {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", line)}


def test_a_stranger_next_to_a_lockstep_plant_gets_no_frame_and_moves_nothing():
    part = Part("plant", "--link", "udpin:127.0.0.1:0", "--seed", "1")
    fc = StandInFc(part.port())
    stranger = udp_socket()
    rogue = codec(FC_SYSTEM, FC_COMPONENT)  # it even claims to be the fc
    per_frame, frames = 25, 40
    try:
        fc.hello()
        first = fc.next_frame()
        assert first is not None
        start_alt = first.alt
        m = first
        for k in range(frames):
            for i in range(per_frame):  # full throttle, armed, stamped for this very frame; and NaN
                u = [1.0] * 4 if i % 2 else [float("nan")] * 4
                stranger.sendto(rogue.hil_actuator_controls_encode(m.time_usec, u + [0.0] * 12,
                                                                   mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 1).pack(rogue),
                                ("127.0.0.1", part.port()))
            stranger.sendto(heartbeat(), ("127.0.0.1", part.port()))
            fc.answer(m.time_usec, [0.0] * 4, armed=False)  # sent after the stranger's: read after them
            m = fc.next_frame()
            assert m is not None, f"frame {k + 1} never came to the fc"
        assert fc.frames == frames + 1
        assert abs(m.alt - start_alt) < 1 and abs(m.vz) < 1  # mm, cm/s: nothing the stranger sent was applied
        assert pending(stranger) == []  # no frame went to the stranger
    finally:
        fc.close()
        rc = part.stop()
        stranger.close()
    assert rc == 0
    c = plant_summary(part.stderr)
    print(f"\nplant: {frames * (per_frame + 1)} stranger datagrams, foreign_datagrams={c['foreign_datagrams']}, "
          f"controls={c['controls']}, frames={c['frames']}")
    assert c["foreign_datagrams"] == frames * (per_frame + 1)
    assert c["clamped_controls"] == 0 and c["stale_controls"] == 0 and c["future_controls"] == 0
    assert c["controls"] == frames


def test_a_restarted_fc_takes_a_lockstep_plant_over_once_the_old_one_is_silent():
    """A restarted `quadsitl fc` speaks from a new port: after FC_QUIET_S of silence it is the fc."""
    part = Part("plant", "--link", "udpin:127.0.0.1:0", "--seed", "1")
    old, new = StandInFc(part.port()), StandInFc(part.port())
    try:
        old.hello()
        m = old.next_frame()
        for _ in range(5):
            old.answer(m.time_usec, [0.0] * 4, armed=False)
            m = old.next_frame()
        waiting = m.time_usec
        old.close()  # it died with frame `waiting` unanswered
        new.hello()
        assert new.next_frame(1.0) is None  # the old one is not silent for long enough yet
        got, deadline = None, time.monotonic() + 20.0
        while got is None and time.monotonic() < deadline:
            new.hello()  # as the fc says hello while it waits for a plant
            got = new.next_frame(0.5)
        assert got is not None and got.time_usec == waiting  # the waiting frame, shown to the new fc
        new.answer(waiting, [0.0] * 4, armed=False)
        assert new.next_frame().time_usec == waiting + 4000  # and the flight goes on with it
    finally:
        new.close()
        part.stop()


def test_a_plant_given_its_peer_talks_only_to_that_fc():
    fc = StandInFc(0)  # its socket first: its address is the plant's --peer
    part = Part("plant", "--link", "udpin:127.0.0.1:0", "--peer", f"127.0.0.1:{fc.sock.getsockname()[1]}")
    fc.addr = ("127.0.0.1", part.port())
    stranger = udp_socket()
    try:
        stranger.sendto(heartbeat(), fc.addr)  # a valid fc hello, but not from the configured peer
        fc.hello()
        m = fc.next_frame()
        assert m is not None and m.time_usec == 0
        fc.answer(0, [0.0] * 4, armed=False)
        assert fc.next_frame().time_usec == 4000
        assert pending(stranger) == []
    finally:
        fc.close()
        part.stop()
        stranger.close()
    assert plant_summary(part.stderr)["foreign_datagrams"] == 1


def _rx_queue_bytes(port: int) -> int:
    """The bytes waiting in the receive queue of the UDP socket bound to 127.0.0.1:port (Linux)."""
    want = f"0100007F:{port:04X}"
    with open("/proc/net/udp") as f:
        for line in f.readlines()[1:]:
            fields = line.split()
            if fields[1] == want:
                return int(fields[4].split(":")[1], 16)
    return 0


def test_a_flood_from_a_stranger_does_not_disturb_a_lockstep_flight(tmp_path):
    plant = Part("plant", "--link", "udpin:127.0.0.1:0", "--scenario", "paper-case1",
                 *sum((["--set", s] for s in QUICK), []))
    port = plant.port()
    fc = subprocess.Popen([sys.executable, "-m", "quadsitl.tools.cli", "fc", "--scenario", "paper-case1", "--sim-link",
                           f"udpout:127.0.0.1:{port}", "--exit-when-done", *sum((["--set", s] for s in QUICK), [])],
                          cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not any("fc connected from" in ln for ln in plant.stderr_lines):  # the fc has the plant pinned
        assert time.monotonic() < deadline and fc.poll() is None, plant.stderr
        time.sleep(0.02)
    sent = [0]
    stop = threading.Event()

    def flood() -> None:
        s = udp_socket()
        rogue = codec(FC_SYSTEM, FC_COMPONENT)
        t = 0
        while not stop.is_set() or sent[0] < 200:
            u = [1.0] * 4 if sent[0] % 3 else [float("nan")] * 4
            s.sendto(rogue.hil_actuator_controls_encode(t, u + [0.0] * 12, mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 1)
                     .pack(rogue), ("127.0.0.1", port))
            sent[0] += 1
            t += 4000
            if sent[0] % 5 == 0:
                time.sleep(0.001)  # a few thousand a second: a flood, not a CPU hog on a shared machine
        s.close()

    flooder = threading.Thread(target=flood, daemon=True)
    flooder.start()
    try:
        _, fc_err = fc.communicate(timeout=240)
    finally:
        if fc.poll() is None:
            fc.kill()
            fc.wait(10)
        stop.set()
        flooder.join(10)
        deadline = time.monotonic() + 20
        while _rx_queue_bytes(port) and time.monotonic() < deadline:  # the plant reads what is left
            time.sleep(0.05)
        assert plant.stop() == 0
    assert fc.returncode == 0, fc_err
    assert "flight done" in fc_err
    c = plant_summary(plant.stderr)
    print(f"\nflood: {sent[0]} stranger datagrams; plant foreign_datagrams={c['foreign_datagrams']}, "
          f"frames={c['frames']}, controls={c['controls']}")
    assert c["foreign_datagrams"] == sent[0]
    assert c["stale_controls"] == 0 and c["future_controls"] == 0 and c["clamped_controls"] == 0


def test_a_stranger_cannot_take_a_realtime_plant():
    part = Part("plant", "--link", "udpin:127.0.0.1:0", "--realtime")
    fc = StandInFc(part.port())
    stranger = udp_socket()
    rogue = codec(FC_SYSTEM, FC_COMPONENT)
    try:
        fc.hello()
        first = fc.next_frame()
        assert first is not None
        n = 0
        deadline = time.monotonic() + 1.5
        while time.monotonic() < deadline:  # the stranger shouts full throttle; the fc says motors off
            stranger.sendto(rogue.hil_actuator_controls_encode(0, [1.0] * 16, mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 1)
                            .pack(rogue), ("127.0.0.1", part.port()))
            n += 1
            m = fc.next_frame(1.0)
            assert m is not None
            fc.answer(m.time_usec, [0.0] * 4, armed=False)
        last = fc.next_frame(1.0)
        assert abs(last.alt - first.alt) < 1 and abs(last.vz) < 1  # it never climbed
        assert pending(stranger) == []
    finally:
        fc.close()
        part.stop()
        stranger.close()
    assert plant_summary(part.stderr)["foreign_datagrams"] >= 1


def test_a_tcpin_plant_refuses_a_second_fc_while_the_first_is_connected():
    part = Part("plant", "--link", "tcpin:127.0.0.1:0")
    port = part.port("tcpin")
    rx = codec(FC_SYSTEM, FC_COMPONENT)

    def frame_from(s: socket.socket, at_least_us: int = 0, timeout_s: float = 10.0):
        """The first frame marker from at_least_us on (a marker may come twice: it is re-sent to a new fc)."""
        end = time.monotonic() + timeout_s
        s.settimeout(0.2)
        while time.monotonic() < end:
            try:
                data = s.recv(65536)
            except socket.timeout:
                continue
            for m in rx.parse_buffer(data) or []:
                if m.get_type() == "HIL_STATE_QUATERNION" and m.time_usec >= at_least_us:
                    return m
        return None

    first = socket.create_connection(("127.0.0.1", port), timeout=5)
    try:
        first.sendall(heartbeat())
        m = frame_from(first)
        assert m is not None and m.time_usec == 0
        second = socket.create_connection(("127.0.0.1", port), timeout=5)
        second.sendall(heartbeat())
        second.settimeout(10)
        try:  # closed by the plant, no frame (a reset, as it closed with our heartbeat unread)
            assert second.recv(65536) == b""
        except ConnectionResetError:
            pass
        answer = codec(FC_SYSTEM, FC_COMPONENT)
        first.sendall(answer.hil_actuator_controls_encode(0, [0.0] * 16, 0, 1).pack(answer))
        assert frame_from(first, 1).time_usec == 4000  # the first fc flies on
        first.close()
        third = socket.create_connection(("127.0.0.1", port), timeout=5)  # after it closed, a new one may come
        third.sendall(heartbeat())
        assert frame_from(third).time_usec == 4000  # shown the frame it waits on, and nothing older
        third.close()
        second.close()
    finally:
        part.stop()
    c = plant_summary(part.stderr)
    assert c["refused_connections"] == 1


# ---------------------------------------------------------------------------------------- bridge and fc


def test_a_stranger_cannot_redirect_a_bridge_endpoint():
    client, stranger = udp_socket(), udp_socket()
    client.settimeout(0.2)
    bridge = Part("bridge", "--vehicle", "udpin:127.0.0.1:0", "--udp", f"127.0.0.1:{addr(client)[1]}", "--tcp", "")
    vehicle = StandInVehicle(int(re.search(r"vehicle udpin:127\.0\.0\.1:(\d+)", bridge.first_line).group(1)))
    vehicle.start()
    ground = codec(255, 190)

    def client_heard(custom_mode: int, timeout_s: float = 20.0) -> tuple[str, int]:
        """Wait for a vehicle heartbeat with this custom_mode; the address it came from."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                data, sender = client.recvfrom(65536)
            except socket.timeout:
                continue
            if any(m.get_type() == "HEARTBEAT" and m.custom_mode == custom_mode for m in ground.parse_buffer(data) or []):
                return sender
        raise AssertionError(f"the client never got the heartbeat with custom_mode {custom_mode}")

    try:
        endpoint = client_heard(0)  # the bridge endpoint's own address
        client.sendto(ground.heartbeat_encode(6, 8, 0, 0, 0).pack(ground), endpoint)  # the station speaks
        rogue = codec(255, 190)
        for _ in range(5):  # the stranger poses as the station: heartbeat and a command
            stranger.sendto(rogue.heartbeat_encode(6, 8, 0, 0, 0).pack(rogue), endpoint)
            stranger.sendto(rogue.command_long_encode(1, 1, 31010, 0, 66, 0, 0, 0, 0, 0, 0).pack(rogue), endpoint)
        client.sendto(ground.command_long_encode(1, 1, 31010, 0, 7, 0, 0, 0, 0, 0, 0).pack(ground), endpoint)
        vehicle.wait_for("the client's command", lambda: any(c[1] == 7 for c in vehicle.commands))
        vehicle.custom_mode = 42  # telemetry sent from now on must still reach the client
        client_heard(42)
    finally:
        vehicle.close()
        assert bridge.stop() == 0
    assert not any(c[1] == 66 for c in vehicle.commands)  # the stranger's commands never reached the fc
    assert pending(stranger) == []  # no telemetry went to the stranger
    counts = link_counts(bridge.stderr, f"udp:127.0.0.1:{addr(client)[1]}")
    assert counts["foreign"] == 10
    stranger.close()
    client.close()


def test_a_signed_bridge_endpoint_is_claimed_only_by_a_signed_datagram():
    from quadsitl.gcs_bridge.server import PEER_QUIET_S, BridgeServer

    clock = FakeClock()
    station, stranger = udp_socket(), udp_socket()
    server = BridgeServer("udpin:127.0.0.1:0", [f"127.0.0.1:{addr(station)[1]}"], None, signing_key=KEY, clock=clock)
    link = next(iter(server.udp.values()))
    endpoint = ("127.0.0.1", link.local_port)

    def serve() -> None:
        link.wait_readable(2.0)
        server.poll(0.0)

    try:
        station.sendto(command_frame(signer(KEY, 1)), endpoint)
        serve()
        assert link.peer == addr(station)
        clock.t += PEER_QUIET_S + 1  # the station went quiet: the endpoint may be claimed...
        stranger.sendto(heartbeat(255, 190), endpoint)  # ...but not unsigned
        serve()
        assert link.peer == addr(station) and link.foreign_datagrams == 1
        stranger.sendto(command_frame(signer(KEY, 2)), endpoint)  # a key holder moved to another port
        serve()
        assert link.peer == addr(stranger)
    finally:
        server.close()
        station.close()
        stranger.close()


def command_frame(mav) -> bytes:
    return mav.command_long_encode(1, 1, 31010, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav)


def test_the_fc_ground_socket_ignores_a_stranger(tmp_path):
    ground, stranger = udp_socket(), udp_socket()
    ground.settimeout(0.2)
    plant = Part("plant", "--link", "udpin:127.0.0.1:0", "--scenario", "paper-case1", "--realtime")
    log = tmp_path / "fc.log"
    fc = subprocess.Popen([sys.executable, "-m", "quadsitl.tools.cli", "fc", "--scenario", "paper-case1", "--sim-link",
                           f"udpout:127.0.0.1:{plant.port()}", "--gcs-link", f"udpout:127.0.0.1:{addr(ground)[1]}",
                           "--realtime", "--set", "flight.auto_start=false", "--log-file", str(log)],
                          cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    mav = codec(255, 190)
    acks: list[int] = []

    def wait_ack(cmd: int, timeout_s: float = 20.0) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                data, _ = ground.recvfrom(65536)
            except socket.timeout:
                continue
            acks.extend(m.command for m in mav.parse_buffer(data) or [] if m.get_type() == "COMMAND_ACK")
            if cmd in acks:
                return
        raise AssertionError(f"no COMMAND_ACK for {cmd}")

    try:
        end = time.monotonic() + 30
        fc_addr = None
        while fc_addr is None:
            assert time.monotonic() < end, "the fc never spoke"
            try:
                _, fc_addr = ground.recvfrom(65536)
            except socket.timeout:
                pass
        rogue = codec(255, 190)
        stranger.sendto(rogue.command_long_encode(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0).pack(rogue), fc_addr)
        stranger.sendto(rogue.param_set_encode(1, 1, b"ALT_KP", 0.0, mavlink.MAV_PARAM_TYPE_REAL32).pack(rogue), fc_addr)
        ground.sendto(mav.command_long_encode(1, 1, 31998, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav), fc_addr)
        wait_ack(31998)  # the stranger's came first on the same socket: it was dropped, not answered
        assert 31999 not in acks and pending(stranger) == []
    finally:
        fc.send_signal(signal.SIGTERM)
        try:
            fc.wait(20)
        except subprocess.TimeoutExpired:
            fc.kill()
            fc.wait(10)
        plant.stop()
    text = log.read_text()
    assert re.search(r"link udpout:127\.0\.0\.1:\d+: refused 2 datagrams from other senders", text), text[-2000:]
    ground.close()
    stranger.close()


def test_up_names_the_part_that_stopped(tmp_path):
    out = tmp_path / "up"
    proc = subprocess.Popen([sys.executable, "-m", "quadsitl.tools.cli", "up", "--out", str(out), "--udp", f"127.0.0.1:{free_port()}",
                             "--tcp", f"127.0.0.1:{free_port(socket.SOCK_STREAM)}", "--vehicle-port", str(free_port())],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert "Ctrl-C stops" in line, line + proc.stderr.read()
        pid = int(subprocess.run(["pgrep", "-f", f"{out}/fc.cap"], capture_output=True, text=True).stdout.split()[0])
        subprocess.run(["kill", "-9", str(pid)])
        rc = proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.wait(30)
    err = proc.stderr.read()
    assert rc == 1
    assert "quadsitl up: the fc stopped (exit code -9); stopping the others" in err, err
