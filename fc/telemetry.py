"""fc -> ground MAVLink: identity and the streams a ground station reads (PX4's encoding).

Streams go out by default at PX4-like rates (QGroundControl does not ask PX4 for streams); each
rate can be changed with SET_MESSAGE_INTERVAL, and any stream (plus AUTOPILOT_VERSION) can be asked
for once with REQUEST_MESSAGE. Times are the fc's clock (simulation time in lockstep).

What depends on health reads the tick's `HealthReport` (fc/health.py, carried by `TickResult.health`):
SYS_STATUS present/enabled/health bits say what the fc really receives and what its estimate is worth,
and, as PX4 does, LOCAL_POSITION_NED and GLOBAL_POSITION_INT stop while the position estimate is
invalid (ALTITUDE while the altitude is, ATTITUDE while the IMU is); GPS_RAW_INT says NO_FIX while GPS
is unhealthy rather than repeat the last fix.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from quadsitl.common.fastmav import FastPacker, msg_id
from quadsitl.common.geodesy import Origin
from quadsitl.common.mav import mavlink, wire_int
from quadsitl.common.rotation import euler_from_quat
from quadsitl.fc.commander import PX4_AUTO_READY
from quadsitl.fc.core import INTERNAL_FIELDS, TickResult
from quadsitl.fc.estimator import Estimate
from quadsitl.fc.health import HealthReport
from quadsitl.fc.standard_modes import MODES_SEQ, current_mode_fields

INT32 = (-(2**31) + 1, 2**31 - 1)  # an int32 field's range, for wire_int: an estimate gone wild still packs
POS_VEL_ACC_MASK = 0  # POSITION_TARGET_LOCAL_NED: position, velocity and acceleration all valid


# default stream intervals [us] (0 = only on request)
DEFAULT_INTERVALS_US = {
    "HEARTBEAT": 1_000_000, "SYS_STATUS": 1_000_000, "BATTERY_STATUS": 1_000_000,
    "EXTENDED_SYS_STATE": 1_000_000, "HOME_POSITION": 2_000_000, "SYSTEM_TIME": 1_000_000,
    "GPS_RAW_INT": 1_000_000, "VFR_HUD": 250_000, "ALTITUDE": 100_000, "ATTITUDE": 50_000,
    "LOCAL_POSITION_NED": 100_000, "GLOBAL_POSITION_INT": 100_000, "POSITION_TARGET_LOCAL_NED": 100_000,
    "DEBUG_VECT": 100_000, "NAMED_VALUE_FLOAT": 1_000_000, "MISSION_CURRENT": 1_000_000,
    "HIGHRES_IMU": 0, "FLIGHT_INFORMATION": 0, "CURRENT_MODE": 2_000_000, "AVAILABLE_MODES_MONITOR": 5_000_000,
}
# SYS_STATUS bits per source the fc may receive (present once seen, healthy while fresh: fc/health.py)
SOURCE_BITS = {
    "imu": mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
    "mag": mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG,
    "baro": mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
    "gps": mavlink.MAV_SYS_STATUS_SENSOR_GPS,
    "pose": mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION,
}
# what the fc itself does, always present: rate and attitude control (healthy with an attitude),
# altitude and position control (healthy with those estimates), motor outputs, the AHRS, pre-arm checks
ATTITUDE_BITS = (mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                 | mavlink.MAV_SYS_STATUS_AHRS)
CONTROL_BITS = (ATTITUDE_BITS | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                | mavlink.MAV_SYS_STATUS_PREARM_CHECK)


def sys_status_bits(h: HealthReport | None) -> tuple[int, int, int]:
    """(present, enabled, health) of SYS_STATUS for a tick's health (None: nothing received yet)."""
    present = CONTROL_BITS
    if h is None:
        return present, present, 0
    for name in h.present:
        present |= SOURCE_BITS[name]
    health = 0 if h.silent else mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    for name in h.healthy:
        health |= SOURCE_BITS[name]
    if h.attitude_valid:
        health |= ATTITUDE_BITS
    if h.altitude_valid:
        health |= mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    if h.position_valid:
        health |= mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    if h.prearm_ok:
        health |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
    return present, present, health
# honest capability bits: what the fc does today
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # reads as PX4 1.15.0 (official) to the tools
BATTERY_V = 16.2  # a healthy 4S pack: what is reported without a battery model (fc/battery.py simulates one)


class Status(NamedTuple):
    """What the commander says of the vehicle, for the heartbeat and EXTENDED_SYS_STATE."""

    custom_mode: int = PX4_AUTO_READY
    armed: bool = False
    landed_state: int = mavlink.MAV_LANDED_STATE_ON_GROUND
    mission_seq: int = 0
    mission_total: int = 0
    home_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)  # where it armed (PX4's home), local NED m
    armed_utc_us: int = 0  # FLIGHT_INFORMATION: when it last armed and took off (0: not yet)
    takeoff_utc_us: int = 0
    intended_custom_mode: int = PX4_AUTO_READY  # the mode the ground last asked for (CURRENT_MODE)


class Telemetry:
    def __init__(self, packer: FastPacker, home: Origin | None = None) -> None:
        self.packer = packer
        self.home = home or Origin()
        self.intervals_us = dict(DEFAULT_INTERVALS_US)
        self._next_us = {name: 0 for name in self.intervals_us}
        self._earliest_us = 0  # the soonest any stream is due: most ticks stop at this one comparison
        self.by_id = {msg_id(name): name for name in self.intervals_us}

    def set_interval(self, message_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL: -1 stops a stream, 0 restores its default; False for a stream we lack."""
        name = self.by_id.get(message_id)
        if name is None:
            return False
        if interval_us < 0:
            self.intervals_us[name] = 0
        elif interval_us == 0:
            self.intervals_us[name] = DEFAULT_INTERVALS_US[name]
        else:
            self.intervals_us[name] = int(interval_us)
        self._next_us[name] = 0  # the new rate starts now, not after the old interval
        self._earliest_us = 0
        return True

    def due(self, t_us: int) -> list[str]:
        """Streams whose time has come (each at most once per call)."""
        if t_us < self._earliest_us:
            return []
        out = []
        earliest = None
        for name, interval in self.intervals_us.items():
            if interval <= 0:
                continue
            if t_us >= self._next_us[name]:
                self._next_us[name] = max(self._next_us[name] + interval, t_us)
                out.append(name)
            nxt = self._next_us[name]
            if earliest is None or nxt < earliest:
                earliest = nxt
        self._earliest_us = earliest if earliest is not None else t_us + 1_000_000
        return out

    def autopilot_version(self) -> bytes:
        return self.packer.pack("AUTOPILOT_VERSION", CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0,
                                [0] * 8, [0] * 8, [0] * 8, 0, 0, 1)

    def build(self, name: str, t_us: int, est: Estimate, tick: TickResult | None, status: Status,
              gps=None, unix_us: int = 0, thrust_fraction: float = 0.0, sensor=None, battery=None) -> list[bytes]:
        """One message of the stream `name` (empty when there is nothing to say yet)."""
        pack = self.packer.pack
        ms = (t_us // 1000) & 0xFFFFFFFF
        p, v = est.position_ned, est.velocity_ned
        h = tick.health if tick is not None else None
        if name == "HEARTBEAT":
            return [self.heartbeat(status)]
        if name == "SYS_STATUS":
            present, enabled, health = sys_status_bits(h)
            present |= mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
            enabled |= mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
            b = battery
            if b is None:
                return [pack("SYS_STATUS", present, enabled, health, 0, int(BATTERY_V * 1000), -1, 100, 0, 0, 0, 0, 0, 0)]
            if b.level < 2:
                health |= mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
            return [pack("SYS_STATUS", present, enabled, health, 0, wire_int(b.voltage_v * 1000, 0, 65535),
                         wire_int(b.current_a * 100, -1, 32767), wire_int(b.remaining * 100, 0, 100), 0, 0, 0, 0, 0, 0)]
        if name == "BATTERY_STATUS":
            b = battery
            if b is None:
                return [pack("BATTERY_STATUS", 0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                             2500, [4050] * 4 + [65535] * 6, -1, -1, -1, 100)]
            cell_mv = wire_int(b.voltage_v / max(b.cells, 1) * 1000, 0, 65534)
            cells = [cell_mv] * min(b.cells, 10) + [65535] * (10 - min(b.cells, 10))
            return [pack("BATTERY_STATUS", 0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                         32767, cells, wire_int(b.current_a * 100, -1, 32767), wire_int(b.consumed_mah, -1, INT32[1]),
                         wire_int(b.energy_j / 100, -1, INT32[1]), wire_int(b.remaining * 100, 0, 100),
                         wire_int(b.time_remaining_s, 0, INT32[1]), mavlink.MAV_BATTERY_CHARGE_STATE_OK + b.level)]
        if name == "EXTENDED_SYS_STATE":
            return [pack("EXTENDED_SYS_STATE", mavlink.MAV_VTOL_STATE_UNDEFINED, status.landed_state)]
        if name == "MISSION_CURRENT":
            return [self.mission_current(status)]
        if name == "CURRENT_MODE":
            return [pack("CURRENT_MODE", *current_mode_fields(status.custom_mode, status.intended_custom_mode))]
        if name == "AVAILABLE_MODES_MONITOR":
            return [pack("AVAILABLE_MODES_MONITOR", MODES_SEQ)]
        if name == "HOME_POSITION":
            hn = status.home_ned
            lat, lon, alt = self.home.to_geodetic(*hn)
            return [pack("HOME_POSITION", wire_int(lat * 1e7, *INT32), wire_int(lon * 1e7, *INT32),
                         wire_int(alt * 1000, *INT32), *hn, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, t_us)]
        if name == "HIGHRES_IMU":  # the plant's newest HIL_SENSOR as read (its bits say what is new)
            if sensor is None:
                return []
            m = sensor.decode() if hasattr(sensor, "decode") else sensor
            return [pack("HIGHRES_IMU", m.time_usec, m.xacc, m.yacc, m.zacc, m.xgyro, m.ygyro, m.zgyro, m.xmag,
                         m.ymag, m.zmag, m.abs_pressure, m.diff_pressure, m.pressure_alt, m.temperature,
                         m.fields_updated & 0xFFFF, 0)]
        if name == "FLIGHT_INFORMATION":
            return [pack("FLIGHT_INFORMATION", ms, status.armed_utc_us, status.takeoff_utc_us, 0)]
        if name == "SYSTEM_TIME":
            return [pack("SYSTEM_TIME", unix_us, ms)]
        if name == "GPS_RAW_INT":
            if gps is None or (h is not None and "gps" not in h.healthy):  # no fix, or none fresh
                return [pack("GPS_RAW_INT", t_us, mavlink.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535, 65535, 65535, 65535, 0)]
            return [pack("GPS_RAW_INT", gps.time_usec, gps.fix_type, gps.lat, gps.lon, gps.alt, gps.eph, gps.epv,
                         gps.vel, gps.cog, gps.satellites_visible)]
        if not est.valid:
            return []
        if h is not None and not (h.position_valid if name in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT") else
                                  h.altitude_valid if name == "ALTITUDE" else h.attitude_valid):
            return []  # PX4 stops publishing what its estimate no longer knows
        if name == "ATTITUDE":
            roll, pitch, yaw = euler_from_quat(est.quat)
            return [pack("ATTITUDE", ms, roll, pitch, yaw, *est.rates_frd)]
        if name == "LOCAL_POSITION_NED":
            return [pack("LOCAL_POSITION_NED", ms, p[0], p[1], p[2], v[0], v[1], v[2])]
        if name == "GLOBAL_POSITION_INT":
            lat, lon, alt = self.home.to_geodetic(*p)
            hdg = self._heading_deg(est)
            return [pack("GLOBAL_POSITION_INT", ms, wire_int(lat * 1e7, *INT32), wire_int(lon * 1e7, *INT32),
                         wire_int(alt * 1000, *INT32), wire_int(-p[2] * 1000, *INT32), wire_int(v[0] * 100),
                         wire_int(v[1] * 100), wire_int(v[2] * 100), wire_int(hdg * 100, 0, 36000) % 36000)]
        if name == "VFR_HUD":
            speed = math.hypot(v[0], v[1])
            return [pack("VFR_HUD", speed, speed, wire_int(self._heading_deg(est), 0, 360) % 360,
                         wire_int(thrust_fraction * 100, 0, 100), self.home.alt_m - p[2], -v[2])]
        if name == "ALTITUDE":
            amsl = self.home.alt_m - p[2]
            return [pack("ALTITUDE", t_us, amsl, amsl, -p[2], -p[2], math.nan, -p[2])]
        if tick is None:
            return []
        if name == "POSITION_TARGET_LOCAL_NED":
            r = tick.setpoint.ref
            return [pack("POSITION_TARGET_LOCAL_NED", ms, mavlink.MAV_FRAME_LOCAL_NED, POS_VEL_ACC_MASK,
                         r.pos[0], r.pos[1], r.pos[2], r.vel[0], r.vel[1], r.vel[2], r.acc[0], r.acc[1], r.acc[2],
                         tick.setpoint.yaw_rad, 0.0)]
        if name == "DEBUG_VECT":
            return self.smc(t_us, tick)
        return []

    @staticmethod
    def _heading_deg(est: Estimate) -> float:
        w, x, y, z = est.quat
        return math.degrees(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))) % 360.0

    def heartbeat(self, status: Status) -> bytes:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if status.armed else 0)
        state = mavlink.MAV_STATE_ACTIVE if status.armed else mavlink.MAV_STATE_STANDBY
        return self.packer.pack(
            "HEARTBEAT", mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, status.custom_mode, state,
        )

    def mission_current(self, status: Status) -> bytes:
        return self.packer.pack("MISSION_CURRENT", status.mission_seq, status.mission_total, 0, 0)

    def statustext(self, severity: int, text: str) -> bytes:
        return self.packer.pack("STATUSTEXT", severity, text.encode()[:50])

    def loop_stats(self, t_us: int, stats: dict, skipped: int) -> list[bytes]:
        """The loop's own statistics, as NAMED_VALUE_FLOAT (microseconds and counts)."""
        ms = (t_us // 1000) & 0xFFFFFFFF
        pack = self.packer.pack
        return [
            pack("NAMED_VALUE_FLOAT", ms, b"loop_p50", stats["period_error_p50_us"]),
            pack("NAMED_VALUE_FLOAT", ms, b"loop_p99", stats["period_error_p99_us"]),
            pack("NAMED_VALUE_FLOAT", ms, b"loop_max", stats["period_error_max_us"]),
            pack("NAMED_VALUE_FLOAT", ms, b"loop_miss", float(stats["missed_deadlines"] + skipped)),
            pack("NAMED_VALUE_FLOAT", ms, b"loop_cpu", stats["compute_p99_us"]),
        ]

    def smc(self, t_us: int, tick: TickResult) -> list[bytes]:
        """Sliding variables s and tracking error e1 (heading frame: forward, right; and down), for live plots."""
        c = tick.control
        if c is None:
            return []
        est_d, ref_d = tick.internals[INTERNAL_FIELDS.index("est_d")], tick.internals[INTERNAL_FIELDS.index("ref_d")]
        return [
            self.packer.pack("DEBUG_VECT", b"smc_s", t_us, c.smc_f.s, c.smc_r.s, 0.0),
            self.packer.pack("DEBUG_VECT", b"trk_err", t_us, c.errors_f[0], c.errors_r[0], est_d - ref_d),
        ]
