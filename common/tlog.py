"""Telemetry logs in pymavlink's `.tlog` format: each MAVLink frame preceded by its wall-clock time as an
8-byte big-endian count of microseconds since the Unix epoch. MAVProxy writes it, and MAVProxy's replay,
MAVExplorer and QGroundControl's log replay read it (pymavlink: `mavutil.mavlink_connection("x.tlog")`).

Flushed at least every FLUSH_S, so a crash or Ctrl-C leaves a log that ends at most that long before it,
on a whole frame.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path

FLUSH_S = 0.5
_STAMP = struct.Struct(">Q")


class TlogWriter:
    def __init__(self, path: str | Path, clock=time.time) -> None:
        self.path = Path(path)
        self._f = self.path.open("ab")
        self._clock = clock
        self._flushed = clock()
        self.frames = 0

    def write(self, frame: bytes, t_s: float | None = None) -> None:
        """One whole MAVLink frame (v1 or v2, signature included), stamped now or at `t_s` (Unix seconds)."""
        now = self._clock()
        self._f.write(_STAMP.pack(int((now if t_s is None else t_s) * 1e6)) + frame)
        self.frames += 1
        if now - self._flushed >= FLUSH_S:
            self._f.flush()
            self._flushed = now

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


def captures_to_tlog(captures: list[str | Path], path: str | Path, prefix: str, epoch_s: float) -> int:
    """The MAVLink channels named `prefix`... of quadsitl captures as one .tlog, frame by frame in time order,
    each stamped epoch_s + its capture time (a lockstep run's simulated time, from the start of the run).
    Junk and bad frames are left out. Returns the frames written."""
    from common.capture import CaptureReader
    from common.fastmav import FastParser, is_bad, is_unknown

    frames: list[tuple[int, int, bytes]] = []
    for k, cap in enumerate(captures):
        reader = CaptureReader(cap)
        parser = FastParser()
        for ch, t_us, payload in reader.read():
            if ch.kind != "mavlink" or not ch.name.startswith(prefix):
                continue
            for msg in parser.parse(payload):
                if not (is_bad(msg) or is_unknown(msg)) and hasattr(msg, "get_msgbuf"):
                    frames.append((t_us, k, bytes(msg.get_msgbuf())))
        reader.close()
    frames.sort(key=lambda f: (f[0], f[1]))
    w = TlogWriter(path)
    try:
        for t_us, _, frame in frames:
            w.write(frame, epoch_s + t_us * 1e-6)
    finally:
        w.close()
    return len(frames)
