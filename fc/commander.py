"""Arming, modes and failsafes, PX4's way. Pure: no I/O, no clock; time comes in as `t` [s].

The commander turns requests (arm, take off, land, return, reposition, set a mode, offboard setpoints,
a mission) into the reference the controller tracks, one `update(t, estimate)` per control tick. As in
PX4, the modes themselves are the navigator's, one file each in fc/navigator/ (mixed into `Commander`:
they share its state), and landing is judged by the one land detector (fc/land_detector.py).
Every move it makes itself is a jerk-limited profile (fc/moves.py) within PX4's MPC_* limits, with
continuous position, velocity, acceleration and jerk, so the sliding-mode tracker meets no step.

Modes carry PX4's custom-mode values (main << 16 | sub << 24). Position mode without sticks holds
position, as Hold does. A scenario's self-running plan (fc/flight.py) is a mode of its own: `quadsitl
fly` starts in it; a ground station's mode change, land, return or disarm takes over from it.

Requests answer `Answer(ok, reason)`; the caller turns that into a MAV_RESULT and a STATUSTEXT.
Things the ground should hear (failsafes, refusals, mission progress) queue in `events`.

Sensor failsafes (PX4's fallback order) read the tick's `HealthReport` (fc/health.py): in the air, no
IMU -> flight termination (no attitude: nothing can fly it; PX4 falls through to Terminate too); no
position estimate for COM_POS_FS_DELAY -> Land on the altitude estimate; no altitude either ->
Descend, a blind descent at MPC_LAND_SPEED held on the IMU-propagated vertical velocity (PX4's
Descend holds a fixed thrust below hover; heartbeat AUTO_LAND as PX4 shows it). Nothing is restored
automatically; modes that need what is missing are refused. An attitude failure (tilt beyond
FD_FAIL_TILT_DEG for FD_FAIL_TILT_S, e.g. a motor gone) is reported, as PX4 does with flight
termination disabled (its default, CBRK_FLIGHTTERM).
"""

from __future__ import annotations

import math

from quadsitl.fc.estimator import Estimate
from quadsitl.fc.flight import AttitudeTarget, FlightConfig, ScenarioFlight, Setpoint, heading_of
from quadsitl.fc.geofence import Fence
from quadsitl.fc.health import HealthReport
from quadsitl.fc.land_detector import LANDED_HEIGHT_M, LandDetector, still
from quadsitl.fc.moves import Path, TurningRamp
from quadsitl.fc.navigator.base import IN_AIR_HEIGHT_M, OK, SEVERITY_CRITICAL, SEVERITY_INFO, SEVERITY_WARNING, Answer, Navigator, _Leg
from quadsitl.fc.navigator.hold import HoldMode
from quadsitl.fc.navigator.land import LandMode
from quadsitl.fc.navigator.mission import MissionMode, _Mission
from quadsitl.fc.navigator.offboard import OffboardMode, OffboardTarget
from quadsitl.fc.navigator.orbit import OrbitMode
from quadsitl.fc.navigator.rtl import ReturnMode
from quadsitl.fc.navigator.takeoff import TakeoffMode
from quadsitl.fc.orbit import Orbit
from quadsitl.fc.params import ParameterStore
from quadsitl.fc.trajectory import Reference, hold

# PX4 custom_mode = main << 16 | sub << 24 (docs/design.md)
PX4_POSCTL = 0x00030000
PX4_OFFBOARD = 0x00060000
PX4_AUTO_READY = 0x01040000
PX4_AUTO_TAKEOFF = 0x02040000
PX4_AUTO_LOITER = 0x03040000
PX4_AUTO_MISSION = 0x04040000
PX4_AUTO_RTL = 0x05040000
PX4_AUTO_LAND = 0x06040000
PX4_DESCEND = PX4_AUTO_LAND  # PX4 shows its Descend failsafe as AUTO_LAND to ground stations
PX4_ORBIT = 0x01030000  # POSCTL, sub-mode ORBIT

MODES = {
    "position": PX4_POSCTL, "offboard": PX4_OFFBOARD, "takeoff": PX4_AUTO_TAKEOFF, "hold": PX4_AUTO_LOITER,
    "mission": PX4_AUTO_MISSION, "return": PX4_AUTO_RTL, "land": PX4_AUTO_LAND, "orbit": PX4_ORBIT,
}
MODE_OF_CUSTOM = {v: k for k, v in MODES.items()}
PLAN_MODE = {  # what the scenario plan's phases look like to a ground station
    "preflight": PX4_AUTO_READY, "spinup": PX4_AUTO_TAKEOFF, "takeoff": PX4_AUTO_TAKEOFF,
    "hold_before": PX4_AUTO_LOITER, "trajectory": PX4_AUTO_MISSION, "hold_after": PX4_AUTO_LOITER,
    "land": PX4_AUTO_LAND, "landed": PX4_AUTO_READY,
}
OFFBOARD_LOSS_MODE = ("position", "position", "position", "return", "land", "hold")  # COM_OBL_RC_ACT
LINK_LOSS_MODE = (None, "hold", "return", "land")  # NAV_DLL_ACT
GROUND_PRESS_M = 0.1  # the idle reference on the ground lies this far below it

# MAV_LANDED_STATE values (kept here so the commander stays free of the MAVLink dialect)
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4
# a scenario plan's phase as MAV_LANDED_STATE (any other phase: in the air)
_PLAN_LANDED = {"takeoff": LANDED_TAKEOFF, "land": LANDED_LANDING, "preflight": LANDED_ON_GROUND, "spinup": LANDED_ON_GROUND,
                "landed": LANDED_ON_GROUND}

NEEDS_POSITION = ("hold", "position", "mission", "return", "takeoff", "offboard", "orbit")  # PX4: local position
FD_FAIL_TILT_DEG = 60.0  # PX4's FD_FAIL_R / FD_FAIL_P defaults
FD_FAIL_TILT_S = 0.3  # PX4's FD_FAIL_R_TTRI / FD_FAIL_P_TTRI defaults
COS_FD_FAIL_TILT = math.cos(math.radians(FD_FAIL_TILT_DEG))
PREARM_REPORT_AFTER_S = 0.5  # a pre-arm problem standing this long is said (well within the second asked)
DESCEND_MIN_S = 1.0  # a blind descent is not taken for landed before it has run this long
DESCEND_PAST_FLOOR_M = 1.0  # a blind descent has landed once its IMU-integrated height is this far below the
# floor (the floor stops the vehicle without a jolt the fc could feel; 1 m covers the integration's drift)


class Commander(Navigator, TakeoffMode, LandMode, HoldMode, ReturnMode, OrbitMode, MissionMode,
                OffboardMode):
    def __init__(self, flight: FlightConfig, params: ParameterStore, plan: bool = True) -> None:
        self.params = params
        self.plan: ScenarioFlight | None = ScenarioFlight(flight) if plan else None
        self.armed = False
        self.mode = "hold"
        self.landed = True
        self.origin: tuple[float, float, float] | None = None  # home, where the estimate first became valid
        self.ground_ned = (0.0, 0.0, 0.0)  # where the vehicle stood when armed (or last landed)
        self.ref = hold((0.0, 0.0, 0.0))
        # the heading to hold [rad]: the scenario's flight.yaw_deg when given; else (PX4's way) the heading the
        # vehicle has, taken when it arms and when it takes off from the ground, then kept by every mode
        # until a command gives one (NAV_TAKEOFF or DO_REPOSITION param4, an offboard yaw, a mission item)
        self.yaw_given = flight.yaw_deg is not None
        self.yaw = math.radians(flight.yaw_deg) if self.yaw_given else 0.0
        self.leg: _Leg | None = None
        self.mission = _Mission()
        self.events: list[tuple[int, str]] = []
        self.reached: list[int] = []  # MISSION_ITEM_REACHED to send
        self.disarm_at: float | None = None  # auto-disarm on the ground (COM_DISARM_PRFLT, COM_DISARM_LAND)
        self._disarm_reason = "Disarmed: no takeoff"
        self.land_detector = LandDetector()
        self.last_t = 0.0
        self.est: Estimate | None = None
        # offboard: the latest target, when setpoints arrived, and the state of its shaping
        self.offboard: OffboardTarget | None = None
        self.offboard_at: float | None = None  # when the latest setpoint arrived
        self.offboard_move: Path | TurningRamp | None = None
        self.offboard_goal: tuple | None = None  # what offboard_move was planned for
        self.gcs_seen_at: float | None = None
        self.link_lost = False
        self._offboard_t: float | None = None
        self._phase = "ready"
        self.nav: HealthReport | None = None  # the tick's health (None: not watched, no sensor failsafes)
        self.orbit_plan: tuple | None = None  # DO_ORBIT: (centre, radius, speed, yaw behaviour, yaw then)
        self.orbit_path: Orbit | None = None  # the circle, once on it
        self.fence = Fence()  # fc/geofence.py: uploaded as mission type FENCE
        self.fence_breached = False
        self.rally: tuple[tuple[float, float, float], ...] = ()  # rally points (NED), for Return
        self.failsafe: str | None = None  # the sensor failsafe taken ("land", "descend", "terminate")
        self.failsafe_took = False  # a failsafe changed the mode since the ground last asked for one
        self._plan_failsafe = False  # a failsafe took over from the scenario plan
        self._descend_since = 0.0
        self._fd_since: float | None = None
        self._fd_said = False
        self._prearm_problems: tuple[str, ...] = ()
        self._prearm_since = 0.0
        self._prearm_said = True

    @property
    def done(self) -> bool:
        """The scenario plan has landed and disarmed (never, once a ground station took over; a failsafe
        that took over ends the run once it has landed and disarmed)."""
        if self._plan_failsafe:
            return not self.armed and self.landed
        return self.plan is not None and self.plan.done

    @property
    def is_armed(self) -> bool:
        if self.plan is not None:
            return self.plan.phase not in ("preflight", "landed")
        return self.armed

    @property
    def custom_mode(self) -> int:
        if self.plan is not None:
            return PLAN_MODE[self.plan.phase]
        return PX4_DESCEND if self.mode == "descend" else MODES[self.mode]

    @property
    def landed_state(self) -> int:
        if self.plan is not None:
            return _PLAN_LANDED.get(self.plan.phase, LANDED_IN_AIR)
        if self.landed or not self.armed:
            return LANDED_ON_GROUND
        if self.mode == "takeoff":
            return LANDED_TAKEOFF
        if self._phase == "land":
            return LANDED_LANDING
        return LANDED_IN_AIR

    @property
    def home_ned(self) -> tuple[float, float, float]:
        """PX4's home: where the vehicle armed (the scenario plan's origin while it flies), local NED m."""
        if self.origin is None and self.plan is not None and self.plan.origin is not None:
            return tuple(self.plan.origin)
        return tuple(self._home())

    def _take_over(self) -> None:
        """A ground station takes charge: leave the scenario plan where it is."""
        if self.plan is None:
            return
        p = self.plan
        self.armed = p.phase not in ("preflight", "landed")
        self.landed = p.phase in ("preflight", "spinup", "landed")
        self.ref = p._last_ref
        self.origin = p.origin if p.phase != "preflight" else self.origin
        self.ground_ned = p.origin
        self.yaw = p.yaw
        self.disarm_at = self._preflight_disarm_at(self.last_t) if self.armed and self.landed else None
        self.plan = None
        self._hold_here()

    def can_arm(self, t: float) -> Answer:
        """PX4's pre-arm checks for the current mode (the SYS_STATUS PREARM_CHECK bit), without arming."""
        if self.est is None or not self.est.valid:
            return Answer(False, "Arming denied: no position estimate yet", temporary=True)
        nav = self.nav
        if nav is not None:
            if not nav.attitude_valid:
                return Answer(False, "Arming denied: no attitude (IMU)", temporary=True)
            if not nav.position_valid:
                return Answer(False, "Arming denied: no position estimate", temporary=True)
        if not self.landed and self.plan is None:
            return Answer(False, "Arming denied: not landed")
        mode = self.mode if self.plan is None else "hold"
        if mode in ("land", "return", "descend"):
            return Answer(False, f"Arming denied: not in {mode.capitalize()} mode")
        if mode == "offboard" and not self._offboard_streaming(t):
            return Answer(False, "Arming denied: no offboard setpoints")
        if mode == "mission" and not self.mission.items:
            return Answer(False, "Arming denied: no mission")
        if self.params["GF_ACTION"] > 0 and not self.fence.empty:  # PX4: never arm where the fence is breached
            p = self.est.position_ned
            why = self.fence.breach(p[0], p[1])
            if why:
                return Answer(False, f"Arming denied: {why}")
        return OK

    def _mode_denied(self, mode: str) -> Answer | None:
        """A mode that cannot run on what the estimate has now (PX4's mode requirements), else None."""
        nav = self.nav
        if nav is None:
            return None
        if mode in NEEDS_POSITION and not nav.position_valid:
            return Answer(False, f"{mode.capitalize()} denied: no position estimate")
        if mode == "land" and not nav.altitude_valid:
            return Answer(False, "Land denied: no altitude estimate")
        return None

    def arm(self, t: float, force: bool = False) -> Answer:
        self._take_over()
        if self.armed:
            return OK
        if not force:
            answer = self.can_arm(t)
            if not answer.ok:
                return answer
        self.armed = True
        self.failsafe = None
        self.disarm_at = self._preflight_disarm_at(t)
        if self.est is not None and self.est.valid:
            self.ground_ned = self.est.position_ned
            self._keep_heading()
        self.ref = hold(self.ground_ned)
        self.leg = None
        if self.mode == "mission":
            self._start_mission(t)
        self._say(SEVERITY_INFO, "Armed")
        return OK

    def disarm(self, t: float, force: bool = False, reason: str = "Disarmed") -> Answer:
        self._take_over()
        if not self.armed:
            return OK
        if not self.landed and not force:
            return Answer(False, "Disarming denied: not landed")
        self.armed = False
        self.leg = None
        self.land_detector.reset()
        self.disarm_at = None
        self.landed = True  # PX4 too: a disarmed vehicle is on the ground (or will be)
        if self.mode in ("land", "return", "takeoff", "descend"):
            self.mode = "hold"  # the next arming should not be refused for the mode a landing left behind
        self._say(SEVERITY_INFO, reason)
        return OK

    def _preflight_disarm_at(self, t: float) -> float | None:
        self._disarm_reason = "Disarmed: no takeoff"
        limit = self.params["COM_DISARM_PRFLT"]
        return t + limit if limit > 0.0 else None

    def set_mode(self, t: float, mode: str) -> Answer:
        """Switch to one of MODES (PX4's rules for offboard and mission entry)."""
        if mode not in MODES:
            return Answer(False, f"mode {mode!r} not available")
        if mode == "takeoff":
            return self.takeoff(t, None)
        if mode == "land":
            return self.land(t)
        if mode == "return":
            return self.return_to_launch(t)
        if mode == "offboard" and not self._offboard_streaming(t):
            return Answer(False, "Offboard denied: setpoints must stream first", temporary=True)
        if mode == "orbit":
            return Answer(False, "Orbit denied: send MAV_CMD_DO_ORBIT")
        if mode == "mission" and not self.mission.items:
            return Answer(False, "Mission denied: no mission uploaded")
        denied = self._mode_denied(mode)
        if denied is not None and self.is_armed:
            return denied
        self._take_over()
        previous = self.mode
        self.mode = mode
        if mode in ("hold", "position"):
            self._hold_here()
        elif mode == "offboard":
            self.offboard_move = None
            self.offboard_goal = None
            self._offboard_t = None
        elif mode == "mission" and (previous != "mission" or self.mission.finished) and self.armed:
            self._start_mission(t)
        return OK

    def set_fence(self, fence: Fence) -> None:
        """A new geofence (fc/geofence.py), checked on the estimated position each tick in the air."""
        self.fence = fence
        self.fence_breached = False

    def _check_fence(self, t: float) -> None:
        """PX4's geofence: a breach of the uploaded fence, GF_MAX_HOR_DIST or GF_MAX_VER_DIST (0: off) is said
        once and acted on by GF_ACTION (0 none, 1 warning, 2 Hold, 3 Return, 4 terminate, 5 Land)."""
        p = self.params
        hmax, vmax = p["GF_MAX_HOR_DIST"], p["GF_MAX_VER_DIST"]
        if self.fence.empty and hmax <= 0.0 and vmax <= 0.0:
            return
        n, e, d = self.est.position_ned
        home = self._home()
        why = self.fence.breach(n, e)
        if not why and hmax > 0.0 and math.hypot(n - home[0], e - home[1]) > hmax:
            why = f"over {hmax:g} m from home"
        if not why and vmax > 0.0 and home[2] - d > vmax:
            why = f"over {vmax:g} m high"
        if not why:
            self.fence_breached = False
            return
        if self.fence_breached:
            return
        self.fence_breached = True
        action = int(p["GF_ACTION"])
        if action == 0:
            return
        then = {1: "", 2: ": Hold", 3: ": Return", 4: ": flight termination", 5: ": Land"}[action]
        self._say(SEVERITY_CRITICAL if action > 1 else SEVERITY_WARNING, f"Geofence: {why}{then}")
        if action == 4:
            self._take_over()
            self.disarm(t, force=True, reason="Disarmed: geofence flight termination")
        elif action > 1:
            self._take_over()
            self._switch(t, {2: "hold", 3: "return", 5: "land"}[action])

    def gcs_heartbeat(self, t: float) -> None:
        if self.link_lost:
            self._say(SEVERITY_INFO, "Data link regained")
        self.gcs_seen_at = t
        self.link_lost = False

    def update(self, t: float, est: Estimate, nav: HealthReport | None = None) -> Setpoint:
        self.last_t = t
        self.est = est
        self.nav = nav
        if nav is not None:
            self._sensor_failsafes(t)
            if not self.armed:
                self._prearm_report(t, nav)
        if self.plan is not None:
            return self.plan.update(t, est)
        if self.origin is None and est.valid:
            self.origin = est.position_ned
            self.ground_ned = est.position_ned
            self.ref = hold(self.ground_ned)
        if not self.armed:
            self._phase = "landed" if self.mode == "land" else "ready"
            if est.valid and self.landed:
                self.ref = hold(est.position_ned)
                self._keep_heading()
            return Setpoint(self._phase, False, self.ref, self.yaw, -1.0)
        self._failsafes(t)
        if not self.landed and self.est.valid:
            self._check_fence(t)
        yaw_rate = 0.0
        if self.mode == "descend":
            ref = self._descend_ref()
        elif self.mode == "offboard":
            ref = self._offboard_ref(t)
            if isinstance(self.offboard, OffboardTarget) and self.offboard.yaw_rate_rad_s is not None:
                yaw_rate = self.offboard.yaw_rate_rad_s
        elif self.mode == "orbit" and self.orbit_path is not None and self.leg is None:
            ref = self.orbit_path.at(t)
            self.yaw = self.orbit_path.yaw(t, heading_of(est))
            yaw_rate = self.orbit_path.yaw_rate(t)
        elif self.leg is not None:
            ref = self._follow_leg(t)
        else:
            ref = hold(self.ref.pos)
        if (self.landed and ref.pos[2] >= self.ground_ned[2] - IN_AIR_HEIGHT_M and self.leg is None
                and self.mode not in ("offboard", "descend")):
            g = self.ground_ned  # armed on the ground: idle, pressed a little into the floor
            ref = hold((g[0], g[1], g[2] + GROUND_PRESS_M))
        self.ref = ref
        self._detect_landing(t, est, ref)
        if self.landed and self.disarm_at is not None and t >= self.disarm_at:
            self.disarm(t, reason=self._disarm_reason)
        if self.mode == "descend":
            self._phase = "land"
        elif not (self._phase == "land" and self.mode in ("return", "mission")):
            self._phase = self.mode
        attitude = self.offboard if self.mode == "offboard" and isinstance(self.offboard, AttitudeTarget) else None
        return Setpoint(self._phase, self.armed, ref, self.yaw, -1.0, attitude, yaw_rate)

    def _failsafes(self, t: float) -> None:
        if self.mode == "offboard" and not self._offboard_alive(t):
            action = OFFBOARD_LOSS_MODE[int(self.params["COM_OBL_RC_ACT"])]
            self._say(SEVERITY_WARNING, f"Offboard lost: switching to {action.capitalize()}")
            self._switch(t, action)
        if (self.gcs_seen_at is not None and not self.link_lost and not self.landed
                and t - self.gcs_seen_at > self.params["COM_DL_LOSS_T"]):
            self.link_lost = True
            action = LINK_LOSS_MODE[int(self.params["NAV_DLL_ACT"])]
            self._say(SEVERITY_WARNING, "Data link lost" + (f": switching to {action.capitalize()}" if action else ""))
            if action is not None:
                self._switch(t, action)

    def battery_level(self, level: int, t: float) -> None:
        """PX4's battery failsafe on a new level (fc/battery.py): said once per level; COM_LOW_BAT_ACT 2 lands at
        critical, 3 returns at critical and lands at emergency; 0 only warns."""
        if level == 0:
            return
        act = int(self.params["COM_LOW_BAT_ACT"])
        action = None
        if level == 2:
            action = {2: "land", 3: "return"}.get(act)
        elif level == 3 and act in (2, 3):
            action = "land"
        name = ("", "Low", "Critical", "Emergency")[level]
        advice = {None: ("Return advised", "Landing advised", "Land now"), "land": ("",) * 3,
                  "return": ("",) * 3}[action][level - 1]
        what = f"switching to {action.capitalize()}" if action is not None else advice
        self._say(SEVERITY_WARNING if level == 1 else SEVERITY_CRITICAL, f"{name} battery level: {what}")
        if action is not None and self._in_air() and self.mode != action:
            self._take_over()
            self._switch(t, action)

    def controller_failed(self, text: str, t: float) -> None:
        """The position controller failed and the fc flies its fallback (fc/core.py): said, and landed if flying."""
        self._say(SEVERITY_CRITICAL, text)
        if self._in_air() and self.mode != "land":
            self._take_over()
            self._switch(t, "land")

    def _in_air(self) -> bool:
        if self.plan is not None:
            return self.plan.phase in ("takeoff", "hold_before", "trajectory", "hold_after", "land")
        return self.armed and not self.landed

    def _sensor_failsafes(self, t: float) -> None:
        """PX4's fallbacks on what the estimate lost: Terminate, Descend or Land (see the module doc)."""
        nav = self.nav
        self._failure_detector(t)
        if nav.silent or (nav.attitude_valid and nav.altitude_valid and nav.position_valid) or not self._in_air():
            return  # silent: the plant is not talking (realtime): no data, no clock, nothing to act on
        was_plan = self.plan is not None
        taken = None
        delay = self.params["COM_POS_FS_DELAY"]

        def lost(since_us: int) -> bool:
            return since_us >= 0 and t - since_us * 1e-6 >= delay

        if not nav.attitude_valid:
            taken = "terminate"
            self._take_over()
            self._say(SEVERITY_CRITICAL, "IMU lost: no attitude: flight termination")
            self.disarm(t, force=True, reason="Disarmed: flight termination")
        elif not nav.altitude_valid and lost(nav.altitude_invalid_since_us):
            if self.mode != "descend":
                taken = self._descend(t, "Altitude lost: Descend (blind)")
        elif not nav.position_valid and lost(nav.position_invalid_since_us):
            if self.mode not in ("land", "descend"):
                if self.land(t).ok:
                    taken = "land"
                    self._say(SEVERITY_CRITICAL, "Position lost: switching to Land")
                else:  # Land needs an altitude; without one (not lost for long yet), descend blind
                    taken = self._descend(t, "Position lost, no altitude: Descend (blind)")
        if taken is not None:
            self.failsafe = taken
            self.failsafe_took = True
            self._plan_failsafe = self._plan_failsafe or was_plan

    def _prearm_report(self, t: float, nav: HealthReport) -> None:
        """Say what keeps the vehicle from arming (PX4's "Preflight Fail: ..."), once a set of problems has
        stood for PREARM_REPORT_AFTER_S (start-up takes a few frames), and again whenever it changes."""
        if nav.attitude_valid and nav.position_valid and "imu" in nav.healthy:
            problems = ()  # the usual tick: nothing to report, nothing built
        else:
            problems = tuple(text for ok, text in (
                ("imu" in nav.healthy, "no IMU data"),
                (nav.attitude_valid, "no attitude estimate"),
                (nav.position_valid, "no position source (GPS or vision)"),
            ) if not ok)
        if problems != self._prearm_problems:
            self._prearm_problems, self._prearm_since, self._prearm_said = problems, t, not problems
        elif not self._prearm_said and t - self._prearm_since >= PREARM_REPORT_AFTER_S:
            self._prearm_said = True
            for text in problems:
                self._say(SEVERITY_CRITICAL, f"Preflight Fail: {text}")

    def _failure_detector(self, t: float) -> None:
        """PX4's attitude failure detection: tilt beyond FD_FAIL_TILT_DEG for FD_FAIL_TILT_S, reported."""
        if not self.is_armed or self.est is None:
            self._fd_since = None
            return
        w, x, y, z = self.est.quat
        cos_tilt = 1.0 - 2.0 * (x * x + y * y)  # the body z axis against the vertical
        if cos_tilt > COS_FD_FAIL_TILT:
            self._fd_since = None
            return
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, cos_tilt))))
        if self._fd_since is None:
            self._fd_since = t
        elif t - self._fd_since >= FD_FAIL_TILT_S and not self._fd_said:
            self._fd_said = True
            self._say(SEVERITY_CRITICAL, f"Critical failure: attitude (tilt {tilt:.0f} deg)")

    def _switch(self, t: float, mode: str) -> None:
        """A failsafe's switch: the mode the ground asked for is no longer the one flown (CURRENT_MODE says so)."""
        self.failsafe_took = True
        if mode == "land":
            self.land(t)
        elif mode == "return":
            self.return_to_launch(t)
        else:
            self.mode = mode
            self._hold_here()

    def _detect_landing(self, t: float, est: Estimate, ref: Reference) -> None:
        """The land detector (fc/land_detector.py) on the estimate; after a blind descent, stopped or far past
        the floor on the IMU alone counts as landed."""
        if self.landed:
            return
        is_still = still(est.velocity_ned)
        if self.mode == "descend":
            asked_down = t - self._descend_since >= DESCEND_MIN_S
            low = True
            if est.position_ned[2] - self.ground_ned[2] > DESCEND_PAST_FLOOR_M:
                is_still = True
        else:
            low = self.ground_ned[2] - est.position_ned[2] < LANDED_HEIGHT_M
            asked_down = ref.pos[2] >= self.ground_ned[2] - LANDED_HEIGHT_M and ref.vel[2] >= 0.0  # not climbing
        if self.land_detector.update(t, low, is_still, asked_down):
            self.landed = True
            self.leg = None
            self.ground_ned = est.position_ned
            self.ref = hold(self.ground_ned)
            self._say(SEVERITY_INFO, "Landing detected")
            if self.mode == "mission" and not self.mission.finished:
                self.reached.append(self.mission.items[self.mission.current].seq)
                self._mission_done()
            self.disarm_at = t + self.params["COM_DISARM_LAND"]
            self._disarm_reason = "Disarmed: landed"
