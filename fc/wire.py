"""PX4 simulator MAVLink -> fc readings, and fc controls -> HIL_ACTUATOR_CONTROLS (the fc's wire boundary).

HIL_SENSOR becomes an IMU reading (accel and gyro bits set), a barometric altitude and a magnetometer
reading (their bits set); ODOMETRY a pose (frame LOCAL_NED, child BODY_FRD); HIL_GPS a NED fix about
home; HIL_STATE_QUATERNION a ground-truth estimate (for EST_SOURCE = 1, never flown on otherwise). Unless
`fc.home` fixes it, the first good fix (GPS or HIL_STATE_QUATERNION) sets home, the origin of local NED.

The clock and the frame are PX4's (SimulatorMavlink's handle_message_hil_sensor): a frame is a
HIL_SENSOR of instance 0 that moves the clock forward (one stamped at the clock again is the same
frame shown again, and is answered again); its time_usec is the lockstep clock, and the answer,
HIL_ACTUATOR_CONTROLS, carries it. Every other message, HIL_STATE_QUATERNION included, may come
before or after it in any order and counts by its own stamp; a HIL_SENSOR stamped a little before the
clock (a delayed baro or mag sample, less than SAMPLE_AGE_US) is a reading, not a frame.

Nothing from the plant is believed blindly (an autopilot's sensor drivers check what they read):
- A frame time moves the fc's clock only forward, and by at most a few of the plant's frame steps
  (the window: FRAME_WINDOW_STEPS times the running mean step, at least FRAME_WINDOW_MIN_US; up to
  MAX_FRAME_STEP_US before a step is known). A jump (back: a restarted plant; ahead: a stalled one, or
  a bad stamp) is believed only once EPOCH_CONFIRM_FRAMES frames in a row continue from it; until then
  those frames are answered (so a lockstep plant is never left waiting) but the clock does not move
  and no tick runs. One bad stamp moves nothing, not even one 0.1 s ahead.
- A sample stamped more than the window after the fc's clock, or more than SAMPLE_AGE_US before it,
  is refused; so is a message that is not what it claims (a pose that is not a rotation or not in
  NED/FRD, a fix off the globe). What the values are worth is fc/health.py's to judge (`admit`):
  every reading goes through it on its way into the estimator.
Every refusal is counted by kind (`refusals`) and logged rate-limited.
"""

from __future__ import annotations

import logging
import math
from typing import NamedTuple

from quadsitl.common.fastmav import FastPacker, Lazy, fast_type, wire_struct
from quadsitl.common.geodesy import Origin
from quadsitl.common.mav import mavlink
from quadsitl.common.ratelog import Throttle
from quadsitl.fc.estimator import BaroReading, Estimate, GpsReading, ImuReading, MagReading, PoseReading
from quadsitl.fc.health import within
from quadsitl.fc.simsensors import SOURCES as SIM_SOURCES, SimulatedSensors

_new = tuple.__new__  # _new(T, (...)): NamedTuple T without its Python-level __new__ (every field given, defaults too)

ACCEL_GYRO_BITS = 0b111111
MAG_BITS = 0b111000000
BARO_ALT_BIT = 1 << 11
ARMED_MODE = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
POSE_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_FRD)
VELOCITY_FRAMES = (mavlink.MAV_FRAME_BODY_FRD,)

MAX_FRAME_STEP_US = 1_000_000  # before a step is known: lockstep frames are 1-20 ms apart
FRAME_WINDOW_STEPS = 4  # frame jitter moves a step by up to half a period either way
FRAME_WINDOW_MIN_US = 25_000
STEP_MEAN_WEIGHT = 0.05  # of each new step in the running mean
EPOCH_CONFIRM_FRAMES = 5
SAMPLE_AGE_US = 1_000_000  # older than the estimator's history (fc/estimator.py HISTORY_S) anyway
TRUTH_RATE_MAX_RAD_S = 100.0

log = logging.getLogger("quadsitl.fc")
_HIL_SENSOR = fast_type("HIL_SENSOR")  # what the fc's FastParser makes of a HIL_SENSOR (SimDecoder.FAST)


class SimDecoder:
    """Turns sim-link messages into readings for a FlightComputer; counts what it refuses."""

    FAST = ("HIL_SENSOR",)
    LAZY = ("HIL_STATE_QUATERNION", "ODOMETRY", "HIL_GPS")  # unpacked off the critical path, or only if used
    SKIP = ("DEBUG_VECT",)  # the plant's disturbance report is for the log, not for the fc

    def __init__(self, fc, home: Origin, seed: int = 0) -> None:
        self.fc = fc
        self.est = fc.estimator
        self.health = fc.health
        self._fuse = {name: getattr(self.est, f"on_{name}") for name in ("imu", "pose", "gps", "baro", "mag")}
        self.home = home
        self.refused = 0
        self.clock_us = -1
        # delayed-source readings (pose, GPS, baro, mag) wait here until the frame has been answered:
        # they are fused at their own sample time anyway, so fusing them off the critical path only
        # means the tick that answers this frame has not seen them yet
        self.deferred: list = []
        self.last_gps = None  # the newest HIL_GPS, for GPS_RAW_INT
        self.last_sensor = None  # the newest HIL_SENSOR read, for HIGHRES_IMU
        self.restarts = 0
        self.skips = 0  # confirmed jumps forward (a plant that stalled)
        self.frame_us = -1  # the time of the frame just ended (answered with it even when refused)
        self.frame_ok = True  # whether that frame moved the clock (False: answer it, run no tick)
        self._epoch: tuple[int, int] | None = None  # (newest time, frames) of an unconfirmed jump
        self.window_us = MAX_FRAME_STEP_US  # how far ahead of the clock a frame or a sample may be
        self._step_us = 0.0  # running mean of the plant's frame steps
        self.refusals: dict[str, int] = {}
        self.early = 0  # samples before the first frame (no clock yet to judge their stamps by)
        self.throttle = Throttle(log)
        self.empty_fields = 0  # HIL_SENSOR baro or mag flagged new but all zero: taken as not sent
        # GPS, baro and mag from ground truth for a plant without them (SENS_EN_*SIM; fc/simsensors.py)
        self.sim = SimulatedSensors(fc.simulated_sensors, fc.params, home, seed,
                                    lambda severity, text: fc.commander.events.append((severity, text)),
                                    _truth_ok, self.learn_home_from_truth)

    def _refuse(self, kind: str, value=None) -> None:
        self.refused += 1
        self.refusals[kind] = self.refusals.get(kind, 0) + 1
        self.throttle(f"sim_{kind}", "sim link: refused %s (%s)", kind, value)

    def fuse_deferred(self) -> None:
        """Fuse the readings held back while the frame was being answered, and any simulated ones due."""
        for fuse, reading in self.deferred:
            fuse(reading)
        self.deferred.clear()
        if self.fc.truth_msg is not None and self.clock_us >= 0:
            for source, reading in self.sim.step(self.clock_us, self.fc.truth_msg):
                if source == "gps":
                    self.last_gps = simulated_hil_gps(reading, self.home)
                self._feed(source, reading, simulated=True)

    def _feed(self, source: str, reading, simulated: bool = False) -> None:
        """One reading into the estimator, if fc/health.py admits it (plausible, not stuck); health hears
        whether the estimator took it (its gates and stamp checks may not). A plant's GPS, baro or mag
        reading is not used while that sensor is simulated with SENS_EN_*SIM = 1 (`_baro`, `_mag`, `_gps`)."""
        health = self.health
        if health.admit(source, reading):
            if not simulated and source in SIM_SOURCES:
                self.sim.plant_reading(source)  # the plant has this sensor (in auto, its own wins)
            before = self.est.fused[source]
            self._fuse[source](reading)
            if self.est.fused[source] != before:
                health.fused(source)

    def _baro(self, r: BaroReading) -> None:
        if not self.sim.ignores("baro"):
            self._feed("baro", r)

    def _mag(self, r: MagReading) -> None:
        if not self.sim.ignores("mag"):
            self._feed("mag", r)

    def _advance_clock(self, time_usec: int) -> bool:
        """A frame ends at time_usec: move the clock if it is believable (see the module docstring).

        Always True (the frame is answered); `frame_ok` says whether the clock moved.
        """
        self.frame_us = t = time_usec
        c = self.clock_us
        if c < 0 or c <= t <= c + self.window_us:
            if c >= 0 and t > c:
                self._learn_step(t - c)
            self.clock_us = max(c, t)
            self._epoch = None
            self.frame_ok = True
            return True
        e = self._epoch
        n = e[1] + 1 if e is not None and e[0] < t <= e[0] + self.window_us else 1
        if n < EPOCH_CONFIRM_FRAMES:
            self._epoch = (t, n)
            self.frame_ok = False
            self._refuse("frame_time", f"t={t} us against the clock's {c} us")
            return True
        self._epoch = None
        if t < c:  # the plant restarted: what the estimator knew belongs to the old run
            self.restarts += 1
            self.est.reset()
            self.health.restart()
            self.deferred.clear()
        else:
            self.skips += 1
            log.warning("the plant's clock jumped %.3f s ahead; following it", (t - c) * 1e-6)
        self.clock_us = t
        self.frame_ok = True
        return True

    def _learn_step(self, step_us: int) -> None:
        """Follow the plant's frame step (a running mean), and the window of believable times with it."""
        m = self._step_us = step_us if self._step_us == 0.0 else self._step_us + STEP_MEAN_WEIGHT * (step_us - self._step_us)
        self.window_us = max(FRAME_WINDOW_MIN_US, int(FRAME_WINDOW_STEPS * m))

    def _sample_time_ok(self, t_us: int, kind: str) -> bool:
        """A sample stamped near the fc's clock (not from the future, not too old for the history).

        Before the first frame there is no clock to judge a stamp by: samples wait for it (ignored and
        counted in `early`), or one stamped in the future would make its source look fresh for good.
        """
        c = self.clock_us
        if c < 0:
            self.early += 1
            return False
        if not c - SAMPLE_AGE_US <= t_us <= c + self.window_us:
            self._refuse(f"{kind}_time", f"t={t_us} us, clock {c} us")
            return False
        return True

    def handle(self, msg) -> bool:
        """Dispatch one message; True if it ends a frame that must be answered.

        A frame ends with HIL_STATE_QUATERNION (our plant, jMAVSim-style). A plant that never sends
        one (PX4's Gazebo bridge style) is answered on each HIL_SENSOR with id 0, whose time is PX4's clock.
        """
        t = "HIL_SENSOR" if type(msg) is _HIL_SENSOR else msg.get_type()
        if t == "HIL_SENSOR":
            if msg.id != 0:
                return False  # another instance than the one fused (PX4 fuses per instance)
            # a frame moves the clock (before the first one it is -1: any stamp does); one stamped less than
            # SAMPLE_AGE_US before the clock is a delayed reading; one older still is a frame of a plant
            # that restarted (believed once confirmed, see _advance_clock)
            if msg.time_usec >= self.clock_us or msg.time_usec < self.clock_us - SAMPLE_AGE_US:
                self._advance_clock(msg.time_usec)
                if self.frame_ok:
                    self._sensor(msg)
                return True  # a frame (if not frame_ok: answered, but nothing in it is believed)
            self._sensor(msg)  # a delayed reading
            if msg.fields_updated & ACCEL_GYRO_BITS == ACCEL_GYRO_BITS:
                # an IMU sample behind the clock: answered with its time, as PX4 answers every HIL_SENSOR (a
                # lockstep plant may wait on it: one whose clock a stray frame ran ahead of), moving nothing
                self.frame_us, self.frame_ok = msg.time_usec, False
                return True
            return False
        if t == "ODOMETRY":
            if not self._sample_time_ok(msg.time_usec, "odometry"):
                return False
            if self.est.have_pose:
                self.deferred.append((self._pose, msg))
            else:
                self._pose(msg)  # the first one initialises the estimate at once
            return False
        if t == "HIL_GPS":
            if self._sample_time_ok(msg.time_usec, "hil_gps"):
                self.deferred.append((self._gps, msg))
            return False
        if t == "HIL_STATE_QUATERNION":  # ground truth: kept undecoded unless flown on (EST_SOURCE = 1)
            if self._sample_time_ok(msg.time_usec, "hil_state_quaternion"):
                checked = not self.fc.use_truth and self.home.known
                if checked or _truth_ok(msg):
                    # the truth's fix sets home once it can be related to the local frame: flown on, or an estimate
                    # that has its position (from motion capture: a pose may come a few ms after the first truth)
                    if not self.home.known and (self.fc.use_truth or self.est.have_position):
                        self.learn_home_from_truth(msg)
                    self.fc.truth_msg = msg
                else:
                    self._refuse("hil_state_quaternion_value")
            return False
        return False

    def _sensor(self, msg) -> None:
        """The IMU, baro and mag parts of a HIL_SENSOR that its bits mark as new."""
        bits = msg.fields_updated
        t = msg.time_usec
        self.last_sensor = msg  # for HIGHRES_IMU
        if bits & ACCEL_GYRO_BITS == ACCEL_GYRO_BITS:
            self._feed("imu", _new(ImuReading, (t, (msg.xacc, msg.yacc, msg.zacc), (msg.xgyro, msg.ygyro, msg.zgyro))))
        if bits & BARO_ALT_BIT:
            if msg.pressure_alt == 0.0 and msg.abs_pressure == 0.0:
                self.empty_fields += 1  # flagged, but zero: a plant without a barometer
            else:
                self.deferred.append((self._baro, _new(BaroReading, (t, msg.pressure_alt))))
        if bits & MAG_BITS == MAG_BITS:
            if msg.xmag == 0.0 and msg.ymag == 0.0 and msg.zmag == 0.0:
                self.empty_fields += 1
            else:
                self.deferred.append((self._mag, _new(MagReading, (t, (msg.xmag, msg.ymag, msg.zmag)))))

    def _pose(self, msg) -> None:
        msg = msg.decode() if isinstance(msg, Lazy) else msg
        if msg.frame_id not in POSE_FRAMES or msg.child_frame_id not in VELOCITY_FRAMES or not is_rotation(msg.q):
            self._refuse("odometry_frame", (msg.frame_id, msg.child_frame_id))  # not NED/FRD, or not a rotation
            return
        self._feed("pose", _new(PoseReading, (msg.time_usec, (msg.x, msg.y, msg.z), tuple(msg.q), (msg.vx, msg.vy, msg.vz))))

    def _gps(self, msg) -> None:
        if self.sim.ignores("gps"):
            return
        msg = msg.decode() if isinstance(msg, Lazy) else msg
        if not on_earth(msg.lat, msg.lon):
            self._refuse("hil_gps_position", (msg.lat, msg.lon))
            return
        self.last_gps = msg
        if msg.fix_type >= 3:
            if not self.home.known:
                self._learn_home(msg.lat, msg.lon, msg.alt, "GPS")
            n, e, d = self.home.to_ned(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
            eph = msg.eph * 0.01 if msg.eph != 65535 else math.nan  # cm; UINT16_MAX: unknown
            self._feed("gps", GpsReading(msg.time_usec, (n, e, d), (msg.vn * 0.01, msg.ve * 0.01, msg.vd * 0.01), eph))

    def learn_home_from_truth(self, msg) -> None:
        m = msg.decode() if isinstance(msg, Lazy) else msg
        self._learn_home(m.lat, m.lon, m.alt, "ground truth (HIL_STATE_QUATERNION)")

    def _learn_home(self, lat_e7: int, lon_e7: int, alt_mm: int, source: str) -> None:
        """The first good fix sets the origin of local NED (PX4's EKF2 origin), mapped to where the estimate
        already is: a frame motion capture started keeps its coordinates."""
        est = self.est
        at = est.estimate().position_ned if (est.have_position or est.have_pose) else (0.0, 0.0, 0.0)
        lat, lon, alt = lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3
        if self.home.learn(lat, lon, alt, at, source):
            log.info("home: %.7f, %.7f, %.2f m AMSL from %s (the fix at local NED %.2f, %.2f, %.2f m)",
                     lat, lon, alt, source, *at)
            self.fc.commander.events.append((mavlink.MAV_SEVERITY_INFO, f"Home set from {source.split(' (')[0]}"))
        else:
            self._refuse("home_fix", (lat, lon, alt))


class SimulatedFix(NamedTuple):
    """A simulated GPS fix in HIL_GPS's fields and units, for GPS_RAW_INT."""

    time_usec: int
    fix_type: int
    lat: int
    lon: int
    alt: int
    eph: int
    epv: int
    vel: int
    cog: int
    satellites_visible: int


def simulated_hil_gps(r: GpsReading, home: Origin) -> SimulatedFix:
    lat, lon, alt = home.to_geodetic(*r.position_ned)
    vn, ve, _ = r.velocity_ned
    cog = round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100) % 36000
    eph = min(65534, round(r.eph_m * 100)) if math.isfinite(r.eph_m) else 65535
    return SimulatedFix(r.time_us, 3, round(lat * 1e7), round(lon * 1e7), round(alt * 1000), eph, eph,
                        min(65534, round(math.hypot(vn, ve) * 100)), cog, 10)


def is_rotation(q) -> bool:
    """A unit quaternion, give or take the wire's float32 rounding (NaN and infinity fail)."""
    if not within(q, 1.01):
        return False
    if len(q) == 4:  # the wire's quaternions: Python 3.11 sum()'s additions, written out (3.12's sum compensates)
        return abs(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3] - 1.0) <= 0.01
    return abs(sum(c * c for c in q) - 1.0) <= 0.01


def on_earth(lat_e7: int, lon_e7: int) -> bool:
    """A latitude and longitude in degE7 that exist."""
    return -900_000_000 <= lat_e7 <= 900_000_000 and -1_800_000_000 <= lon_e7 <= 1_800_000_000


def _truth_ok(msg) -> bool:
    """A HIL_STATE_QUATERNION worth keeping as ground truth: a rotation, rates and a place on Earth."""
    msg = msg.decode() if isinstance(msg, Lazy) else msg
    return (is_rotation(msg.attitude_quaternion) and on_earth(msg.lat, msg.lon)
            and within((msg.rollspeed, msg.pitchspeed, msg.yawspeed), TRUTH_RATE_MAX_RAD_S))


def truth_estimate(msg, home: Origin) -> Estimate:
    """Ground truth of a HIL_STATE_QUATERNION (to the wire's cm and degE7 precision)."""
    msg = msg.decode() if isinstance(msg, Lazy) else msg
    n, e, d = home.to_ned(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
    return Estimate(
        msg.time_usec, (n, e, d), (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01),
        tuple(msg.attitude_quaternion), (msg.rollspeed, msg.pitchspeed, msg.yawspeed), True,
    )


_HIL_ACTUATOR_CONTROLS = wire_struct("HIL_ACTUATOR_CONTROLS", ("time_usec", "flags", "controls", "mode"))
_ZEROS = (0.0,) * 16  # the unused controls


def actuator_controls(packer: FastPacker, time_usec: int, controls: list[float], armed: bool, lockstep: bool) -> bytes:
    """HIL_ACTUATOR_CONTROLS answering the frame at time_usec (PX4: mode bit 128 armed, flags bit 0 lockstep):
    its payload packed with pymavlink's struct in wire order at once (FastPacker.pack's bytes, tested)."""
    mode = ARMED_MODE if armed else mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    return packer.frame("HIL_ACTUATOR_CONTROLS", _HIL_ACTUATOR_CONTROLS.pack(
        time_usec, 1 if lockstep else 0, *controls, *_ZEROS[len(controls):], mode))
