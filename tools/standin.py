"""A minimal stand-in fc: answers every plant frame with fixed controls (for benches and tests).

Not a controller: it only shows what the plant costs on its own, with a partner that does the least
a PX4-protocol fc must do (parse the frame, answer its time_usec).
"""

from __future__ import annotations

import select
import socket
import time

from quadsitl.common.mav import FC_COMPONENT, FC_SYSTEM, codec, mavlink


class StandInFc:
    """Speaks to a plant on udpin:127.0.0.1:PORT from its own socket."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self.addr = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = codec(FC_SYSTEM, FC_COMPONENT)
        self.rx = codec(FC_SYSTEM, FC_COMPONENT)
        self.last: dict[str, object] = {}
        self.frames = 0

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def hello(self) -> None:
        self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0).pack(self.mav))

    def answer(self, time_usec: int, controls: list[float], armed: bool = True) -> None:
        c = list(controls) + [0.0] * (16 - len(controls))
        mode = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        self.send(self.mav.hil_actuator_controls_encode(time_usec, c, mode, 1).pack(self.mav))

    def receive(self, timeout_s: float) -> list:
        """Messages that arrive within timeout_s (returns as soon as something arrived)."""
        r, _, _ = select.select([self.sock], [], [], timeout_s)
        out = []
        if r:
            while True:
                try:
                    data = self.sock.recv(65536)
                except BlockingIOError:
                    break
                out.extend(self.rx.parse_buffer(data) or [])
        for m in out:
            self.last[m.get_type()] = m
        return out

    def next_frame(self, timeout_s: float = 5.0):
        """Block until a frame marker (HIL_STATE_QUATERNION) arrives; returns it, or None."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for m in self.receive(min(0.05, max(0.0, deadline - time.monotonic()))):
                if m.get_type() == "HIL_STATE_QUATERNION":
                    self.frames += 1
                    return m
        return None

    def fly(self, frames: int, controls: list[float], timeout_s: float = 5.0) -> int:
        """Answer `frames` frames with `controls`; returns how many were answered."""
        for i in range(frames):
            m = self.next_frame(timeout_s)
            if m is None:
                return i
            self.answer(m.time_usec, controls)
        return frames

    def close(self) -> None:
        self.sock.close()
