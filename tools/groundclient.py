"""A small ground-station client over a quadsitl link URL (udpin:, tcp:): what `send-trajectory` and
`bench loop` use to talk to the vehicle as MAVSDK would (system 245, component 190).

It sends its own heartbeat at 1 Hz, keeps the newest message of each type, retries commands as
MAVSDK does (0.5 s, three resends) and reads the ACK of each.
"""

from __future__ import annotations

import math
import time
from typing import Callable

from quadsitl.common.mav import codec, mavlink
from quadsitl.common.transport import Link


class GroundClientError(RuntimeError):
    """The vehicle did not answer, or refused."""


class GroundClient:
    def __init__(self, url: str, system: int = 245, component: int = 190) -> None:
        self.link = Link(url)
        self.link.connect()
        self.mav = codec(system, component)
        self.rx = codec(system, component)
        self.latest: dict[str, object] = {}
        self.on_message: Callable[[object, float], None] | None = None
        self._next_hb = 0.0
        self.texts: list[str] = []

    def close(self) -> None:
        self.link.close()

    def send(self, msg) -> None:
        self.link.send(msg.pack(self.mav))

    def pump(self, seconds: float = 0.0) -> None:
        """Receive for up to `seconds` (at least one poll), sending our heartbeat when due."""
        end = time.monotonic() + seconds
        while True:
            now = time.monotonic()
            if now >= self._next_hb and self.latest.get("HEARTBEAT") is not None:
                self._next_hb = now + 1.0
                self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                    mavlink.MAV_STATE_ACTIVE))
            if self.link.wait_readable(max(0.0, min(end - now, 0.05))):
                for data in self.link.recv():
                    stamp = time.monotonic()
                    for m in self.rx.parse_buffer(data) or []:
                        kind = m.get_type()
                        if kind == "BAD_DATA" or m.get_srcSystem() != 1:
                            continue
                        self.latest[kind] = m
                        if kind == "STATUSTEXT":
                            self.texts.append(m.text)
                        if self.on_message is not None:
                            self.on_message(m, stamp)
            if time.monotonic() >= end:
                return

    def wait(self, what: str, predicate: Callable[[], bool], timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > end:
                raise GroundClientError(f"timed out after {timeout_s:g} s waiting for {what}")
            self.pump(0.05)

    def connect(self, timeout_s: float = 30.0) -> None:
        """Wait for the vehicle's heartbeat (a udpin client learns the vehicle's address from it)."""
        self.wait("the vehicle's heartbeat", lambda: "HEARTBEAT" in self.latest, timeout_s)
        self._next_hb = 0.0
        self.pump(0.0)

    def command(self, command: int, *params: float, timeout_s: float = 0.5, retries: int = 3) -> int:
        """COMMAND_LONG to 1/1; the MAV_RESULT of its COMMAND_ACK (raises if none comes)."""
        p = (list(params) + [math.nan] * 7)[:7]
        for attempt in range(retries + 1):
            self.latest.pop("COMMAND_ACK", None)
            self.send(self.mav.command_long_encode(1, 1, command, attempt, *p))
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                self.pump(0.01)
                ack = self.latest.get("COMMAND_ACK")
                if ack is not None and ack.command == command:
                    return ack.result
        raise GroundClientError(f"no COMMAND_ACK for command {command}")

    def require(self, command: int, *params: float, what: str = "") -> None:
        result = self.command(command, *params)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            reason = self.texts[-1] if self.texts else ""
            raise GroundClientError(f"{what or command} refused (MAV_RESULT {result}) {reason}".strip())

    def set_param(self, name: str, value: float, timeout_s: float = 3.0) -> None:
        self.latest.pop("PARAM_VALUE", None)
        self.send(self.mav.param_set_encode(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32))
        self.wait(f"PARAM_VALUE {name}", lambda: getattr(self.latest.get("PARAM_VALUE"), "param_id", "") == name,
                  timeout_s)
        got = self.latest["PARAM_VALUE"].param_value
        if abs(got - value) > 1e-6 * max(1.0, abs(value)):
            raise GroundClientError(f"{name} stayed {got} (asked {value}): {self.texts[-1] if self.texts else ''}")

    @property
    def custom_mode(self) -> int:
        hb = self.latest.get("HEARTBEAT")
        return hb.custom_mode if hb is not None else 0

    @property
    def armed(self) -> bool:
        hb = self.latest.get("HEARTBEAT")
        return bool(hb is not None and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def in_air(self) -> bool:
        s = self.latest.get("EXTENDED_SYS_STATE")
        return s is not None and s.landed_state in (mavlink.MAV_LANDED_STATE_IN_AIR, mavlink.MAV_LANDED_STATE_TAKEOFF)

    def take_off(self, altitude_m: float, timeout_s: float = 60.0) -> None:
        """Arm, take off to `altitude_m` (through MIS_TAKEOFF_ALT, as MAVSDK does) and wait for Hold there."""
        from quadsitl.fc.commander import PX4_AUTO_LOITER

        self.set_param("MIS_TAKEOFF_ALT", altitude_m)
        self.require(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, what="arm")
        self.require(mavlink.MAV_CMD_NAV_TAKEOFF, what="take-off")

        def there() -> bool:
            p = self.latest.get("LOCAL_POSITION_NED")
            return (self.custom_mode == PX4_AUTO_LOITER and p is not None and abs(-p.z - altitude_m) < 0.2
                    and abs(p.vz) < 0.1)

        self.wait(f"hold at {altitude_m:g} m", there, timeout_s)
