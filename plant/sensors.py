"""Sensor models: sampled at their own rates, noisy, biased, quantized, delayed and jittered.

Each sensor samples the true state at physics-step boundaries (its rate must divide the physics
rate), adds white noise and a random-walk bias, quantizes, and queues the sample for delivery at
`sample time + delay + U(0, jitter)`. Delivery times are kept non-decreasing per sensor, so samples
arrive in time order and always carry their true sample time (`time_us`). Times are integer
microseconds of simulation time, as on the wire.

The default suite, `paper-mocap` (used by the paper scenarios), is: IMU 250 Hz (ADIS16448-class
noise from PX4's Gazebo IMU plugin), barometer 50 Hz, magnetometer 50 Hz, GPS 10 Hz with 100 ms delay,
and a motion-capture pose source (`ODOMETRY`) at 100 Hz with 1 mm / 0.1 deg noise and 5 ms +
U(0, 2 ms) latency.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from quadsitl.common.config import ConfigError, spec
from quadsitl.common.geodesy import Home
from quadsitl.common.native import optional_extension, wanted
from quadsitl.common.rotation import quat_from_rotation_vector, quat_multiply, quat_normalize, rotate_ned_to_body
from quadsitl.plant.failures import SensorFailure

_new = tuple.__new__  # _new(T, (...)): NamedTuple T without its Python-level __new__ (every field given, defaults too)

_sensing = optional_extension("quadsitl.plant._sensing")  # Imu.measure, Odometry.measure in C (plant/_sensing.c)

Vec3 = tuple[float, float, float]


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class ImuConfig:
    """Accelerometer and gyroscope (HIL_SENSOR accel + gyro fields)."""

    enabled: bool = spec(True)
    rate_hz: float = spec(250.0, unit="Hz", gt=0.0)
    delay_s: float = spec(0.0, unit="s", ge=0.0, le=1.0)
    delay_jitter_s: float = spec(0.0, unit="s", ge=0.0, le=1.0, doc="extra delay, uniform in [0, jitter]")
    accel_noise_std_m_s2: float = spec(0.063, unit="m/s^2", ge=0.0, doc="per sample; 0.004 m/s^2/sqrt(Hz) at 250 Hz")
    accel_bias_walk_m_s2_sqrt_s: float = spec(0.006, unit="m/s^2/sqrt(s)", ge=0.0)
    accel_quantization_m_s2: float = spec(0.0048, unit="m/s^2", ge=0.0, doc="16 g / 2^15")
    gyro_noise_std_rad_s: float = spec(0.0054, unit="rad/s", ge=0.0, doc="per sample; 3.4e-4 rad/s/sqrt(Hz) at 250 Hz")
    gyro_bias_walk_rad_s_sqrt_s: float = spec(3.9e-5, unit="rad/s/sqrt(s)", ge=0.0)
    gyro_quantization_rad_s: float = spec(0.00107, unit="rad/s", ge=0.0, doc="2000 deg/s / 2^15")


@dataclass(frozen=True)
class BaroConfig:
    """Barometer (HIL_SENSOR abs_pressure, pressure_alt, temperature), ISA atmosphere."""

    enabled: bool = spec(True)
    rate_hz: float = spec(50.0, unit="Hz", gt=0.0)
    delay_s: float = spec(0.0, unit="s", ge=0.0, le=1.0)
    delay_jitter_s: float = spec(0.0, unit="s", ge=0.0, le=1.0)
    noise_std_hpa: float = spec(0.01, unit="hPa", ge=0.0, doc="1 Pa, as PX4's Gazebo baro plugin")
    bias_walk_hpa_sqrt_s: float = spec(0.0, unit="hPa/sqrt(s)", ge=0.0)
    quantization_hpa: float = spec(0.0012, unit="hPa", ge=0.0)


@dataclass(frozen=True)
class MagConfig:
    """Magnetometer (HIL_SENSOR mag fields), a constant earth field rotated into the body."""

    enabled: bool = spec(True)
    rate_hz: float = spec(50.0, unit="Hz", gt=0.0)
    delay_s: float = spec(0.0, unit="s", ge=0.0, le=1.0)
    delay_jitter_s: float = spec(0.0, unit="s", ge=0.0, le=1.0)
    field_ned_gauss: tuple[float, float, float] = spec(
        (0.2177, 0.0103, 0.4277), unit="gauss", doc="Zurich: 0.48 G, inclination 63 deg, declination 2.7 deg"
    )
    noise_std_gauss: float = spec(0.0028, unit="gauss", ge=0.0, doc="0.0004 G/sqrt(Hz) at 50 Hz")
    bias_walk_gauss_sqrt_s: float = spec(6.4e-6, unit="gauss/sqrt(s)", ge=0.0)
    quantization_gauss: float = spec(0.001, unit="gauss", ge=0.0)


@dataclass(frozen=True)
class GpsConfig:
    """GPS (HIL_GPS); the wire quantizes to degE7, mm and cm/s."""

    enabled: bool = spec(True)
    rate_hz: float = spec(10.0, unit="Hz", gt=0.0)
    delay_s: float = spec(0.1, unit="s", ge=0.0, le=1.0)
    delay_jitter_s: float = spec(0.0, unit="s", ge=0.0, le=1.0)
    horizontal_noise_std_m: float = spec(0.3, unit="m", ge=0.0)
    vertical_noise_std_m: float = spec(0.5, unit="m", ge=0.0)
    velocity_noise_std_m_s: float = spec(0.05, unit="m/s", ge=0.0)
    position_bias_walk_m_sqrt_s: float = spec(0.02, unit="m/sqrt(s)", ge=0.0)
    satellites: int = spec(12, ge=0, le=255)


@dataclass(frozen=True)
class OdometryConfig:
    """Motion-capture-grade pose and velocity source (ODOMETRY, frame LOCAL_NED, child BODY_FRD)."""

    enabled: bool = spec(True)
    rate_hz: float = spec(100.0, unit="Hz", gt=0.0)
    delay_s: float = spec(0.005, unit="s", ge=0.0, le=1.0)
    delay_jitter_s: float = spec(0.002, unit="s", ge=0.0, le=1.0)
    position_noise_std_m: float = spec(0.001, unit="m", ge=0.0)
    attitude_noise_std_rad: float = spec(0.0017, unit="rad", ge=0.0, doc="0.1 deg")
    velocity_noise_std_m_s: float = spec(0.01, unit="m/s", ge=0.0)
    rate_noise_std_rad_s: float = spec(0.005, unit="rad/s", ge=0.0)
    position_quantization_m: float = spec(0.0001, unit="m", ge=0.0)


@dataclass(frozen=True)
class SensorSuiteConfig:
    """The sensors of a scenario; the defaults are the `paper-mocap` suite."""

    imu: ImuConfig = spec(default_factory=ImuConfig)
    baro: BaroConfig = spec(default_factory=BaroConfig)
    mag: MagConfig = spec(default_factory=MagConfig)
    gps: GpsConfig = spec(default_factory=GpsConfig)
    odometry: OdometryConfig = spec(default_factory=OdometryConfig)


# --------------------------------------------------------------------------- samples


class ImuSample(NamedTuple):
    time_us: int
    accel_frd_m_s2: Vec3
    gyro_frd_rad_s: Vec3


class BaroSample(NamedTuple):
    time_us: int
    abs_pressure_hpa: float
    pressure_alt_m: float
    temperature_c: float


class MagSample(NamedTuple):
    time_us: int
    mag_frd_gauss: Vec3


class GpsSample(NamedTuple):
    time_us: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned_m_s: Vec3
    eph_m: float
    epv_m: float
    satellites: int


class OdometrySample(NamedTuple):
    time_us: int
    position_ned_m: Vec3
    quat_wxyz: tuple[float, float, float, float]
    velocity_frd_m_s: Vec3
    rates_frd_rad_s: Vec3


class Truth(NamedTuple):
    """What a sensor may look at when it samples."""

    state: list[float]
    specific_force_frd_m_s2: Vec3 | None


# --------------------------------------------------------------------------- helpers


class Normals:
    """Standard normal draws from a seeded Generator, fetched in blocks (cheap per draw)."""

    BLOCK = 2048

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.buf: list[float] = []
        self.pos = 0

    def next(self) -> float:
        if self.pos >= len(self.buf):
            self.buf = self.rng.standard_normal(self.BLOCK).tolist()
            self.pos = 0
        v = self.buf[self.pos]
        self.pos += 1
        return v

    def take(self, n: int) -> list[float]:
        """n draws at once (one slice instead of n calls), in the same order as n calls of next()."""
        pos = self.pos
        if pos + n > len(self.buf):
            return [self.next() for _ in range(n)]
        self.pos = pos + n
        return self.buf[pos:pos + n]


def huge(rng: np.random.Generator, lo: float, hi: float, n: int) -> tuple[float, ...]:
    """n values of magnitude uniform in [lo, hi] and random sign (injected garbage)."""
    mags = rng.uniform(lo, hi, n)
    signs = rng.choice((-1.0, 1.0), n)
    return tuple(float(m * s) for m, s in zip(mags, signs))


def quantize(value: float, step: float) -> float:
    """Round to the nearest multiple of step (no-op for step 0)."""
    return round(value / step) * step if step > 0.0 else value


ISA_T0_K = 288.15
ISA_P0_HPA = 1013.25
ISA_LAPSE_K_M = 0.0065
_ISA_EXP = 9.80665 * 0.0289644 / (8.31446 * ISA_LAPSE_K_M)  # g M / (R L)


def isa_pressure_hpa(alt_m: float) -> float:
    """ISA static pressure at an altitude above mean sea level."""
    return ISA_P0_HPA * (1.0 - ISA_LAPSE_K_M * alt_m / ISA_T0_K) ** _ISA_EXP


def isa_altitude_m(pressure_hpa: float) -> float:
    """Inverse of isa_pressure_hpa."""
    return ISA_T0_K / ISA_LAPSE_K_M * (1.0 - (pressure_hpa / ISA_P0_HPA) ** (1.0 / _ISA_EXP))


# --------------------------------------------------------------------------- sensors


class Sensor:
    """Sampling schedule and delivery queue shared by every sensor kind."""

    name = "sensor"

    def __init__(self, cfg, physics_rate_hz: float, rng: np.random.Generator, path: str) -> None:
        ratio = physics_rate_hz / cfg.rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(
                f"{path}.rate_hz: {cfg.rate_hz:g} Hz does not divide the physics rate {physics_rate_hz:g} Hz"
            )
        self.cfg = cfg
        self.period_steps = int(round(ratio))
        self.normals = Normals(rng)
        self.rng = rng
        self.sample_dt_s = 1.0 / cfg.rate_hz
        self.delay_us = int(round(cfg.delay_s * 1e6))
        self.jitter_us = cfg.delay_jitter_s * 1e6
        self.queue: deque = deque()
        self.last_delivery_us = 0
        self.failure: SensorFailure | None = None  # set by the simulator (plant/failures.py)

    def _walk(self, bias: list[float], density: float) -> None:
        if density > 0.0:
            s = density * math.sqrt(self.sample_dt_s)
            for i, v in enumerate(self.normals.take(len(bias))):
                bias[i] += s * v

    def sample(self, time_us: int, truth: Truth) -> None:
        """Take a sample now and queue it for delivery (unless an injected failure says otherwise).

        The sensor measures and draws its delay whatever its failure mode, so its random streams
        (noise, bias walk, jitter) stay those of the unfailed run and an "ok" resumes them exactly.
        """
        value = self.measure(time_us, truth)
        deliver = time_us + self.delay_us
        if self.jitter_us > 0.0:
            deliver += int(self.jitter_us * self.rng.random())  # rng.uniform(0, jitter)'s value, 4x cheaper
        f = self.failure
        if f is not None:
            if f.mode != "ok":
                value = self._failed(f, value, time_us)
                if value is None:
                    return
            f.last = value
        if deliver < self.last_delivery_us:
            deliver = self.last_delivery_us  # keep time order within this sensor
        self.last_delivery_us = deliver
        self.queue.append((deliver, value))

    def measure(self, time_us: int, truth: Truth):  # pragma: no cover - abstract
        raise NotImplementedError

    def garbage(self, time_us: int, rng: np.random.Generator):  # pragma: no cover - abstract
        """A sample of random values far outside anything this sensor reads (finite)."""
        raise NotImplementedError

    def _failed(self, f: SensorFailure, value, time_us: int):
        """What a failed sensor delivers instead of `value` (None: nothing)."""
        if f.mode == "off":
            return None
        if f.mode == "stuck":
            return f.last._replace(time_us=time_us) if f.last is not None else None
        if f.mode == "garbage":
            return self.garbage(time_us, f.rng)
        return value if f.passes(time_us) else None  # intermittent

    def due(self, now_us: int) -> list:
        """Samples whose delivery time has come, oldest first."""
        out = []
        q = self.queue
        while q and q[0][0] <= now_us:
            out.append(q.popleft()[1])
        return out


class Imu(Sensor):
    name = "imu"
    needs_specific_force = True

    def __init__(self, cfg: ImuConfig, physics_rate_hz: float, rng: np.random.Generator, path: str) -> None:
        super().__init__(cfg, physics_rate_hz, rng, path)
        self.accel_bias = [0.0, 0.0, 0.0]
        self.gyro_bias = [0.0, 0.0, 0.0]
        self.use_c = wanted(_sensing)  # False: the Python reference below

    def measure(self, time_us: int, truth: Truth) -> ImuSample:
        if self.use_c:
            c, nm = self.cfg, self.normals
            out = _sensing.imu_measure(
                nm.buf, nm.pos, self.accel_bias, self.gyro_bias, c.accel_bias_walk_m_s2_sqrt_s,
                c.gyro_bias_walk_rad_s_sqrt_s, self.sample_dt_s, c.accel_noise_std_m_s2, c.accel_quantization_m_s2,
                c.gyro_noise_std_rad_s, c.gyro_quantization_rad_s, truth.specific_force_frd_m_s2, truth.state)
            if out is not None:  # None: nothing drawn or walked; the Python answers (a new block, not finite, ...)
                nm.pos = out[0]
                return tuple.__new__(ImuSample, (time_us, out[1], out[2]))  # ImuSample(...) without its __new__ frame
        return self.measure_python(time_us, truth)

    def measure_python(self, time_us: int, truth: Truth) -> ImuSample:
        """The reference measurement (plant/_sensing.c's imu_measure, the same arithmetic and draws)."""
        c = self.cfg
        self._walk(self.accel_bias, c.accel_bias_walk_m_s2_sqrt_s)
        self._walk(self.gyro_bias, c.gyro_bias_walk_rad_s_sqrt_s)
        n0, n1, n2, n3, n4, n5 = self.normals.take(6)
        f = truth.specific_force_frd_m_s2
        s = truth.state
        sa, qa = c.accel_noise_std_m_s2, c.accel_quantization_m_s2
        sg, qg = c.gyro_noise_std_rad_s, c.gyro_quantization_rad_s
        ab, gb = self.accel_bias, self.gyro_bias
        accel = (
            quantize(f[0] + ab[0] + sa * n0, qa),
            quantize(f[1] + ab[1] + sa * n1, qa),
            quantize(f[2] + ab[2] + sa * n2, qa),
        )
        gyro = (
            quantize(s[10] + gb[0] + sg * n3, qg),
            quantize(s[11] + gb[1] + sg * n4, qg),
            quantize(s[12] + gb[2] + sg * n5, qg),
        )
        return ImuSample(time_us, accel, gyro)

    def garbage(self, time_us: int, rng: np.random.Generator) -> ImuSample:
        return ImuSample(time_us, huge(rng, 200.0, 2000.0, 3), huge(rng, 50.0, 500.0, 3))  # > 16 g, > 2000 deg/s


class Baro(Sensor):
    name = "baro"
    needs_specific_force = False

    def __init__(self, cfg: BaroConfig, physics_rate_hz: float, rng: np.random.Generator, path: str, home: Home) -> None:
        super().__init__(cfg, physics_rate_hz, rng, path)
        self.home_alt_m = home.alt_m
        self.bias = [0.0]

    def measure(self, time_us: int, truth: Truth) -> BaroSample:
        c = self.cfg
        self._walk(self.bias, c.bias_walk_hpa_sqrt_s)
        alt = self.home_alt_m - truth.state[2]
        p = quantize(isa_pressure_hpa(alt) + self.bias[0] + c.noise_std_hpa * self.normals.next(), c.quantization_hpa)
        temperature = ISA_T0_K - ISA_LAPSE_K_M * alt - 273.15
        return _new(BaroSample, (time_us, p, isa_altitude_m(p), round(temperature, 2)))

    def garbage(self, time_us: int, rng: np.random.Generator) -> BaroSample:
        return BaroSample(time_us, float(rng.uniform(2000.0, 1e5)), huge(rng, 1e4, 1e6, 1)[0], float(rng.uniform(-200.0, 500.0)))


class Mag(Sensor):
    name = "mag"
    needs_specific_force = False

    def __init__(self, cfg: MagConfig, physics_rate_hz: float, rng: np.random.Generator, path: str) -> None:
        super().__init__(cfg, physics_rate_hz, rng, path)
        self.bias = [0.0, 0.0, 0.0]

    def measure(self, time_us: int, truth: Truth) -> MagSample:
        c = self.cfg
        self._walk(self.bias, c.bias_walk_gauss_sqrt_s)
        s = truth.state
        b = rotate_ned_to_body((s[6], s[7], s[8], s[9]), c.field_ned_gauss)
        n, bias = self.normals.next, self.bias
        sd, q = c.noise_std_gauss, c.quantization_gauss
        x = quantize(b[0] + bias[0] + sd * n(), q)  # x, y, z in turn: the draws' order
        y = quantize(b[1] + bias[1] + sd * n(), q)
        return _new(MagSample, (time_us, (x, y, quantize(b[2] + bias[2] + sd * n(), q))))

    def garbage(self, time_us: int, rng: np.random.Generator) -> MagSample:
        return MagSample(time_us, huge(rng, 5.0, 500.0, 3))  # the earth's field is under 0.7 gauss


class Gps(Sensor):
    name = "gps"
    needs_specific_force = False

    def __init__(self, cfg: GpsConfig, physics_rate_hz: float, rng: np.random.Generator, path: str, home: Home) -> None:
        super().__init__(cfg, physics_rate_hz, rng, path)
        self.home = home
        self.bias = [0.0, 0.0, 0.0]

    def measure(self, time_us: int, truth: Truth) -> GpsSample:
        c = self.cfg
        self._walk(self.bias, c.position_bias_walk_m_sqrt_s)
        s = truth.state
        n = self.normals.next
        sh, sv, svel = c.horizontal_noise_std_m, c.vertical_noise_std_m, c.velocity_noise_std_m_s
        lat, lon, alt = self.home.to_geodetic(
            s[0] + self.bias[0] + sh * n(), s[1] + self.bias[1] + sh * n(), s[2] + self.bias[2] + sv * n()
        )
        vel = (s[3] + svel * n(), s[4] + svel * n(), s[5] + svel * n())
        return GpsSample(time_us, lat, lon, alt, vel, max(sh, 0.01), max(sv, 0.01), c.satellites)

    def garbage(self, time_us: int, rng: np.random.Generator) -> GpsSample:
        c = self.cfg
        return GpsSample(time_us, float(rng.uniform(-90.0, 90.0)), float(rng.uniform(-180.0, 180.0)),
                         huge(rng, 1e4, 1e6, 1)[0], huge(rng, 100.0, 300.0, 3), max(c.horizontal_noise_std_m, 0.01),
                         max(c.vertical_noise_std_m, 0.01), c.satellites)


class Odometry(Sensor):
    name = "odometry"
    needs_specific_force = False

    def __init__(self, cfg: OdometryConfig, physics_rate_hz: float, rng: np.random.Generator, path: str) -> None:
        super().__init__(cfg, physics_rate_hz, rng, path)
        self.use_c = wanted(_sensing)  # False: the Python reference below

    def measure(self, time_us: int, truth: Truth) -> OdometrySample:
        if self.use_c:
            c, nm = self.cfg, self.normals
            out = _sensing.odometry_measure(nm.buf, nm.pos, truth.state, c.position_noise_std_m, c.position_quantization_m,
                                            c.attitude_noise_std_rad, c.velocity_noise_std_m_s, c.rate_noise_std_rad_s)
            if out is not None:  # None: nothing drawn; the Python answers (a new block, not finite, ...)
                nm.pos = out[0]
                return tuple.__new__(OdometrySample, (time_us, out[1], out[2], out[3], out[4]))
        return self.measure_python(time_us, truth)

    def measure_python(self, time_us: int, truth: Truth) -> OdometrySample:
        """The reference measurement (plant/_sensing.c's odometry_measure, the same arithmetic and draws)."""
        c = self.cfg
        s = truth.state
        n = self.normals.take(12)
        sp, qp = c.position_noise_std_m, c.position_quantization_m
        pos = (quantize(s[0] + sp * n[0], qp), quantize(s[1] + sp * n[1], qp), quantize(s[2] + sp * n[2], qp))
        sa = c.attitude_noise_std_rad
        q = (s[6], s[7], s[8], s[9])
        if sa > 0.0:
            q = quat_multiply(q, quat_from_rotation_vector(sa * n[3], sa * n[4], sa * n[5]))
        v_frd = rotate_ned_to_body((s[6], s[7], s[8], s[9]), (s[3], s[4], s[5]))
        sv, sr = c.velocity_noise_std_m_s, c.rate_noise_std_rad_s
        vel = (v_frd[0] + sv * n[6], v_frd[1] + sv * n[7], v_frd[2] + sv * n[8])
        rates = (s[10] + sr * n[9], s[11] + sr * n[10], s[12] + sr * n[11])
        return OdometrySample(time_us, pos, q, vel, rates)

    def garbage(self, time_us: int, rng: np.random.Generator) -> OdometrySample:
        q = quat_normalize(tuple(float(v) for v in rng.standard_normal(4)))  # a rotation: the position is the garbage
        return OdometrySample(time_us, huge(rng, 1e4, 1e6, 3), q, huge(rng, 100.0, 1000.0, 3), huge(rng, 50.0, 500.0, 3))


def build_sensors(
    cfg: SensorSuiteConfig, physics_rate_hz: float, seed_seq: np.random.SeedSequence, home: Home
) -> list[Sensor]:
    """The enabled sensors of a suite, each with its own random stream."""
    seeds = seed_seq.spawn(5)
    rngs = [np.random.default_rng(s) for s in seeds]
    out: list[Sensor] = []
    if cfg.imu.enabled:
        out.append(Imu(cfg.imu, physics_rate_hz, rngs[0], "sensors.imu"))
    if cfg.baro.enabled:
        out.append(Baro(cfg.baro, physics_rate_hz, rngs[1], "sensors.baro", home))
    if cfg.mag.enabled:
        out.append(Mag(cfg.mag, physics_rate_hz, rngs[2], "sensors.mag"))
    if cfg.gps.enabled:
        out.append(Gps(cfg.gps, physics_rate_hz, rngs[3], "sensors.gps", home))
    if cfg.odometry.enabled:
        out.append(Odometry(cfg.odometry, physics_rate_hz, rngs[4], "sensors.odometry"))
    return out
