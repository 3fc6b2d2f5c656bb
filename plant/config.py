"""The plant's section of a scenario: rates, home, start pose, sensors, disturbances, link faults, failures."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from quadsitl.common.config import ConfigError, build, spec
from quadsitl.common.geodesy import Home
from quadsitl.common.vehicle import VehicleScale
from quadsitl.plant.disturbance import DisturbanceConfig, build_disturbance
from quadsitl.plant.failures import FailureConfig, build_failures
from quadsitl.plant.sensors import SensorSuiteConfig


@dataclass(frozen=True)
class InitialPose:
    """Where the vehicle starts (at rest)."""

    position_ned_m: tuple[float, float, float] = spec((0.0, 0.0, 0.0), unit="m", doc="p_d = 0 is the floor")
    yaw_deg: float = spec(0.0, unit="deg", ge=-360.0, le=360.0)


@dataclass(frozen=True)
class LinkImpairmentConfig:
    """Faults on plant -> fc traffic (seeded; all off by default)."""

    loss_probability: float = spec(0.0, ge=0.0, le=0.5)
    duplicate_probability: float = spec(0.0, ge=0.0, le=0.5)
    reorder_probability: float = spec(0.0, ge=0.0, le=0.5)
    reorder_max_messages: int = spec(3, ge=1, le=100, doc="a reordered message is held back by up to this many")


@dataclass(frozen=True)
class TimingConfig:
    """Timing faults of the fc as the plant imposes them, in simulation time (seeded; all off by default).

    Quantized to physics steps (1 ms at 1 kHz: raise physics_rate_hz for a finer grain).
    """

    loop_jitter: float = spec(0.0, ge=0.0, le=0.49, doc="frame (fc sample) time perturbation, a fraction of the period")
    loop_jitter_distribution: Literal["uniform", "gaussian"] = spec(
        "uniform", doc="uniform on +-jitter, or gaussian with sigma = jitter (clipped to +-0.49)")
    latency_s: float = spec(0.0, unit="s", ge=0.0, le=0.5, doc="controls take effect this long after their frame")
    latency_jitter_s: float = spec(0.0, unit="s", ge=0.0, le=0.5, doc="plus a uniform part in [0, this]")


@dataclass(frozen=True)
class RealtimeConfig:
    """Realtime-clock behaviour."""

    controls_timeout_s: float = spec(0.5, unit="s", gt=0.0, doc="no controls for this long: motors spin down")


@dataclass(frozen=True)
class PlantConfig:
    """Everything the plant takes from a scenario's `plant:` section."""

    physics_rate_hz: float = spec(1000.0, unit="Hz", ge=100.0, le=10000.0)
    frame_rate_hz: float = spec(250.0, unit="Hz", ge=10.0, le=1000.0, doc="sensor frames = lockstep exchanges")
    home: Home = spec(default_factory=Home)
    initial: InitialPose = spec(default_factory=InitialPose)
    sensors: SensorSuiteConfig = spec(default_factory=SensorSuiteConfig)
    link_impairments: LinkImpairmentConfig = spec(default_factory=LinkImpairmentConfig)
    realtime: RealtimeConfig = spec(default_factory=RealtimeConfig)
    timing: TimingConfig = spec(default_factory=TimingConfig)
    vehicle_scale: VehicleScale = spec(default_factory=VehicleScale, doc="the vehicle flown against its file: e.g. "
                                                                          "motor_time_constant_scale 2 for motors twice as slow")
    disturbances: tuple[Any, ...] = field(default=())  # built by build_plant_config
    failures: tuple[FailureConfig, ...] = field(default=())  # injected failures (plant/failures.py), likewise

    def __post_init__(self) -> None:
        for key, rate in (("physics_rate_hz", self.physics_rate_hz), ("frame_rate_hz", self.frame_rate_hz)):
            if abs(1e6 / rate - round(1e6 / rate)) > 1e-6:
                raise ConfigError(f"{key}: {rate:g} Hz is not a whole number of microseconds per step")
        ratio = self.physics_rate_hz / self.frame_rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(
                f"frame_rate_hz: {self.frame_rate_hz:g} Hz does not divide physics_rate_hz {self.physics_rate_hz:g} Hz"
            )
        if self.initial.position_ned_m[2] > 0.0:
            raise ConfigError("initial.position_ned_m: p_d must be <= 0 (the floor is at p_d = 0)")

    @property
    def steps_per_frame(self) -> int:
        return int(round(self.physics_rate_hz / self.frame_rate_hz))


def build_plant_config(section: Any) -> PlantConfig:
    """Validate a scenario's `plant:` mapping (None or {} gives the defaults)."""
    data = dict(section or {})
    if not isinstance(section or {}, dict):
        raise ConfigError("plant: must be a mapping")
    raw = data.pop("disturbances", []) or []
    if not isinstance(raw, list):
        raise ConfigError("plant.disturbances: must be a list")
    dists: tuple[DisturbanceConfig, ...] = tuple(
        build_disturbance(d, f"plant.disturbances[{i}]") for i, d in enumerate(raw)
    )
    failures = build_failures(data.pop("failures", None), "plant.failures")
    cfg = build(PlantConfig, data, "plant")
    return PlantConfig(**{**cfg.__dict__, "disturbances": dists, "failures": failures})
