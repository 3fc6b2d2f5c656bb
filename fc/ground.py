"""What the fc does with a ground station's messages: vehicle commands, modes, offboard setpoints,
missions and parameters, answered PX4's way. No sockets here: each message in, the packets to send out.

- COMMAND_LONG / COMMAND_INT: ARM_DISARM (param2 21196 forces), NAV_TAKEOFF (param7 AMSL altitude, or
  MIS_TAKEOFF_ALT when NaN, as MAVSDK sends it), NAV_LAND, NAV_RETURN_TO_LAUNCH, DO_REPOSITION (lat/lon
  degE7 in COMMAND_INT, degrees in COMMAND_LONG; NaN keeps the current value), DO_SET_MODE (param1 base
  mode, param2 main, param3 sub), DO_SET_STANDARD_MODE (fc/standard_modes.py), MISSION_START,
  GET_HOME_POSITION. A refusal answers DENIED (or
  TEMPORARILY_REJECTED when it may work soon) with a STATUSTEXT saying why.
- SET_MODE (the message QGroundControl sends): no ACK; the next heartbeat shows the mode, a refusal
  comes as a STATUSTEXT.
- SET_POSITION_TARGET_LOCAL_NED: fc/setpoints.py checks it; a refused one is counted, logged and
  answered with a STATUSTEXT (at most one a second), and the vehicle flies on with the last good one.
- HEARTBEAT from a ground station feeds the data-link-loss failsafe (COM_DL_LOSS_T, NAV_DLL_ACT).
"""

from __future__ import annotations

import logging
import math

from quadsitl.common.failure_injection import InjectionRefused, read_injection
from quadsitl.common.fastmav import FastPacker
from quadsitl.common.geodesy import Origin
from quadsitl.common.mav import PLANT_COMPONENT, PLANT_SYSTEM, mavlink
from quadsitl.common.ratelog import Throttle
from quadsitl.common.rotation import euler_from_quat
from quadsitl.fc.commander import MODE_OF_CUSTOM, MODES, Answer
from quadsitl.fc.orbit import MAX_RADIUS_M, MIN_RADIUS_M
from quadsitl.fc.mission import MissionService
from quadsitl.fc.services import CommandService, ParamService
from quadsitl.fc.standard_modes import current_mode_fields, mode_for_standard
from quadsitl.fc.setpoints import attitude_target, offboard_target

ORBIT_RADIUS_DEFAULT_M = 10.0  # DO_ORBIT without a radius
log = logging.getLogger("quadsitl.fc")

FORCE_MAGIC = 21196
REFUSAL_TEXT_EVERY_US = 1_000_000


def custom_mode_of(main: float, sub: float) -> int:
    """PX4's custom_mode from DO_SET_MODE's main and sub mode numbers."""
    return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24


class GroundServices:
    def __init__(self, fc, packer: FastPacker, home: Origin, params_file: str | None = None) -> None:
        self.fc = fc
        self.commander = fc.commander
        self.packer = packer
        self.home = home
        self.throttle = Throttle(log)  # refusals are counted per kind; only some become log lines
        self.params = ParamService(fc, packer, params_file, self.throttle)
        self.commands = CommandService(packer, self.throttle)
        self.missions = MissionService(self.commander, packer, home, self.throttle)
        self.setpoints = 0
        self.setpoints_refused = 0
        self._next_refusal_text_us = 0
        self._t_us = 0
        self._mission_seq = -1
        self.sim_outbox: list[bytes] = []  # packets for the plant (e.g. injected failures); the server sends them
        self._asked_mode: int | None = None  # the custom mode the ground's last accepted mode request left flying
        self._mode_said: int | None = None  # the custom mode CURRENT_MODE last said
        M = mavlink
        for command, handler in (
            (M.MAV_CMD_COMPONENT_ARM_DISARM, self._arm_disarm),
            (M.MAV_CMD_INJECT_FAILURE, self._inject_failure),
        ):
            self.commands.register(command, handler)
        for command, handler in (  # requests for a mode: what they leave flying is the mode the ground intends
            (M.MAV_CMD_NAV_TAKEOFF, self._takeoff),
            (M.MAV_CMD_NAV_LAND, lambda m: self._result(self.commander.land(self._t))),
            (M.MAV_CMD_NAV_RETURN_TO_LAUNCH, lambda m: self._result(self.commander.return_to_launch(self._t))),
            (M.MAV_CMD_DO_REPOSITION, self._reposition),
            (M.MAV_CMD_DO_ORBIT, self._orbit),
            (M.MAV_CMD_DO_SET_MODE, self._do_set_mode),
            (M.MAV_CMD_DO_SET_STANDARD_MODE, self._do_set_standard_mode),
            (M.MAV_CMD_MISSION_START, lambda m: self._result(self.commander.start_mission(self._t))),
        ):
            self.commands.register(command, self._intends(handler))

    def _intends(self, handler):
        """A mode request's handler that, once accepted, records the mode it left flying as the one intended."""
        def run(m):
            answer = handler(m)
            if answer[0] == mavlink.MAV_RESULT_ACCEPTED:
                self._asked()
            return answer
        return run

    def _asked(self) -> None:
        self._asked_mode = self.commander.custom_mode
        self.commander.failsafe_took = False

    @property
    def mode_changed(self) -> bool:
        """The mode flown is not the one CURRENT_MODE last said (drain says it)."""
        return self.commander.custom_mode != self._mode_said

    @property
    def intended_custom_mode(self) -> int:
        """CURRENT_MODE's intended mode: the one the ground asked for while a failsafe flies another, else the
        mode flown (the vehicle's own moves on, take-off to Hold, mission to Land, are what was intended)."""
        c = self.commander
        return self._asked_mode if c.failsafe_took and self._asked_mode is not None else c.custom_mode

    @property
    def _t(self) -> float:
        return self._t_us * 1e-6

    def handle(self, m, t_us: int) -> list[bytes]:
        """Answer one message addressed to us (or broadcast); [] when there is nothing to say."""
        self._t_us = t_us
        kind = m.get_type()
        src = (m.get_srcSystem(), m.get_srcComponent())
        if kind.startswith("PARAM_"):
            return self.params.handle(m)
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            return self.commands.handle(m, src, t_us)
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            return self._setpoint(m, t_us)
        if kind == "SET_ATTITUDE_TARGET":
            return self._setpoint(m, t_us, attitude=True)
        if kind.startswith("MISSION_"):
            return self.missions.handle(m, src, t_us)
        if kind == "SET_MODE":
            if not m.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return [self.text(mavlink.MAV_SEVERITY_WARNING, "SET_MODE: only PX4 custom modes")]
            answer = self._set_custom_mode(m.custom_mode)
            if answer.ok:
                self._asked()
            return [] if answer.ok else [self.text(mavlink.MAV_SEVERITY_WARNING, answer.reason)]
        if kind == "HEARTBEAT" and m.type == mavlink.MAV_TYPE_GCS:
            self.commander.gcs_heartbeat(self._t)
        return []

    def drain(self, t_us: int) -> list[bytes]:
        """What the commander and the mission protocol have to say since the last call."""
        c = self.commander
        out = self.missions.poll(t_us)
        for severity, text in c.events:
            log.log(logging.WARNING if severity <= mavlink.MAV_SEVERITY_WARNING else logging.INFO, "%s", text)
            out.append(self.text(severity, text))
        c.events.clear()
        for seq in c.reached:
            out.append(self.packer.pack("MISSION_ITEM_REACHED", seq))
        c.reached.clear()
        if self.mode_changed:  # CURRENT_MODE on every change (and every 2 s as a stream)
            self._mode_said = c.custom_mode
            out.append(self.packer.pack("CURRENT_MODE", *current_mode_fields(c.custom_mode, self.intended_custom_mode)))
        if c.mission.current != self._mission_seq and self.missions.items:
            self._mission_seq = c.mission.current
            out.append(self.packer.pack("MISSION_CURRENT", c.mission.current, len(self.missions.items), 0, 0))
        return out

    # ------------------------------------------------------------------ commands

    def _result(self, answer: Answer) -> tuple[int, list[bytes]]:
        if answer.ok:
            return mavlink.MAV_RESULT_ACCEPTED, []
        self.throttle("command_refused", "%s", answer.reason)
        result = mavlink.MAV_RESULT_TEMPORARILY_REJECTED if answer.temporary else mavlink.MAV_RESULT_DENIED
        return result, [self.text(mavlink.MAV_SEVERITY_WARNING if answer.temporary else mavlink.MAV_SEVERITY_CRITICAL,
                                   answer.reason)]

    def _arm_disarm(self, m) -> tuple[int, list[bytes]]:
        force = m.param2 == FORCE_MAGIC
        if m.param1 == 1.0:
            return self._result(self.commander.arm(self._t, force))
        if m.param1 == 0.0:
            return self._result(self.commander.disarm(self._t, force))
        return self._result(Answer(False, f"ARM_DISARM: param1 {m.param1} is neither 0 nor 1"))

    def _takeoff(self, m) -> tuple[int, list[bytes]]:
        alt = m.z if m.get_type() == "COMMAND_INT" else m.param7
        relative = m.get_type() == "COMMAND_INT" and m.frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                                                 mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        above_home = None if math.isnan(alt) else (alt if relative else alt - self.home.alt_m)  # param7 is AMSL
        if above_home is not None and not math.isfinite(above_home):
            return self._result(Answer(False, "Takeoff denied: altitude not finite"))
        return self._result(self.commander.takeoff(self._t, above_home, math.radians(m.param4)
                                                   if math.isfinite(m.param4) else None))

    def _global_target(self, m, what: str, amsl: bool = False) -> tuple[float, float, float] | Answer:
        """The local NED point a command's lat/lon/alt name (COMMAND_INT degE7 in a global frame, COMMAND_LONG
        degrees AMSL; NaN or INT32_MAX on an axis: where the reference is), or the refusal. `amsl`: the altitude
        is AMSL whatever the frame says (PX4's DO_ORBIT; MAVSDK sends its AMSL altitude in GLOBAL_RELATIVE_ALT)."""
        if m.get_type() == "COMMAND_INT":
            lat = m.x * 1e-7 if m.x != 0x7FFFFFFF else math.nan
            lon = m.y * 1e-7 if m.y != 0x7FFFFFFF else math.nan
            alt = m.z
            relative = not amsl and m.frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            if m.frame not in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                               mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                return Answer(False, f"{what} denied: frame {m.frame} not global")
        else:
            lat, lon, alt, relative = m.param5, m.param6, m.param7, False
        if any(math.isinf(v) for v in (lat, lon, alt)) or abs(lat) > 90.0 or abs(lon) > 180.0:
            return Answer(False, f"{what} denied: position out of range")
        here = self.commander.ref.pos
        h_lat, h_lon, h_alt = self.home.to_geodetic(*here)
        amsl = (alt + self.home.alt_m if relative else alt) if not math.isnan(alt) else h_alt
        n, e, d = self.home.to_ned(h_lat if math.isnan(lat) else lat, h_lon if math.isnan(lon) else lon, amsl)
        if math.hypot(n, e) > 10_000.0 or not 0.5 <= -d <= 1000.0:
            return Answer(False, f"{what} denied: target out of range")
        return n, e, d

    def _reposition(self, m) -> tuple[int, list[bytes]]:
        target = self._global_target(m, "Reposition")
        if isinstance(target, Answer):
            return self._result(target)
        yaw = math.radians(m.param4) if math.isfinite(m.param4) else None
        return self._result(self.commander.reposition(self._t, target, yaw))

    def _orbit(self, m) -> tuple[int, list[bytes]]:
        """DO_ORBIT: param1 radius (m, > 0 clockwise; NaN: ORBIT_RADIUS_DEFAULT_M), param2 tangential speed (NaN:
        1 m/s), param3 yaw behaviour (NaN: 0, front to the centre), the centre by lat/lon and AMSL altitude (as
        PX4's Orbit reads param7, whatever the frame)."""
        radius = ORBIT_RADIUS_DEFAULT_M if math.isnan(m.param1) else m.param1
        if not (math.isfinite(radius) and MIN_RADIUS_M <= abs(radius) <= MAX_RADIUS_M):
            return self._result(Answer(False, f"Orbit denied: radius {m.param1} outside {MIN_RADIUS_M:g}..{MAX_RADIUS_M:g} m"))
        if math.isinf(m.param2):
            return self._result(Answer(False, "Orbit denied: speed infinite"))
        behaviour = 0 if math.isnan(m.param3) else m.param3
        if behaviour not in (0, 1, 2, 3, 4):
            return self._result(Answer(False, f"Orbit denied: yaw behaviour {m.param3}"))
        centre = self._global_target(m, "Orbit", amsl=True)
        if isinstance(centre, Answer):
            return self._result(centre)
        log.info("orbit: centre %.2f, %.2f, %.2f m (local NED), radius %.1f m, speed %s, yaw behaviour %d (%s, frame %s)",
                 *centre, radius, m.param2, behaviour, m.get_type(), getattr(m, "frame", "-"))
        return self._result(self.commander.orbit(self._t, centre, radius, m.param2, int(behaviour)))

    def _do_set_mode(self, m) -> tuple[int, list[bytes]]:
        if not (math.isfinite(m.param1) and math.isfinite(m.param2) and math.isfinite(m.param3)):
            return self._result(Answer(False, "DO_SET_MODE: mode numbers not finite"))
        if not int(m.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self._result(Answer(False, "DO_SET_MODE: only PX4 custom modes"))
        return self._result(self._set_custom_mode(custom_mode_of(m.param2, m.param3)))

    def _do_set_standard_mode(self, m) -> tuple[int, list[bytes]]:
        """DO_SET_STANDARD_MODE: param1 a MAV_STANDARD_MODE (fc/standard_modes.py)."""
        mode = mode_for_standard(m.param1) if math.isfinite(m.param1) else None
        if mode is None:
            return self._result(Answer(False, f"standard mode {m.param1} not available"))
        return self._result(self._set_custom_mode(MODES[mode]))

    def _set_custom_mode(self, custom_mode: int) -> Answer:
        mode = MODE_OF_CUSTOM.get(custom_mode)
        if mode is None:
            return Answer(False, f"mode 0x{custom_mode:08x} not available (no RC, no manual modes)")
        answer = self.commander.set_mode(self._t, mode)
        if answer.ok:
            log.info("mode %s", mode)
        return answer

    # ------------------------------------------------------------------ setpoints

    def _setpoint(self, m, t_us: int, attitude: bool = False) -> list[bytes]:
        try:
            if attitude:
                target = attitude_target(m.type_mask, m.q, (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate),
                                         m.thrust)
            else:
                heading = euler_from_quat(self.fc.state().quat)[2]
                target = offboard_target(m.type_mask, m.coordinate_frame, (m.x, m.y, m.z), (m.vx, m.vy, m.vz),
                                         (m.afx, m.afy, m.afz), m.yaw, m.yaw_rate, heading)
        except ValueError as exc:
            self.setpoints_refused += 1
            self.throttle("setpoint_refused", "setpoint refused: %s", exc)
            if t_us >= self._next_refusal_text_us:
                self._next_refusal_text_us = t_us + REFUSAL_TEXT_EVERY_US
                return [self.text(mavlink.MAV_SEVERITY_WARNING, f"setpoint refused: {exc}")]
            return []
        self.setpoints += 1
        self.commander.offboard_setpoint(self._t, target)
        return []

    def text(self, severity: int, text: str) -> bytes:
        return self.packer.pack("STATUSTEXT", severity, text.encode()[:50])

    def _inject_failure(self, m) -> tuple[int, list[bytes]]:
        """MAV_CMD_INJECT_FAILURE (gated by SYS_FAILURE_EN, as PX4): checked here, applied by the plant.

        An accepted one goes to the plant as the same COMMAND_LONG (sim_outbox, sent by the server); the
        plant applies it at its next frame, in simulation time.
        """
        if self.fc.params["SYS_FAILURE_EN"] != 1:
            return self._result(Answer(False, "Failure injection disabled"))
        try:
            failure = read_injection(m.param1, m.param2, m.param3, self.fc.mixer.n)
        except InjectionRefused as exc:
            if exc.unsupported:
                self.throttle("injection_unsupported", "Failure injection: %s", exc)
                return mavlink.MAV_RESULT_UNSUPPORTED, [self.text(mavlink.MAV_SEVERITY_WARNING,
                                                                  f"Failure injection: {exc}")]
            return self._result(Answer(False, f"Failure injection: {exc}"))
        text = f"Failure injected: {failure.describe()}"
        log.warning("%s", text)
        self.sim_outbox.append(self.packer.pack("COMMAND_LONG", PLANT_SYSTEM, PLANT_COMPONENT,
                                                mavlink.MAV_CMD_INJECT_FAILURE, 0, m.param1, m.param2, m.param3,
                                                0.0, 0.0, 0.0, 0.0))
        return mavlink.MAV_RESULT_ACCEPTED, [self.text(mavlink.MAV_SEVERITY_WARNING, text)]
