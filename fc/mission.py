"""The MAVLink mission protocol (upload, download, clear) and mission items in local NED.

Upload: MISSION_COUNT -> the fc requests each seq in order with MISSION_REQUEST_INT -> MISSION_ITEM_INT
-> a final MISSION_ACK; a silent partner is re-requested every 1.5 s, then the upload is cancelled.
Download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT (or the legacy MISSION_REQUEST)
per seq -> MISSION_ITEM_INT. Seq 0 is the first real item (PX4's habit: no home item). Items are
checked as they arrive; a bad one ends the upload with the MAV_MISSION_RESULT that names its fault.
Every frame gets the same limits (MAX_RANGE_M from home, 0.5..1000 m up); a parameter that is NaN
means "the default", as PX4 reads it, and one that is infinite is refused; a legacy MISSION_ITEM whose
x or y does not fit the MISSION_ITEM_INT it is stored as is refused, so a download never has to pack
an impossible value.
Items PX4 flies: waypoints, take-off, land, return, LOITER_TIME (a waypoint held param1 s), LOITER_UNLIM (held
until moved on), NAV_DELAY (held where the vehicle is, param1 s: how MAVSDK sends a loiter time), DO_CHANGE_SPEED (the horizontal speed of the legs after it, clamped to MPC_XY_VEL_MAX);
payload items (camera, gimbal, ROI, servo: IGNORED) are kept, downloaded as sent and flown past, and the
upload says how many. A new upload while a mission flies replaces it, flown from its first item.
Fence and rally points (mission types FENCE and RALLY, fc/geofence.py) are uploaded, downloaded and cleared
the same way, each type on its own; a complete upload replaces that type's items and goes to the commander.
"""

from __future__ import annotations

import logging
import math

from quadsitl.common.fastmav import FastPacker
from quadsitl.common.geodesy import Origin
from quadsitl.common.mav import mavlink
from quadsitl.common.ratelog import Throttle
from quadsitl.fc.commander import Commander
from quadsitl.fc.navigator.mission import MissionItem
from quadsitl.fc.geofence import fence_from_items, rally_from_items

log = logging.getLogger("quadsitl.fc")

RETRY_S = 1.5
RETRIES = 5
MAX_RANGE_M = 10_000.0  # horizontal distance from home, in every frame
MAX_HOLD_S = 3600.0
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
KINDS = {
    mavlink.MAV_CMD_NAV_WAYPOINT: "waypoint", mavlink.MAV_CMD_NAV_TAKEOFF: "takeoff",
    mavlink.MAV_CMD_NAV_LAND: "land", mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: "return",
    mavlink.MAV_CMD_NAV_LOITER_TIME: "waypoint", mavlink.MAV_CMD_NAV_LOITER_UNLIM: "waypoint",
    mavlink.MAV_CMD_DO_CHANGE_SPEED: "speed", mavlink.MAV_CMD_NAV_DELAY: "waypoint",
}
# payload items a plan carries (camera, gimbal, region of interest, servos): a multirotor without that payload
# flies on past them, as PX4 does when the payload is absent; the upload notes how many it passes over
IGNORED = {
    mavlink.MAV_CMD_DO_SET_ROI: "ROI", mavlink.MAV_CMD_DO_SET_ROI_LOCATION: "ROI", mavlink.MAV_CMD_DO_SET_ROI_NONE: "ROI",
    mavlink.MAV_CMD_DO_SET_ROI_WPNEXT_OFFSET: "ROI", mavlink.MAV_CMD_DO_MOUNT_CONTROL: "gimbal",
    mavlink.MAV_CMD_DO_MOUNT_CONFIGURE: "gimbal", mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW: "gimbal",
    mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE: "gimbal", mavlink.MAV_CMD_DO_DIGICAM_CONTROL: "camera",
    mavlink.MAV_CMD_DO_DIGICAM_CONFIGURE: "camera", mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST: "camera",
    mavlink.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL: "camera", mavlink.MAV_CMD_IMAGE_START_CAPTURE: "camera",
    mavlink.MAV_CMD_IMAGE_STOP_CAPTURE: "camera", mavlink.MAV_CMD_VIDEO_START_CAPTURE: "camera",
    mavlink.MAV_CMD_VIDEO_STOP_CAPTURE: "camera", mavlink.MAV_CMD_SET_CAMERA_MODE: "camera",
    mavlink.MAV_CMD_SET_CAMERA_ZOOM: "camera", mavlink.MAV_CMD_SET_CAMERA_FOCUS: "camera",
    mavlink.MAV_CMD_DO_SET_SERVO: "servo", mavlink.MAV_CMD_DO_SET_RELAY: "servo",
}
SPEED_MAX_M_S = 100.0
GLOBAL_FRAMES = {mavlink.MAV_FRAME_GLOBAL: False, mavlink.MAV_FRAME_GLOBAL_INT: False,
                 mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: True, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: True}


def item_to_ned(msg, home: Origin) -> MissionItem:
    """A MISSION_ITEM_INT as a MissionItem in local NED, or ValueError(MAV_MISSION_RESULT, reason)."""
    if msg.command in IGNORED:
        return MissionItem(msg.seq, "ignored", (math.nan, math.nan, math.nan), note=IGNORED[msg.command],
                           command=msg.command)
    kind = KINDS.get(msg.command)
    if kind is None:
        raise ValueError(mavlink.MAV_MISSION_UNSUPPORTED, f"command {msg.command} not supported in missions")
    params = (msg.param1, msg.param2, msg.param3, msg.param4)
    for i, p in enumerate(params):
        if math.isinf(p):  # NaN is PX4's "default"; infinity is nobody's
            raise ValueError(mavlink.MAV_MISSION_INVALID_PARAM1 + i, f"param{i + 1} infinite")
    if msg.command == mavlink.MAV_CMD_NAV_DELAY:  # hold where the last item left the vehicle (MAVSDK's loiter time)
        delay = 0.0 if math.isnan(msg.param1) else msg.param1
        if not 0.0 <= delay <= MAX_HOLD_S:  # -1 means a time of day (params 2-4): not kept by this fc
            raise ValueError(mavlink.MAV_MISSION_INVALID_PARAM1, f"delay {delay:g} s outside 0..{MAX_HOLD_S:g}")
        return MissionItem(msg.seq, "waypoint", (math.nan, math.nan, math.nan), hold_s=delay, command=msg.command)
    if kind == "speed":  # param2 the speed (-1 or NaN: no change), param1 its kind (air, ground: one for us)
        speed = msg.param2
        if math.isnan(speed) or speed == -1.0:
            speed = math.nan
        elif not 0.0 < speed <= SPEED_MAX_M_S:
            raise ValueError(mavlink.MAV_MISSION_INVALID_PARAM2, f"speed {speed:g} m/s outside 0..{SPEED_MAX_M_S:g}")
        return MissionItem(msg.seq, kind, (math.nan, math.nan, math.nan), speed_m_s=speed, command=msg.command)
    if msg.command == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
        hold_s = math.inf  # until the mission is moved on (MISSION_SET_CURRENT) or the mode changed
    else:
        hold_s = 0.0 if math.isnan(msg.param1) else msg.param1
    if kind == "waypoint" and not 0.0 <= hold_s <= MAX_HOLD_S and hold_s != math.inf:
        raise ValueError(mavlink.MAV_MISSION_INVALID_PARAM1, f"hold time {hold_s:g} s outside 0..{MAX_HOLD_S:g}")
    if kind == "return":
        return MissionItem(msg.seq, kind, (math.nan, math.nan, math.nan), command=msg.command)
    if not math.isfinite(msg.z):
        raise ValueError(mavlink.MAV_MISSION_INVALID_PARAM7, "altitude not finite")
    yaw = math.radians(msg.param4) if math.isfinite(msg.param4) else math.nan
    if msg.frame == mavlink.MAV_FRAME_LOCAL_NED:
        n, e, d = msg.x * 1e-4, msg.y * 1e-4, msg.z
        if math.hypot(n, e) > MAX_RANGE_M:
            raise ValueError(mavlink.MAV_MISSION_INVALID_PARAM5_X, f"waypoint {math.hypot(n, e):.0f} m from home")
    elif msg.frame in GLOBAL_FRAMES:
        lat, lon = msg.x * 1e-7, msg.y * 1e-7
        if not (-90.0 <= lat <= 90.0):
            raise ValueError(mavlink.MAV_MISSION_INVALID_PARAM5_X, f"latitude {lat} out of range")
        if not (-180.0 <= lon <= 180.0):
            raise ValueError(mavlink.MAV_MISSION_INVALID_PARAM6_Y, f"longitude {lon} out of range")
        alt_amsl = msg.z + home.alt_m if GLOBAL_FRAMES[msg.frame] else msg.z
        if msg.x == 0 and msg.y == 0:  # no position: where the vehicle is (take-off, land)
            n = e = math.nan
            d = home.alt_m - alt_amsl
        else:
            n, e, d = home.to_ned(lat, lon, alt_amsl)
            if math.hypot(n, e) > MAX_RANGE_M:
                raise ValueError(mavlink.MAV_MISSION_INVALID_PARAM5_X, f"waypoint {math.hypot(n, e):.0f} m from home")
    else:
        raise ValueError(mavlink.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {msg.frame} not supported")
    if kind != "land" and not 0.5 <= -d <= 1000.0:
        raise ValueError(mavlink.MAV_MISSION_INVALID_PARAM7, f"altitude {-d:.1f} m above home outside 0.5..1000")
    if kind == "takeoff":
        n = e = math.nan
    return MissionItem(msg.seq, kind, (n, e, d), hold_s=hold_s if kind == "waypoint" else 0.0, yaw_rad=yaw,
                       command=msg.command)


class MissionService:
    def __init__(self, commander: Commander, packer: FastPacker, home: Origin, throttle: Throttle | None = None) -> None:
        self.commander = commander
        self.throttle = throttle or Throttle(log)
        self.packer = packer
        self.home = home
        self.items: list = []  # the uploaded MISSION_ITEM_INT messages, as received (for download)
        self.fence_items: list = []  # the same for the FENCE and RALLY types
        self.rally_items: list = []
        self._type = mavlink.MAV_MISSION_TYPE_MISSION  # of the upload under way
        self._partner: tuple[int, int] | None = None
        self._count = 0
        self._incoming: list = []
        self._last_rx_us = 0
        self._retries = 0
        self.refused = 0

    @property
    def uploading(self) -> bool:
        return self._partner is not None

    def handle(self, msg, src: tuple[int, int], now_us: int) -> list[bytes]:
        t = msg.get_type()
        mission_type = getattr(msg, "mission_type", 0)
        if t == "MISSION_COUNT":
            return self._begin_upload(msg.count, mission_type, src, now_us)
        if t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._item(msg, src, now_us)
        if t == "MISSION_REQUEST_LIST":
            stored = self._stored(mission_type)
            if stored is None:
                return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
            return [self.packer.pack("MISSION_COUNT", src[0], src[1], len(stored), mission_type)]
        if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            stored = self._stored(mission_type)
            if stored is None or not 0 <= msg.seq < len(stored):
                return [self._ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)]
            return [self._item_packet(stored[msg.seq], src, mission_type)]
        if t == "MISSION_CLEAR_ALL":
            if mission_type in (mavlink.MAV_MISSION_TYPE_FENCE, mavlink.MAV_MISSION_TYPE_ALL):
                self.fence_items = []
                self.commander.set_fence(fence_from_items([], self.home))
            if mission_type in (mavlink.MAV_MISSION_TYPE_RALLY, mavlink.MAV_MISSION_TYPE_ALL):
                self.rally_items = []
                self.commander.set_rally(())
            if mission_type in (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_ALL):
                answer = self.commander.set_mission([])
                if not answer.ok:
                    return [self._ack(src, mavlink.MAV_MISSION_DENIED, mission_type)]
                self.items = []
            elif mission_type not in (mavlink.MAV_MISSION_TYPE_FENCE, mavlink.MAV_MISSION_TYPE_RALLY):
                return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
            return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mission_type)]
        if t == "MISSION_SET_CURRENT":
            self.commander.set_mission_current(self.commander.last_t, msg.seq)
            return []
        if t == "MISSION_ACK" and self._partner == src and msg.type != mavlink.MAV_MISSION_ACCEPTED:
            log.warning("mission upload from %s cancelled by the sender (result %d)", src, msg.type)
            self._partner = None  # the uploader gave up
        return []  # MISSION_ACK from the ground ends a download: nothing to answer

    def poll(self, now_us: int) -> list[bytes]:
        """Re-request the item a silent uploader owes us; cancel after RETRIES."""
        if self._partner is None or now_us - self._last_rx_us < RETRY_S * 1e6:
            return []
        self._retries += 1
        self._last_rx_us = now_us
        if self._retries > RETRIES:
            src, self._partner = self._partner, None
            log.warning("mission upload from %s cancelled: no item %d", src, len(self._incoming))
            return [self._ack(src, mavlink.MAV_MISSION_OPERATION_CANCELLED, self._type)]
        return [self._request(len(self._incoming))]

    def _stored(self, mission_type: int) -> list | None:
        return {mavlink.MAV_MISSION_TYPE_MISSION: self.items, mavlink.MAV_MISSION_TYPE_FENCE: self.fence_items,
                mavlink.MAV_MISSION_TYPE_RALLY: self.rally_items}.get(mission_type)

    def _begin_upload(self, count: int, mission_type: int, src, now_us: int) -> list[bytes]:
        if self._stored(mission_type) is None:
            return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
        if count == 0:
            if mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
                return self._complete(src, mission_type, [])
            answer = self.commander.set_mission([])
            if answer.ok:
                self.items = []
            return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED if answer.ok else mavlink.MAV_MISSION_DENIED)]
        if count > 1000:
            return [self._ack(src, mavlink.MAV_MISSION_NO_SPACE)]
        if self._partner is not None and self._partner != src:  # PX4: busy with another uploader
            return [self._ack(src, mavlink.MAV_MISSION_DENIED),
                    self.packer.pack("STATUSTEXT", mavlink.MAV_SEVERITY_WARNING, b"mission upload busy")]
        self._partner, self._count, self._incoming, self._type = src, count, [], mission_type
        self._last_rx_us, self._retries = now_us, 0
        return [self._request(0)]

    def _complete(self, src, mission_type: int, items: list) -> list[bytes]:
        """A whole FENCE or RALLY upload: checked as a whole, then it replaces that type's items."""
        try:
            if mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
                fence = fence_from_items(items, self.home)
            else:
                rally = rally_from_items(items, self.home)
        except ValueError as exc:
            result, reason = exc.args
            self.refused += 1
            self.throttle("fence_refused", "%s upload refused: %s", _TYPE_NAME[mission_type], reason)
            return [self._ack(src, result, mission_type),
                    self.packer.pack("STATUSTEXT", mavlink.MAV_SEVERITY_WARNING, reason.encode()[:50])]
        if mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            self.fence_items = items
            self.commander.set_fence(fence)
        else:
            self.rally_items = items
            self.commander.set_rally(rally)
        log.info("%s of %d items accepted", _TYPE_NAME[mission_type], len(items))
        return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mission_type)]

    def _item(self, msg, src, now_us: int) -> list[bytes]:
        if self._partner != src:
            return []  # not uploading with this sender (a stray or late resend)
        expected = len(self._incoming)
        if msg.seq != expected:
            return [self._request(expected)]  # a resend of one we have, or one ahead: ask again in order
        self._last_rx_us = now_us
        if getattr(msg, "mission_type", 0) != self._type:
            self._partner = None
            return [self._ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE, self._type)]
        if self._type != mavlink.MAV_MISSION_TYPE_MISSION:  # fence and rally: checked whole, at the end
            if msg.get_type() == "MISSION_ITEM":
                try:
                    msg = _as_int_item(msg)
                except ValueError as exc:
                    self._partner = None
                    return [self._ack(src, exc.args[0], self._type)]
            self._incoming.append(msg)
            self._retries = 0
            if len(self._incoming) < self._count:
                return [self._request(len(self._incoming))]
            self._partner = None
            return self._complete(src, self._type, self._incoming)
        try:
            if msg.get_type() == "MISSION_ITEM":  # legacy float item: store as its INT form
                msg = _as_int_item(msg)
            item_to_ned(msg, self.home)
        except ValueError as exc:
            result, reason = exc.args
            self.refused += 1
            self._partner = None
            self.throttle("mission_item_refused", "mission item %d refused: %s", msg.seq, reason)
            return [self._ack(src, result), self.packer.pack("STATUSTEXT", mavlink.MAV_SEVERITY_WARNING,
                                                             f"mission item {msg.seq}: {reason}".encode()[:50])]
        self._incoming.append(msg)
        self._retries = 0  # the budget of re-requests is per item
        if len(self._incoming) < self._count:
            return [self._request(len(self._incoming))]
        self._partner = None
        items = [item_to_ned(m, self.home) for m in self._incoming]
        answer = self.commander.set_mission(items)
        if not answer.ok:
            return [self._ack(src, mavlink.MAV_MISSION_DENIED),
                    self.packer.pack("STATUSTEXT", mavlink.MAV_SEVERITY_WARNING, answer.reason.encode()[:50])]
        self.items = self._incoming
        log.info("mission of %d items accepted", len(self.items))
        out = [self._ack(src, mavlink.MAV_MISSION_ACCEPTED)]
        passed = sorted({i.note for i in items if i.kind == "ignored"})
        if passed:
            n = sum(i.kind == "ignored" for i in items)
            text = f"Mission: {n} items flown past ({', '.join(passed)})"
            log.info("%s", text)
            out.append(self.packer.pack("STATUSTEXT", mavlink.MAV_SEVERITY_INFO, text.encode()[:50]))
        return out

    def _request(self, seq: int) -> bytes:
        s, c = self._partner
        return self.packer.pack("MISSION_REQUEST_INT", s, c, seq, self._type)

    def _ack(self, src, result: int, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> bytes:
        return self.packer.pack("MISSION_ACK", src[0], src[1], result, mission_type)

    def _item_packet(self, m, src, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> bytes:
        current = 1 if mission_type == mavlink.MAV_MISSION_TYPE_MISSION and m.seq == self.commander.mission.current else 0
        return self.packer.pack("MISSION_ITEM_INT", src[0], src[1], m.seq, m.frame, m.command, current,
                                m.autocontinue, m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z, mission_type)


_TYPE_NAME = {mavlink.MAV_MISSION_TYPE_FENCE: "fence", mavlink.MAV_MISSION_TYPE_RALLY: "rally points"}


def _as_int_item(msg):
    """A legacy MISSION_ITEM (float lat/lon) as the MISSION_ITEM_INT it stands for, or ValueError."""
    frame = {mavlink.MAV_FRAME_GLOBAL: mavlink.MAV_FRAME_GLOBAL_INT,
             mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}.get(msg.frame, msg.frame)
    scale = 1e4 if msg.frame == mavlink.MAV_FRAME_LOCAL_NED else 1e7
    x, y = (_int32(v * scale, result) for v, result in ((msg.x, mavlink.MAV_MISSION_INVALID_PARAM5_X),
                                                          (msg.y, mavlink.MAV_MISSION_INVALID_PARAM6_Y)))
    return mavlink.MAVLink_mission_item_int_message(
        msg.target_system, msg.target_component, msg.seq, frame, msg.command, msg.current, msg.autocontinue,
        msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z, getattr(msg, "mission_type", 0))


def _int32(value: float, result: int) -> int:
    """A legacy item's scaled x or y as the int32 MISSION_ITEM_INT carries (NaN: no position), or ValueError."""
    if math.isnan(value):
        return 0
    if not INT32_MIN <= value <= INT32_MAX:  # +/-inf too
        raise ValueError(result, f"coordinate {value:g} does not fit the item")
    return round(value)
