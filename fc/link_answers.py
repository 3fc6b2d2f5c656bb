"""The fc's answers on the ground link that need the loop's state but not the commander: TIMESYNC and PING,
REQUEST_MESSAGE (AUTOPILOT_VERSION, AVAILABLE_MODES, any telemetry message once), SET_MESSAGE_INTERVAL,
GET_HOME_POSITION, and the target filter in front of fc/ground.py (a message for another system or
component is not ours to answer). fc/server.py runs the loops and hands each ground message here.
"""

from __future__ import annotations

import time

from quadsitl.common.fastmav import is_bad, is_unknown
from quadsitl.common.mav import FC_COMPONENT, FC_SYSTEM, mavlink, param_int
from quadsitl.fc.standard_modes import AVAILABLE, available_modes_fields

MAX_MESSAGE_ID = 0xFFFFFF  # MAVLink 2 message ids are 24 bits
MAX_INTERVAL_US = 1e10


class LinkAnswers:
    def __init__(self, server) -> None:
        """`server`: the FcServer whose telemetry, decoder, last tick and status the answers read."""
        self.s = server
        commands = server.commands
        commands.register(mavlink.MAV_CMD_REQUEST_MESSAGE, self._request_message, idempotent=True)
        commands.register(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                          lambda m: (mavlink.MAV_RESULT_ACCEPTED, [server.telemetry.autopilot_version()]),
                          idempotent=True)
        commands.register(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, self._set_message_interval, idempotent=True)
        commands.register(mavlink.MAV_CMD_GET_HOME_POSITION, self._home_position, idempotent=True)

    def _refuse(self, text: str) -> tuple[int, list[bytes]]:
        """DENIED with a STATUSTEXT and a rate-limited log line: a request that can never work as sent."""
        self.s.throttle("command_denied", "%s", text)
        return mavlink.MAV_RESULT_DENIED, [self.s.ground.text(mavlink.MAV_SEVERITY_WARNING, text)]

    def _request_message(self, m) -> tuple[int, list[bytes]]:
        """REQUEST_MESSAGE: acknowledge, then send it once (AUTOPILOT_VERSION or any stream we have)."""
        wanted = param_int(m.param1, 0, MAX_MESSAGE_ID)
        if wanted is None:
            return self._refuse("REQUEST_MESSAGE: param1 not a message id")
        if wanted == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return mavlink.MAV_RESULT_ACCEPTED, [self.s.telemetry.autopilot_version()]
        if wanted == mavlink.MAVLINK_MSG_ID_AVAILABLE_MODES:  # param2: 0 every mode, else its 1-based index
            index = param_int(m.param2, 0, 255)
            fields = available_modes_fields(index) if index is not None else []
            if not fields:
                return self._refuse(f"AVAILABLE_MODES: no mode {m.param2} (1..{len(AVAILABLE)}, 0: all)")
            return mavlink.MAV_RESULT_ACCEPTED, [self.s.ground.packer.pack("AVAILABLE_MODES", *f) for f in fields]
        name = self.s.telemetry.by_id.get(wanted)
        if name is None or name in ("NAMED_VALUE_FLOAT", "DEBUG_VECT"):
            return mavlink.MAV_RESULT_UNSUPPORTED, []  # a message we do not have: say so
        t = max(self.s.decoder.clock_us, 0)
        msgs = self.s.telemetry.build(name, t, self.s.fc.state(), self.s.last, self.s.status(),
                                    gps=self.s.decoder.last_gps, unix_us=int(time.time() * 1e6),
                                    sensor=self.s.decoder.last_sensor, battery=self.s.fc.battery.state)
        return (mavlink.MAV_RESULT_ACCEPTED, msgs) if msgs else (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, [])

    def _home_position(self, m) -> tuple[int, list[bytes]]:
        msgs = self.s.telemetry.build("HOME_POSITION", max(self.s.decoder.clock_us, 0), self.s.fc.state(), self.s.last, self.s.status())
        return mavlink.MAV_RESULT_ACCEPTED, msgs

    def _set_message_interval(self, m) -> int | tuple[int, list[bytes]]:
        """SET_MESSAGE_INTERVAL: param1 a message id, param2 the interval in us (-1 stop, 0 default)."""
        wanted = param_int(m.param1, 0, MAX_MESSAGE_ID)
        if wanted is None:
            return self._refuse("SET_MESSAGE_INTERVAL: param1 not a message id")
        if not -1.0 <= m.param2 <= MAX_INTERVAL_US:  # NaN and +/-inf fail this too
            return self._refuse("SET_MESSAGE_INTERVAL: interval out of range")
        interval = -1 if m.param2 < 0 else int(m.param2)
        ok = self.s.telemetry.set_interval(wanted, interval)
        return mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_UNSUPPORTED

    def answer(self, m, t_us: int) -> list[bytes]:
        """The answer to one ground message addressed to us (or to everyone)."""
        if is_bad(m) or is_unknown(m):
            self.s.counters.gcs_rejected += 1
            return []
        target = getattr(m, "target_system", 0)
        component = getattr(m, "target_component", 0)
        if target not in (0, FC_SYSTEM) or component not in (0, FC_COMPONENT):
            return []  # for another system or component (a camera, a gimbal): not ours to answer
        kind = m.get_type()
        if kind == "TIMESYNC":
            if m.tc1 != 0:
                return []  # an answer (ours or someone's): never answer an answer
            return [self.s.gcs_packer.pack("TIMESYNC", t_us * 1000, m.ts1)]
        if kind == "PING":
            if m.target_system != 0:
                return []  # a reply to someone's ping
            return [self.s.gcs_packer.pack("PING", m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent())]
        out = self.s.ground.handle(m, t_us)
        out.extend(self.s.ground.drain(t_us))
        return out
