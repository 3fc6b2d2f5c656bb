"""A lean MAVLink 2 framer for the sim link's hot path, built on pymavlink's own message definitions.

pymavlink's parser walks bytes through a state machine and builds a full message object per packet
(about 10 us each here); lockstep pays that on every frame. This module packs and splits MAVLink 2
frames itself, checks each CRC (with pymavlink's CRC-extra table and the fastcrc routine pymavlink
uses), and unpacks payloads with pymavlink's generated struct formats into small named tuples whose
fields have pymavlink's names. Messages without a fast decoder are handed to pymavlink's `decode`,
so every message type still works. MAVLink 1 frames are framed and checked the same way.

Bad CRCs, truncated frames and junk are returned as `BadData` (counted by the caller, never raised).

The framing itself (trim, header and CRC when packing; the scan for start bytes, lengths and CRCs when
parsing, and the decoding of the lazy and skipped types and of the fast ones without a char field) has a
C twin, common/_framing.c, that makes the same decisions byte for byte and builds the same objects; the
Python below is the reference and runs where the C was not built (common/native.py).
"""

from __future__ import annotations

import struct
from collections import namedtuple
from typing import Any, Iterable

from quadsitl.common.mav import mavlink
from quadsitl.common.native import optional_extension, wanted

_framing = optional_extension("quadsitl.common._framing")

try:  # the fast CRC pymavlink itself uses when present
    from fastcrc.crc16 import mcrf4xx as _crc
except ImportError:  # pragma: no cover - pymavlink's pure-Python fallback
    def _crc(data: bytes, crc: int = 0xFFFF) -> int:
        c = mavlink.x25crc()
        c.crc = crc
        c.accumulate(data)
        return c.crc

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
STX_V2 = 0xFD
STX_V1 = 0xFE


class BadData:
    """Bytes that are not a valid packet."""

    __slots__ = ("data", "reason")

    def __init__(self, data: bytes, reason: str) -> None:
        self.data, self.reason = data, reason

    def get_type(self) -> str:
        return "BAD_DATA"


class Unknown:
    """A well-formed packet whose message id the dialect does not define."""

    __slots__ = ("msgid",)

    def __init__(self, msgid: int) -> None:
        self.msgid = msgid

    def get_type(self) -> str:
        return "UNKNOWN"


class Skipped:
    """A valid packet of a type the reader chose not to decode."""

    __slots__ = ()

    def get_type(self) -> str:
        return "SKIPPED"


SKIPPED = Skipped()


class Lazy:
    """A checked packet whose payload is unpacked only when asked (`decode()`): for messages the
    reader needs later or rarely. `time_usec` is read at once (it is the first wire field of the
    types made lazy here). common/_framing.c makes one as __init__ does (its three slots set)."""

    __slots__ = ("spec", "payload", "time_usec")
    _TIME = struct.Struct("<Q")

    def __init__(self, spec, payload: bytes) -> None:
        self.spec = spec
        self.payload = payload
        self.time_usec = self._TIME.unpack_from(payload + bytes(8))[0] if len(payload) < 8 else \
            self._TIME.unpack_from(payload)[0]

    def get_type(self) -> str:
        return self.spec.cls.msgname

    def decode(self):
        return self.spec.unpack(self.payload)


class _Spec:
    """Per message type: pymavlink's class and, for fast types, a tuple builder."""

    def __init__(self, cls) -> None:
        self.cls = cls
        self.crc_extra = cls.crc_extra
        self.crc_extra_byte = bytes((cls.crc_extra,))
        self.size = cls.unpacker.size
        self.unpacker = cls.unpacker
        names = list(cls.ordered_fieldnames)  # wire order; array_lengths is in wire order too
        types = [cls.fieldtypes[cls.fieldnames.index(n)] for n in names]  # fieldtypes: declaration order
        self.plan = []  # (start, count, is_char) in the flat unpacked tuple, per wire-ordered field
        pos = 0
        for length, ftype in zip(cls.array_lengths, types):
            is_array = bool(length) and ftype != "char"
            self.plan.append((pos, length if is_array else 1, ftype == "char"))
            pos += length if is_array else 1
        self.has_arrays = any(c != 1 or ch for _, c, ch in self.plan)
        self.tuple_type = tt = namedtuple(cls.msgname.lower(), names)
        # a generated builder: T(f[0], f[1:5], f[5], ...) is several times faster than a generator
        parts = []
        for start, count, is_char in self.plan:
            if count != 1:
                parts.append(f"f[{start}:{start + count}]")
            elif is_char:
                parts.append(f"f[{start}].split(b'\\0', 1)[0].decode('ascii', 'replace')")
            else:
                parts.append(f"f[{start}]")
        # (tuple.__new__ as namedtuple's own _make does, without its Python-level __new__ and _make frames)
        self.build = eval(f"lambda f: N(T, ({', '.join(parts)},))", {"N": tuple.__new__, "T": tt})  # noqa: S307 - our own code
        self.tuple_type.get_type = lambda _self, _n=cls.msgname: _n
        self.tuple_type.msgname = cls.msgname
        # declaration order -> wire order for packing
        self.pack_order = [cls.fieldnames.index(n) for n in names]
        self.array_fields = {cls.fieldnames.index(n) for n, (_, c, _) in zip(names, self.plan) if c != 1}
        # pymavlink's own defaults for trailing (extension) fields, e.g. HEARTBEAT.mavlink_version = 3
        import inspect

        encode = getattr(mavlink.MAVLink, f"{cls.msgname.lower()}_encode")
        params = list(inspect.signature(encode).parameters.values())[1:]
        self.defaults = [p.default for p in params]
        args = ", ".join(f"*v[{i}]" if i in self.array_fields else f"v[{i}]" for i in self.pack_order)
        self.pack_payload = eval(f"lambda v: P({args})", {"P": cls.unpacker.pack})  # noqa: S307

    def unpack_flat(self, payload: bytes) -> tuple:
        """The payload's wire fields as one flat tuple (array elements in line, char fields as bytes)."""
        if len(payload) < self.size:
            payload = payload + bytes(self.size - len(payload))  # MAVLink 2 trims trailing zeros
        return self.unpacker.unpack_from(payload)

    def unpack(self, payload: bytes):
        flat = self.unpack_flat(payload)
        if not self.has_arrays:
            return _new_tuple(self.tuple_type, flat)  # _make's tuple.__new__ (the format gives every field)
        return self.build(flat)


_new_tuple = tuple.__new__
_SPECS: dict[int, _Spec] = {}
_CRC_EXTRAS: dict[int, int] = {mid: cls.crc_extra for mid, cls in mavlink.mavlink_map.items()}  # what C checks by


def _spec(msgid: int) -> _Spec | None:
    s = _SPECS.get(msgid)
    if s is None:
        cls = mavlink.mavlink_map.get(msgid)
        if cls is None:
            return None
        s = _SPECS[msgid] = _Spec(cls)
    return s


def msg_id(name: str) -> int:
    return getattr(mavlink, f"MAVLINK_MSG_ID_{name}")


def wire_struct(name: str, fields: tuple[str, ...]) -> struct.Struct:
    """pymavlink's struct of message `name`'s payload, for a hot path that packs it at once (then `frame`s it),
    once its wire order is checked to be `fields`: a dialect that orders them otherwise fails at import."""
    cls = mavlink.mavlink_map[msg_id(name)]
    if tuple(cls.ordered_fieldnames) != tuple(fields):
        raise ValueError(f"{name}: the wire order is {cls.ordered_fieldnames}, not {list(fields)}")
    return cls.unpacker


_BY_NAME: dict[str, tuple[int, _Spec]] = {}


def _named(name: str) -> tuple[int, _Spec]:
    hit = _BY_NAME.get(name)
    if hit is None:
        mid = msg_id(name)
        hit = _BY_NAME[name] = (mid, _spec(mid))
    return hit


class FastPacker:
    """Packs messages as MAVLink 2 with its own sequence counter (`use_c` False: the Python framing)."""

    def __init__(self, system: int, component: int, use_c: bool | None = None) -> None:
        self.system, self.component = system, component
        self.seq = 0
        self.use_c = wanted(_framing) and (use_c is None or use_c)

    def pack(self, name: str, *values: Any) -> bytes:
        """Pack message `name` from its fields in pymavlink's declaration order (arrays as lists)."""
        mid, spec = _BY_NAME.get(name) or _named(name)  # (the call only the first time)
        if len(values) < len(spec.defaults):
            values = values + tuple(spec.defaults[len(values):])
        return self._frame(mid, spec, spec.pack_payload(values))

    def frame(self, name: str, payload: bytes) -> bytes:
        """A message `name` whose payload is already packed (full length, wire order), framed as pack frames it."""
        mid, spec = _BY_NAME.get(name) or _named(name)
        return self._frame(mid, spec, payload)

    def _frame(self, mid: int, spec: _Spec, payload: bytes) -> bytes:
        if self.use_c:
            frame = _framing.frame_v2(payload, self.seq, self.system, self.component, mid, spec.crc_extra)
            if frame is not None:  # None: not bytes, or a header field out of range (struct.pack below refuses it)
                self.seq = (self.seq + 1) & 0xFF
                return frame
        n = len(payload)
        while n > 1 and payload[n - 1] == 0:
            n -= 1
        header = _HEADER.pack(STX_V2, n, 0, 0, self.seq, self.system, self.component, mid & 0xFFFF, mid >> 16)
        self.seq = (self.seq + 1) & 0xFF
        body = header + payload[:n]
        crc = _crc(spec.crc_extra_byte, _crc(body[1:], 0xFFFF))
        return body + _CRC.pack(crc)


class FastParser:
    """Splits datagrams (or a stream) into decoded messages; `fast` names get named tuples."""

    def __init__(self, fast: Iterable[str] = (), stream: bool = False, skip: Iterable[str] = (),
                 lazy: Iterable[str] = (), use_c: bool | None = None) -> None:
        self.fast = {msg_id(n) for n in fast}
        self.skip = {msg_id(n) for n in skip}  # checked, counted by the caller as Skipped, not decoded
        self.lazy = {msg_id(n) for n in lazy}  # checked; unpacked on demand (see Lazy)
        for mid in self.lazy:
            if mavlink.mavlink_map[mid].ordered_fieldnames[0] != "time_usec":
                raise ValueError(f"{mavlink.mavlink_map[mid].msgname}: lazy types must start with time_usec")
        self.stream = stream
        self._tail = b""
        self._slow = mavlink.MAVLink(None)
        self._slow.robust_parsing = True
        self.use_c = wanted(_framing) and (use_c is None or use_c)
        self._decoders = self._c_decoders() if self.use_c else {}

    def _c_decoders(self) -> dict:
        """What common/_framing.c's split decodes itself, by message id, as `_decode` would (see decode there):
        the fast types but those with a char field (their text is the Python's to decode), the lazy and the
        skipped ones; any other id comes back as a plain tuple for `_decode`."""
        if Lazy.__slots__ != ("spec", "payload", "time_usec"):  # what the C sets, as Lazy.__init__ does
            raise RuntimeError("fastmav.Lazy's slots changed: common/_framing.c makes one with its three")
        out: dict = {mid: (2, SKIPPED) for mid in self.skip}
        for mid in self.lazy:
            out[mid] = (1, Lazy, _SPECS.get(mid) or _spec(mid))
        for mid in self.fast:
            spec = _SPECS.get(mid) or _spec(mid)
            if spec is None:
                out.pop(mid, None)
            elif not any(is_char for _, _, is_char in spec.plan):
                plan = tuple((start, count) for start, count, _ in spec.plan) if spec.has_arrays else None
                out[mid] = (0, spec.tuple_type, spec.unpacker, spec.size, plan)
            else:
                out.pop(mid, None)  # a lazy or skipped entry must not win over fast (_decode's order)
        return out

    def parse(self, data: bytes) -> list:
        """Messages of a datagram (or the next stream chunk), with junk and bad frames as BadData."""
        if self.stream and self._tail:
            data = self._tail + data
            self._tail = b""
        if not self.use_c or type(data) is not bytes:  # a bytearray keeps its type in what the Python returns
            return self._parse_python(data)
        out, pos, raw = _framing.split(data, self.stream, _CRC_EXTRAS, self._decoders)
        if raw:  # junk, unknown ids and the types the C leaves to _decode: (code, ...) tuples
            decode = self._decode
            for k, item in enumerate(out):
                if type(item) is tuple:
                    code = item[0]
                    if code == 2:  # (2, msgid, payload, start, end): its CRC checked
                        out[k] = decode(item[1], item[2], data, item[3], item[4])
                    elif code == 0:  # (0, start, end)
                        out[k] = BadData(data[item[1]:item[2]], "junk")
                    else:  # (1, msgid)
                        out[k] = Unknown(item[1])
        return self._rest(data, pos, out) if pos < len(data) else out

    def _decode(self, mid: int, payload: bytes, data: bytes, pos: int, end: int):
        """What a checked frame (data[pos:end], its payload given) is read as: the reader's choice by id."""
        if mid in self.fast:
            return (_SPECS.get(mid) or _spec(mid)).unpack(payload)  # (the call only the first time)
        if mid in self.lazy:
            return Lazy(_SPECS.get(mid) or _spec(mid), payload)
        if mid in self.skip:
            return SKIPPED
        try:
            return self._slow.decode(bytearray(data[pos:end]))
        except Exception as exc:  # pymavlink raises MAVError, struct.error and others on odd frames
            return BadData(data[pos:end], f"{type(exc).__name__}: {exc}")

    def _rest(self, data: bytes, pos: int, out: list) -> list:
        """After the scan stopped at `pos`: a stream keeps the frame still arriving; a datagram's rest is bad."""
        if pos < len(data):
            if self.stream:
                self._tail = data[pos:]  # a frame still arriving
            else:
                out.append(BadData(data[pos:], "truncated"))
        return out

    def _parse_python(self, data: bytes) -> list:
        """The reference scan (common/_framing.c's split makes the same decisions)."""
        out: list = []
        n = len(data)
        pos = 0
        junk_start = -1

        def junk_until(p: int) -> None:
            nonlocal junk_start
            if junk_start >= 0:
                out.append(BadData(data[junk_start:p], "junk"))
                junk_start = -1

        while pos < n:
            b0 = data[pos]
            if b0 == STX_V2:
                head, crc_skip = 10, 1
            elif b0 == STX_V1:
                head, crc_skip = 6, 1
            else:
                if junk_start < 0:
                    junk_start = pos
                pos += 1
                continue
            if pos + head > n:
                if self.stream:
                    break  # the rest of the header is still to come
                if junk_start < 0:
                    junk_start = pos
                pos += 1
                continue
            mlen = data[pos + 1]
            if b0 == STX_V2:
                signed = data[pos + 2] & 0x01
                end = pos + 12 + mlen + (13 if signed else 0)
                mid = data[pos + 7] | (data[pos + 8] << 8) | (data[pos + 9] << 16)
            else:
                end = pos + 8 + mlen
                mid = data[pos + 5]
            if end > n:
                if self.stream:
                    break  # the rest of the frame is still to come
                if junk_start < 0:  # a datagram holds whole frames: this start byte was junk
                    junk_start = pos
                pos += 1
                continue
            crc_end = pos + head + mlen
            spec = _spec(mid)
            if spec is None:
                # no CRC-extra to check it by: believe it only if another frame (or the end) follows
                if end == n or data[end] in (STX_V1, STX_V2):
                    junk_until(pos)
                    out.append(Unknown(mid))
                    pos = end
                else:
                    if junk_start < 0:
                        junk_start = pos
                    pos += 1
                continue
            crc = _crc(spec.crc_extra_byte, _crc(data[pos + crc_skip:crc_end], 0xFFFF))
            if crc != _CRC.unpack_from(data, crc_end)[0]:
                if junk_start < 0:
                    junk_start = pos
                pos += 1  # resynchronise on the next start byte
                continue
            junk_until(pos)
            out.append(self._decode(mid, data[pos + head:crc_end], data, pos, end))
            pos = end
        junk_until(pos)
        return self._rest(data, pos, out)

    def reset(self) -> None:
        """Forget a partial frame (a stream's peer changed)."""
        self._tail = b""

    @property
    def pending(self) -> bool:
        """Bytes of an incomplete frame are held (stream mode)."""
        return bool(self._tail)

    def resync(self) -> list:
        """A stream stalled on a partial 'frame': its start byte was junk. Drop it and parse the rest.

        (A stray 0xFD with a large length byte would otherwise wait for bytes that never come.)
        """
        if not self._tail:
            return []
        junk, rest = self._tail[:1], self._tail[1:]
        self._tail = b""
        return [BadData(junk, "stalled start byte"), *self.parse(rest)]


def frame_length(data: bytes, pos: int) -> int:
    """Bytes of the MAVLink frame starting at data[pos] (v2 or v1, signature included), from its header."""
    if data[pos] == STX_V2:
        return 12 + data[pos + 1] + (13 if data[pos + 2] & 0x01 else 0)
    return 8 + data[pos + 1]


def frame_payload(frame: bytes) -> tuple[int, bytes]:
    """(message id, payload) of one whole frame, v2 or v1 (as FrameSplitter gives them)."""
    if frame[0] == STX_V2:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16), frame[10:10 + frame[1]]
    return frame[5], frame[6:6 + frame[1]]


def spec_of(msgid: int) -> "_Spec | None":
    """A known message type's definition (pymavlink's class, struct and field plan), or None."""
    return _spec(msgid)


class FrameSplitter:
    """Each checked frame of a known type in a datagram, as its bytes came (signature included), junk, bad
    and unknown frames left out: for logs that keep frames (a .tlog), with nothing decoded.

    The scan is FastParser's (every type skipped), whose items cover the datagram in order: a BadData holds
    its bytes, a frame's length is in its header.
    """

    def __init__(self, use_c: bool | None = None) -> None:
        self._parser = FastParser(skip=[cls.msgname for cls in mavlink.mavlink_map.values()], use_c=use_c)
        self.dropped = 0  # junk runs, bad and unknown frames left out

    def frames(self, data: bytes) -> list[bytes]:
        out: list[bytes] = []
        pos = 0
        for item in self._parser.parse(data):
            kind = type(item)
            if kind is BadData:
                pos += len(item.data)
                self.dropped += 1
                continue
            end = pos + frame_length(data, pos)
            if kind is Unknown:
                self.dropped += 1
            else:
                out.append(data[pos:end])
            pos = end
        return out


def fast_type(name: str) -> type:
    """The named-tuple type FastParser returns for message `name`."""
    return _named(name)[1].tuple_type


def is_bad(msg) -> bool:
    return isinstance(msg, BadData) or (hasattr(msg, "get_msgId") and msg.get_msgId() < 0)


def is_unknown(msg) -> bool:
    return isinstance(msg, Unknown) or msg.get_type() == "UNKNOWN"
