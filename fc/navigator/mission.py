"""Mission: fly the uploaded items in order (PX4's rules for DO items, loiters, speeds, take-off and return)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from quadsitl.fc.moves import Limits
from quadsitl.fc.navigator.base import OK, SEVERITY_INFO, Answer, _Leg


@dataclass(frozen=True)
class MissionItem:
    """A mission item the commander can fly, already in local NED (seq as on the wire)."""

    seq: int
    kind: str  # "waypoint", "takeoff", "land", "return", "speed" (DO_CHANGE_SPEED), "ignored" (a payload item)
    pos_ned: tuple[float, float, float]  # NaN for "here" on an axis
    hold_s: float = 0.0  # inf: until moved on (LOITER_UNLIM)
    yaw_rad: float = math.nan
    speed_m_s: float = math.nan  # "speed": the legs' horizontal speed from here on (NaN: no change)
    note: str = ""  # "ignored": what it was for (camera, gimbal, ROI, servo)
    command: int = 0  # the MAV_CMD it came as


@dataclass
class _Mission:
    items: list[MissionItem] = field(default_factory=list)
    current: int = 0
    reached_at: float | None = None
    finished: bool = False
    speed_m_s: float = math.nan  # set by DO_CHANGE_SPEED items flown so far (NaN: MPC_XY_VEL_MAX)


class MissionMode:
    """Mission: set, start, jump to an item, fly each and say each reached."""

    def set_mission(self, items: list[MissionItem]) -> Answer:
        """A new mission; one uploaded while a mission flies replaces it and is flown from its first item, from
        where the vehicle is stopping (PX4 switches to the new one)."""
        flying = self.mode == "mission" and self.armed and not self.landed and not self.mission.finished
        self.mission = _Mission(list(items))
        if flying:
            if not self.mission.items:
                self._say(SEVERITY_INFO, "Mission cleared: holding")
                self.mode = "hold"
                self._hold_here()
            else:
                self._say(SEVERITY_INFO, "Mission updated: flying the new one")
                self._fly_item(self.last_t, [], self._stop_point())
        return OK

    def start_mission(self, t: float) -> Answer:
        """MISSION_START: switch to mission mode and fly from the first item."""
        if not self.mission.items:
            return Answer(False, "Mission denied: no mission uploaded")
        denied = self._mode_denied("mission")
        if denied is not None and self.is_armed:
            return denied
        self._take_over()
        self.mode = "mission"
        self.mission.current = 0
        self.mission.finished = False
        if self.armed:
            self._start_mission(t)
        return OK

    def _start_mission(self, t: float) -> None:
        m = self.mission
        if not m.items:
            return
        if m.finished:  # flown to the end before: start again from the first item, as PX4 does
            m.current = 0
        m.finished = False
        m.reached_at = None
        m.current = min(m.current, len(m.items) - 1)
        prefix: list[tuple[float, float, float]] = []
        here = self._stop_point() if not self.landed else self.ground_ned
        if self.landed and m.items[m.current].kind != "takeoff":  # PX4 inserts a take-off first
            here = (self.ground_ned[0], self.ground_ned[1], self._home()[2] - self.params["MIS_TAKEOFF_ALT"])
            prefix = [here]
        self._fly_item(t, prefix, here)

    def set_mission_current(self, t: float, seq: int) -> None:
        """MISSION_SET_CURRENT: fly from item `seq` now if the mission is flying, else start there."""
        m = self.mission
        if not 0 <= seq < len(m.items):
            return
        m.current = seq
        m.finished = False
        m.reached_at = None
        if self.mode == "mission" and self.armed and not self.landed:
            self._fly_item(t, [], self._stop_point())

    def _fly_item(self, t: float, prefix: list[tuple[float, float, float]], here: tuple[float, float, float]) -> None:
        """Fly to the current item (after `prefix`, the inserted take-off), from `here`."""
        m = self.mission
        while m.items[m.current].kind in ("speed", "ignored"):  # DO items take effect at once, in order
            item = m.items[m.current]
            if item.kind == "speed" and not math.isnan(item.speed_m_s):
                m.speed_m_s = item.speed_m_s
            self.reached.append(item.seq)
            if m.current + 1 >= len(m.items):
                self._mission_done()
                self._hold_here()
                return
            m.current += 1
        item = m.items[m.current]
        if item.kind == "land":
            p = item.pos_ned
            target = (here[0] if math.isnan(p[0]) else p[0], here[1] if math.isnan(p[1]) else p[1], here[2])
            self._fly([*prefix, target], "land", t)
            return
        if item.kind == "return":
            self._fly([*prefix, *self._return_path(here)], "land", t)
            return
        target = tuple(h if math.isnan(v) else v for v, h in zip(item.pos_ned, here))
        if math.isfinite(item.yaw_rad):
            self.yaw = item.yaw_rad
        self._fly([*prefix, target], "next", t, self._mission_limits())  # type: ignore[list-item]

    def _mission_limits(self) -> Limits | None:
        """The legs' limits: DO_CHANGE_SPEED's speed, never above MPC_XY_VEL_MAX (None: the defaults)."""
        speed = self.mission.speed_m_s
        if math.isnan(speed):
            return None
        lim = self._limits()
        return replace(lim, xy_speed=min(speed, lim.xy_speed))

    def _mission_arrived(self, t: float) -> None:
        m = self.mission
        item = m.items[m.current]
        if m.reached_at is None:
            m.reached_at = t
            self.reached.append(item.seq)
        self.leg = _Leg([], "next", None)  # hold here while the item's hold time runs
        if t - m.reached_at < item.hold_s:
            return
        m.reached_at = None
        self.leg = None
        if m.current + 1 >= len(m.items):
            self._mission_done()
            return
        m.current += 1
        self._fly_item(t, [], self.ref.pos)

    def _mission_done(self) -> None:
        self.mission.finished = True
        self._say(SEVERITY_INFO, "Mission finished")
