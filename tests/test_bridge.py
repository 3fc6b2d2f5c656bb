"""gcs_bridge: MAVLink routing, then the real process between an fc and three ground stations."""

import re
import socket
import subprocess
import sys
import time

from quadsitl.common.mav import codec, mavlink
from quadsitl.gcs_bridge.router import Router
from tests.procs import ROOT, Part
from tests.test_services import Ground


def test_routing_rules():
    r = Router()
    links = ["vehicle", "qgc", "sdk"]
    assert r.route("vehicle", 1, 0, links) == ["qgc", "sdk"]  # broadcast: everywhere but its source
    assert r.route("qgc", 255, 1, links) == ["vehicle"]  # to system 1, which lives on the vehicle link
    assert r.route("sdk", 245, 0, links) == ["vehicle", "qgc"]
    assert r.route("vehicle", 1, 255, links) == ["qgc"]  # an answer goes only where 255 was heard
    assert r.route("vehicle", 1, 77, links) == []  # nobody has heard of 77: dropped, counted
    assert r.counters["vehicle"].dropped_no_route == 1
    r.forget("qgc")
    assert r.route("vehicle", 1, 255, links) == []


class TcpGround:
    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        self.sock.settimeout(0.2)
        self.mav = codec(253, 190)
        self.rx = codec(253, 190)

    def receive(self, seconds: float) -> list:
        out, deadline = [], time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                data = self.sock.recv(65536)
            except socket.timeout:
                continue
            out.extend(self.rx.parse_buffer(data) or [])
        return out

    def send(self, msg) -> None:
        self.sock.sendall(msg.pack(self.mav))


def test_bridge_routes_between_the_fc_and_every_ground_station():
    qgc, sdk = Ground(), Ground()
    sdk.mav = codec(245, 190)
    bridge = Part("bridge", "--vehicle", "udpin:127.0.0.1:0", "--udp", f"127.0.0.1:{qgc.port}",
                  "--udp", f"127.0.0.1:{sdk.port}", "--tcp", "127.0.0.1:0")
    vehicle_port = int(re.search(r"vehicle udpin:127\.0\.0\.1:(\d+)", bridge.first_line).group(1))
    tcp_port = int(re.search(r"tcp 127\.0\.0\.1:(\d+)", bridge.first_line).group(1))
    # realtime, as ground stations are used (lockstep would stream telemetry at 30x)
    plant = Part("plant", "--link", "udpin:127.0.0.1:0", "--scenario", "paper-case1", "--realtime")
    fc = subprocess.Popen([sys.executable, "-m", "quadsitl.tools.cli", "fc", "--scenario", "paper-case1", "--sim-link",
                           f"udpout:127.0.0.1:{plant.port()}", "--gcs-link", f"udpout:127.0.0.1:{vehicle_port}",
                           "--realtime"],
                          cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    tcp = TcpGround(tcp_port)
    try:
        # the vehicle's heartbeat reaches every ground station
        for g in (qgc, sdk):
            assert any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 for m in g.receive(3.0))
        assert any(m.get_type() == "HEARTBEAT" for m in tcp.receive(1.5))
        # a command from QGC is answered to QGC only (COMMAND_ACK targets 255/190)
        qgc.send(qgc.mav.command_long_encode(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0))
        got = qgc.receive(10.0, want=lambda ms: any(m.get_type() == "COMMAND_ACK" for m in ms))  # a busy machine: patience
        got += qgc.receive(0.5)  # and nothing more: one ack
        acks_qgc = [m for m in got if m.get_type() == "COMMAND_ACK"]
        acks_sdk = [m for m in sdk.receive(0.5) if m.get_type() == "COMMAND_ACK"]
        acks_tcp = [m for m in tcp.receive(0.5) if m.get_type() == "COMMAND_ACK"]
        assert len(acks_qgc) == 1 and acks_qgc[0].result == mavlink.MAV_RESULT_UNSUPPORTED
        assert acks_sdk == [] and acks_tcp == []
        # the TCP client's broadcast heartbeat reaches the other ground stations too
        tcp.send(tcp.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        assert any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 253 for m in qgc.receive(1.0))
        # junk on a ground link is dropped and the vehicle flies on
        qgc.sock.sendto(b"\xfd\x09garbage" * 20, qgc.vehicle)
        assert any(m.get_type() == "ATTITUDE" for m in qgc.receive(1.0))
    finally:
        tcp.sock.close()
        fc.terminate()
        fc.wait(10)
        plant.stop()
        bridge.stop()
    line = next(ln for ln in bridge.stderr.splitlines() if f"link udp:127.0.0.1:{qgc.port}:" in ln)
    assert int(re.search(r"bad (\d+)", line).group(1)) >= 1  # the junk was counted on QGC's link


def test_quadsitl_up_serves_a_ground_station_and_stops_cleanly(tmp_path):
    import os
    import signal as sig

    qgc = Ground()
    proc = subprocess.Popen([sys.executable, "-m", "quadsitl.tools.cli", "up", "--out", str(tmp_path / "up"), "--udp",
                             f"127.0.0.1:{qgc.port}", "--tcp", "127.0.0.1:0"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert "Ctrl-C stops" in line, line + proc.stderr.read()
        got = qgc.receive(5.0, want=lambda ms: any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 for m in ms))
        assert any(m.get_type() == "HEARTBEAT" for m in got)
        qgc.send(qgc.mav.param_request_read_encode(1, 1, b"SMC_RHO", -1))
        got = qgc.receive(3.0, want=lambda ms: any(m.get_type() == "PARAM_VALUE" for m in ms))
        assert any(m.get_type() == "PARAM_VALUE" and m.param_id == "SMC_RHO" for m in got)
    finally:
        proc.send_signal(sig.SIGINT)
        rc = proc.wait(20)
    assert rc == 0
    leftovers = subprocess.run(["pgrep", "-f", str(tmp_path / "up")], capture_output=True, text=True).stdout
    assert leftovers.strip() == ""  # plant, fc and bridge all stopped
    assert os.path.getsize(tmp_path / "up" / "bridge.cap") > 0
