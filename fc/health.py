"""Sensor health and the validity of the estimate, PX4's way. Pure: no I/O, no clock (time comes in).

`Health` sees every reading on its way from the wire (fc/wire.py) into the estimator: the wire layer
asks `admit(source, reading)`, fuses only what it admits, and says `fused(source)` when the estimator
took it (its gates may refuse what looks plausible here). Per source it keeps when a good reading last
arrived and when one was last fused, on the fc's clock: arrival, not sample time, so a sensor with a
long configured delay (a GPS 0.5 s late) is late, not lost. A reading is refused, counted and not fused when it
fails a plausibility check (values no such sensor can read, NaN and infinity included: PX4's sensors
module does the same before EKF2) or repeats the previous values exactly for STUCK_US (PX4's
DataValidator: a live sensor has noise). The IMU is exempt from the stuck check: a simulated IMU may be
noise-free, and one at rest then repeats itself exactly; a noise-free baro, mag, GPS or pose that
repeats itself for STUCK_US is taken as stuck, as PX4 would. Time stamps are the wire layer's to check (against the fc's
clock), gates the estimator's (against its prediction); this module checks values.

Once per tick `update(t_us)` gives a `HealthReport`:

- per source: present (seen once) and healthy (a good reading within its timeout, TIMEOUT_US);
- attitude valid (a fresh IMU), altitude valid (a fresh pose, barometer or GPS aiding the vertical),
  position valid (a fresh pose or GPS aiding the horizontal), each with the time it became invalid
  (the commander's failsafes wait COM_POS_FS_DELAY on it);
- `silent`: the plant is not talking (set by the realtime server, `plant_silent`), which clears
  everything at once, since a frozen clock would keep every sample looking fresh.

"Aiding" uses the time a source was last fused once it has been fused, and the time a good reading
last arrived otherwise.
Transitions are said as STATUSTEXT through `events` (the commander's queue): lost, refused, regained.
"""

from __future__ import annotations

import math
from typing import NamedTuple

SOURCES = ("imu", "baro", "mag", "gps", "pose")
AIDING = ("imu", "pose", "gps", "baro")  # what the attitude, altitude and position estimates rest on
LABELS = {"imu": "IMU", "baro": "Barometer", "mag": "Compass", "gps": "GPS", "pose": "Vision position"}

# No good reading for this long: the source is lost (sample time against the fc's clock).
TIMEOUT_US = {
    "imu": 100_000,  # 25 samples at 250 Hz: beyond it attitude and velocity are not propagated at all
    "baro": 300_000,  # 15 samples at 50 Hz
    "mag": 300_000,  # 15 samples at 50 Hz
    "gps": 500_000,  # 5 fixes at 10 Hz; fixes arrive 100 ms after their sample time already
    "pose": 300_000,  # the estimator's own pose timeout (EstimatorConfig.pose_timeout_s): it falls back then
}
STUCK_US = 500_000  # identical values this long: stuck (noise makes two real samples differ)
TEXT_EVERY_US = 2_000_000  # at most one text per source this often (an intermittent sensor flaps)

# plausibility: what no sensor of this vehicle can read
IMU_ACCEL_MAX = 16 * 9.81  # m/s^2: the accelerometer's full scale (16 g)
IMU_GYRO_MAX = math.radians(2000.0)  # rad/s: the gyro's full scale
BARO_ALT_RANGE = (-500.0, 9000.0)  # m AMSL: below the Dead Sea shore to above any take-off site
BARO_RATE_MAX = 100.0  # m/s between samples: no multirotor climbs or sinks faster
MAG_NORM_RANGE = (0.05, 2.0)  # gauss: the earth's field is 0.25..0.65 G, motors add well under 1 G
GPS_RANGE_M = 50_000.0  # m from home, per horizontal axis: far beyond any flight of this vehicle
POSE_RANGE_M = 10_000.0  # m: a motion-capture volume is metres wide; 10 km is generous
SPEED_MAX = 100.0  # m/s per axis, for GPS and pose velocities


def within(values, limit: float) -> bool:
    """Every value finite and at most `limit` in size (NaN fails the comparison, so it is refused)."""
    for v in values:
        if not -limit <= v <= limit:
            return False
    return True


class HealthReport(NamedTuple):
    """One tick's view of what the fc receives and what its estimate is worth."""

    time_us: int  # when it was evaluated (a report stands until something can change)
    present: frozenset[str]  # sources seen at least once
    healthy: frozenset[str]  # sources with a good reading within their timeout
    attitude_valid: bool
    altitude_valid: bool
    position_valid: bool
    attitude_invalid_since_us: int  # -1 while valid
    altitude_invalid_since_us: int
    position_invalid_since_us: int
    silent: bool = False  # the plant stopped talking (realtime)
    prearm_ok: bool = False  # arming would be allowed now (filled in by the FlightComputer)


class _Source:
    __slots__ = ("name", "present", "seen_us", "good_us", "fused_us", "refused", "values", "same_since_us", "why",
                 "healthy",
                 "was_healthy", "quiet_until_us")

    def __init__(self, name: str) -> None:
        self.name = name
        self.present = False  # seen at least once (a plant restart keeps it)
        self.seen_us = -1  # sample time of the newest reading seen (-1: never)
        self.good_us = -1  # fc time when a good reading last arrived (was passed on to the estimator)
        self.fused_us = -1  # fc time when the estimator last fused one
        self.refused = 0
        self.values = None  # the previous reading's values, for the stuck check
        self.same_since_us = -1
        self.why = ""  # why the newest reading was refused ("" when it was passed on)
        self.healthy = False
        self.was_healthy = False  # healthy at some point: only then is a recovery news
        self.quiet_until_us = -1  # no text about this source before then (TEXT_EVERY_US)


class Health:
    """Watches the estimator's inputs; `update(t_us)` once per tick gives the HealthReport."""

    def __init__(self, estimator, events: list | None = None) -> None:
        self.est = estimator
        self.events: list[tuple[int, str]] = events if events is not None else []
        self.sources = {name: _Source(name) for name in SOURCES}
        self.silent = False
        self.now_us = 0
        self._since = {"attitude": 0, "altitude": 0, "position": 0}  # invalid since (-1: valid)
        self._prev_gps = None
        self._prev_baro = None
        self._checks = {name: getattr(self, f"_check_{name}") for name in SOURCES}
        # the report cannot change before _valid_until_us (the first expiry of a fresh source) unless a
        # reading arrives for a source that is not fresh (_dirty): most ticks reuse it (fc/health.py runs
        # on every tick, so it must cost a comparison, not a re-evaluation)
        self._stale: set[str] = set(SOURCES)
        self._dirty = True
        self._valid_until_us = -1
        self.report = self._report()

    # ------------------------------------------------------------------ readings

    def admit(self, name: str, reading) -> bool:
        """Note a reading of source `name` (a fc/estimator.py reading); True when it may be fused."""
        src = self.sources[name]
        t = reading.time_us
        if name in self._stale or not src.present:
            self._dirty = True
        src.present = True
        if t > src.seen_us:
            src.seen_us = t
        why = self._checks[name](reading)
        if not why and name != "imu":
            values = reading[1:]
            if values != src.values:
                src.values = values
                src.same_since_us = t
            elif t - src.same_since_us >= STUCK_US:
                why = "stuck"
        if why:
            src.refused += 1
            src.why = why
            return False
        src.why = ""
        src.good_us = self.now_us
        return True

    def fused(self, name: str) -> None:
        """The estimator fused the reading just admitted (the wire layer's word, from its counters)."""
        self.sources[name].fused_us = self.now_us
        if name in self._stale:
            self._dirty = True

    def restart(self) -> None:
        """The plant restarted (the wire layer saw its clock go back): old sample times mean nothing now."""
        for s in self.sources.values():
            s.seen_us = s.good_us = s.fused_us = s.same_since_us = -1
            s.values = None
        self._prev_baro = None
        self._dirty = True

    @staticmethod
    def _check_imu(r) -> str:
        return "" if within(r.accel_frd, IMU_ACCEL_MAX) and within(r.gyro_frd, IMU_GYRO_MAX) else "data implausible"

    def _check_baro(self, r) -> str:
        if not BARO_ALT_RANGE[0] <= r.altitude_m <= BARO_ALT_RANGE[1]:
            return "data implausible"
        prev, self._prev_baro = self._prev_baro, r
        if prev is not None and r.time_us > prev.time_us:
            if abs(r.altitude_m - prev.altitude_m) > BARO_RATE_MAX * (r.time_us - prev.time_us) * 1e-6 + 1.0:
                return "data implausible"
        return ""

    @staticmethod
    def _check_mag(r) -> str:
        f = r.field_frd
        n = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]) if within(f, MAG_NORM_RANGE[1]) else math.nan
        return "" if MAG_NORM_RANGE[0] <= n <= MAG_NORM_RANGE[1] else "data implausible"

    @staticmethod
    def _check_gps(r) -> str:
        p, v = r.position_ned, r.velocity_ned
        if not within(p[:2], GPS_RANGE_M) or not -BARO_ALT_RANGE[1] <= p[2] <= -BARO_ALT_RANGE[0]:
            return "data implausible"
        return "" if within(v, SPEED_MAX) else "data implausible"

    @staticmethod
    def _check_pose(r) -> str:
        return "" if within(r.position_ned, POSE_RANGE_M) and within(r.velocity_frd, SPEED_MAX) else "data implausible"

    # ------------------------------------------------------------------ the tick

    def plant_silent(self, silent: bool, t_us: int) -> None:
        """The realtime server's word: no frame from the plant for its timeout (True), or frames again.

        While silent every source is unhealthy and the estimate invalid, at once: the fc's clock stands
        still without frames, so sample ages alone would never show it.
        """
        if silent == self.silent:
            return
        self.silent = silent
        self._dirty = True
        if silent:
            self._say(2, "Simulator silent: no sensor data")
        else:
            self._say(6, "Simulator data back")
        self.update(max(t_us, self.now_us))

    def _expiry(self, name: str, fused: bool) -> int:
        """Until when the source is fresh (-1: it never was): its newest good reading plus its timeout;
        with fused=True the estimator's newest fused one, when it reports one."""
        src = self.sources[name]
        t = src.fused_us if fused and src.fused_us >= 0 else src.good_us
        return t + TIMEOUT_US[name] if t >= 0 else -1

    def _fresh(self, name: str, now: int, fused: bool) -> bool:
        """A good reading within the timeout; with fused=True, the estimator's word when it gives one."""
        return now <= self._expiry(name, fused)

    def update(self, t_us: int) -> HealthReport:
        """Evaluate freshness at the fc's time t_us; say what changed; the report for this tick."""
        self.now_us = t_us
        if not self._dirty and t_us <= self._valid_until_us:
            return self.report  # nothing can have changed (see __init__)
        silent = self.silent
        for name, s in self.sources.items():
            healthy = not silent and self._fresh(name, t_us, False)
            if healthy != s.healthy and not silent and s.was_healthy and t_us >= s.quiet_until_us:
                s.quiet_until_us = t_us + TEXT_EVERY_US
                label = LABELS[name]
                severity = 2 if name == "imu" else 4  # critical: no attitude without it
                if healthy:
                    self._say(6, f"{label} regained")
                elif s.why:
                    self._say(severity, f"{label} {s.why}: ignored")
                else:
                    self._say(severity, f"{label} lost: no data for {TIMEOUT_US[name] // 1000} ms")
            s.healthy = healthy
            s.was_healthy = s.was_healthy or healthy
        self.report = self._report()
        self._dirty = False
        until, stale = 2**62, set()
        for name in SOURCES:
            kinds = (False, True) if name in AIDING else (False,)
            fresh_until = [e for e in (self._expiry(name, fused) for fused in kinds) if e >= t_us]
            if silent or len(fresh_until) < len(kinds):
                stale.add(name)
            until = min(until, *fresh_until) if fresh_until else until
        self._stale, self._valid_until_us = stale, until
        return self.report

    def _report(self) -> HealthReport:
        now = self.now_us
        est = self.est
        ok = not self.silent
        fresh = {n: ok and self._fresh(n, now, True) for n in AIDING}
        attitude = fresh["imu"] and est.have_attitude
        estimate = attitude and est.have_position
        altitude = estimate and (fresh["pose"] or fresh["baro"] or fresh["gps"])
        position = estimate and (fresh["pose"] or fresh["gps"])
        since = self._since
        for key, valid in (("attitude", attitude), ("altitude", altitude), ("position", position)):
            if valid:
                since[key] = -1
            elif since[key] < 0:
                since[key] = now
        return HealthReport(
            now,
            frozenset(n for n, s in self.sources.items() if s.present),
            frozenset(n for n, s in self.sources.items() if s.healthy),
            attitude, altitude, position, since["attitude"], since["altitude"], since["position"], self.silent,
        )

    def refused(self) -> dict[str, int]:
        """Readings refused here per source (implausible, stuck or stamped in the future)."""
        return {n: s.refused for n, s in self.sources.items()}

    def _say(self, severity: int, text: str) -> None:
        self.events.append((severity, text))

