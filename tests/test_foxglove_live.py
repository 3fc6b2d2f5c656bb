"""`--foxglove`: the run's channels served on Foxglove's WebSocket protocol, checked with a client written from the
protocol's spec (HTTP upgrade offering the subprotocols foxglove.sdk.v1 and foxglove.websocket.v1, then JSON ops
in text frames and binary messageData frames), not with Foxglove's own client."""

import base64
import json
import os
import socket
import struct
import time

from tests.procs import free_port


class WsClient:
    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                           f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                           "Sec-WebSocket-Protocol: foxglove.sdk.v1, foxglove.websocket.v1\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        self.headers = head.decode()
        self.buf = b""

    def _need(self, n: int) -> bytes:
        while len(self.buf) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise EOFError
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def frame(self) -> tuple[int, bytes]:
        b0, b1 = self._need(2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", self._need(2))[0]
        elif n == 127:
            n = struct.unpack(">Q", self._need(8))[0]
        return b0 & 0x0F, self._need(n)

    def send_json(self, obj) -> None:
        data = json.dumps(obj).encode()
        mask = os.urandom(4)
        head = bytes([0x81]) + (bytes([0x80 | len(data)]) if len(data) < 126 else bytes([0x80 | 126]) + struct.pack(">H", len(data)))
        self.sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))


def test_the_live_view_advertises_the_runs_topics_and_sends_their_messages(tmp_path):
    from quadsitl.tools.foxglove_live import FoxgloveLive

    port = free_port(socket.SOCK_STREAM)
    live = FoxgloveLive(port=port)
    try:
        client = WsClient(port)
        assert "101" in client.headers.split("\r\n")[0] and "sec-websocket-protocol: foxglove." in client.headers.lower()
        schema = json.dumps({"type": "object", "properties": {"x": {"type": "number"}}}).encode()
        live(("/fc/internals", "json", "fc/internals", schema), 1_000_000, b'{"x": 1.5}')
        channels, server_info = {}, None
        deadline = time.monotonic() + 10
        while not channels and time.monotonic() < deadline:
            op, payload = client.frame()
            if op == 1:
                msg = json.loads(payload)
                if msg["op"] == "serverInfo":
                    server_info = msg
                elif msg["op"] == "advertise":
                    channels = {c["topic"]: c for c in msg["channels"]}
        assert server_info is not None and "/fc/internals" in channels
        ch = channels["/fc/internals"]
        assert ch["encoding"] == "json" and ch["schemaName"] == "fc/internals"
        client.send_json({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": ch["id"]}]})
        got = None
        client.sock.settimeout(0.2)  # the subscription takes effect a moment after it is sent: log until one comes
        deadline = time.monotonic() + 10
        while got is None and time.monotonic() < deadline:
            live(("/fc/internals", "json", "fc/internals", schema), 2_000_000, b'{"x": 2.5}')
            try:
                op, payload = client.frame()
            except TimeoutError:
                continue
            if op == 2 and payload[0] == 1:  # messageData: opcode, subscription id, log time (ns), payload
                sub, t_ns = struct.unpack("<IQ", payload[1:13])
                got = (sub, t_ns, json.loads(payload[13:]))
        assert got == (7, 2_000_000, {"x": 2.5})
    finally:
        live.close()


def test_quadsitl_up_foxglove_serves_the_vehicle_live(tmp_path):
    """`quadsitl up --foxglove PORT`: the vehicle on the ground, seen live by a Foxglove client: its transform,
    the simulator's messages and the ground link's, as run.mcap has them."""
    from tests.procs import Up

    port = free_port(socket.SOCK_STREAM)
    up = Up(tmp_path, "--foxglove", str(port))
    try:
        deadline = time.monotonic() + 30
        client = None
        while client is None and time.monotonic() < deadline:
            try:
                client = WsClient(port)
            except OSError:
                time.sleep(0.2)
        wanted = {"/tf", "/vehicle/location", "/sim/plant_to_fc/HIL_SENSOR", "/gcs/fc_to_gcs/HEARTBEAT"}
        topics: set[str] = set()
        while not wanted <= topics and time.monotonic() < deadline:
            op, payload = client.frame()
            if op == 1 and json.loads(payload)["op"] == "advertise":
                topics |= {c["topic"] for c in json.loads(payload)["channels"]}
        assert wanted <= topics, sorted(topics)
    finally:
        rc, out = up.stop()
    assert rc == 0, out
    assert (tmp_path / "run.mcap").stat().st_size > 10_000


def test_a_bad_or_busy_foxglove_port_is_refused_before_anything_starts(tmp_path):
    import subprocess
    import sys

    from tests.procs import ROOT

    def run(command, *args):
        return subprocess.run([sys.executable, "-m", "quadsitl.tools.cli", command, "--out", str(tmp_path / "u"), *args],
                              cwd=ROOT, capture_output=True, text=True, timeout=60)

    done = run("up", "--foxglove", "70000")
    assert done.returncode == 2 and "a port is 1..65535, got 70000" in done.stderr, done.stderr
    done = run("up", "--foxglove", "paper-case1")  # the scenario read as the port: the message says where it goes
    assert done.returncode == 2 and "`quadsitl up paper-case1 --foxglove`" in done.stderr, done.stderr
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        for command in ("up", "fly"):
            extra = ["--realtime"] if command == "fly" else []
            done = run(command, *extra, "--foxglove", str(busy.getsockname()[1]))
            assert done.returncode == 2 and "--foxglove: cannot serve on 127.0.0.1:" in done.stderr, done.stderr
            assert not (tmp_path / "u").exists()  # nothing started, no run folder made
