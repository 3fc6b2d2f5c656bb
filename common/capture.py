"""Capture files: what a part saw and did, appended cheaply on the hot path, read while written.

A capture starts with a magic line and is a sequence of records, each a header and a payload.
Channel 0 declares channels: its payload is JSON `{"id", "name", "kind", "fields"}`, kind "mavlink"
(payload = raw MAVLink bytes, one or several packets) or "floats" (payload = little-endian doubles
named by `fields`). A channel is declared before its first record.

Formats:

- `QSCAP2` (written): header `<IIqI` = payload length, channel id (uint32), time in simulation
  microseconds (int64), CRC-32 of the first 16 header bytes and the payload.
- `QSCAP1` (read only): header `<IHq`, channel id uint16 and no CRC.

Channel ids are widened, not reused: the gcs bridge opens one channel per TCP client, and 65,536 of
them over a long run overflowed the uint16 id. With uint32 ids a channel keeps one meaning for the
whole file (a reader never has to follow re-declarations, and each client stays its own MCAP topic),
and the 2^32 - 1 ids would take hundreds of GB of declarations to exhaust.

Surviving a kill: writers buffer and flush every `flush_every` records or `flush_interval_s`
seconds (checked when a record is written), so a killed process leaves every flushed record readable.
`CaptureReader` reads what is complete and keeps a partial tail for the next call, so a live capture
can be followed while its writer runs; a record cut short by a kill is that tail (`tail_bytes`).
A record that cannot be what a writer wrote (bad CRC, undeclared channel, impossible length, floats
of the wrong size) stops the reader there: `error` says where and why, and everything before it
has been read. `tools/recorder.py` turns captures into MCAP.
"""

from __future__ import annotations

import json
import logging
import struct
import time
import zlib
from array import array
from pathlib import Path
from typing import Iterable, Iterator, NamedTuple

log = logging.getLogger("quadsitl.capture")
MAGIC = b"QSCAP2\n"
MAGIC_V1 = b"QSCAP1\n"  # uint16 channel ids, no CRC: still read
_PRE = struct.Struct("<IIq")  # length, channel, time: what the CRC covers ahead of the payload
_HEAD = struct.Struct("<IIqI")
_HEAD_V1 = struct.Struct("<IHq")
_CRC = struct.Struct("<I")
_crc32 = zlib.crc32
_monotonic = time.monotonic
MAX_CHANNEL = 0xFFFFFFFF
MAX_PAYLOAD = 1 << 24  # 16 MiB: far above any datagram or TCP read a part records
_INT64 = (-(1 << 63), (1 << 63) - 1)


def _clamped_stamp(time_us) -> int:
    """A record's time as int64 can hold it: a runaway clock's stamp clamped (NaN and inf raise, in int())."""
    return min(max(int(time_us), _INT64[0]), _INT64[1])


class Channel(NamedTuple):
    id: int
    name: str
    kind: str
    fields: tuple[str, ...]


class CaptureWriter:
    """Appends records to a QSCAP2 capture; flushes often enough that a kill loses little."""

    def __init__(self, path: str | Path, flush_every: int = 256, flush_interval_s: float = 1.0) -> None:
        self.path = Path(path)
        self._f = open(self.path, "wb", buffering=1 << 16)
        self._f.write(MAGIC)
        self._f.flush()  # a reader may open the file at once
        self._channels: dict[str, int] = {}
        self._structs: dict[int, struct.Struct] = {}
        self._count = 0
        self.flush_every = flush_every
        self.flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.dropped = 0  # records refused (payload over MAX_PAYLOAD)
        self.error: str | None = None  # why recording stopped, if it did (a full disk)

    def channel(self, name: str, kind: str = "mavlink", fields: tuple[str, ...] = ()) -> int:
        """Declare (once) and return a channel id."""
        cid = self._channels.get(name)
        if cid is not None:
            return cid
        cid = len(self._channels) + 1
        if cid > MAX_CHANNEL:
            raise OverflowError(f"{self.path}: more than {MAX_CHANNEL} channels")
        self._channels[name] = cid
        if kind == "floats":
            self._structs[cid] = struct.Struct(f"<{len(fields)}d")
        meta = json.dumps({"id": cid, "name": name, "kind": kind, "fields": list(fields)}).encode()
        self._write(0, 0, meta)
        return cid

    def _write(self, cid: int, time_us: int, payload: bytes) -> None:
        f = self._f
        if f is None:
            return
        n = len(payload)
        if n > MAX_PAYLOAD:
            self.dropped += 1
            return
        try:
            pre = _PRE.pack(n, cid, time_us)
        except struct.error:  # a stamp beyond int64 (a runaway clock) must not stop the part
            pre = _PRE.pack(n, cid, _clamped_stamp(time_us))
        try:
            f.write(b"".join((pre, _CRC.pack(_crc32(payload, _crc32(pre))), payload)))  # one call a record
            self._count += 1
            if self._count >= self.flush_every or _monotonic() - self._last_flush >= self.flush_interval_s:
                self.flush()
        except OSError as exc:
            self._failed(exc)

    def _failed(self, exc: OSError) -> None:
        """A full disk (or a vanished file): the capture stops, said once; the part it records goes on."""
        self.error = f"{self.path}: {exc}"
        log.error("capture stopped: %s", self.error)
        f, self._f = self._f, None
        try:
            f.close()
        except OSError:
            pass

    def raw(self, cid: int, time_us: int, payload: bytes) -> None:
        self._write(cid, time_us, payload)

    def floats(self, cid: int, time_us: int, values: Iterable[float]) -> None:
        self._write(cid, time_us, self._structs[cid].pack(*values))

    def flush(self) -> None:
        if self._f is not None:
            try:
                self._f.flush()
            except OSError as exc:
                self._failed(exc)
                return
            self._count = 0
            self._last_flush = time.monotonic()

    def close(self) -> None:
        if self._f is not None:
            try:
                self._f.close()
            except OSError as exc:
                log.error("capture %s: %s", self.path, exc)
            self._f = None


class FloatCapture:
    """A capture kept in memory, float channels only: what a sweep point needs for its metrics.

    The parts write to it as to a CaptureWriter (raw datagrams are not kept), so the metrics of an
    in-process flight come from the very samples a capture file would hold: each record's values are
    packed with the file's own struct (the same doubles, the same refusal of a wrong count) into one
    growing buffer per channel, its time into an int64 array. That costs no more a record than a
    tuple in a list, takes a quarter of the memory, and needs no conversion at the end (a 26 s flight's
    channels took ~50 ms to turn from tuples into arrays).
    """

    keeps_raw = False  # a part with no other reader of its ground telemetry need not build it

    def __init__(self) -> None:
        self._channels: dict[str, int] = {}
        self._fields: dict[int, tuple[str, ...]] = {}
        self._rows: dict[int, tuple[struct.Struct, bytearray, array]] = {}
        self.dropped = 0

    def channel(self, name: str, kind: str = "mavlink", fields: tuple[str, ...] = ()) -> int:
        cid = self._channels.setdefault(name, len(self._channels) + 1)
        if kind == "floats" and cid not in self._rows:
            self._fields[cid] = tuple(fields)
            self._rows[cid] = (struct.Struct(f"<{len(fields)}d"), bytearray(), array("q"))
        return cid

    def raw(self, cid: int, time_us: int, payload: bytes) -> None:
        return None

    def floats(self, cid: int, time_us: int, values: Iterable[float]) -> None:
        packing, data, times = self._rows[cid]
        payload = packing.pack(*values)  # a wrong count raises before anything is kept, as CaptureWriter's
        try:
            times.append(time_us)
        except (TypeError, OverflowError):  # a stamp beyond int64, or not an int: CaptureWriter's clamp
            times.append(_clamped_stamp(time_us))
        data += payload

    def arrays(self, name: str):
        """(fields, time_us int64 (n,), values float64 (n, len(fields))) of a float channel as numpy
        arrays of their own (the capture can go on growing); no fields and no rows if never declared."""
        import numpy as np

        cid = self._channels.get(name)
        if cid is None or cid not in self._fields:
            return (), np.zeros(0, dtype=np.int64), np.zeros((0, 0))
        fields, (_, data, times) = self._fields[cid], self._rows[cid]
        values = np.frombuffer(data, dtype="<f8").astype(np.float64).reshape(len(times), len(fields))
        return fields, np.array(times, dtype=np.int64), values

    def flush(self) -> None:
        return None

    def close(self) -> None:
        return None


class CaptureReader:
    """Reads complete records from a capture that may still be growing (QSCAP2 or QSCAP1)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._f = None
        self._buf = b""
        self._v1 = False
        self.channels: dict[int, Channel] = {}
        self._structs: dict[int, struct.Struct] = {}
        self.records = 0  # records read, declarations included
        self.offset = 0  # file offset just past the last record read
        self.skipped_declarations = 0  # declarations whose JSON could not be used
        self.error: str | None = None  # why reading stopped before the end, if it did

    def _open(self) -> bool:
        if self._f is None:
            try:
                self._f = open(self.path, "rb")
            except FileNotFoundError:
                return False
            magic = self._f.read(len(MAGIC))
            if len(magic) < len(MAGIC) and (MAGIC.startswith(magic) or MAGIC_V1.startswith(magic)):
                self._f.close()  # not written yet: try again on the next call
                self._f = None
                return False
            if magic not in (MAGIC, MAGIC_V1):
                self._f.close()
                self.error = f"{self.path}: not a quadsitl capture (starts with {magic!r})"
                return False
            self._v1 = magic == MAGIC_V1
            self.offset = len(magic)
        return True

    @property
    def tail_bytes(self) -> int:
        """Bytes after the last complete record: a record still being written, or cut by a kill."""
        return len(self._buf)

    def _stop(self, pos: int, reason: str) -> None:
        self.error = (f"{self.path}: {reason} at byte {self.offset + pos}; "
                      f"read the {self.records} records before it")

    def _declare(self, payload: bytes) -> None:
        """Channel 0: learn a channel, or skip a declaration that is not one."""
        try:
            meta = json.loads(payload)
            ch = Channel(int(meta["id"]), str(meta["name"]), str(meta["kind"]), tuple(str(f) for f in meta["fields"]))
            if ch.id <= 0 or ch.kind not in ("mavlink", "floats"):
                raise ValueError(ch)
        except (ValueError, KeyError, TypeError, AttributeError, RecursionError):
            self.skipped_declarations += 1
            return
        self.channels[ch.id] = ch
        if ch.kind == "floats":
            self._structs[ch.id] = struct.Struct(f"<{len(ch.fields)}d")

    def read(self) -> Iterator[tuple[Channel, int, bytes]]:
        """(channel, time_us, payload) for every complete record not yet read."""
        if self.error is not None or not self._open():
            return
        self._buf += self._f.read()
        buf = self._buf
        pos = 0
        n = len(buf)
        v1 = self._v1
        head_s = _HEAD_V1 if v1 else _HEAD
        head = head_s.size
        crc32 = zlib.crc32
        view = memoryview(buf)
        try:
            while pos + head <= n:
                if v1:
                    length, cid, t = head_s.unpack_from(buf, pos)
                else:
                    length, cid, t, crc = head_s.unpack_from(buf, pos)
                if length > MAX_PAYLOAD or (cid and cid not in self.channels):
                    self._stop(pos, f"record of {length} bytes on undeclared channel {cid}"
                               if length <= MAX_PAYLOAD else f"record of impossible length {length}")
                    break
                end = pos + head + length
                if end > n:
                    break  # not complete yet (or cut by a kill)
                if not v1 and crc32(view[pos + head:end], crc32(view[pos:pos + 16])) != crc:
                    self._stop(pos, "bad CRC")
                    break
                payload = buf[pos + head:end]
                if cid == 0:
                    self._declare(payload)
                else:
                    st = self._structs.get(cid)
                    if st is not None and st.size != length:
                        self._stop(pos, f"float record of {length} bytes on a {st.size}-byte channel {cid}")
                        break
                pos = end
                self.records += 1
                if cid:
                    yield self.channels[cid], t, payload
        finally:
            view.release()
            self.offset += pos
            if self.error is not None:
                self._buf = b""
                self.close()
            else:
                self._buf = buf[pos:]

    def floats(self, ch: Channel, payload: bytes) -> tuple[float, ...]:
        return self._structs[ch.id].unpack(payload)

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
