"""Captures -> one MCAP per run: JSON messages with a JSON Schema per message type (Foxglove-ready).

Every MAVLink message of every captured link becomes a message on topic `/<link>/<MESSAGE>` (one
channel per message type and link), JSON-encoded from pymavlink's field names, with schema
`mavlink.<MESSAGE>`. Float channels (`/fc/internals`, `/plant/truth`, `/fc/loop`) become JSON objects
of their named fields. log_time and publish_time are simulation time in nanoseconds.

JSON has no NaN or infinity: every non-finite float (NaN, +inf, -inf), in MAVLink fields and arrays
and in float channels alike, is written as null, and the schemas say so (`["number", "null"]`).
Stamps are clamped into MCAP's unsigned 64-bit nanoseconds, so no value a part records can stop the
log. A capture that stops early (a record cut by a kill, or bytes that are no record) is converted up
to that point and named in `problems()`.

The writer closes a chunk every `flush_every` messages, so a run killed half way leaves a file
that reads back up to its last chunk (`read_mcap(..., tolerate_truncation=True)`).
"""

from __future__ import annotations

import json
import math
import signal
import struct
from pathlib import Path
from typing import Iterator

from mcap.writer import CompressionType, Writer

from quadsitl.common.capture import CaptureReader, Channel
from quadsitl.common.fastmav import FrameSplitter, frame_payload, spec_of
from quadsitl.common.mav import mavlink

_NUMBER = ["number", "null"]  # null: a non-finite float
_JSON_TYPES = {
    "float": _NUMBER, "double": _NUMBER, "char": "string",
    "int8_t": "integer", "uint8_t": "integer", "int16_t": "integer", "uint16_t": "integer",
    "int32_t": "integer", "uint32_t": "integer", "int64_t": "integer", "uint64_t": "integer",
    "uint8_t_mavlink_version": "integer",
}


def mavlink_schema(name: str) -> dict:
    """JSON Schema of a MAVLink message type, from pymavlink's definitions."""
    cls = mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{name}")]
    props = {}
    for fname, ftype in zip(cls.fieldnames, cls.fieldtypes):
        wire_index = cls.ordered_fieldnames.index(fname)
        length = cls.array_lengths[wire_index]
        base = _JSON_TYPES.get(ftype, _NUMBER)
        if length and ftype != "char":
            props[fname] = {"type": "array", "items": {"type": base}, "minItems": length, "maxItems": length}
        else:
            props[fname] = {"type": base}
    return {"title": f"mavlink.{name}", "type": "object", "properties": props,
            "description": f"MAVLink {name} (id {cls.id}), fields as pymavlink names them"}


def floats_schema(name: str, fields: tuple[str, ...]) -> dict:
    return {"title": name, "type": "object", "properties": {f: {"type": _NUMBER} for f in fields}}


_dumps = json.JSONEncoder(check_circular=False, allow_nan=False).encode
_MAX_NS = (1 << 64) - 1
_isfinite = math.isfinite
_HIL_STATE_QUATERNION = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION


class _Null:
    """Formats as JSON's null under %r: what a template writes for a non-finite float."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "null"


_NULL = _Null()


class _JsonForm:
    """How one MAVLink type becomes its JSON text: for a type of numbers only, `template % flat_fields` (the
    keys in wire order, as `_asdict` gives them; repr of an int or a finite float is what the JSON encoder
    writes, and a non-finite float is written null); for a type with text, the decoded message through
    `json_value` and the encoder."""

    def __init__(self, spec) -> None:
        self.spec = spec
        self.name = spec.cls.msgname
        items = []
        for fname, (_, count, is_char) in zip(spec.cls.ordered_fieldnames, spec.plan):
            if is_char:
                items = None  # text: decoded, then encoded by json
                break
            items.append(f'"{fname}": ' + (f"[{', '.join(['%r'] * count)}]" if count != 1 else "%r"))
        self.template = None if items is None else "{" + ", ".join(items) + "}"

    def text(self, payload: bytes) -> str:
        if self.template is not None:
            flat = self.spec.unpack_flat(payload)
            if _isfinite(sum(flat)):  # all finite (or huge ones whose sum overflows: then checked one by one)
                return self.template % flat
            return self.template % tuple(x if _isfinite(x) else _NULL for x in flat)
        return _dumps({k: json_value(v) for k, v in self.spec.unpack(payload)._asdict().items()})


def json_value(v):
    """A MAVLink field value as JSON can hold it: non-finite floats -> None, bytes -> text, arrays -> lists."""
    if isinstance(v, float):
        return v if _isfinite(v) else None
    if isinstance(v, (tuple, list)):  # (a finite float or an int as it is: one call less per element)
        return [x if type(x) is int or (type(x) is float and _isfinite(x)) else json_value(x) for x in v]
    if isinstance(v, (bytes, bytearray)):
        return bytes(v).decode("ascii", "replace")
    return v


class McapRecorder:
    """Follows capture files and appends their records to an MCAP file."""

    def __init__(self, path: str | Path, captures: list[str | Path], flush_every: int = 4000,
                 foxglove: bool = True, live=None) -> None:
        """`foxglove`: add Foxglove's well-known channels (tools/foxglove_view.py); `live`: a sink that also gets
        every message as it is written (tools/foxglove_live.py serves them over Foxglove's WebSocket)."""
        self.path = Path(path)
        self._file = open(self.path, "wb")
        self.writer = Writer(self._file, chunk_size=1 << 20, compression=CompressionType.ZSTD)
        self.writer.start(profile="", library="quadsitl")
        self.readers = [CaptureReader(p) for p in captures]
        self.splitter = FrameSplitter()  # datagrams -> checked frames; each type's JSON form below
        self._forms: dict[int, _JsonForm] = {}
        self._mavlink_cids: dict[tuple[str, int], int] = {}  # (link, message id) -> channel
        self.channels: dict[str, int] = {}
        self.schemas: dict[str, int] = {}
        self.messages = 0
        self.bad = 0
        self._since_flush = 0
        self.flush_every = flush_every
        self._templates: dict[int, str] = {}
        self.live = live
        self._channel_info: dict[int, tuple[str, str, str, bytes]] = {}  # cid -> topic, encoding, schema name, schema
        self.view = None
        if foxglove:
            from quadsitl.tools.foxglove_view import FoxgloveView

            self.view = FoxgloveView(self._foxglove)

    def _channel(self, topic: str, schema_name: str, schema) -> int:
        """Channel id of a topic, registering it (and its schema, built by `schema()`) the first time."""
        cid = self.channels.get(topic)
        if cid is None:
            sid = self.schemas.get(schema_name)
            if sid is None:
                sid = self.writer.register_schema(schema_name, "jsonschema", json.dumps(schema()).encode())
                self.schemas[schema_name] = sid
            cid = self.writer.register_channel(topic, "json", sid)
            self.channels[topic] = cid
            if self.live is not None:
                self._channel_info[cid] = (topic, "json", schema_name, json.dumps(schema()).encode())
        return cid

    def _foxglove(self, out) -> None:
        """One Foxglove message (protobuf, the SDK's schema) onto its channel."""
        cid = self.channels.get(out.topic)
        if cid is None:
            sid = self.schemas.get(out.schema_name)
            if sid is None:
                sid = self.schemas[out.schema_name] = self.writer.register_schema(out.schema_name, "protobuf", out.schema)
            cid = self.channels[out.topic] = self.writer.register_channel(out.topic, "protobuf", sid)
            self._channel_info[cid] = (out.topic, "protobuf", out.schema_name, out.schema)
        self._emit(cid, out.time_us, out.data)

    def _emit(self, cid: int, time_us: int, data: bytes) -> None:
        t = min(max(0, time_us) * 1000, _MAX_NS)
        self.writer.add_message(cid, log_time=t, publish_time=t, data=data, sequence=self.messages & 0xFFFFFFFF)
        if self.live is not None:
            self.live(self._channel_info[cid], t, data)
        self.messages += 1
        self._since_flush += 1
        if self._since_flush >= self.flush_every:
            self.flush()

    def _mavlink(self, ch: Channel, time_us: int, payload: bytes) -> None:
        splitter = self.splitter
        dropped = splitter.dropped
        frames = splitter.frames(bytes(payload))
        self.bad += splitter.dropped - dropped
        for frame in frames:
            mid, body = frame_payload(frame)
            form = self._forms.get(mid)
            if form is None:
                form = self._forms[mid] = _JsonForm(spec_of(mid))
            cid = self._mavlink_cids.get((ch.name, mid))
            if cid is None:
                name = form.name
                cid = self._mavlink_cids[(ch.name, mid)] = self._channel(
                    f"/{ch.name}/{name}", f"mavlink.{name}", lambda: mavlink_schema(name))
            self._emit(cid, time_us, form.text(body).encode())
            if self.view is not None and mid == _HIL_STATE_QUATERNION and ch.name == "sim/plant_to_fc":
                self.view.state_message(form.spec.unpack(body), time_us)

    def poll(self) -> int:
        """Convert whatever the captures hold now; returns how many messages were written."""
        before = self.messages
        for r in self.readers:
            for ch, t, payload in r.read():
                if ch.kind == "mavlink":
                    self._mavlink(ch, t, payload)
                else:
                    values = r.floats(ch, payload)
                    topic = f"/{ch.name}"
                    cid = self.channels.get(topic)
                    if cid is None:
                        cid = self._channel(topic, ch.name, lambda: floats_schema(ch.name, ch.fields))
                        self._templates[cid] = "{" + ", ".join(f'"{f}": %r' for f in ch.fields) + "}"
                    if _isfinite(sum(values)):  # all finite (a sum of huge ones may overflow: the slow path then)
                        text = self._templates[cid] % values  # repr of a finite float is valid JSON
                    else:
                        text = _dumps({f: (v if _isfinite(v) else None) for f, v in zip(ch.fields, values)})
                    self._emit(cid, t, text.encode())
                    if self.view is not None:
                        if ch.name == "plant/truth":
                            self.view.truth(ch.fields, values, t)
                        elif ch.name == "fc/internals":
                            self.view.internals(ch.fields, values, t)
        return self.messages - before

    def poll_held(self) -> int:
        """poll() with SIGINT and SIGTERM held until it returns: a Ctrl-C (raised as KeyboardInterrupt by
        `up`'s and `fly`'s handlers) then lands between polls, never inside a message being written."""
        mask = getattr(signal, "pthread_sigmask", None)
        if mask is None:  # no signal masks here (Windows): as poll()
            return self.poll()
        old = mask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        try:
            return self.poll()
        finally:
            mask(signal.SIG_SETMASK, old)

    def problems(self) -> list[str]:
        """Why a capture was not read to its end: corrupt records (reading stopped there) or a cut tail."""
        out = [r.error for r in self.readers if r.error]
        for r in self.readers:
            if r.error is None and r.tail_bytes:
                out.append(f"{r.path}: last record cut short ({r.tail_bytes} bytes dropped), as a killed writer leaves it")
        return out

    def flush(self) -> None:
        """Close the open chunk and push it to disk (what a killed run keeps)."""
        self.writer.flush()
        self._since_flush = 0

    def abandon(self) -> None:
        """Write nothing: close and remove the MCAP (the captures stay; `quadsitl mcap` rebuilds it)."""
        self._file.close()
        for r in self.readers:
            r.close()
        Path(self._file.name).unlink(missing_ok=True)
        self.messages = 0

    def finish(self) -> None:
        self.poll()
        if self.view is not None:
            self.view.finish()
        self.writer.finish()
        self._file.close()
        for r in self.readers:
            r.close()


def read_mcap(path: str | Path, tolerate_truncation: bool = False) -> Iterator[tuple[str, int, dict]]:
    """(topic, log_time ns, message) of every message; with tolerate_truncation, a cut file reads to its last chunk."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader, make_reader

    with open(path, "rb") as f:
        if not tolerate_truncation:
            for _schema, channel, message in make_reader(f).iter_messages():
                yield channel.topic, message.log_time, _decoded(channel, message.data)
            return
        try:
            for _schema, channel, message in NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False):
                yield channel.topic, message.log_time, _decoded(channel, message.data)
        except (McapError, struct.error, EOFError):
            return


def _decoded(channel, data: bytes):
    """A JSON channel's message as a dict; a protobuf one (Foxglove's schemas) as its bytes."""
    return json.loads(data) if channel.message_encoding == "json" else bytes(data)
