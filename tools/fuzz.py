"""`quadsitl fuzz TARGET`: hostile input on one link of the vehicle, and what it did to the target.

Targets (all loopback only; any other host is refused):

- `ground`: the ground link of a running `quadsitl up`, as a ground station is heard there: UDP from the
  endpoint port the bridge sends to (`--udp HOST:PORT`, bound by the fuzzer, as QGroundControl binds
  14550) and/or a TCP client of the bridge (`--tcp HOST:PORT`). A second, well-formed client (`--monitor
  URL`, tools/groundclient.py) watches the vehicle: LOCAL_POSITION_NED drift from where it was when the
  fuzzing began, heartbeat mode and armed bit, and every parameter before and after (PARAM_REQUEST_LIST).
- `sim-fc`: the plant side toward a running `quadsitl fc`: the fuzzer listens where the fc connects
  (`--listen`, udpin), runs the plant's own Simulator in lockstep (every frame answered as the plant
  does it) and mixes fuzz in between the frames.
- `sim-plant`: the fc side toward a running `quadsitl plant` (`--plant HOST:PORT`): a stand-in fc that
  answers each frame with motors off, plus fuzz.

`--start` makes each target self-contained in a temporary run folder: `ground` runs `quadsitl up`, arms
and takes off a vehicle to `--altitude` through the monitor and fuzzes it while it holds; `sim-fc` runs
`quadsitl fc` against the fuzzer's plant; `sim-plant` runs a plant and an fc in lockstep with the fuzzer
between them (it forwards the fc's traffic and fuzzes the plant). Sim flights then run on without fuzz
until the fc reports the flight done, so the report can say whether it still finished.

What is sent (seeded by `--seed`, bounded by `--count` packets and `--seconds`): random bytes; valid
MAVLink 2 frames of random common-dialect messages with random and extreme field values (NaN, +/-inf,
+/-1e30, 0, integer limits, huge timestamps); the same with a corrupted CRC; truncated and oversized
frames; MAVLink 1 frames; signed frames (random signature); and, for the messages the vehicle acts on
(every MAV_CMD the fc registers, PARAM_SET, missions, offboard setpoints, modes, message requests on the
ground link; HIL_SENSOR, HIL_GPS, ODOMETRY, HIL_STATE_QUATERNION, HIL_ACTUATOR_CONTROLS on the sim link)
extreme values in every field. `--only-invalid` restricts the input to what must not be actionable (junk,
bad CRCs, non-finite or out-of-range values, messages for other systems or components, unknown commands
and modes, stale sim samples), so a hovering vehicle must neither move nor change a mode or parameter.

The report (stdout, and JSON with `--json FILE`): packets by kind, rate, the answers heard (COMMAND_ACK
results, PARAM_VALUE, STATUSTEXT, MISSION_ACK), exits of the processes it started, tracebacks in the run
folder's logs (`--run-dir` for a target started elsewhere), the parts' counters (their stop lines), the
vehicle's drift and mode/armed/parameter changes (ground), and whether the flight finished (sim).
The fuzzer's own source system ids are 2..254 except the monitor's 245: never the vehicle's 1, so the
monitor can tell the vehicle's messages from fuzz the bridge forwards to every ground link.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import math
import random
import re
import select
import shutil
import socket
import struct
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from quadsitl.common.fastmav import FastParser, Lazy, is_bad, is_unknown
from quadsitl.common.fastmav import _crc  # the CRC routine every part uses (fastcrc, or pymavlink's fallback)
from quadsitl.common.mav import codec, mavlink

ROOT = Path(__file__).resolve().parents[1]
NAN, INF = math.nan, math.inf
VEHICLE_SYSTEM = 1
MONITOR_SYSTEM, MONITOR_COMPONENT = 245, 190  # tools/groundclient.py's MAVSDK-like identity
FUZZ_SYSTEMS = [s for s in range(2, 255) if s != MONITOR_SYSTEM]
FRAME_US = 4000  # the default lockstep frame period (250 Hz), for timestamps near "now"

FLOAT_EXTREMES = (NAN, INF, -INF, 1e30, -1e30, 0.0, -0.0, 3.4e38, -3.4e38, 1e-45, 1.0, -1.0)
DOUBLE_EXTREMES = FLOAT_EXTREMES + (1e300, -1e300, 1.7e308)
INVALID_FLOATS = (NAN, INF, -INF, 1e30, -1e30)  # never a meaningful value in any field
NO_NAN_INVALID = (INF, -INF, 1e30, -1e30)  # NaN means "keep / default" in some command params
INT_RANGES = {"B": (0, 255), "b": (-128, 127), "H": (0, 65535), "h": (-32768, 32767), "I": (0, 2**32 - 1),
              "i": (-2**31, 2**31 - 1), "Q": (0, 2**64 - 1), "q": (-2**63, 2**63 - 1)}
_HDR2 = struct.Struct("<BBBBBBBHB")
_HDR1 = struct.Struct("<BBBBBB")
_CRCS = struct.Struct("<H")
_F32 = struct.Struct("<f")
_I32 = struct.Struct("<i")

M = mavlink
GROUND_MESSAGES = ("COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST",
                   "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_INT", "MISSION_REQUEST",
                   "MISSION_REQUEST_LIST", "MISSION_SET_CURRENT", "MISSION_CLEAR_ALL", "MISSION_ACK",
                   "SET_POSITION_TARGET_LOCAL_NED", "SET_MODE", "HEARTBEAT", "TIMESYNC", "PING", "SETUP_SIGNING")
TO_FC_MESSAGES = ("HIL_SENSOR", "HIL_GPS", "ODOMETRY", "HIL_STATE_QUATERNION", "HEARTBEAT", "DEBUG_VECT",
                  "HIL_ACTUATOR_CONTROLS")
TO_PLANT_MESSAGES = ("HIL_ACTUATOR_CONTROLS", "HEARTBEAT", "HIL_SENSOR", "COMMAND_LONG")
# MAV_CMD ids a ground station uses that the fc may not handle (an UNSUPPORTED answer is the right one)
EXTRA_COMMANDS = ("MAV_CMD_DO_SET_HOME", "MAV_CMD_PREFLIGHT_CALIBRATION", "MAV_CMD_DO_MOTOR_TEST",
                  "MAV_CMD_DO_CHANGE_SPEED", "MAV_CMD_NAV_WAYPOINT", "MAV_CMD_DO_FLIGHTTERMINATION",
                  "MAV_CMD_INJECT_FAILURE", "MAV_CMD_REQUEST_PROTOCOL_VERSION")
# commands whose parameters the fc ignores: with any parameters they are valid, so --only-invalid sends
# them only to other systems or components
PARAMLESS_COMMANDS = frozenset(getattr(M, n) for n in (
    "MAV_CMD_NAV_LAND", "MAV_CMD_NAV_RETURN_TO_LAUNCH", "MAV_CMD_MISSION_START", "MAV_CMD_GET_HOME_POSITION",
    "MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES"))


class FuzzError(RuntimeError):
    """The fuzzer could not be set up (bad address, target not there)."""


# ---------------------------------------------------------------------------------------- addresses

def loopback_address(text: str, what: str) -> tuple[str, int]:
    """HOST:PORT (or [v6]:PORT) checked to be loopback; FuzzError says what is wrong."""
    host, sep, port = text.rpartition(":")
    if not sep:
        raise FuzzError(f"{what} {text!r}: expected HOST:PORT")
    host = host.strip("[]") or "127.0.0.1"
    if host == "localhost":
        host = "127.0.0.1"
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        raise FuzzError(f"{what} {text!r}: {host!r} is not an IP address; the fuzzer only talks to loopback "
                        "(127.x.x.x or ::1)") from None
    if not ip.is_loopback:
        raise FuzzError(f"{what} {text!r}: {host} is not a loopback address; the fuzzer refuses to send "
                        "anywhere but 127.x.x.x or ::1")
    try:
        number = int(port)
    except ValueError:
        raise FuzzError(f"{what} {text!r}: port {port!r} is not a number") from None
    if not 0 < number <= 65535:
        raise FuzzError(f"{what} {text!r}: port {number} out of range")
    return host, number


def _family(host: str) -> int:
    return socket.AF_INET6 if ":" in host else socket.AF_INET


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---------------------------------------------------------------------------------------- frames

@dataclass
class MessageSpec:
    """What it takes to pack one message type: wire-order fields (name, struct code, count)."""

    msgid: int
    name: str
    crc_extra: int
    packer: struct.Struct
    fields: list[tuple[str, str, int]]

    @classmethod
    def of(cls, msg_class) -> "MessageSpec":
        tokens = re.findall(r"(\d*)([a-zA-Z])", msg_class.unpacker.format)
        names = list(msg_class.ordered_fieldnames)
        if len(tokens) != len(names):  # pragma: no cover - pymavlink's format is one token per field
            raise ValueError(f"{msg_class.msgname}: format {msg_class.unpacker.format} does not match its fields")
        fields = [(n, code, int(count or 1)) for n, (count, code) in zip(names, tokens)]
        return cls(msg_class.id, msg_class.msgname, msg_class.crc_extra, msg_class.unpacker, fields)

    def has(self, name: str) -> bool:
        return any(f[0] == name for f in self.fields)


SPECS: dict[int, MessageSpec] = {mid: MessageSpec.of(c) for mid, c in sorted(M.mavlink_map.items())}
BY_NAME: dict[str, MessageSpec] = {s.name: s for s in SPECS.values()}
TARGETED = [s for s in SPECS.values() if s.has("target_system")]


def frame_v2(spec: MessageSpec, payload: bytes, system: int, component: int, seq: int, trim: bool = True,
             incompat: int = 0, compat: int = 0, extra: bytes = b"") -> bytes:
    """A MAVLink 2 frame with a correct CRC (trailing zeros trimmed unless trim=False); `extra` follows."""
    n = len(payload)
    if trim:
        while n > 1 and payload[n - 1] == 0:
            n -= 1
    body = _HDR2.pack(0xFD, n, incompat, compat, seq, system, component, spec.msgid & 0xFFFF, spec.msgid >> 16) \
        + payload[:n]
    return body + _CRCS.pack(_crc(bytes((spec.crc_extra,)), _crc(body[1:], 0xFFFF))) + extra


def frame_v1(spec: MessageSpec, payload: bytes, system: int, component: int, seq: int) -> bytes:
    """A MAVLink 1 frame (message ids below 256) with a correct CRC."""
    body = _HDR1.pack(0xFE, len(payload), seq, system, component, spec.msgid) + payload
    return body + _CRCS.pack(_crc(bytes((spec.crc_extra,)), _crc(body[1:], 0xFFFF)))


def _coerce(code: str, v):
    """A value made to fit a struct code: ints clamped (non-finite -> the low limit), floats as floats."""
    if code in INT_RANGES:
        lo, hi = INT_RANGES[code]
        if isinstance(v, float):
            v = int(v) if math.isfinite(v) else lo
        return min(max(int(v), lo), hi)
    if code in "fd":
        v = float(v)
        return max(-3.4e38, min(3.4e38, v)) if code == "f" and math.isfinite(v) else v
    return v


def _bits(v: float) -> bytes:
    return struct.pack("<d", v)


# ---------------------------------------------------------------------------------------- generator

def registered_commands() -> list[int]:
    """Every MAV_CMD named in the fc's modules that register command handlers (fc/ground.py, fc/server.py
    and any other with a `register(` call), plus the ones known at the time of writing; sorted."""
    ids = set()
    for path in (ROOT / "fc").glob("*.py"):
        text = path.read_text()
        if ".register(" not in text:
            continue
        for name in re.findall(r"\bMAV_CMD_[A-Z0-9_]+", text):
            value = getattr(M, name, None)
            if isinstance(value, int):
                ids.add(value)
    for name in ("MAV_CMD_COMPONENT_ARM_DISARM", "MAV_CMD_NAV_TAKEOFF", "MAV_CMD_NAV_LAND",
                 "MAV_CMD_NAV_RETURN_TO_LAUNCH", "MAV_CMD_DO_REPOSITION", "MAV_CMD_DO_SET_MODE",
                 "MAV_CMD_MISSION_START", "MAV_CMD_REQUEST_MESSAGE", "MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES",
                 "MAV_CMD_SET_MESSAGE_INTERVAL", "MAV_CMD_GET_HOME_POSITION"):
        ids.add(getattr(M, name))
    return sorted(ids)


def _px4_modes() -> list[int]:
    try:
        from quadsitl.fc.commander import MODE_OF_CUSTOM

        return sorted(MODE_OF_CUSTOM)
    except Exception:  # noqa: BLE001 - the fuzzer must run whatever state the fc package is in
        return [0x00030000, 0x00060000, 0x03040000, 0x05040000, 0x06040000]


def _param_names() -> list[tuple[str, str, float, float]]:
    try:
        from quadsitl.fc.params import PARAMS

        return [(p.name, p.kind, p.lo, p.hi) for p in PARAMS]
    except Exception:  # noqa: BLE001
        return [("ALT_KP", "float", 0.0, 100.0), ("MIS_TAKEOFF_ALT", "float", 0.5, 100.0)]


GROUND_KINDS = {"junk": 8, "random_msg": 14, "bad_crc": 10, "truncated": 8, "oversized": 5, "mavlink1": 8,
                "signed": 7, "interesting": 34, "mission": 2, "other_target": 4}
GROUND_INVALID_KINDS = {"junk": 14, "bad_crc": 16, "truncated": 10, "other_target": 20, "nonfinite": 28,
                        "unsupported": 6, "bad_mode": 6}
SIM_KINDS = {"junk": 10, "random_msg": 12, "bad_crc": 10, "truncated": 8, "oversized": 5, "mavlink1": 6,
             "signed": 6, "interesting": 43}
SIM_INVALID_KINDS = {"junk": 25, "bad_crc": 25, "truncated": 15, "nonfinite": 35}


class Generator:
    """Seeded packets for one link: `next()` -> (kind, [packet bytes, ...]).

    `link` is "ground", "to_fc" or "to_plant"; `now_us` is the sim link's current frame time (the caller
    keeps it up to date), so "near now", stale and future stamps mean something.
    """

    def __init__(self, seed: int, link: str, only_invalid: bool = False) -> None:
        self.rng = random.Random(seed)
        self.link = link
        self.only_invalid = only_invalid
        self.now_us = 0
        self.seq = 0
        if link == "ground":
            kinds = GROUND_INVALID_KINDS if only_invalid else GROUND_KINDS
            self.interesting = [BY_NAME[n] for n in GROUND_MESSAGES if n in BY_NAME]
        else:
            kinds = SIM_INVALID_KINDS if only_invalid else SIM_KINDS
            names = TO_FC_MESSAGES if link == "to_fc" else TO_PLANT_MESSAGES
            self.interesting = [BY_NAME[n] for n in names if n in BY_NAME]
        self.kinds = list(kinds)
        self.weights = list(kinds.values())
        self.commands = registered_commands()
        self.extra_commands = [getattr(M, n) for n in EXTRA_COMMANDS if hasattr(M, n)]
        self.unsupported = [c for c in [*self.extra_commands, 0, 1, 65535, 31000, 42424] if c not in self.commands]
        self.modes = _px4_modes()
        self.params = _param_names()
        self.specs = list(SPECS.values())
        self.v1_specs = [s for s in self.specs if s.msgid < 256]
        self.targeted = TARGETED
        self._builders: dict[str, Callable[[bool], dict]] = {
            "COMMAND_LONG": self._command_long, "COMMAND_INT": self._command_int, "PARAM_SET": self._param_set,
            "PARAM_REQUEST_READ": self._param_read, "MISSION_COUNT": self._mission_count,
            "MISSION_ITEM_INT": lambda inv: self._mission_item(inv, True), "MISSION_ITEM": self._mission_item,
            "SET_POSITION_TARGET_LOCAL_NED": self._setpoint, "SET_MODE": self._set_mode,
            "HIL_SENSOR": self._hil_sensor, "HIL_GPS": self._hil_gps, "ODOMETRY": self._odometry,
            "HIL_STATE_QUATERNION": self._hil_state, "HIL_ACTUATOR_CONTROLS": self._hil_controls,
        }

    # ------------------------------------------------------------------ values

    def value(self, code: str, count: int = 1):
        """A random or extreme value for a struct code (a list for arrays, bytes for char[])."""
        if code == "s":
            return self._text(count)
        if count > 1:
            return [self.value(code) for _ in range(count)]
        r = self.rng
        x = r.random()
        if code == "f":
            if x < 0.45:
                return r.choice(FLOAT_EXTREMES)
            return r.uniform(-1e3, 1e3) if x < 0.85 else r.uniform(-3e38, 3e38)
        if code == "d":
            if x < 0.45:
                return r.choice(DOUBLE_EXTREMES)
            return r.uniform(-1e3, 1e3) if x < 0.85 else r.uniform(-1e300, 1e300)
        lo, hi = INT_RANGES[code]
        if x < 0.45:
            return r.choice((lo, hi, 0, 1, hi - 1, lo + 1, -1 if lo < 0 else hi // 2))
        return r.randint(0, min(hi, 1000)) if x < 0.7 else r.randint(lo, hi)

    def _text(self, n: int) -> bytes:
        r = self.rng
        x = r.random()
        if x < 0.3:
            return bytes(r.getrandbits(8) for _ in range(n))
        if x < 0.6:
            return bytes(r.randint(32, 126) for _ in range(n))
        if x < 0.8 and self.params:
            return r.choice(self.params)[0].encode()[:n]
        return b"" if x < 0.9 else b"\xff" * n

    def _invalid_float(self, allow_nan: bool = True) -> float:
        return self.rng.choice(INVALID_FLOATS if allow_nan else NO_NAN_INVALID)

    def _stamp(self, invalid: bool = False) -> int:
        """A sim-link time_usec: now, near now, stale, far future, zero, the uint64 limit, random."""
        r, now = self.rng, self.now_us
        if invalid:  # stale only: never a sample that could be fused or move a clock forward
            return max(0, now - FRAME_US * r.randint(1, 2000)) if now > FRAME_US else 0
        return r.choice((now, now, now, max(0, now - FRAME_US), now + FRAME_US, now + r.randint(1, 10**7),
                         max(0, now - r.randint(1, 10**7)), 0, 2**64 - 1, now + 10**12, r.getrandbits(64),
                         2**63))

    def _meaningful(self, x: float) -> float:
        """A command parameter: a plausible value, an extreme one, or a random one."""
        r = self.rng
        if x < 0.35:
            return r.choice((0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 21196.0, 148.0, 435.0, 242.0, 32.0, 33.0, 490.0,
                             488.0, 5.0, -1.0, NAN, 1e6))
        if x < 0.75:
            return r.choice(FLOAT_EXTREMES)
        return r.uniform(-1e4, 1e4)

    # ------------------------------------------------------------------ messages

    def _targets(self, invalid: bool) -> dict:
        r = self.rng
        if invalid:
            return {"target_system": r.randint(2, 255), "target_component": r.randint(0, 255)} if r.random() < 0.5 \
                else {"target_system": VEHICLE_SYSTEM, "target_component": r.randint(2, 255)}
        x = r.random()
        if x < 0.8:
            return {"target_system": 1, "target_component": 1}
        return {"target_system": r.choice((0, 1)), "target_component": r.choice((0, 1, r.randint(0, 255)))}

    def _command_long(self, invalid: bool) -> dict:
        r = self.rng
        cmd = r.choice(self.commands) if r.random() < 0.85 else r.choice(self.extra_commands or self.commands)
        if invalid:
            cmd = r.choice([c for c in self.commands if c not in PARAMLESS_COMMANDS])
            params = [self._invalid_float(allow_nan=False) for _ in range(7)]
        else:
            params = [self._meaningful(r.random()) for _ in range(7)]
        return {"command": cmd, "confirmation": r.choice((0, 1, 255)),
                **{f"param{i + 1}": v for i, v in enumerate(params)}}

    def _command_int(self, invalid: bool) -> dict:
        r = self.rng
        out = self._command_long(invalid)
        out.pop("confirmation")
        out.pop("param5"), out.pop("param6")
        z = out.pop("param7")
        lat, lon = int(47.397742e7), int(8.545594e7)
        out.update(x=r.choice((lat, lat + r.randint(-10**6, 10**6), 0x7FFFFFFF, -2**31, 0, r.randint(-2**31, 2**31 - 1))),
                   y=r.choice((lon, lon + r.randint(-10**6, 10**6), 0x7FFFFFFF, -2**31, 0, r.randint(-2**31, 2**31 - 1))),
                   z=z, frame=r.choice((0, 3, 5, 6, 1, 255, r.randint(0, 255))), current=r.choice((0, 1, 2)),
                   autocontinue=r.choice((0, 1)))
        if invalid:
            out.update(x=r.choice((2**31 - 1 - 1, -2**31, 2**31 - 2)), y=r.choice((2**31 - 2, -2**31)))
        return out

    def _param_set(self, invalid: bool) -> dict:
        r = self.rng
        name, kind, lo, hi = r.choice(self.params)
        if invalid:
            if r.random() < 0.2:  # an unknown name
                return {"param_id": b"FUZZ_" + bytes(r.randint(65, 90) for _ in range(6)),
                        "param_value": r.uniform(-10, 10), "param_type": M.MAV_PARAM_TYPE_REAL32}
            if kind == "int" and r.random() < 0.5:  # bytewise INT32 far outside the range
                bits = r.choice((2**31 - 1, -2**31, int(hi) + 1000, int(lo) - 1000))
                return {"param_id": name.encode(), "param_value": _F32.unpack(_I32.pack(bits))[0],
                        "param_type": M.MAV_PARAM_TYPE_INT32}
            value = r.choice((NAN, INF, -INF, 1e30, -1e30, hi + 1e6 + abs(hi), lo - 1e6 - abs(lo)))
            return {"param_id": name.encode(), "param_value": value, "param_type": M.MAV_PARAM_TYPE_REAL32}
        x = r.random()
        value = r.uniform(lo, hi) if x < 0.3 else r.choice((lo, hi, 0.0, *FLOAT_EXTREMES)) if x < 0.8 \
            else r.uniform(-1e6, 1e6)
        ptype = r.choice((M.MAV_PARAM_TYPE_REAL32, M.MAV_PARAM_TYPE_INT32, r.randint(0, 255)))
        if kind == "int" and ptype == M.MAV_PARAM_TYPE_INT32 and math.isfinite(value) and abs(value) < 2**31:
            value = _F32.unpack(_I32.pack(int(value)))[0]
        pid = name.encode() if r.random() < 0.85 else self._text(16)
        return {"param_id": pid, "param_value": value, "param_type": ptype}

    def _param_read(self, invalid: bool) -> dict:
        r = self.rng
        return {"param_index": r.choice((-1, -2, -32768, 32767, 0, r.randint(0, 40))), "param_id": self._text(16)}

    def _mission_count(self, invalid: bool) -> dict:
        r = self.rng
        return {"count": r.choice((0, 1, 2, 5, 65535, 1000, r.randint(0, 65535))),
                "mission_type": r.choice((0, 0, 1, 2, 255)), "opaque_id": r.getrandbits(32)}

    def _mission_item(self, invalid: bool, as_int: bool = False) -> dict:
        r = self.rng
        lat, lon = 47.397742, 8.545594
        out = {"seq": r.choice((0, 1, 2, 65535, r.randint(0, 10))),
               "frame": r.choice((0, 1, 3, 5, 6, 2, 7, 255, r.randint(0, 255))),
               "command": r.choice((16, 22, 21, 20, 17, 19, 177, r.randint(0, 65535))),
               "current": r.choice((0, 1)), "autocontinue": r.choice((0, 1)),
               "mission_type": r.choice((0, 0, 1, 2, 255))}
        for i in range(1, 5):
            out[f"param{i}"] = self._invalid_float() if invalid else self._meaningful(r.random())
        if invalid:
            out["x"] = out["y"] = 0
            out["z"] = self._invalid_float()
        else:
            out["x"] = r.choice((lat, lat + 0.001, 1e30, -1e30, NAN, INF, 0.0, 300e3, 5.0))
            out["y"] = r.choice((lon, lon - 0.001, 1e30, -1e30, NAN, INF, 0.0, 300e3, 5.0))
            out["z"] = r.choice((5.0, 10.0, 0.0, -5.0, 1e30, NAN, INF, -INF, 1e6))
            if as_int:  # degE7 (or local cm) integers: near home, the int32 limits, far away
                out["x"] = r.choice((int(lat * 1e7), int(lat * 1e7) + 10000, 2**31 - 1, -2**31, 0, 500))
                out["y"] = r.choice((int(lon * 1e7), int(lon * 1e7) - 10000, 2**31 - 1, -2**31, 0, 500))
        return out

    def _setpoint(self, invalid: bool) -> dict:
        r = self.rng
        names = ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate")
        if invalid:
            out = {n: self._invalid_float() for n in names}
            out["type_mask"] = 0
        else:
            out = {n: r.choice((0.0, r.uniform(-5, 5), *FLOAT_EXTREMES)) for n in names}
            out["type_mask"] = r.choice((0x09F8, 0x0DC7, 0x0C38, 0, 0xFFFF, r.randint(0, 65535)))
        out["coordinate_frame"] = r.choice((1, 1, 7, 8, 9, 0, 255, r.randint(0, 255)))
        out["time_boot_ms"] = r.getrandbits(32)
        return out

    def _set_mode(self, invalid: bool) -> dict:
        r = self.rng
        if invalid:
            if r.random() < 0.5:  # not a custom mode at all
                return {"base_mode": r.choice((0, 0x80, 0x40, 0x10)), "custom_mode": r.choice(self.modes)}
            bad = r.getrandbits(32)
            while bad in self.modes:
                bad = r.getrandbits(32)
            return {"base_mode": M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, "custom_mode": bad}
        return {"base_mode": r.choice((1, 1, 0x81, 0, 255)),
                "custom_mode": r.choice(self.modes) if r.random() < 0.7 else r.getrandbits(32)}

    def _hil_sensor(self, invalid: bool) -> dict:
        r = self.rng
        out = {"time_usec": self._stamp(invalid), "id": 0 if r.random() < 0.8 else r.randint(0, 255),
               "fields_updated": r.choice((0x1FFF, 0x1E3F, 0x3F, 0x1C0, 0xE00, 0, 2**32 - 1, r.getrandbits(32)))}
        plausible = (0.0, 0.0, -9.81, 0.0, 0.0, 0.0, 0.21, 0.01, 0.43, 955.0, 0.0, 0.0, 25.0)
        names = ("xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag", "zmag", "abs_pressure",
                 "diff_pressure", "pressure_alt", "temperature")
        for n, p in zip(names, plausible):
            out[n] = p + r.gauss(0, 0.05) if r.random() < 0.5 else r.choice((*FLOAT_EXTREMES, p + 5.0, p - 50.0))
        if invalid:
            out["fields_updated"] = 0x1FFF
            out[r.choice(names[:6])] = self._invalid_float()
            out[r.choice(names[6:9])] = self._invalid_float()
            out["pressure_alt"] = self._invalid_float()
        return out

    def _hil_gps(self, invalid: bool) -> dict:
        r = self.rng
        lat, lon = int(47.397742e7), int(8.545594e7)
        out = {"time_usec": self._stamp(invalid), "fix_type": r.choice((3, 3, 4, 0, 1, 255)),
               "lat": r.choice((lat, lat + r.randint(-2000, 2000), 2**31 - 1, -2**31, 0, r.randint(-2**31, 2**31 - 1))),
               "lon": r.choice((lon, lon + r.randint(-2000, 2000), 2**31 - 1, -2**31, 0)),
               "alt": r.choice((490000, 488000, 2**31 - 1, -2**31, 0, r.randint(-2**31, 2**31 - 1))),
               "eph": r.choice((50, 0, 65535)), "epv": r.choice((50, 0, 65535)), "vel": r.randint(0, 65535),
               "vn": r.choice((0, 32767, -32768, r.randint(-500, 500))), "ve": r.choice((0, 32767, -32768)),
               "vd": r.choice((0, 32767, -32768)), "cog": r.randint(0, 65535),
               "satellites_visible": r.choice((10, 0, 255))}
        if invalid:
            out["fix_type"] = r.choice((0, 1))  # no fix: nothing to fuse
        return out

    def _odometry(self, invalid: bool) -> dict:
        r = self.rng
        q = [r.gauss(0, 1) for _ in range(4)]
        norm = math.sqrt(sum(c * c for c in q)) or 1.0
        out = {"time_usec": self._stamp(invalid), "frame_id": r.choice((1, 1, 20, 0, 255)),
               "child_frame_id": r.choice((12, 12, 8, 0, 255)),
               "q": [c / norm for c in q] if r.random() < 0.6 else [r.choice(FLOAT_EXTREMES) for _ in range(4)]}
        for n in ("x", "y", "z"):
            out[n] = r.choice((r.gauss(0, 0.1), 5.0, -5.0, -2.0, 1e30, -1e30, NAN, INF, 300e3))
        for n in ("vx", "vy", "vz", "rollspeed", "pitchspeed", "yawspeed"):
            out[n] = r.choice((0.0, r.gauss(0, 0.1), *FLOAT_EXTREMES))
        if invalid:
            out[r.choice(("x", "y", "z"))] = self._invalid_float()
        return out

    def _hil_state(self, invalid: bool) -> dict:
        r = self.rng
        return {"time_usec": self._stamp(invalid),
                "attitude_quaternion": [r.choice((1.0, 0.0, *FLOAT_EXTREMES)) for _ in range(4)]}

    def _hil_controls(self, invalid: bool) -> dict:
        r = self.rng
        return {"time_usec": self._stamp(invalid),
                "controls": [r.choice((0.0, 0.5, 1.0, 2.0, -1.0, *FLOAT_EXTREMES)) if r.random() < 0.5
                             else r.random() for _ in range(16)],
                "mode": r.choice((129, 128, 1, 0, 255)), "flags": r.choice((1, 0, 2**64 - 1))}

    def _payload(self, spec: MessageSpec, overrides: dict | None = None) -> bytes:
        values = []
        o = overrides or {}
        for name, code, count in spec.fields:
            v = o[name] if name in o else self.value(code, count)
            if code == "s":
                values.append(v if isinstance(v, bytes) else bytes(v))
            elif count > 1:
                values.extend(v)
            else:
                values.append(v)
        try:
            return spec.packer.pack(*values)
        except (struct.error, OverflowError, TypeError):  # an override of the wrong type or range: coerce it
            flat = [(code, v) for (_, code, count), v in zip(
                [f for f in spec.fields for _ in range(1 if f[1] == "s" else f[2])], values)]
            return spec.packer.pack(*[_coerce(code, v) for code, v in flat])

    def _frame(self, spec: MessageSpec, overrides: dict | None = None, **kw) -> bytes:
        self.seq = (self.seq + 1) & 0xFF
        r = self.rng
        return frame_v2(spec, self._payload(spec, overrides), r.choice(FUZZ_SYSTEMS), r.randint(0, 255),
                        self.seq, trim=r.random() < 0.9, **kw)

    def _interesting(self, invalid: bool = False) -> tuple[MessageSpec, dict]:
        r = self.rng
        spec = r.choice(self.interesting)
        build = self._builders.get(spec.name)
        overrides = build(invalid) if build is not None else {}
        if spec.has("target_system") and self.link == "ground":
            overrides.update(self._targets(False))
        return spec, overrides

    def _valid_frame(self) -> bytes:
        if self.rng.random() < 0.5:
            return self._frame(*self._interesting())
        return self._frame(self.rng.choice(self.specs))

    # ------------------------------------------------------------------ kinds

    def next(self) -> tuple[str, list[bytes]]:
        kind = self.rng.choices(self.kinds, self.weights)[0]
        return kind, getattr(self, f"_k_{kind}")()

    def _k_junk(self) -> list[bytes]:
        r = self.rng
        n = r.choice((1, 2, 10, 12, 64, 280, r.randint(1, 600)))
        data = bytearray(r.getrandbits(8) for _ in range(n))
        if r.random() < 0.5:
            data[0] = r.choice((0xFD, 0xFE))
        if r.random() < 0.2:  # start bytes all over (a stream parser must resync, not stall)
            for i in range(0, n, r.randint(2, 12)):
                data[i] = 0xFD
        return [bytes(data)]

    def _k_random_msg(self) -> list[bytes]:
        return [self._frame(self.rng.choice(self.specs))]

    def _k_interesting(self) -> list[bytes]:
        return [self._frame(*self._interesting())]

    def _k_bad_crc(self) -> list[bytes]:
        r = self.rng
        frame = bytearray(self._frame(*self._interesting(self.only_invalid)) if r.random() < 0.6 else self._valid_frame())
        i = len(frame) - r.choice((1, 2))
        frame[i] ^= r.randint(1, 255)
        return [bytes(frame)]

    def _k_truncated(self) -> list[bytes]:
        frame = self._valid_frame()
        return [frame[:self.rng.randint(1, len(frame) - 1)]]

    def _k_oversized(self) -> list[bytes]:
        r = self.rng
        if r.random() < 0.05:  # one huge datagram (or stream chunk): a few frames and junk, repeated
            chunk = b"".join(self._valid_frame() if r.random() < 0.7 else self._k_junk()[0] for _ in range(8))
            return [(chunk * (60000 // len(chunk) + 1))[:r.randint(30000, 65000)]]
        spec, overrides = self._interesting() if r.random() < 0.5 else (r.choice(self.specs), None)
        payload = self._payload(spec, overrides)
        payload += bytes(r.getrandbits(8) for _ in range(r.randint(1, max(1, 255 - len(payload)))))
        self.seq = (self.seq + 1) & 0xFF
        return [frame_v2(spec, payload[:255], r.choice(FUZZ_SYSTEMS), r.randint(0, 255), self.seq, trim=False)]

    def _k_mavlink1(self) -> list[bytes]:
        r = self.rng
        pool = [s for s in self.interesting if s.msgid < 256]
        if pool and r.random() < 0.5:
            spec = r.choice(pool)
            build = self._builders.get(spec.name)
            overrides = build(False) if build else {}
            if spec.has("target_system") and self.link == "ground":
                overrides.update(self._targets(False))
        else:
            spec, overrides = r.choice(self.v1_specs), None
        self.seq = (self.seq + 1) & 0xFF
        return [frame_v1(spec, self._payload(spec, overrides), r.choice(FUZZ_SYSTEMS), r.randint(0, 255), self.seq)]

    def _k_signed(self) -> list[bytes]:
        r = self.rng
        spec, overrides = self._interesting() if r.random() < 0.6 else (r.choice(self.specs), None)
        signature = bytes((r.randint(0, 255),)) + r.getrandbits(48).to_bytes(6, "little") \
            + r.getrandbits(48).to_bytes(6, "little")
        return [self._frame(spec, overrides, incompat=0x01, extra=signature)]

    def _k_mission(self) -> list[bytes]:
        """An upload (COUNT, then every item with extreme values), then a download of it."""
        r = self.rng
        n = r.randint(1, 4)
        t = {"target_system": 1, "target_component": 1}
        mtype = r.choice((0, 0, 0, 1, 2))
        item = BY_NAME["MISSION_ITEM_INT"] if r.random() < 0.5 else BY_NAME["MISSION_ITEM"]
        out = [self._frame(BY_NAME["MISSION_COUNT"], {**t, "count": n, "mission_type": mtype, "opaque_id": 0})]
        for seq in range(n):
            out.append(self._frame(item, {**self._mission_item(False, item.name == "MISSION_ITEM_INT"), **t, "seq": seq,
                                          "mission_type": mtype}))
        out.append(self._frame(BY_NAME["MISSION_REQUEST_LIST"], {**t, "mission_type": mtype}))
        for seq in range(n):
            out.append(self._frame(BY_NAME["MISSION_REQUEST_INT"], {**t, "seq": seq, "mission_type": mtype}))
        return out

    def _k_other_target(self) -> list[bytes]:
        r = self.rng
        if r.random() < 0.6 and self.link == "ground":
            spec, overrides = self._interesting()
            if not spec.has("target_system"):
                spec = r.choice(self.targeted)
                overrides = {}
        else:
            spec, overrides = r.choice(self.targeted), {}
        overrides.update(self._targets(True))
        if not spec.has("target_component"):
            overrides["target_system"] = r.randint(2, 255)
        return [self._frame(spec, overrides)]

    def _k_nonfinite(self) -> list[bytes]:
        r = self.rng
        if self.link == "ground":
            name = r.choice(("COMMAND_LONG", "COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "PARAM_SET",
                             "SET_POSITION_TARGET_LOCAL_NED", "MISSION_ITEM_INT", "MISSION_ITEM"))
            overrides = self._builders[name](True)
            overrides.update(target_system=1, target_component=r.choice((1, 0)))
        else:
            name = r.choice(("HIL_SENSOR", "ODOMETRY", "HIL_GPS") if self.link == "to_fc" else ("HIL_ACTUATOR_CONTROLS",))
            overrides = self._builders[name](True)
        return [self._frame(BY_NAME[name], overrides)]

    def _k_unsupported(self) -> list[bytes]:
        r = self.rng
        name = r.choice(("COMMAND_LONG", "COMMAND_INT"))
        overrides = self._builders[name](False)
        overrides.update(command=r.choice(self.unsupported), target_system=1, target_component=1)
        return [self._frame(BY_NAME[name], overrides)]

    def _k_bad_mode(self) -> list[bytes]:
        return [self._frame(BY_NAME["SET_MODE"], {**self._set_mode(True), "target_system": 1})]


# ---------------------------------------------------------------------------------------- answers

def split_frames(data: bytes) -> tuple[list[tuple[int, int, bytes]], bytes]:
    """(system, message id, frame bytes) of each MAVLink frame in `data`, and an incomplete tail.

    No CRC check: a cheap header scan to pick out the vehicle's frames among a flood; decode what you keep.
    """
    out = []
    pos, n = 0, len(data)
    while pos < n:
        b0 = data[pos]
        if b0 == 0xFD:
            if pos + 10 > n:
                break
            end = pos + 12 + data[pos + 1] + (13 if data[pos + 2] & 1 else 0)
            system, mid = data[pos + 5], data[pos + 7] | data[pos + 8] << 8 | data[pos + 9] << 16
        elif b0 == 0xFE:
            if pos + 6 > n:
                break
            end = pos + 8 + data[pos + 1]
            system, mid = data[pos + 3], data[pos + 5]
        else:
            pos += 1
            continue
        if end > n:
            break
        out.append((system, mid, data[pos:end]))
        pos = end
    return out, data[pos:]


WANTED_ANSWERS = {M.MAVLINK_MSG_ID_COMMAND_ACK, M.MAVLINK_MSG_ID_PARAM_VALUE, M.MAVLINK_MSG_ID_STATUSTEXT,
                  M.MAVLINK_MSG_ID_MISSION_ACK, M.MAVLINK_MSG_ID_MISSION_REQUEST_INT, M.MAVLINK_MSG_ID_MISSION_COUNT}
def _enum_name(enum: str, value: int) -> str:
    entry = M.enums.get(enum, {}).get(value)
    return entry.name.replace(f"{enum}_", "") if entry is not None else str(value)


class AnswerCounter:
    """Counts the vehicle's answers heard on a fuzz link; any bytes at all are fine."""

    def __init__(self) -> None:
        self.mav = codec(MONITOR_SYSTEM, MONITOR_COMPONENT)
        self.messages = 0
        self.bytes = 0
        self.acks: Counter = Counter()
        self.mission_acks: Counter = Counter()
        self.counts: Counter = Counter()
        self.texts: Counter = Counter()
        self.decode_errors = 0
        self._tail = b""

    def feed(self, data: bytes, stream: bool = False) -> None:
        self.bytes += len(data)
        try:
            frames, tail = split_frames(self._tail + data if stream else data)
        except Exception:  # noqa: BLE001 - never let an answer stop the fuzzer
            self.decode_errors += 1
            self._tail = b""
            return
        self._tail = tail[-600:] if stream else b""
        for system, mid, frame in frames:
            if system != VEHICLE_SYSTEM:
                continue
            self.messages += 1
            if mid not in WANTED_ANSWERS:
                continue
            try:
                m = self.mav.decode(bytearray(frame))
            except Exception:  # noqa: BLE001
                self.decode_errors += 1
                continue
            kind = m.get_type()
            self.counts[kind] += 1
            if kind == "COMMAND_ACK":
                self.acks[_enum_name("MAV_RESULT", m.result)] += 1
            elif kind == "MISSION_ACK":
                self.mission_acks[_enum_name("MAV_MISSION_RESULT", m.type)] += 1
            elif kind == "STATUSTEXT":
                text = m.text if isinstance(m.text, str) else repr(m.text)
                if len(self.texts) < 200 or text in self.texts:
                    self.texts[text] += 1

    def report(self) -> dict:
        return {"messages": self.messages, "bytes": self.bytes, "COMMAND_ACK": dict(self.acks),
                "PARAM_VALUE": self.counts["PARAM_VALUE"], "STATUSTEXT": self.counts["STATUSTEXT"],
                "MISSION_ACK": dict(self.mission_acks), "MISSION_REQUEST_INT": self.counts["MISSION_REQUEST_INT"],
                "decode_errors": self.decode_errors,
                "top_texts": [f"{n}x {t}" for t, n in self.texts.most_common(8)]}


# ---------------------------------------------------------------------------------------- logs

def scan_logs(run_dir: Path | None) -> dict:
    """Tracebacks (count and shortened text) and crash lines in every *.log of a run folder."""
    out = {"tracebacks": 0, "traceback_texts": [], "crash_lines": [], "logs": []}
    if run_dir is None or not Path(run_dir).is_dir():
        return out
    for path in sorted(Path(run_dir).glob("*.log")):
        out["logs"].append(path.name)
        try:
            lines = path.read_text(errors="replace").splitlines()
        except OSError:
            continue
        for i, line in enumerate(lines):
            if "crashed at" in line or "a part stopped" in line:
                out["crash_lines"].append(f"{path.name}: {line.strip()}")
            if "Traceback (most recent call last)" not in line:
                continue
            out["tracebacks"] += 1
            block = [line]
            for nxt in lines[i + 1:i + 200]:
                block.append(nxt)
                if nxt and not nxt.startswith((" ", "\t")):
                    break
            files = [b.strip() for b in block if b.strip().startswith("File ")]
            short = "\n".join([*files[-3:], block[-1].strip()])
            if len(out["traceback_texts"]) < 20:
                out["traceback_texts"].append(f"{path.name}: {short}")
    return out


STOP_LINE = {"fc": "fc stopped at t=", "plant": "plant stopped at t="}


def stop_counters(log: Path, part: str) -> dict:
    """The counters of a part's stop line (`fc stopped at ...`, `plant stopped at ...`), as numbers."""
    try:
        text = log.read_text(errors="replace")
    except OSError:
        return {}
    lines = [x for x in text.splitlines() if STOP_LINE[part] in x]
    if not lines:
        return {}
    line = lines[-1]
    out: dict = {"line": line.split(" INFO ", 1)[-1].strip()}
    m = re.search(r"stopped at t=([-0-9.e+]+)", line)
    if m:
        out["t_s"] = float(m.group(1))
    for key, value in re.findall(r"([A-Za-z_]+)=(-?[0-9.]+(?:e[-+]?\d+)?)", line):
        if key != "t":
            out[key] = float(value) if "." in value or "e" in value else int(value)
    return out


# ---------------------------------------------------------------------------------------- links

class UdpGroundLink:
    """A UDP ground station on the endpoint port the bridge sends to; it learns the bridge from its datagrams."""

    stream = False

    def __init__(self, host: str, port: int) -> None:
        self.name = f"udp:{host}:{port}"
        self.sock = socket.socket(_family(host), socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            raise FuzzError(f"--udp {host}:{port}: cannot bind the endpoint port ({exc.strerror}); is a ground "
                            "station already using it?") from None
        self.sock.setblocking(False)
        self.peer: tuple | None = None
        self.errors = 0

    def wait_peer(self, timeout_s: float, answers: AnswerCounter) -> None:
        end = time.monotonic() + timeout_s
        while self.peer is None and time.monotonic() < end:
            select.select([self.sock], [], [], 0.1)
            self.drain(answers)
        if self.peer is None:
            raise FuzzError(f"{self.name}: nothing heard from a bridge in {timeout_s:g} s (is `quadsitl up` running "
                            "with this UDP endpoint?)")

    def send(self, packets: list[bytes]) -> int:
        sent = 0
        for p in packets:
            try:
                self.sock.sendto(p, self.peer)
                sent += 1
            except (BlockingIOError, InterruptedError):
                select.select([], [self.sock], [], 0.05)
                self.errors += 1
            except OSError:
                self.errors += 1  # ICMP refused (the bridge is gone) or a full buffer: lost, as on a real link
        return sent

    def drain(self, answers: AnswerCounter) -> None:
        for _ in range(10000):
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.errors += 1
                continue
            self.peer = addr
            answers.feed(data)

    def close(self) -> None:
        self.sock.close()


class TcpGroundLink:
    """A TCP client of the bridge; reconnects when the connection drops."""

    stream = True

    def __init__(self, host: str, port: int) -> None:
        self.name = f"tcp:{host}:{port}"
        self.addr = (host, port)
        self.sock: socket.socket | None = None
        self.errors = 0
        self.reconnects = 0
        self._next_try = 0.0
        self._connect(10.0)
        if self.sock is None:
            raise FuzzError(f"--tcp {host}:{port}: cannot connect to the bridge")

    def _connect(self, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while True:
            s = socket.socket(_family(self.addr[0]), socket.SOCK_STREAM)
            try:
                s.settimeout(5.0)  # sendall blocks while the bridge catches up; longer means it is stuck
                s.connect(self.addr)
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self.sock = s
                return
            except OSError:
                s.close()
                if time.monotonic() >= end:
                    return
                time.sleep(0.1)

    def send(self, packets: list[bytes]) -> int:
        if self.sock is None:
            if time.monotonic() < self._next_try:
                return 0
            self._next_try = time.monotonic() + 0.5
            self._connect(0.0)
            if self.sock is None:
                return 0
            self.reconnects += 1
        try:
            self.sock.sendall(b"".join(packets))
            return len(packets)
        except OSError:  # reset, broken pipe, or a bridge that stopped reading for a second
            self.errors += 1
            self.sock.close()
            self.sock = None
            return 0

    def drain(self, answers: AnswerCounter) -> None:
        if self.sock is None:
            return
        for _ in range(1000):
            try:
                if not select.select([self.sock], [], [], 0)[0]:
                    return
                data = self.sock.recv(262144)
            except OSError:
                data = b""
            if not data:
                self.errors += 1
                self.sock.close()
                self.sock = None
                return
            answers.feed(data, stream=True)

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()


# ---------------------------------------------------------------------------------------- monitor

class Monitor:
    """A well-formed ground station on its own link (tools/groundclient.py): take-off, parameters, and,
    while the flood lasts, a cheap watch of the vehicle's LOCAL_POSITION_NED and HEARTBEAT."""

    def __init__(self, url: str) -> None:
        from quadsitl.tools.groundclient import GroundClient

        self.client = GroundClient(url, MONITOR_SYSTEM, MONITOR_COMPONENT)
        self.url = url
        self.errors = 0
        self.samples = 0
        self.origin: tuple[float, float, float] | None = None
        self.origin_ms: int | None = None  # the fc's clock (simulation time) at the origin and at the last sample
        self.last_ms: int | None = None
        self.max_h = self.max_v = 0.0
        self.last_pos: tuple[float, float, float] | None = None
        self.mode0: tuple[int, bool] | None = None
        self.mode_changes: list[str] = []
        self.mode_changed = self.armed_changed = False
        self.last_mode: tuple[int, bool] | None = None
        self._tail = b""
        self._next_hb = 0.0
        self.heartbeats = 0

    def connect(self, timeout_s: float = 30.0) -> None:
        self.client.connect(timeout_s)

    def pump(self, seconds: float) -> None:
        try:
            self.client.pump(seconds)
        except Exception:  # noqa: BLE001 - a weird message must not end the run
            self.errors += 1

    def arm_origin(self) -> None:
        """Start measuring from here: the vehicle's position and mode now."""
        self.pump(0.0)
        p = self.client.latest.get("LOCAL_POSITION_NED")
        hb = self.client.latest.get("HEARTBEAT")
        self.origin = (p.x, p.y, p.z) if p is not None else None
        self.origin_ms = self.last_ms = p.time_boot_ms if p is not None else None
        self.last_pos = self.origin
        if hb is not None:
            self.mode0 = self.last_mode = (hb.custom_mode, bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED))

    def poll(self) -> None:
        """Read what is pending without pymavlink's parser (the link carries the fuzzer's forwarded flood)."""
        link = self.client.link
        now = time.monotonic()
        if now >= self._next_hb:
            self._next_hb = now + 1.0
            try:
                self.client.send(self.client.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                                                  M.MAV_STATE_ACTIVE))
            except Exception:  # noqa: BLE001
                self.errors += 1
        try:
            chunks = link.recv()
        except Exception:  # noqa: BLE001
            self.errors += 1
            return
        for data in chunks:
            frames, tail = split_frames(self._tail + data if link.is_stream else data)
            self._tail = tail[-600:] if link.is_stream else b""
            for system, mid, frame in frames:
                if system != VEHICLE_SYSTEM or mid not in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_HEARTBEAT):
                    continue
                try:
                    m = self.client.rx.decode(bytearray(frame))
                except Exception:  # noqa: BLE001
                    self.errors += 1
                    continue
                self.client.latest[m.get_type()] = m
                if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
                    self._heartbeat(m)
                else:
                    self._position(m)

    def _heartbeat(self, hb) -> None:
        if hb.get_srcComponent() != 1:
            return
        self.heartbeats += 1
        mode = (hb.custom_mode, bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED))
        if self.mode0 is not None:
            self.mode_changed |= mode[0] != self.mode0[0]
            self.armed_changed |= mode[1] != self.mode0[1]
        if self.last_mode is not None and mode != self.last_mode and len(self.mode_changes) < 20:
            self.mode_changes.append(f"custom_mode 0x{self.last_mode[0]:08x} armed {self.last_mode[1]} -> "
                                     f"0x{mode[0]:08x} armed {mode[1]}")
        self.last_mode = mode

    def _position(self, p) -> None:
        self.samples += 1
        self.last_pos = (p.x, p.y, p.z)
        self.last_ms = p.time_boot_ms
        if self.origin is None:
            self.origin, self.origin_ms = self.last_pos, p.time_boot_ms
        h = math.hypot(p.x - self.origin[0], p.y - self.origin[1])
        v = abs(p.z - self.origin[2])
        self.max_h = h if h > self.max_h or not math.isfinite(h) else self.max_h
        self.max_v = v if v > self.max_v or not math.isfinite(v) else self.max_v

    def params(self, timeout_s: float = 8.0) -> dict[str, float]:
        """Every parameter, by PARAM_REQUEST_LIST (missing ones re-read by index, as QGroundControl does)."""
        c = self.client
        values: dict[int, tuple[str, float]] = {}
        count = [None]

        def on(m, _stamp) -> None:
            if m.get_type() == "PARAM_VALUE" and m.get_srcSystem() == VEHICLE_SYSTEM:
                count[0] = m.param_count
                pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode("ascii", "replace")
                values[m.param_index] = (pid, m.param_value)

        c.on_message = on
        try:
            c.send(c.mav.param_request_list_encode(1, 1))
            end = time.monotonic() + timeout_s
            last_ask = time.monotonic()
            while time.monotonic() < end and (count[0] is None or len(values) < count[0]):
                self.pump(0.05)
                if count[0] is not None and time.monotonic() - last_ask > 0.5:
                    last_ask = time.monotonic()
                    for i in sorted(set(range(count[0])) - set(values))[:20]:
                        c.send(c.mav.param_request_read_encode(1, 1, b"", i))
                elif count[0] is None and time.monotonic() - last_ask > 1.0:
                    last_ask = time.monotonic()
                    c.send(c.mav.param_request_list_encode(1, 1))
        finally:
            c.on_message = None
        return {name: value for name, value in values.values()}

    def drift(self) -> dict:
        return {"max_horizontal_m": self.max_h, "max_vertical_m": self.max_v, "samples": self.samples,
                "origin_ned_m": list(self.origin) if self.origin else None,
                "last_ned_m": list(self.last_pos) if self.last_pos else None}

    def close(self) -> None:
        self.client.close()


def truth_drift(plant_capture: Path, start_ms: int, end_ms: int) -> dict | None:
    """How far the vehicle really moved (the plant's ground truth, not the fc's estimate) between two
    times of the fc's clock, which is the plant's simulation time; None without truth in that span."""
    from quadsitl.common.capture import CaptureReader

    if not plant_capture.exists():
        return None
    reader = CaptureReader(plant_capture)
    origin = None
    max_h = max_v = 0.0
    for ch, t_us, payload in reader.read():
        if ch.name != "plant/truth" or not start_ms * 1000 <= t_us <= end_ms * 1000:
            continue
        n, e, d = reader.floats(ch, payload)[:3]
        if origin is None:
            origin = (n, e, d)
        max_h = max(max_h, math.hypot(n - origin[0], e - origin[1]))
        max_v = max(max_v, abs(d - origin[2]))
    reader.close()
    return None if origin is None else {"truth_max_horizontal_m": max_h, "truth_max_vertical_m": max_v}


def _param_diff(before: dict[str, float], after: dict[str, float]) -> dict[str, list]:
    """{name: [before, after]} of every parameter whose value (bits) differs or that appeared."""
    return {name: [before.get(name), after[name]] for name in sorted(after)
            if name not in before or _bits(before[name]) != _bits(after[name])}


# ---------------------------------------------------------------------------------------- runs

@dataclass
class Budget:
    count: int
    seconds: float
    rate: float | None = None  # packets per second, None = as fast as possible
    start: float = field(default_factory=time.monotonic)
    sent: int = 0

    def left(self) -> bool:
        return self.sent < self.count and time.monotonic() - self.start < self.seconds

    def pace(self) -> None:
        if self.rate:
            ahead = self.sent / self.rate - (time.monotonic() - self.start)
            if ahead > 0:
                time.sleep(min(ahead, 0.1))


@dataclass
class Part:
    """A process the fuzzer started, with its log."""

    name: str
    proc: object
    log: Path
    exited: int | None = None  # the exit code if it ended before we stopped it

    def check(self) -> bool:
        if self.exited is None and self.proc.poll() is not None:
            self.exited = self.proc.returncode
        return self.exited is None


def _start_part(name: str, args: list[str], log: Path) -> Part:
    from quadsitl.tools.fly import _start

    return Part(name, _start(args, log), log)


def _stop_parts(parts: list[Part], timeout_s: float = 120.0) -> dict:
    from quadsitl.tools.fly import _stop

    out = {}
    for p in reversed(parts):
        p.check()
        code, _ = _stop(p.proc, timeout_s)
        out[p.name] = {"exited_by_itself": p.exited is not None, "exit_code": p.exited if p.exited is not None else code}
        try:  # what it printed after its first line (`up`: which part stopped, whether run.mcap was written)
            said = [x.strip() for x in (p.proc.stdout.read() or "").splitlines() if x.strip()]
        except (OSError, ValueError):
            said = []
        if said:
            out[p.name]["stdout"] = said[-5:]
    return out


def _first_line(part: Part, timeout_s: float) -> str:
    from quadsitl.tools.fly import _first_line as first

    return first(part.proc, timeout_s)


def _scenario_file(run_dir: Path, scenario: str, overrides: list[str]) -> tuple[Path, dict]:
    import yaml

    from quadsitl.common.scenario import read_scenario
    from quadsitl.tools.fly import validate

    data = read_scenario(scenario, list(overrides))
    validate(data)
    path = run_dir / "scenario.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path, data


def _fuzz_loop(gen: Generator, budget: Budget, send: Callable[[list[bytes]], int], sent: Counter,
               between: Callable[[], bool], batch: int = 32) -> None:
    """Generate and send until the budget is spent or `between` (run every batch) says stop."""
    while budget.left():
        for _ in range(batch):
            kind, packets = gen.next()
            n = send(packets)
            sent[kind] += n
            budget.sent += len(packets)
        if not between():
            return
        budget.pace()


def run_ground(args: argparse.Namespace, run_dir: Path | None, parts: list[Part], report: dict) -> None:
    """Fuzz the ground link(s); with a monitor, measure drift, mode and parameter changes."""
    udp = [loopback_address(u, "--udp") for u in args.udp or []]
    tcp = [loopback_address(t, "--tcp") for t in args.tcp or []]
    monitor_url = args.monitor
    if args.start:
        run_dir.mkdir(parents=True, exist_ok=True)
        fuzz_udp, mon_udp, tcp_port, vehicle = free_port(), free_port(), free_port(socket.SOCK_STREAM), free_port()
        scen, _ = _scenario_file(run_dir, args.scenario, args.set)
        up = _start_part("up", ["up", str(scen), "--udp", f"127.0.0.1:{fuzz_udp}", "--udp", f"127.0.0.1:{mon_udp}",
                                "--tcp", f"127.0.0.1:{tcp_port}", "--vehicle-port", str(vehicle), "--out", str(run_dir)],
                         run_dir / "up.log")
        parts.append(up)
        if "quadsitl up: vehicle" not in _first_line(up, 60.0):
            raise FuzzError(f"quadsitl up did not start: {(run_dir / 'up.log').read_text()[-2000:]}")
        udp = [("127.0.0.1", fuzz_udp)] if args.link in ("udp", "both") else []
        tcp = [("127.0.0.1", tcp_port)] if args.link in ("tcp", "both") else []
        monitor_url = f"udpin:127.0.0.1:{mon_udp}"
    elif not udp and not tcp:
        udp = [("127.0.0.1", 14550)]
    if monitor_url is None and not args.start:
        monitor_url = "tcp:127.0.0.1:5760" if udp else "udpin:127.0.0.1:14540"
    if monitor_url and monitor_url != "none":
        scheme, _, rest = monitor_url.partition(":")
        loopback_address(rest, "--monitor")
    answers = AnswerCounter()
    monitor = None
    links: list = []
    from quadsitl.tools.groundclient import GroundClientError

    try:
        if monitor_url and monitor_url != "none":
            monitor = Monitor(monitor_url)
            monitor.connect(30.0)
            if args.start:
                monitor.client.take_off(args.altitude)
                monitor.pump(args.settle)
            before = monitor.params()
            if not before:
                raise FuzzError(f"the monitor ({monitor_url}) got no parameters from the vehicle")
        for host, port in udp:
            link = UdpGroundLink(host, port)
            links.append(link)
            link.wait_peer(30.0, answers)
        for host, port in tcp:
            links.append(TcpGroundLink(host, port))
        report["links"] = [link.name for link in links]
        if monitor is not None:
            monitor.arm_origin()
        gen = Generator(args.seed, "ground", args.only_invalid)
        sent: Counter = Counter()
        budget = Budget(args.count, args.seconds, args.rate)
        turn = [0]

        def send(packets: list[bytes]) -> int:
            link = links[turn[0] % len(links)]
            return link.send(packets)

        def between() -> bool:
            turn[0] += 1
            for link in links:
                link.drain(answers)
            if monitor is not None:
                monitor.poll()
            return all(p.check() for p in parts)

        _fuzz_loop(gen, budget, send, sent, between)
        elapsed = time.monotonic() - budget.start
        report.update(sent=dict(sent), packets=budget.sent, seconds=elapsed,
                      rate_pps=budget.sent / elapsed if elapsed > 0 else 0.0,
                      send_errors=sum(link.errors for link in links),
                      tcp_reconnects=sum(getattr(link, "reconnects", 0) for link in links))
        end = time.monotonic() + args.settle
        while time.monotonic() < end:  # the vehicle may still be moving: keep watching
            for link in links:
                link.drain(answers)
            if monitor is not None:
                monitor.poll()
            time.sleep(0.01)
        report["answers"] = answers.report()
        if monitor is not None:
            alive = all(p.check() for p in parts)
            after = monitor.params() if alive else {}
            report["params_after_count"] = len(after)
            mode_now = monitor.last_mode
            if monitor.mode0 is None:
                raise FuzzError("the monitor heard no heartbeat from the vehicle")
            truth = None
            if run_dir is not None and monitor.origin_ms is not None and monitor.last_ms is not None:
                time.sleep(1.5)  # the plant's capture is flushed at least once a second
                truth = truth_drift(run_dir / "plant.cap", monitor.origin_ms, monitor.last_ms)
            report["drift"] = {
                **monitor.drift(), **(truth or {}),
                "mode_changed": monitor.mode_changed, "armed_changed": monitor.armed_changed,
                "mode_at_end": f"0x{mode_now[0]:08x} armed {mode_now[1]}" if mode_now else None,
                "mode_changes": monitor.mode_changes,
                "mode_at_start": f"0x{monitor.mode0[0]:08x} armed {monitor.mode0[1]}" if monitor.mode0 else None,
                "params_changed": _param_diff(before, after),
                "params_missing_after": sorted(set(before) - set(after)),
                "params_before_count": len(before), "params_fetched_after": bool(after),
                "monitor_heartbeats": monitor.heartbeats, "monitor_errors": monitor.errors,
            }
    except GroundClientError as exc:
        raise FuzzError(f"the monitor ({monitor_url}): {exc}") from None
    finally:
        for link in links:
            link.close()
        if monitor is not None:
            monitor.close()


class SimFcPlant:
    """The plant side toward an fc (sim-fc): the plant's own Simulator in lockstep, frames as the plant sends
    them, every answer parsed by FastParser (so no answer can raise)."""

    def __init__(self, scenario: dict, seed: int, host: str, port: int) -> None:
        from quadsitl.common.fastmav import FastPacker
        from quadsitl.common.mav import PLANT_COMPONENT, PLANT_SYSTEM
        from quadsitl.plant.app import build_simulator
        from quadsitl.plant.wire import WireEncoder

        self.sim = build_simulator(None, scenario, seed)
        self.enc = WireEncoder(FastPacker(PLANT_SYSTEM, PLANT_COMPONENT), self.sim.cfg.home)
        self.sock = socket.socket(_family(host), socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            raise FuzzError(f"--listen {host}:{port}: cannot bind ({exc.strerror})") from None
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.parser = FastParser(["HIL_ACTUATOR_CONTROLS"])
        self.peer: tuple | None = None
        self.c = Counter()
        self.max_answer_us = 0
        self.max_tilt_deg = 0.0  # of the true attitude: a tumble shows here
        self._hb_every = max(1, int(round(self.sim.cfg.frame_rate_hz)))

    def wait_peer(self, timeout_s: float, alive: Callable[[], bool]) -> None:
        end = time.monotonic() + timeout_s
        while self.peer is None and time.monotonic() < end and alive():
            if select.select([self.sock], [], [], 0.1)[0]:
                self._read(None)
        if self.peer is None:
            raise FuzzError(f"no fc connected to udpin:127.0.0.1:{self.port} in {timeout_s:g} s")

    def send_frame(self) -> None:
        sim = self.sim
        packets = [p for _, p in self.enc.frame_messages(sim.deliveries(), sim.time_us)]
        self._frame_sensor = packets[0]  # the frame's HIL_SENSOR (PX4's frame), shown again when unanswered
        if self.c["frames"] % self._hb_every == 0:
            packets.append(self.enc.heartbeat())
        packets.append(self.enc.ground_truth(sim.time_us, sim.state, sim.specific_force_frd()))
        self._send(b"".join(packets))
        self.c["frames"] += 1

    def _send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.peer)
        except (BlockingIOError, InterruptedError):
            select.select([], [self.sock], [], 0.05)
            self.c["send_errors"] += 1
        except OSError:
            self.c["send_errors"] += 1

    def send_fuzz(self, packets: list[bytes]) -> int:
        for p in packets:
            self._send(p)
        return len(packets)

    def _read(self, want_us: int | None):
        """Read pending datagrams; the controls answering `want_us`, if they came."""
        got = None
        for _ in range(1000):
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.c["recv_errors"] += 1
                continue
            if self.peer is None:
                self.peer = addr
            elif addr != self.peer:
                self.c["other_senders"] += 1
                continue
            try:
                msgs = self.parser.parse(data)
            except Exception:  # noqa: BLE001
                self.c["parse_errors"] += 1
                continue
            for m in msgs:
                if is_bad(m) or is_unknown(m) or isinstance(m, Lazy):
                    self.c["bad_answers"] += 1
                    continue
                if m.get_type() != "HIL_ACTUATOR_CONTROLS":
                    self.c["other_messages"] += 1
                    continue
                self.max_answer_us = max(self.max_answer_us, int(m.time_usec))
                if want_us is not None and m.time_usec == want_us:
                    got = m
                    self.c["answers"] += 1
                elif want_us is not None:
                    self.c["stale_answers" if m.time_usec < want_us else "future_answers"] += 1
        return got

    def wait_answer(self, timeout_s: float, alive: Callable[[], bool]) -> bool:
        """Lockstep: wait for the controls of this frame (re-sending its marker every 0.5 s), then step."""
        from quadsitl.plant.sim import clamp_controls

        sim = self.sim
        t = sim.time_us
        start = time.monotonic()
        next_resend = start + 0.5
        while True:
            m = self._read(t)
            if m is not None:
                controls, _ = clamp_controls(list(m.controls), sim.rotors.n)
                sim.command(controls, bool(m.mode & M.MAV_MODE_FLAG_SAFETY_ARMED))
                sim.advance_frame()
                qx, qy = sim.state[7], sim.state[8]
                self.max_tilt_deg = max(self.max_tilt_deg, math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (qx * qx + qy * qy))))))
                return True
            now = time.monotonic()
            if now - start > timeout_s or not alive():
                self.c["gave_up_waiting"] += 1
                return False
            if now >= next_resend:
                next_resend = now + 0.5
                self.c["marker_resends"] += 1
                self._send(self._frame_sensor + self.enc.ground_truth(t, sim.state, sim.specific_force_frd()))
            select.select([self.sock], [], [], 0.05)

    def close(self) -> None:
        self.sock.close()


def _log_has(log: Path, text: str) -> bool:
    try:
        return text in log.read_text(errors="replace")
    except OSError:
        return False


def _flight_end(log: Path) -> tuple[bool, str | None]:
    """(finished, the fc's 'flight done' line): finished means done in phase landed (fc/server.py's line)."""
    try:
        lines = [x for x in log.read_text(errors="replace").splitlines() if "flight done at" in x]
    except OSError:
        return False, None
    if not lines:
        return False, None
    line = lines[0].split(" INFO ", 1)[-1].strip()
    return "phase landed" in line, line


def run_sim_fc(args: argparse.Namespace, run_dir: Path | None, parts: list[Part], report: dict) -> None:
    host, port = loopback_address(args.listen, "--listen")
    if args.start:
        run_dir.mkdir(parents=True, exist_ok=True)
        port = 0
    scen_path = None
    if args.start:
        scen_path, scenario = _scenario_file(run_dir, args.scenario, args.set)
    else:
        from quadsitl.common.scenario import read_scenario

        scenario = read_scenario(args.scenario, list(args.set))
    plant = SimFcPlant(scenario, args.seed, host, port)
    try:
        fc_log = None
        if args.start:
            fc_log = run_dir / "fc.log"
            parts.append(_start_part("fc", ["fc", "--scenario", str(scen_path), "--sim-link",
                                            f"udpout:127.0.0.1:{plant.port}", "--seed", str(args.seed)], fc_log))
        alive = lambda: all(p.check() for p in parts)  # noqa: E731
        plant.wait_peer(30.0, alive)
        report["links"] = [f"udpin:{host}:{plant.port} (plant side, lockstep)"]
        gen = Generator(args.seed, "to_fc", args.only_invalid)
        sent: Counter = Counter()
        budget = Budget(args.count, args.seconds, args.rate)
        r = random.Random(args.seed + 1)
        per_frame = max(1, args.per_frame)
        while budget.left() and alive():
            gen.now_us = plant.sim.time_us
            before = r.randint(0, per_frame)
            for i in range(per_frame):
                if i == before:
                    plant.send_frame()
                kind, packets = gen.next()
                sent[kind] += plant.send_fuzz(packets)
                budget.sent += len(packets)
            if before == per_frame:
                plant.send_frame()
            if not plant.wait_answer(args.answer_timeout, alive):
                break
            budget.pace()
        elapsed = time.monotonic() - budget.start
        report.update(sent=dict(sent), packets=budget.sent, seconds=elapsed,
                      rate_pps=budget.sent / elapsed if elapsed > 0 else 0.0, fuzz_sim_time_s=plant.sim.time_s)
        if args.start and fc_log is not None:  # clean frames until the flight is done
            end = time.monotonic() + args.finish_timeout
            next_check = 0.0
            while time.monotonic() < end and alive():
                now = time.monotonic()
                if now >= next_check:
                    next_check = now + 0.25
                    if _log_has(fc_log, "flight done at"):
                        break
                plant.send_frame()
                if not plant.wait_answer(args.answer_timeout, alive):
                    break
            report["flight_finished"], report["flight_done_line"] = _flight_end(fc_log)
        st = plant.sim.state
        report["sim_time_s"] = plant.sim.time_s
        report["plant_side"] = {**dict(plant.c), "max_answer_time_s": plant.max_answer_us * 1e-6,
                                "max_tilt_deg": round(plant.max_tilt_deg, 2),
                                "final_position_ned_m": [round(float(v), 3) for v in st[0:3]]}
    finally:
        plant.close()


class SimPlantSide:
    """The fc side toward a plant (sim-plant): a stand-in fc (motors off) or, with an fc behind it, a relay
    that forwards the fc's traffic and fuzzes the plant in between."""

    def __init__(self, plant: tuple[str, int], listen: tuple[str, int] | None) -> None:
        self.plant = plant
        self.to_plant = socket.socket(_family(plant[0]), socket.SOCK_DGRAM)
        self.to_plant.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.to_plant.bind((plant[0], 0))
        self.to_plant.setblocking(False)
        self.from_fc = None
        self.fc_peer: tuple | None = None
        if listen is not None:
            self.from_fc = socket.socket(_family(listen[0]), socket.SOCK_DGRAM)
            self.from_fc.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
            self.from_fc.bind(listen)
            self.from_fc.setblocking(False)
        self.port = self.from_fc.getsockname()[1] if self.from_fc else 0
        self.parser = FastParser(lazy=["HIL_STATE_QUATERNION"])
        self.mav = codec(VEHICLE_SYSTEM, 1)
        self.now_us = 0
        self.c = Counter()
        self.new_frame = False

    def _send(self, sock, data: bytes, addr) -> None:
        if addr is None:
            return
        try:
            sock.sendto(data, addr)
        except (BlockingIOError, InterruptedError):
            select.select([], [sock], [], 0.05)
            self.c["send_errors"] += 1
        except OSError:
            self.c["send_errors"] += 1

    def send_fuzz(self, packets: list[bytes]) -> int:
        for p in packets:
            self._send(self.to_plant, p, self.plant)
        return len(packets)

    def hello(self) -> None:
        if self.from_fc is None:
            self._send(self.to_plant, self.mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 0)
                       .pack(self.mav), self.plant)

    def serve(self, timeout_s: float) -> None:
        """Forward (or answer) what is pending; notes each new frame time of the plant."""
        socks = [self.to_plant] + ([self.from_fc] if self.from_fc else [])
        try:
            ready = select.select(socks, [], [], timeout_s)[0]
        except (OSError, ValueError):
            return
        if self.to_plant in ready:
            for _ in range(1000):
                try:
                    data = self.to_plant.recv(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self.c["recv_errors"] += 1
                    break
                self._from_plant(data)
        if self.from_fc is not None and self.from_fc in ready:
            for _ in range(1000):
                try:
                    data, addr = self.from_fc.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self.c["recv_errors"] += 1
                    break
                self.fc_peer = addr
                self.c["fc_datagrams"] += 1
                self._send(self.to_plant, data, self.plant)

    def _from_plant(self, data: bytes) -> None:
        self.c["plant_datagrams"] += 1
        if self.from_fc is not None:
            self._send(self.from_fc, data, self.fc_peer)
        try:
            msgs = self.parser.parse(data)
        except Exception:  # noqa: BLE001
            self.c["parse_errors"] += 1
            return
        for m in msgs:
            if isinstance(m, Lazy) and m.get_type() == "HIL_STATE_QUATERNION":
                t = int(m.time_usec)
                if t != self.now_us or self.c["frames"] == 0:
                    self.c["frames"] += 1
                    self.new_frame = True
                self.now_us = t
                if self.from_fc is None:  # stand-in: answer every marker, motors off
                    c = [0.0] * 16
                    self._send(self.to_plant, self.mav.hil_actuator_controls_encode(t, c, 0, 1).pack(self.mav),
                               self.plant)

    def close(self) -> None:
        self.to_plant.close()
        if self.from_fc is not None:
            self.from_fc.close()


def run_sim_plant(args: argparse.Namespace, run_dir: Path | None, parts: list[Part], report: dict) -> None:
    fc_log = None
    if args.start:
        run_dir.mkdir(parents=True, exist_ok=True)
        scen, _ = _scenario_file(run_dir, args.scenario, args.set)
        plant = _start_part("plant", ["plant", "--scenario", str(scen), "--link", "udpin:127.0.0.1:0", "--seed",
                                      str(args.seed)], run_dir / "plant.log")
        parts.append(plant)
        m = re.search(r"udpin:127\.0\.0\.1:(\d+)", _first_line(plant, 60.0))
        if not m:
            raise FuzzError(f"the plant did not start: {(run_dir / 'plant.log').read_text()[-2000:]}")
        side = SimPlantSide(("127.0.0.1", int(m.group(1))), ("127.0.0.1", 0))
        fc_log = run_dir / "fc.log"
        parts.append(_start_part("fc", ["fc", "--scenario", str(scen), "--sim-link", f"udpout:127.0.0.1:{side.port}",
                                        "--seed", str(args.seed)], fc_log))
        report["links"] = [f"relay fc -> udpin:127.0.0.1:{side.port} -> plant udpin:127.0.0.1:{m.group(1)}"]
    else:
        side = SimPlantSide(loopback_address(args.plant, "--plant"), None)
        report["links"] = [f"stand-in fc -> plant {args.plant}"]
    try:
        alive = lambda: all(p.check() for p in parts)  # noqa: E731
        end = time.monotonic() + 30.0
        next_hello = 0.0
        while side.c["frames"] == 0:
            if time.monotonic() > end or not alive():
                raise FuzzError("no frame from the plant in 30 s")
            if time.monotonic() >= next_hello:
                side.hello()
                next_hello = time.monotonic() + 1.0
            side.serve(0.1)
        gen = Generator(args.seed, "to_plant", args.only_invalid)
        sent: Counter = Counter()
        budget = Budget(args.count, args.seconds, args.rate)
        per_frame = max(1, args.per_frame)
        last_frame = time.monotonic()
        while budget.left() and alive():
            if side.new_frame:
                side.new_frame = False
                last_frame = time.monotonic()
                gen.now_us = side.now_us
                for _ in range(per_frame):
                    kind, packets = gen.next()
                    sent[kind] += side.send_fuzz(packets)
                    budget.sent += len(packets)
                budget.pace()
            elif time.monotonic() - last_frame > args.answer_timeout:
                side.c["gave_up_waiting"] += 1
                break
            side.serve(0.05)
        elapsed = time.monotonic() - budget.start
        report.update(sent=dict(sent), packets=budget.sent, seconds=elapsed,
                      rate_pps=budget.sent / elapsed if elapsed > 0 else 0.0, fuzz_sim_time_s=side.now_us * 1e-6)
        if args.start and fc_log is not None:
            end = time.monotonic() + args.finish_timeout
            next_check = 0.0
            while time.monotonic() < end and alive():
                if time.monotonic() >= next_check:
                    next_check = time.monotonic() + 0.25
                    if _log_has(fc_log, "flight done at"):
                        break
                side.serve(0.05)
            report["flight_finished"], report["flight_done_line"] = _flight_end(fc_log)
        report["sim_time_s"] = side.now_us * 1e-6
        report["fc_side"] = dict(side.c)
    finally:
        side.close()


# ---------------------------------------------------------------------------------------- cli

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("target", choices=["ground", "sim-fc", "sim-plant"],
                   help="ground: the ground link of `quadsitl up`; sim-fc: play the plant toward an fc; "
                        "sim-plant: play the fc toward a plant")
    p.add_argument("--start", action="store_true", help="start the target in a temporary run folder (self-contained)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--count", type=int, default=100_000, help="packets to send at most (default 100000)")
    p.add_argument("--seconds", type=float, default=60.0, help="wall seconds of fuzzing at most (default 60)")
    p.add_argument("--rate", type=float, default=None, help="packets per second at most (default: as fast as it goes)")
    p.add_argument("--only-invalid", action="store_true", help="only input that must not be actionable")
    p.add_argument("--udp", action="append", default=None, metavar="HOST:PORT",
                   help="ground: the UDP endpoint the bridge sends to (bound by the fuzzer; default 127.0.0.1:14550)")
    p.add_argument("--tcp", action="append", default=None, metavar="HOST:PORT", help="ground: the bridge's TCP port")
    p.add_argument("--link", choices=["udp", "tcp", "both"], default="both",
                   help="ground --start: fuzz the UDP endpoint, the TCP port, or both (default both)")
    p.add_argument("--monitor", default=None, metavar="URL",
                   help="ground: a well-formed client's link for drift and parameters (udpin:/tcp:; 'none' for none; "
                        "default tcp:127.0.0.1:5760, or udpin:127.0.0.1:14540 when fuzzing TCP)")
    p.add_argument("--listen", default="127.0.0.1:4560", metavar="HOST:PORT", help="sim-fc: where the fc connects")
    p.add_argument("--plant", default="127.0.0.1:4560", metavar="HOST:PORT", help="sim-plant: the plant's link")
    p.add_argument("--per-frame", type=int, default=8, help="sim targets: fuzz packets per lockstep frame (default 8)")
    p.add_argument("--scenario", default="paper-case1", help="scenario for --start (and sim-fc's plant)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key (--start)")
    p.add_argument("--altitude", type=float, default=2.0, help="ground --start: hover altitude [m] (default 2)")
    p.add_argument("--settle", type=float, default=1.0, help="ground: seconds watched before and after the fuzz")
    p.add_argument("--answer-timeout", type=float, default=10.0, help="sim: give up after this long without frames")
    p.add_argument("--finish-timeout", type=float, default=120.0, help="sim --start: wait this long for the flight's end")
    p.add_argument("--run-dir", default=None, help="the target's run folder: its *.log are searched for tracebacks")
    p.add_argument("--out", default=None, help="--start: keep the run folder here (default: a temporary one, removed)")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the report as JSON")


def fuzz(args: argparse.Namespace) -> dict:
    """Run one fuzz session; the report (raises FuzzError when it cannot start)."""
    for host in [*(args.udp or []), *(args.tcp or [])]:
        loopback_address(host, "--udp/--tcp")
    loopback_address(args.listen, "--listen")
    loopback_address(args.plant, "--plant")
    if args.count < 0 or args.seconds <= 0:
        raise FuzzError("--count must be >= 0 and --seconds > 0")
    temp = None
    if args.start:
        run_dir = Path(args.out) if args.out else Path(temp := tempfile.mkdtemp(prefix=f"quadsitl-fuzz-{args.target}-"))
    else:
        run_dir = Path(args.run_dir) if args.run_dir else None
    report: dict = {"target": args.target, "seed": args.seed, "only_invalid": args.only_invalid,
                    "started": args.start, "run_dir": str(run_dir) if run_dir and not temp else None}
    parts: list[Part] = []
    try:
        {"ground": run_ground, "sim-fc": run_sim_fc, "sim-plant": run_sim_plant}[args.target](args, run_dir, parts, report)
    except KeyboardInterrupt:
        report["interrupted"] = True
    except FuzzError as exc:
        report["error"] = str(exc)
    finally:
        for p in parts:
            p.check()
        report["processes"] = _stop_parts(parts) if parts else {}
        report["exits"] = sum(1 for p in report["processes"].values() if p["exited_by_itself"])
        if run_dir is not None:
            logs = scan_logs(run_dir)
            report.update(tracebacks=logs["tracebacks"], traceback_texts=logs["traceback_texts"],
                          crash_lines=logs["crash_lines"])
            counters = {}
            for part in ("fc", "plant"):
                c = stop_counters(run_dir / f"{part}.log", part)
                if c:
                    counters[part] = c
            bridge = run_dir / "bridge.log"
            if bridge.exists():
                counters["bridge"] = [x.split(" INFO ", 1)[-1] for x in bridge.read_text(errors="replace").splitlines()
                                      if " link " in x and " rx " in x]
            report["counters"] = counters
            if args.start and args.target == "ground":
                mcap = run_dir / "run.mcap"
                report["run_mcap_bytes"] = mcap.stat().st_size if mcap.exists() else 0
        if temp:
            shutil.rmtree(temp, ignore_errors=True)
    return report


def format_report(r: dict) -> str:
    lines = [f"quadsitl fuzz {r['target']}{' --only-invalid' if r.get('only_invalid') else ''} (seed {r['seed']}): "
             f"{r.get('packets', 0)} packets in {r.get('seconds', 0.0):.1f} s = {r.get('rate_pps', 0.0):.0f} packets/s"
             f" on {', '.join(r.get('links', [])) or '-'}"]
    if r.get("error"):
        lines.append(f"  error: {r['error']}")
    if r.get("sent"):
        lines.append("  sent by kind: " + ", ".join(f"{k} {v}" for k, v in sorted(r["sent"].items())))
    a = r.get("answers")
    if a:
        lines.append(f"  answers: {a['messages']} vehicle messages; COMMAND_ACK {a['COMMAND_ACK'] or '-'}; "
                     f"PARAM_VALUE {a['PARAM_VALUE']}; STATUSTEXT {a['STATUSTEXT']}; MISSION_ACK {a['MISSION_ACK'] or '-'}")
        for t in a.get("top_texts", [])[:5]:
            lines.append(f"    text: {t}")
    for side in ("plant_side", "fc_side"):
        if r.get(side):
            lines.append(f"  {side.replace('_', ' ')}: " + ", ".join(f"{k}={v}" for k, v in sorted(r[side].items())))
    procs = r.get("processes") or {}
    lines.append(f"  exits: {r.get('exits', 0)}" + (" (" + ", ".join(
        f"{n} {'exited by itself' if p['exited_by_itself'] else 'stopped'} with {p['exit_code']}"
        for n, p in procs.items()) + ")" if procs else ""))
    for n, p in procs.items():
        for x in p.get("stdout", []):
            lines.append(f"    {n}: {x}")
    lines.append(f"  tracebacks: {r.get('tracebacks', 'n/a (no run folder)')}")
    for t in r.get("traceback_texts", [])[:6]:
        lines.append("    " + t.replace("\n", "\n    "))
    for t in r.get("crash_lines", [])[:6]:
        lines.append(f"    {t}")
    for part, c in (r.get("counters") or {}).items():
        if isinstance(c, dict):
            lines.append(f"  {part}: {c.get('line', '')}")
        else:
            for x in c:
                lines.append(f"  bridge: {x}")
    if "run_mcap_bytes" in r:
        lines.append(f"  run.mcap: {r['run_mcap_bytes']} bytes" + ("" if r["run_mcap_bytes"] else " (NOT written)"))
    d = r.get("drift")
    if d:
        if "truth_max_horizontal_m" in d:
            lines.append(f"  true drift (plant): max horizontal {d['truth_max_horizontal_m']:.3f} m, "
                         f"max vertical {d['truth_max_vertical_m']:.3f} m")
        lines.append(f"  drift: max horizontal {d['max_horizontal_m']:.3f} m, max vertical {d['max_vertical_m']:.3f} m "
                     f"({d['samples']} LOCAL_POSITION_NED); mode changed: {'yes' if d['mode_changed'] else 'no'}, "
                     f"armed changed: {'yes' if d['armed_changed'] else 'no'}; parameters changed: "
                     + (f"{', '.join(d['params_changed']) or 'none'}" if d.get("params_fetched_after")
                        else "not known (no parameters fetched after: a part stopped)")
                     + (f"; missing after: {', '.join(d['params_missing_after'])}"
                        if d.get("params_fetched_after") and d["params_missing_after"] else ""))
        for ch in d.get("mode_changes", [])[:4]:
            lines.append(f"    {ch}")
    if "flight_finished" in r:
        lines.append(f"  flight finished: {'yes' if r['flight_finished'] else 'NO'} ({r.get('flight_done_line') or 'no flight done line'}; "
                     f"sim time {r.get('sim_time_s', 0):.1f} s)")
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    try:
        report = fuzz(args)
    except FuzzError as exc:
        print(f"quadsitl fuzz: {exc}", file=sys.stderr)
        return 2
    print(format_report(report), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1, default=str))
    if report.get("error"):
        print(f"quadsitl fuzz: {report['error']}", file=sys.stderr)
        return 2 if not report.get("packets") else 1
    return 0
