"""GPS, barometer and magnetometer simulated from the plant's ground truth, for plants that send only an IMU.

PX4's SITL does this with sensor_gps_sim, sensor_baro_sim and sensor_mag_sim (SENS_EN_GPSSIM,
SENS_EN_BAROSIM, SENS_EN_MAGSIM): a simulator that sends HIL_STATE_QUATERNION and accel + gyro only
still gets a vehicle the autopilot's own estimator can fly. Here the same parameters choose, per sensor:

- 0: never (the default, as PX4's: a sensor the plant does not send is missing, and the pre-arm check
  says so; the fc's log says which parameter would simulate it when the plant sends ground truth);
- 1: always from ground truth; the plant's own readings of that sensor are ignored (and counted);
- 2: auto: simulated when the plant has sent none of that sensor in DETECT_S of simulated time since its
  first ground truth (flag bits unset, zero fields, or silence), and stopped once the plant's own appear.

The readings come from the plant's own sensor models (plant/sensors.py: rates, noise, bias walks, delay,
degE7/hPa/gauss units), configured by the scenario's `fc.simulated_sensors` section with the same keys as
`plant.sensors`, and seeded with the run's seed, so a lockstep run repeats exactly. They go into the
estimator through the same health checks as the plant's (so SYS_STATUS shows them present and healthy),
and switching one on or off is said in the log and as a STATUSTEXT.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

import numpy as np

from quadsitl.common.config import spec
from quadsitl.common.fastmav import Lazy
from quadsitl.common.geodesy import Home, Origin
from quadsitl.common.mav import mavlink
from quadsitl.fc.estimator import BaroReading, GpsReading, MagReading
from quadsitl.fc.params import ParameterStore
from quadsitl.plant.sensors import Baro, BaroConfig, Gps, GpsConfig, Mag, MagConfig, Sensor, Truth

log = logging.getLogger("quadsitl.fc")

SOURCES = ("gps", "baro", "mag")
PARAM = {"gps": "SENS_EN_GPSSIM", "baro": "SENS_EN_BAROSIM", "mag": "SENS_EN_MAGSIM"}
PARAM_GPS, PARAM_BARO, PARAM_MAG = (PARAM[s] for s in SOURCES)
LABEL = {"gps": "GPS", "baro": "Baro", "mag": "Mag"}
OFF, ON, AUTO = 0, 1, 2
DETECT_S = 1.0  # auto: a sensor the plant has not sent this long after its first ground truth is simulated


@dataclass(frozen=True)
class SimulatedSensorsConfig:
    """A scenario's `fc.simulated_sensors`: the models of the sensors simulated from ground truth (the keys of
    `plant.sensors.gps`, `.baro` and `.mag`; default: our plant's default models)."""

    gps: GpsConfig = spec(default_factory=GpsConfig)
    baro: BaroConfig = spec(default_factory=BaroConfig)
    mag: MagConfig = spec(default_factory=MagConfig)


class SimulatedSensors:
    """Per sensor: whether it is simulated now, and the readings due from ground truth."""

    def __init__(self, cfg: SimulatedSensorsConfig, params, origin: Origin, seed: int,
                 say: Callable[[int, str], None], truth_ok: Callable[[object], bool],
                 learn_origin: Callable[[object], None]) -> None:
        self.cfg = cfg
        self.params = params
        # a ParameterStore's own dict (changed in place, read every frame without a call), or the mapping given
        self._pv = params.values if isinstance(params, ParameterStore) else params
        self.origin = origin
        self.say = say
        self.truth_ok = truth_ok  # a decoded HIL_STATE_QUATERNION worth sampling (the wire's check)
        self.learn_origin = learn_origin  # sets home from a truth message, the vehicle at local 0
        self._seeds = np.random.SeedSequence([seed, 0x5E5]).spawn(len(SOURCES))
        self.active: dict[str, bool] = {s: False for s in SOURCES}
        self.plant_seen: dict[str, bool] = {s: False for s in SOURCES}  # the plant has sent a good one
        self.ignored: dict[str, int] = {s: 0 for s in SOURCES}  # the plant's own readings not used (mode 1)
        self.produced: dict[str, int] = {s: 0 for s in SOURCES}
        self._models: dict[str, Sensor] = {}
        self._next_us: dict[str, int] = {}
        self._sampled_us: dict[str, int] = {}  # the truth time each sensor last sampled
        self.first_truth_us = -1
        self._decided = False
        self._hinted = False
        self._switches = 0  # starts and stops so far
        self._switched_on: tuple | None = None  # what _decide's switch last ran with

    def mode(self, source: str) -> int:
        return int(self._pv[PARAM[source]])

    def ignores(self, source: str) -> bool:
        """Whether a reading of `source` from the plant is not used (simulated with mode 1); counted."""
        if self.active[source] and self.mode(source) == ON:
            self.ignored[source] += 1
            return True
        return False

    def plant_reading(self, source: str) -> None:
        """The plant sent a reading of `source` that health admitted: in auto, the plant's own wins."""
        self.plant_seen[source] = True
        if self.active[source]:
            self._stop(source, f"{LABEL[source]}: the plant's own now, simulation off")

    def step(self, clock_us: int, truth_msg) -> list[tuple[str, object]]:
        """The simulated readings due by `clock_us`, sampled from the newest HIL_STATE_QUATERNION (None when
        the plant sends none; decoded and checked only when a sample is due)."""
        if truth_msg is None:
            return []
        if self.first_truth_us < 0:
            self.first_truth_us = clock_us
        self._decide(clock_us)
        if not (self.active["gps"] or self.active["baro"] or self.active["mag"]):
            return []
        if not self.origin.known:  # nothing else set home (no GPS, no pose): the truth's fix, the vehicle at 0
            self.learn_origin(truth_msg)
            if not self.origin.known:
                return []
        out: list[tuple[str, object]] = []
        state = None
        truth = None
        for source in SOURCES:
            if not self.active[source]:
                continue
            model = self._models.get(source) or self._model(source, clock_us)
            # each truth is sampled at most once per sensor: a plant that stopped sending it leaves the sensors
            # quiet (health then sees them stale) instead of repeating one truth as fresh readings
            if clock_us >= self._next_us[source] and truth_msg.time_usec > self._sampled_us.get(source, -1):
                self._sampled_us[source] = truth_msg.time_usec
                if state is None:
                    truth = truth_msg.decode() if isinstance(truth_msg, Lazy) else truth_msg
                    if not self.truth_ok(truth):
                        return out
                    state = self._state(truth)
                model.sample(truth.time_usec, Truth(state, None))
                self._next_us[source] += int(round(1e6 / model.cfg.rate_hz))
                if self._next_us[source] <= clock_us:  # a gap in the truth: the schedule restarts from now
                    self._next_us[source] = clock_us + int(round(1e6 / model.cfg.rate_hz))
            for sample in model.due(clock_us):
                out.append((source, self._reading(source, sample)))
                self.produced[source] += 1
        return out

    def _decide(self, clock_us: int) -> None:
        pv = self._pv
        # what the switch below reads: the three parameters and (by its count of starts and stops) `active`; once
        # it has run with them, running it again with the same changes nothing (every frame asks)
        if (pv[PARAM_GPS], pv[PARAM_BARO], pv[PARAM_MAG], self._switches) != self._switched_on:
            for source in SOURCES:
                mode = self.mode(source)
                if mode == ON and not self.active[source]:
                    self._start(source, f"{LABEL[source]} simulated from ground truth ({PARAM[source]})")
                elif mode == OFF and self.active[source]:
                    self._stop(source, f"{LABEL[source]}: simulation off ({PARAM[source]}=0)")
            self._switched_on = (pv[PARAM_GPS], pv[PARAM_BARO], pv[PARAM_MAG], self._switches)
        if self._decided or clock_us - self.first_truth_us < DETECT_S * 1e6:
            return
        self._decided = True
        missing = [s for s in SOURCES if not self.plant_seen[s] and not self.active[s]]
        for source in missing:
            if self.mode(source) == AUTO:
                self._start(source, f"{LABEL[source]}: none from the plant, simulated from truth")
        unsimulated = [s for s in missing if not self.active[s]]
        if unsimulated and not self._hinted:
            self._hinted = True
            names = ", ".join(LABEL[s] for s in unsimulated)
            params = ", ".join(f"{PARAM[s]}=1" for s in unsimulated)
            log.warning("the plant sends ground truth (HIL_STATE_QUATERNION) but no %s: %s (or 2, auto) simulates "
                        "it from the ground truth, as PX4's SITL sensor_*_sim modules do", names, params)
            if "gps" in unsimulated:
                self.say(mavlink.MAV_SEVERITY_INFO, "Set SENS_EN_GPSSIM=1: GPS from ground truth")

    def _start(self, source: str, text: str) -> None:
        """Say it (STATUSTEXT; the fc's log has every text it says) and start from a fresh model."""
        self._switches += 1
        self.active[source] = True
        self._models.pop(source, None)
        self.say(mavlink.MAV_SEVERITY_INFO, text)

    def _stop(self, source: str, text: str) -> None:
        self._switches += 1
        self.active[source] = False
        self._models.pop(source, None)
        self.say(mavlink.MAV_SEVERITY_INFO, text)

    def _model(self, source: str, clock_us: int) -> Sensor:
        """The plant's sensor model of `source`, about the fc's home (known by now), on its own seeded stream."""
        rng = np.random.default_rng(self._seeds[SOURCES.index(source)])
        home = Home(self.origin.lat_deg, self.origin.lon_deg, self.origin.alt_m)
        c = getattr(self.cfg, source)
        path = f"fc.simulated_sensors.{source}"
        model: Sensor
        if source == "gps":
            model = Gps(c, c.rate_hz, rng, path, home)
        elif source == "baro":
            model = Baro(c, c.rate_hz, rng, path, home)
        else:
            model = Mag(c, c.rate_hz, rng, path)
        self._models[source] = model
        self._next_us[source] = clock_us
        return model

    def _state(self, truth) -> list[float]:
        """The plant-state layout the sensor models read: NED position about home, NED velocity, quaternion."""
        n, e, d = self.origin.to_ned(truth.lat * 1e-7, truth.lon * 1e-7, truth.alt * 1e-3)
        return [n, e, d, truth.vx * 0.01, truth.vy * 0.01, truth.vz * 0.01, *truth.attitude_quaternion]

    def _reading(self, source: str, s):
        if source == "gps":
            n, e, d = self.origin.to_ned(s.lat_deg, s.lon_deg, s.alt_m)
            return GpsReading(s.time_us, (n, e, d), tuple(s.vel_ned_m_s), s.eph_m)
        if source == "baro":
            return BaroReading(s.time_us, s.pressure_alt_m)
        return MagReading(s.time_us, tuple(s.mag_frd_gauss))

