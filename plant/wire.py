"""Plant samples -> PX4 simulator MAVLink messages (the plant's one boundary to the wire).

IMU, barometer and magnetometer samples with the same sample time share one HIL_SENSOR (its
`fields_updated` bits say which parts are new). Every frame carries exactly one HIL_SENSOR (id 0)
stamped at the frame's time (`frame_messages` puts it first; plant/server.py sends it after the
frame's other messages and before its delayed samples): in PX4's protocol that message is the frame,
its time_usec the lockstep clock, and the fc's answer carries it; when no sample falls on the frame
time (an IMU slower than the frames, or delayed) it goes with no bits set. GPS becomes HIL_GPS (degE7, mm, cm/s: the wire's
quantization); motion capture becomes ODOMETRY (frame LOCAL_NED, child BODY_FRD); ground truth goes
out as HIL_STATE_QUATERNION and the applied disturbance as DEBUG_VECT.
"""

from __future__ import annotations

import math
import struct

from quadsitl.common.geodesy import Home
from quadsitl.common.fastmav import FastPacker, wire_struct
from quadsitl.common.mav import mavlink, wire_int
from quadsitl.common.native import optional_extension, wanted
from quadsitl.plant.sensors import BaroSample, GpsSample, ImuSample, MagSample, OdometrySample

ACCEL_BITS = 0b111
GYRO_BITS = 0b111000
MAG_BITS = 0b111000000
BARO_BITS = (1 << 9) | (1 << 11) | (1 << 12)  # abs_pressure, pressure_alt, temperature
NAN_COV = [math.nan] + [0.0] * 20  # "unknown covariance" per the ODOMETRY spec

# ODOMETRY as the plant sends it: what follows the 14 fields of the sample (time, position, q, velocity, rates)
# is always the same (unknown covariances, frames, counter, estimator type, quality), so it is packed once
_ODOMETRY = wire_struct("ODOMETRY", (
    "time_usec", "x", "y", "z", "q", "vx", "vy", "vz", "rollspeed", "pitchspeed", "yawspeed", "pose_covariance",
    "velocity_covariance", "frame_id", "child_frame_id", "reset_counter", "estimator_type", "quality"))
_ODOMETRY_HEAD = struct.Struct(_ODOMETRY.format[:_ODOMETRY.format.index("21f")])
_ODOMETRY_TAIL = _ODOMETRY.pack(0, *[0.0] * 13, *NAN_COV, *NAN_COV, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                                0, mavlink.MAV_ESTIMATOR_TYPE_MOCAP, 100)[_ODOMETRY_HEAD.size:]

# HIL_SENSOR, every frame: its payload packed with pymavlink's own struct at once (FastPacker.pack's bytes
# without the generic call; tested)
_HIL_SENSOR = wire_struct("HIL_SENSOR", (
    "time_usec", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag", "zmag", "abs_pressure",
    "diff_pressure", "pressure_alt", "temperature", "fields_updated", "id"))

_wire = optional_extension("quadsitl.plant._wire")  # ground_truth's payload in C (plant/_wire.c, the same bytes)

DEBUG_GAMMA = "gamma"  # DEBUG_VECT name: x, y = paper gamma on x and y [m/s^4]
DEBUG_FORCE = "dist_f"  # external force, NED [N]
DEBUG_TORQUE = "dist_m"  # external torque, FRD [N m]
DEBUG_WIND = "wind"  # wind, NED [m/s]


class WireEncoder:
    """Packs plant samples into MAVLink bytes with one codec (sequence numbers in order); its home is fixed
    at construction (plant/_wire.c reads a copy of it)."""

    def __init__(self, packer: FastPacker, home: Home, use_c: bool | None = None) -> None:
        self.packer = packer
        self.home = home
        self.use_c = wanted(_wire) and (use_c is None or use_c) and type(home) is Home
        if self.use_c:  # what plant/_wire.c reads: Home.to_geodetic's origin and radii
            self._geo = (float(home.lat_deg), float(home.lon_deg), float(home.alt_m), *map(float, home._radii))

    def frame_messages(self, samples: list, frame_time_us: int) -> list[tuple[str, bytes]]:
        """A frame's sensor messages: its HIL_SENSOR at frame_time_us first, then the rest in time order."""
        if len(samples) == 1 and type(samples[0]) is ImuSample and samples[0].time_us == frame_time_us:
            return self.sensor_messages(samples)  # the usual frame: one IMU sample, at the frame time
        out = [None]  # the frame's HIL_SENSOR goes first: the first one stamped at the frame time, else its clock
        for kind, data, t in self._timed(samples):
            if out[0] is None and t == frame_time_us and kind == "HIL_SENSOR":
                out[0] = (kind, data)
            else:
                out.append((kind, data))
        if out[0] is None:
            out[0] = ("HIL_SENSOR", self.frame_clock(frame_time_us))
        return out

    def frame_clock(self, frame_time_us: int) -> bytes:
        """A HIL_SENSOR with no bits at the frame time: the frame's clock without any sample."""
        return self._pack_hil_sensor(frame_time_us)

    def sensor_messages(self, samples: list) -> list[tuple[str, bytes]]:
        """(message type, packed bytes) for time-ordered samples."""
        if len(samples) == 1 and type(samples[0]) is ImuSample:  # the usual frame: one IMU sample
            return [("HIL_SENSOR", self._pack_hil_sensor(samples[0].time_us, samples[0]))]
        return [(kind, data) for kind, data, _ in self._timed(samples)]

    def _timed(self, samples: list) -> list[tuple[str, bytes, int]]:
        """(message type, packed bytes, sample time) for time-ordered samples: IMU, baro and mag samples of one
        time in one HIL_SENSOR (the last of each kind in it), packed when a sample of another time or kind comes."""
        out: list[tuple[str, bytes, int]] = []
        t = None  # the time of the HIL_SENSOR being gathered (None: none is)
        imu = mag = baro = None
        for s in samples:
            if isinstance(s, (ImuSample, BaroSample, MagSample)):
                if t is not None and t != s.time_us:
                    out.append(("HIL_SENSOR", self._pack_hil_sensor(t, imu, mag, baro), t))
                    t = None
                if t is None:
                    t, imu, mag, baro = s.time_us, None, None, None
                name = type(s).__name__  # (a subclass of another name is in no field, as before)
                if name == "ImuSample":
                    imu = s
                elif name == "MagSample":
                    mag = s
                elif name == "BaroSample":
                    baro = s
                continue
            if t is not None:
                out.append(("HIL_SENSOR", self._pack_hil_sensor(t, imu, mag, baro), t))
                t = None
            if isinstance(s, GpsSample):
                out.append(("HIL_GPS", self._hil_gps(s), s.time_us))
            elif isinstance(s, OdometrySample):
                out.append(("ODOMETRY", self._odometry(s), s.time_us))
        if t is not None:
            out.append(("HIL_SENSOR", self._pack_hil_sensor(t, imu, mag, baro), t))
        return out

    def _pack_hil_sensor(self, time_us: int, imu: ImuSample | None = None, m: MagSample | None = None,
                         b: BaroSample | None = None) -> bytes:
        """HIL_SENSOR with the fields of the samples given, and their bits set."""
        bits = 0
        acc = gyr = mag = (0.0, 0.0, 0.0)
        p = alt = temp = 0.0
        if imu is not None:
            acc, gyr = imu.accel_frd_m_s2, imu.gyro_frd_rad_s
            bits |= ACCEL_BITS | GYRO_BITS
        if m is not None:
            mag = m.mag_frd_gauss
            bits |= MAG_BITS
        if b is not None:
            p, alt, temp = b.abs_pressure_hpa, b.pressure_alt_m, b.temperature_c
            bits |= BARO_BITS
        return self.packer.frame("HIL_SENSOR", _HIL_SENSOR.pack(
            time_us, acc[0], acc[1], acc[2], gyr[0], gyr[1], gyr[2], mag[0], mag[1], mag[2], p, 0.0, alt, temp, bits, 0))

    def _hil_gps(self, g: GpsSample) -> bytes:
        vn, ve, vd = g.vel_ned_m_s
        ground = math.hypot(vn, ve)
        cog = min(round((math.degrees(math.atan2(ve, vn)) % 360.0) * 100.0), 35999) if ground > 0.1 else 65535
        return self.packer.pack("HIL_GPS", 
            g.time_us, 3, int(round(g.lat_deg * 1e7)), int(round(g.lon_deg * 1e7)), int(round(g.alt_m * 1000.0)),
            wire_int(g.eph_m * 100.0, 0, 65534), wire_int(g.epv_m * 100.0, 0, 65534),
            wire_int(ground * 100.0, 0, 65534), wire_int(vn * 100.0, -32767, 32767),
            wire_int(ve * 100.0, -32767, 32767), wire_int(vd * 100.0, -32767, 32767),
            wire_int(cog, 0, 65535), g.satellites,
        )

    def _odometry(self, o: OdometrySample) -> bytes:
        """ODOMETRY: the sample's fields packed, then the constant rest (the codec's bytes for all fields: tested)."""
        return self.packer.frame("ODOMETRY", _ODOMETRY_HEAD.pack(
            o.time_us, *o.position_ned_m, *o.quat_wxyz, *o.velocity_frd_m_s, *o.rates_frd_rad_s) + _ODOMETRY_TAIL)

    def ground_truth(self, time_us: int, state: list[float], specific_force_frd: tuple[float, float, float]) -> bytes:
        """HIL_STATE_QUATERNION of the true state (the lockstep frame marker); acc = body specific force."""
        if self.use_c:
            payload = _wire.state_quaternion_payload(time_us, state, specific_force_frd, self._geo)
            if payload is not None:  # None: a value only the Python answers (not finite, out of a field's range)
                return self.packer.frame("HIL_STATE_QUATERNION", payload)
        return self.ground_truth_python(time_us, state, specific_force_frd)

    def ground_truth_python(self, time_us: int, state: list[float], specific_force_frd: tuple[float, float, float]) -> bytes:
        """The reference encoding (plant/_wire.c gives the same payload)."""
        lat, lon, alt = self.home.to_geodetic(state[0], state[1], state[2])
        speed = math.sqrt(state[3] ** 2 + state[4] ** 2 + state[5] ** 2) * 100.0
        mg = 1000.0 / 9.80665
        i16 = wire_int
        return self.packer.pack(
            "HIL_STATE_QUATERNION", time_us, state[6:10], state[10], state[11], state[12],
            round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0),
            i16(state[3] * 100.0), i16(state[4] * 100.0), i16(state[5] * 100.0),
            min(round(speed), 65535), min(round(speed), 65535),
            i16(specific_force_frd[0] * mg), i16(specific_force_frd[1] * mg), i16(specific_force_frd[2] * mg),
        )

    def debug_vect(self, name: str, time_us: int, v: tuple[float, float, float]) -> bytes:
        return self.packer.pack("DEBUG_VECT", name.encode(), time_us, v[0], v[1], v[2])

    def heartbeat(self) -> bytes:
        return self.packer.pack("HEARTBEAT", 
            mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
        )
