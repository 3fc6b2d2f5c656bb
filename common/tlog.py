"""Telemetry logs in pymavlink's `.tlog` format: each MAVLink frame preceded by its wall-clock time as an
8-byte big-endian count of microseconds since the Unix epoch. MAVProxy writes it, and MAVProxy's replay,
MAVExplorer and QGroundControl's log replay read it (pymavlink: `mavutil.mavlink_connection("x.tlog")`).

Flushed at least every FLUSH_S, so a crash or Ctrl-C leaves a log that ends at most that long before it,
on a whole frame.
"""

from __future__ import annotations

import logging
import struct
import time
from pathlib import Path

FLUSH_S = 0.5
_STAMP = struct.Struct(">Q")
log = logging.getLogger("quadsitl.tlog")


class TlogWriter:
    def __init__(self, path: str | Path, clock=time.time) -> None:
        self.path = Path(path)
        self._f = self.path.open("wb")  # a rerun into the same folder starts its log afresh
        self._clock = clock
        self._flushed = clock()
        self.frames = 0
        self.error: str | None = None  # why writing stopped, if it did

    def write(self, frame: bytes, t_s: float | None = None) -> None:
        """One whole MAVLink frame (v1 or v2, signature included), stamped now or at `t_s` (Unix seconds).
        A failed write (a full disk) stops the log, said once: the link it records must not stop with it."""
        if self.error is not None:
            return
        now = self._clock()
        try:
            self._f.write(_STAMP.pack(int((now if t_s is None else t_s) * 1e6)) + frame)
            if now - self._flushed >= FLUSH_S:
                self._f.flush()
                self._flushed = now
        except (OSError, ValueError, OverflowError) as exc:
            self.error = f"{self.path}: {exc}"
            log.error("tlog stopped after %d frames: %s", self.frames, self.error)
            return
        self.frames += 1

    def close(self) -> None:
        if not self._f.closed:
            try:
                self._f.close()
            except OSError as exc:
                log.error("tlog %s: %s", self.path, exc)


def captures_to_tlog(captures: list[str | Path], path: str | Path, prefix: str, epoch_s: float) -> int:
    """The MAVLink channels named `prefix`... of quadsitl captures as one .tlog, frame by frame in time order,
    each stamped epoch_s + its capture time (a lockstep run's simulated time, from the start of the run).
    Junk and bad frames are left out. Returns the frames written."""
    from quadsitl.common.capture import CaptureReader
    from quadsitl.common.fastmav import FrameSplitter

    def frames_of(k: int, cap):
        reader = CaptureReader(cap)
        splitter = FrameSplitter()  # the frames as they came, each CRC checked, none decoded
        try:
            for ch, t_us, payload in reader.read():
                if ch.kind != "mavlink" or not ch.name.startswith(prefix):
                    continue
                for frame in splitter.frames(bytes(payload)):
                    yield t_us, k, frame
        finally:
            reader.close()

    if len(captures) == 1:  # one capture is already in time order: streamed
        frames = frames_of(0, captures[0])
    else:
        frames = sorted((f for k, cap in enumerate(captures) for f in frames_of(k, cap)), key=lambda f: (f[0], f[1]))
    w = TlogWriter(path)
    n = 0
    try:
        for t_us, _, frame in frames:
            w.write(frame, epoch_s + t_us * 1e-6)
            n += 1
    finally:
        w.close()
    return n
