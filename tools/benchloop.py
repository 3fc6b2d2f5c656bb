"""`quadsitl bench loop`: the fc's realtime loop with and without ground stations, and the command
round trip through the bridge, in one `quadsitl up` run.

The vehicle is armed and hovering (so the controller runs). Phase 1: no ground client says anything
(the bench only listens on the QGroundControl port, which the bridge sends to anyway). Phase 2: three
clients talk at once: a QGroundControl-style one on UDP (heartbeat, parameter and mission downloads
every 3 s), a MAVSDK-style one on UDP (heartbeat, setpoints at 20 Hz, a COMMAND_LONG every 100 ms
whose round trip to its COMMAND_ACK is timed) and a TCP one (heartbeat, a parameter read at 5 Hz).
Each phase's figure is the fc's own p99 period error over its last 10 s window (NAMED_VALUE_FLOAT
loop_p99, which the fc computes over 2500 ticks), read once the window lies inside the phase.
"""

from __future__ import annotations

import select
import signal
import socket
import subprocess
import sys
import tempfile
import time

import numpy as np

from quadsitl.common.mav import mavlink
from quadsitl.tools.groundclient import GroundClient

PHASE_S = 12.0  # > the fc's 10 s statistics window


def _free(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _loop_p99(client: GroundClient, seconds: float, others: list[GroundClient] = (), work=None) -> float:
    """Listen (and let `work` talk) for `seconds`; the fc's last loop_p99 report [us]."""
    end = time.monotonic() + seconds
    last: list[float] = []

    def on_message(m, _stamp: float) -> None:
        if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "loop_p99":
            last.append(m.value)

    client.on_message = on_message
    fds = {c.link.fileno_list()[0]: c for c in [client, *others]}
    while time.monotonic() < end:
        ready, _, _ = select.select(list(fds), [], [], 0.01)
        for fd in ready:
            fds[fd].pump(0.0)
        if work is not None:
            work()
    client.on_message = None
    if not last:
        raise RuntimeError("no loop statistics heard from the fc")
    return last[-1]


def bench_loop() -> int:
    qgc_port, sdk_port, tcp_port = _free(), _free(), _free(socket.SOCK_STREAM)
    with tempfile.TemporaryDirectory() as tmp:
        up = subprocess.Popen(
            [sys.executable, "-m", "quadsitl.tools.cli", "up", "--udp", f"127.0.0.1:{qgc_port}", "--udp", f"127.0.0.1:{sdk_port}",
             "--tcp", f"127.0.0.1:{tcp_port}", "--vehicle-port", str(_free()), "--out", tmp],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            if "quadsitl up: vehicle" not in up.stdout.readline():
                print("bench loop: quadsitl up did not start", file=sys.stderr)
                return 1
            sdk = GroundClient(f"udpin:127.0.0.1:{sdk_port}")
            sdk.connect()
            sdk.take_off(3.0)
            sdk.set_param("COM_DL_LOSS_T", 60.0)  # the quiet phase is longer than the default 10 s
            listener = GroundClient(f"udpin:127.0.0.1:{qgc_port}")
            listener.connect()
            listener._next_hb = float("inf")  # silent: it only reads
            quiet_p99 = _loop_p99(listener, PHASE_S)

            qgc = listener
            qgc._next_hb = 0.0
            tcp = GroundClient(f"tcp:127.0.0.1:{tcp_port}", system=255, component=230)
            sdk.pump(0.0)
            hold = sdk.latest["POSITION_TARGET_LOCAL_NED"]
            rtts: list[float] = []
            lost = [0]
            pending: dict[str, float] = {}
            next_at = {"qgc": 0.0, "sp": 0.0, "cmd": 0.0, "tcp": 0.0}

            def on_sdk(m, stamp: float) -> None:
                if m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_REQUEST_MESSAGE and "cmd" in pending:
                    rtts.append(stamp - pending.pop("cmd"))

            sdk.on_message = on_sdk

            def talk() -> None:
                now = time.monotonic()
                if now >= next_at["qgc"]:
                    next_at["qgc"] = now + 3.0
                    qgc.send(qgc.mav.param_request_list_encode(1, 1))
                    qgc.send(qgc.mav.mission_request_list_encode(1, 1, 0))
                if now >= next_at["sp"]:
                    next_at["sp"] = now + 0.05
                    sdk.send(sdk.mav.set_position_target_local_ned_encode(
                        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x09F8, hold.x, hold.y, hold.z, 0, 0, 0, 0, 0, 0, 0, 0))
                if now >= next_at["cmd"] and ("cmd" not in pending or now - pending["cmd"] > 0.5):
                    next_at["cmd"] = now + 0.1  # one command in flight at a time (a lost one times out)
                    lost[0] += "cmd" in pending
                    pending["cmd"] = time.monotonic()
                    sdk.send(sdk.mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                         mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0))
                if now >= next_at["tcp"]:
                    next_at["tcp"] = now + 0.2
                    tcp.send(tcp.mav.param_request_read_encode(1, 1, b"SMC_RHO", -1))

            tcp.send(tcp.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            busy_p99 = _loop_p99(qgc, PHASE_S, [sdk, tcp], talk)
            for c in (qgc, sdk, tcp):
                c.pump(0.0)
            sdk.command(mavlink.MAV_CMD_NAV_LAND)
        finally:
            up.send_signal(signal.SIGINT)
            try:
                up.wait(60)
            except subprocess.TimeoutExpired:
                up.kill()
    ratio = busy_p99 / quiet_p99 if quiet_p99 > 0 else float("inf")
    print(f"fc realtime period error p99: {quiet_p99:.0f} us with no ground clients, {busy_p99:.0f} us with "
          f"three clients streaming (QGroundControl-style and MAVSDK-style on UDP, one on TCP): ratio {ratio:.2f} "
          f"({'within' if ratio <= 2.0 else 'NOT within'} 2x)")
    r = np.array(rtts) * 1e3
    if len(r):
        p50, p99 = np.percentile(r, (50, 99))
        print(f"command round trip through the bridge (COMMAND_LONG -> COMMAND_ACK, udp): p50 {p50:.2f} ms, "
              f"p99 {p99:.2f} ms, max {r.max():.2f} ms over {len(r)} commands ({lost[0]} unanswered in 0.5 s) "
              f"({'within' if p50 <= 5.0 else 'NOT within'} 5 ms at p50)")
    return 0
