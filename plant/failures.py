"""Injected failures of sensors and motors, applied by the plant in simulation time (deterministic).

Two ways in, one state: a scenario's `plant.failures` list (`{at_s: 20, sensor: gps, mode: off}`,
`{at_s: 30, motor: 2, mode: off}`), and MAV_CMD_INJECT_FAILURE forwarded by the fc over the sim link
(PX4's SITL failure injection). Either is applied at the start of the next frame whose time has come,
so a lockstep run with a seed replays exactly.

Per sensor a mode, which the sensor models in plant/sensors.py consult at each sample:

- ok: normal samples;
- off: no samples (a HIL_SENSOR then carries no bits for that sensor);
- stuck: the last value delivered, again and again, with fresh time stamps;
- garbage: random values far outside what the sensor can read (finite: they pass the wire, not sanity);
- intermittent: on and off in seeded bursts of INTERMITTENT_MIN_S..INTERMITTENT_MAX_S each.

A motor that is off gets zero commanded speed whatever the fc asks: it spins down with its motor
time constant and then makes no thrust.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from quadsitl.common.config import ConfigError, build, spec
from quadsitl.common.failure_injection import MOTOR_MODES, InjectionRefused, read_injection

log = logging.getLogger("quadsitl.plant")

SENSORS = ("imu", "baro", "mag", "gps", "odometry")  # the keys of plant.sensors
SENSOR_MODES = ("ok", "off", "stuck", "garbage", "intermittent")
INTERMITTENT_MIN_S = 0.1  # a burst of an intermittent sensor (on or off) lasts at least this long
INTERMITTENT_MAX_S = 1.0  # and at most this: shorter than the fc's position-loss delay on average



@dataclass(frozen=True)
class FailureConfig:
    """One entry of `plant.failures`: at a time, a sensor or a motor goes into a mode."""

    at_s: float = spec(unit="s", ge=0.0, doc="simulation time the failure starts (at the next frame)")
    mode: Literal["ok", "off", "stuck", "garbage", "intermittent"] = spec(doc="ok restores")
    sensor: str = spec("", doc="which sensor: imu, baro, mag, gps or odometry (or a motor)")
    motor: int = spec(0, ge=0, le=16, doc="which motor, 1..n (or a sensor)")


def build_failures(raw: Any, path: str = "plant.failures") -> tuple[FailureConfig, ...]:
    """Validate a scenario's failure list (each entry's error names its index and key)."""
    if raw is None:
        return ()
    if not isinstance(raw, list):
        raise ConfigError(f"{path}: must be a list")
    out = []
    for i, item in enumerate(raw):
        if isinstance(item, dict) and item.get("mode") is False:
            item = {**item, "mode": "off"}  # YAML 1.1 reads an unquoted `off` as false
        f = build(FailureConfig, item, f"{path}[{i}]")
        if bool(f.sensor) == bool(f.motor):
            raise ConfigError(f"{path}[{i}]: needs exactly one of sensor and motor (1..n)")
        if f.sensor and f.sensor not in SENSORS:
            raise ConfigError(f"{path}[{i}].sensor: unknown sensor {f.sensor!r} (known: {', '.join(SENSORS)})")
        if f.motor and f.mode not in MOTOR_MODES:
            raise ConfigError(f"{path}[{i}].mode: a motor can be 'ok' or 'off', got {f.mode!r}")
        out.append(f)
    return tuple(out)


class SensorFailure:
    """The failure mode of one sensor and what it needs: the last value, a seeded generator."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.mode = "ok"
        self.rng = rng
        self.last = None  # the newest sample delivered, for "stuck"
        self._burst_on = True
        self._burst_end_us = -1

    def set(self, mode: str, time_us: int) -> None:
        self.mode = mode
        self._burst_on = True
        self._burst_end_us = time_us  # an intermittent sensor draws its first burst at the next sample

    def passes(self, time_us: int) -> bool:
        """Intermittent: whether this sample falls in an on burst (advances the seeded bursts)."""
        while time_us >= self._burst_end_us:
            self._burst_on = not self._burst_on
            self._burst_end_us += int(self.rng.uniform(INTERMITTENT_MIN_S, INTERMITTENT_MAX_S) * 1e6)
        return self._burst_on


class Failures:
    """Sensor modes and failed motors; scheduled and requested changes are applied by `apply_due`."""

    def __init__(self, schedule: tuple[FailureConfig, ...], n_motors: int, seed_seq: np.random.SeedSequence) -> None:
        for i, f in enumerate(schedule):
            if f.motor > n_motors:
                raise ConfigError(f"plant.failures[{i}].motor: {f.motor}, but the vehicle has {n_motors} motors")
        self.sensors = {name: SensorFailure(np.random.default_rng(s))
                        for name, s in zip(SENSORS, seed_seq.spawn(len(SENSORS)))}
        self.motor_off = [False] * n_motors
        self._schedule = sorted(schedule, key=lambda f: f.at_s)  # stable: same time, file order
        self._requests: list[tuple[str | int, str]] = []
        self.applied: list[tuple[int, str, str]] = []  # (time_us, unit, mode), for the log and tests

    @property
    def pending(self) -> bool:
        return bool(self._requests or self._schedule)

    def request(self, unit: str | int, mode: str) -> None:
        """A change to apply at the next frame: a sensor name, or a motor number (0: all)."""
        self._requests.append((unit, mode))

    def request_mavlink(self, unit: float, kind: float, instance: float) -> str:
        """MAV_CMD_INJECT_FAILURE's param1..3 as the fc forwards them; '' if queued, else why not."""
        try:
            failure = read_injection(unit, kind, instance, len(self.motor_off))
        except InjectionRefused as exc:
            return str(exc)
        self.request(failure.target, failure.mode)
        return ""

    def apply_due(self, time_us: int) -> bool:
        """Apply what is due at this frame's start; True if a motor changed (controls need recomputing)."""
        changes: list[tuple[str | int, str]] = []
        while self._schedule and self._schedule[0].at_s * 1e6 <= time_us + 0.5:
            f = self._schedule.pop(0)
            changes.append((f.sensor or f.motor, f.mode))
        changes.extend(self._requests)
        self._requests.clear()
        motors = False
        for unit, mode in changes:
            if isinstance(unit, str):
                self.sensors[unit].set(mode, time_us)
                label = unit
            else:
                for i in range(len(self.motor_off)):
                    if unit in (0, i + 1):
                        self.motor_off[i] = mode == "off"
                motors = True
                label = f"motor {unit}" if unit else "all motors"
            self.applied.append((time_us, label, mode))
            log.warning("failure injected at t=%.3f s: %s %s", time_us * 1e-6, label, mode)
        return motors
