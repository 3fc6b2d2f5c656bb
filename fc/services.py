"""The fc's MAVLink services on the ground link: parameters and commands (PX4's behaviour).

Each service takes a decoded message and returns the packets to answer with; the server sends them.

- Parameters (MAVLink parameter protocol): PARAM_REQUEST_LIST answers every parameter with a constant
  param_count and index 0..n-1; PARAM_REQUEST_READ by id or index; PARAM_SET always answers with
  PARAM_VALUE, the new value or, when refused, the old one, plus a STATUSTEXT saying why. Values are
  encoded bytewise (PX4's MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): an INT32 parameter travels as
  the float whose bytes are the integer's. A change goes through `FlightComputer.set_param` (so the gain
  check runs again) and is saved to the parameter file, which is read back at start.
- Commands: every COMMAND_LONG / COMMAND_INT gets exactly one COMMAND_ACK; a command nobody handles gets
  MAV_RESULT_UNSUPPORTED; a resent duplicate of an accepted command with an effect (same sender, command
  and parameters within 1.5 s, as MAVSDK retries, with no other command from that sender in between) is
  acknowledged again and not run twice; a request (REQUEST_MESSAGE, SET_MESSAGE_INTERVAL, ...) is
  answered every time, since MAVSDK asks for AUTOPILOT_VERSION twice within 60 ms and wants both. A
  handler that raises answers MAV_RESULT_FAILED (a bug, logged with its traceback), never stops the fc. A refused command changed nothing, so sending it again (say, take-off once
  armed) runs it again; arm, disarm, arm runs all three.
"""

from __future__ import annotations

import json
import logging
import struct
from pathlib import Path
from typing import Callable

from quadsitl.common.config import ConfigError
from quadsitl.common.fastmav import FastPacker
from quadsitl.common.mav import mavlink
from quadsitl.common.ratelog import Throttle, wire_text

log = logging.getLogger("quadsitl.fc")

_F32 = struct.Struct("<f")
_I32 = struct.Struct("<i")
RESTART_PARAMS = frozenset({"LOOP_RATE", "EST_ATT_GAIN", "EST_MAG_DECL"})  # read once, at start (saved now)
DUPLICATE_WINDOW_US = 1_500_000  # MAVSDK retries three times at 0.5 s


def encode_param(kind: str, value: float) -> tuple[float, int]:
    """(wire value, MAV_PARAM_TYPE) of a parameter, INT32 bytewise."""
    if kind == "int":
        return _F32.unpack(_I32.pack(int(value)))[0], mavlink.MAV_PARAM_TYPE_INT32
    return float(value), mavlink.MAV_PARAM_TYPE_REAL32


def decode_param(kind: str, wire: float, wire_type: int) -> float:
    """The value a PARAM_SET carries (bytewise INT32, or a plain float)."""
    if kind == "int" and wire_type in (mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT32,
                                       mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_INT8,
                                       mavlink.MAV_PARAM_TYPE_UINT8, mavlink.MAV_PARAM_TYPE_UINT16):
        return float(_I32.unpack(_F32.pack(wire))[0])
    return float(wire)


def param_id(raw) -> str:
    """A param_id field as text (pymavlink gives str; NUL padding removed)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\0", 1)[0]


class ParamService:
    def __init__(self, fc, packer: FastPacker, store_path: str | Path | None = None,
                 throttle: Throttle | None = None) -> None:
        self.fc = fc
        self.packer = packer
        self.store_path = Path(store_path) if store_path else None
        self.throttle = throttle or Throttle(log)
        self.refused = 0
        self.stored: dict[str, float] = {}  # what the file holds: loaded ones and accepted PARAM_SETs only
        self.load()

    def load(self) -> None:
        """Apply the saved parameters (they win over the scenario's, as PX4's stored ones do)."""
        if self.store_path is None or not self.store_path.exists():
            return
        try:
            saved = json.loads(self.store_path.read_text())
        except (OSError, ValueError) as exc:
            log.error("parameter file %s unreadable (%s): ignored", self.store_path, exc)
            return
        if not isinstance(saved, dict):
            log.error("parameter file %s: expected an object of NAME: value, got %s: ignored", self.store_path,
                      type(saved).__name__)
            return
        for name, value in saved.items():
            try:
                self.fc.set_param(name, value)
                self.stored[name] = self.fc.params[name]
            except ConfigError as exc:
                log.error("parameter file %s: %s: ignored", self.store_path, exc)

    def save(self, name: str) -> None:
        """Store an accepted change (with what the file held): written whole, then renamed, so a crash
        never leaves half a file. Not fsynced: this runs in the control loop, and a sync can take tens of ms."""
        self.stored[name] = self.fc.params[name]
        if self.store_path is None:
            return
        tmp = self.store_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.stored, indent=1, sort_keys=True))
        tmp.replace(self.store_path)

    def value_packet(self, index: int) -> bytes:
        schema = self.fc.params.schema
        p = schema[index]
        wire, wire_type = encode_param(p.kind, self.fc.params[p.name])
        return self.packer.pack("PARAM_VALUE", p.name.encode(), wire, wire_type, len(schema), index)

    def handle(self, msg) -> list[bytes]:
        t = msg.get_type()
        if t == "PARAM_REQUEST_LIST":
            return [self.value_packet(i) for i in range(len(self.fc.params.schema))]
        if t == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                return [self.value_packet(msg.param_index)] if msg.param_index < len(self.fc.params.schema) else []
            name = param_id(msg.param_id)
            return [self.value_packet(self.fc.params.index(name))] if name in self.fc.params.by_name else []
        if t == "PARAM_SET":
            return self._set(msg)
        return []

    def _set(self, msg) -> list[bytes]:
        name = param_id(msg.param_id)
        p = self.fc.params.by_name.get(name)
        if p is None:
            self.refused += 1
            self.throttle("param_unknown", "PARAM_SET %s: unknown parameter", wire_text(name))
            return [self._text(mavlink.MAV_SEVERITY_WARNING, f"param {name!r}: unknown")]
        value = decode_param(p.kind, msg.param_value, msg.param_type)
        try:
            check = self.fc.set_param(name, value)
        except ConfigError as exc:
            self.refused += 1
            self.throttle("param_refused", "PARAM_SET refused: %s", exc)
            return [self.value_packet(self.fc.params.index(name)), self._text(mavlink.MAV_SEVERITY_WARNING, f"param {exc}")]
        self.save(name)
        out = [self.value_packet(self.fc.params.index(name))]
        if name in RESTART_PARAMS:
            out.append(self._text(mavlink.MAV_SEVERITY_NOTICE, f"param {name}: applies after a restart"))
        if not check.ok:
            out.append(self._text(mavlink.MAV_SEVERITY_WARNING, check.warning))
        return out

    def _text(self, severity: int, text: str) -> bytes:
        return self.packer.pack("STATUSTEXT", severity, text.encode()[:50])


Handler = Callable[[object], "int | tuple[int, list[bytes]]"]  # -> MAV_RESULT, or it and what follows the ACK


class CommandService:
    def __init__(self, packer: FastPacker, throttle: Throttle | None = None) -> None:
        self.packer = packer
        self.throttle = throttle or Throttle(log)
        self.failed = 0
        self.handlers: dict[int, Handler] = {}
        self.idempotent: set[int] = set()  # commands a resend simply runs again (requests for messages)
        self._recent: dict[tuple, tuple[int, int]] = {}  # key -> (result, time_us)
        self.unsupported = 0
        self.duplicates = 0

    def register(self, command: int, handler: Handler, idempotent: bool = False) -> None:
        self.handlers[command] = handler
        if idempotent:
            self.idempotent.add(command)

    @staticmethod
    def _key(msg, src: tuple[int, int]) -> tuple:
        if msg.get_type() == "COMMAND_LONG":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        else:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z, msg.frame)
        # NaN != NaN: compare parameters by their bits, so MAVSDK's all-NaN takeoff dedups too
        return (src, msg.command, tuple(_F32.pack(v) if isinstance(v, float) else v for v in params))

    def handle(self, msg, src: tuple[int, int], now_us: int) -> list[bytes]:
        """Exactly one COMMAND_ACK for the command (and any duplicate of it)."""
        self._recent = {k: v for k, v in self._recent.items() if now_us - v[1] < DUPLICATE_WINDOW_US}
        key = self._key(msg, src)
        extra: list[bytes] = []
        if key in self._recent and msg.command not in self.idempotent:
            self.duplicates += 1
            result = self._recent[key][0]
        else:
            handler = self.handlers.get(msg.command)
            if handler is None:
                self.unsupported += 1
                result = mavlink.MAV_RESULT_UNSUPPORTED
            else:
                try:
                    result = handler(msg)
                    if isinstance(result, tuple):
                        result, extra = result
                except (ValueError, ConfigError) as exc:
                    self.throttle("command_denied", "command %d refused: %s", msg.command, exc)
                    result = mavlink.MAV_RESULT_DENIED
                except Exception:  # a bug in a handler: answer FAILED, keep flying
                    self.failed += 1
                    if self.failed == 1:
                        log.exception("command %d: handler raised; answered FAILED", msg.command)
                    self.throttle("command_failed", "command %d: handler raised; answered FAILED", msg.command)
                    result = mavlink.MAV_RESULT_FAILED
            if msg.command not in self.idempotent:  # a new command from this sender: its earlier ones are done
                self._recent = {k: v for k, v in self._recent.items() if k[0] != src}
            if result in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS) \
                    and msg.command not in self.idempotent:
                self._recent[key] = (result, now_us)  # a refusal changed nothing: a resend may run again
        return [self.packer.pack("COMMAND_ACK", msg.command, result, 0, 0, src[0], src[1]), *extra]
