"""Disturbances on the vehicle, configured per scenario and seeded (numpy Generator per source).

Kinds:
- `paper_random`: the paper's Fig. 3 "random signal with a flat": a uniform random part held for
  `hold_s`, plus a constant `offset`, so |gamma| <= L by construction. It is injected where the
  paper puts it, at the input of the four-integrator chain (eq. 26): gamma is in the units of
  s-dot (m/s^4), and the plant applies it as an angular acceleration gamma/g about the roll axis for y
  (y'''' = g phi'') and -gamma/g about the pitch axis for x (x'''' = -g theta''), so that the
  paper's condition rho > L keeps its meaning.
- `force_step`, `force_sine` (NED, N); `torque_step`, `torque_sine` (body FRD, N m).
- `wind`: a constant NED wind plus optional Dryden turbulence (MIL-F-8785C low-altitude model,
  shaping filters discretised with scipy and run in blocks), acting through the vehicle's drag.

`Disturbances.at(step)` returns what acts during physics step `step`; it is pure given the seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple, Union

import numpy as np
from quadsitl.common.config import ConfigError, build, spec
from quadsitl.common.vehicle import GRAVITY_M_S2

Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class PaperRandomConfig:
    """The paper's bounded random disturbance at the chain input (Fig. 3)."""

    type: Literal["paper_random"]
    bound_L: float = spec(unit="m/s^4", gt=0.0, doc="the bound L: |gamma| <= L")
    offset: float = spec(0.0, unit="m/s^4", doc="constant part (the 'flat')")
    hold_s: float = spec(1.0, unit="s", gt=0.0, doc="how long each random value is held")
    axes: Literal["x", "y", "xy"] = spec("x", doc="chain(s) disturbed")
    start_s: float = spec(0.0, unit="s", ge=0.0)
    end_s: float | None = spec(None, unit="s", ge=0.0, doc="none: until the end")

    def __post_init__(self) -> None:
        if abs(self.offset) > self.bound_L:
            raise ConfigError(f"offset: |offset| {abs(self.offset)} exceeds bound_L {self.bound_L}")


@dataclass(frozen=True)
class StepConfig:
    """A constant force (NED, N) or torque (FRD, N m) between start_s and end_s."""

    type: Literal["force_step", "torque_step"]
    value: tuple[float, float, float] = spec(unit="N (force, NED) or N m (torque, FRD)")
    start_s: float = spec(0.0, unit="s", ge=0.0)
    end_s: float | None = spec(None, unit="s", ge=0.0)


@dataclass(frozen=True)
class SineConfig:
    """amplitude * sin(2 pi f t + phase), force (NED, N) or torque (FRD, N m)."""

    type: Literal["force_sine", "torque_sine"]
    amplitude: tuple[float, float, float] = spec(unit="N or N m")
    frequency_hz: float = spec(unit="Hz", gt=0.0)
    phase_rad: float = spec(0.0, unit="rad")
    start_s: float = spec(0.0, unit="s", ge=0.0)
    end_s: float | None = spec(None, unit="s", ge=0.0)


@dataclass(frozen=True)
class WindConfig:
    """Constant wind plus Dryden turbulence; acts through the vehicle's linear drag."""

    type: Literal["wind"]
    mean_ned_m_s: tuple[float, float, float] = spec((0.0, 0.0, 0.0), unit="m/s", doc="air velocity, NED")
    turbulence_w20_m_s: float = spec(0.0, unit="m/s", ge=0.0, doc="wind speed at 20 ft (light 7.7, moderate 15.4)")
    altitude_m: float = spec(10.0, unit="m", gt=0.0, le=300.0, doc="altitude for the turbulence scales")
    airspeed_m_s: float = spec(5.0, unit="m/s", gt=0.0, doc="speed through the turbulence field")
    start_s: float = spec(0.0, unit="s", ge=0.0)
    end_s: float | None = spec(None, unit="s", ge=0.0)


DisturbanceConfig = Union[PaperRandomConfig, StepConfig, SineConfig, WindConfig]
_KINDS = {
    "paper_random": PaperRandomConfig,
    "force_step": StepConfig, "torque_step": StepConfig,
    "force_sine": SineConfig, "torque_sine": SineConfig,
    "wind": WindConfig,
}


def build_disturbance(data: object, path: str) -> DisturbanceConfig:
    """One disturbance entry of a scenario, by its `type`."""
    if not isinstance(data, dict) or "type" not in data:
        raise ConfigError(f"{path}: must be a mapping with a 'type' ({', '.join(_KINDS)})")
    kind = data["type"]
    if kind not in _KINDS:
        raise ConfigError(f"{path}.type: unknown disturbance {kind!r} (known: {', '.join(_KINDS)})")
    cfg = build(_KINDS[kind], data, path)
    end = getattr(cfg, "end_s", None)
    if end is not None and end <= cfg.start_s:
        raise ConfigError(f"{path}.end_s: must be after start_s")
    return cfg


class DisturbanceSample(NamedTuple):
    """What acts on the vehicle during one physics step."""

    gamma_m_s4: tuple[float, float] = (0.0, 0.0)  # chain-input disturbance on x, y
    force_ned_n: Vec3 = ZERO3
    torque_frd_nm: Vec3 = ZERO3
    wind_ned_m_s: Vec3 = ZERO3

    @property
    def angular_accel_frd_rad_s2(self) -> Vec3:
        """The paper gamma as a body angular acceleration: roll gamma_y/g, pitch -gamma_x/g."""
        return (self.gamma_m_s4[1] / GRAVITY_M_S2, -self.gamma_m_s4[0] / GRAVITY_M_S2, 0.0)


AFTER = 1 << 62  # _PaperRandom.key once its window has ended
HOLD_SEARCH_MAX = 1 << 40  # steps: a value held longer than this is taken as held for good
NEVER_STEP = 1 << 62  # same_until's answer with no disturbance at all


def _active(cfg, t: float) -> bool:
    return t >= cfg.start_s and (cfg.end_s is None or t < cfg.end_s)


class _PaperRandom:
    def __init__(self, cfg: PaperRandomConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.span = cfg.bound_L - abs(cfg.offset)
        self.index = -1
        self.value = (0.0, 0.0)

    def key(self, t: float) -> int:
        """Which held value acts at t: -1 before the start, the hold index while active, AFTER once ended;
        it never decreases as t grows, and the value is the same wherever it is the same."""
        c = self.cfg
        if t < c.start_s:
            return -1
        if c.end_s is not None and t >= c.end_s:
            return AFTER
        return int((t - c.start_s) / c.hold_s)

    def gamma(self, t: float) -> tuple[float, float]:
        c = self.cfg
        k = self.key(t)
        if k < 0 or k == AFTER:  # outside its window
            return (0.0, 0.0)
        while self.index < k:  # draw in order, so the sequence depends only on the seed
            rx, ry = self.rng.uniform(-self.span, self.span, size=2).tolist()
            self.value = (c.offset + rx if "x" in c.axes else 0.0, c.offset + ry if "y" in c.axes else 0.0)
            self.index += 1
        return self.value


class _Dryden:
    """Dryden turbulence velocities (u, v, w along the wind axes, taken as N, E, D) in blocks."""

    BLOCK = 4096

    def __init__(self, cfg: WindConfig, dt: float, rng: np.random.Generator) -> None:
        from scipy import signal  # imported only when turbulence is used (it is heavy)

        self._lfilter = signal.lfilter
        h_ft = cfg.altitude_m / 0.3048
        v = cfg.airspeed_m_s
        sigma_w = 0.1 * cfg.turbulence_w20_m_s
        sigma_u = sigma_w / (0.177 + 0.000823 * h_ft) ** 0.4
        lw = cfg.altitude_m
        lu = (h_ft / (0.177 + 0.000823 * h_ft) ** 1.2) * 0.3048
        filters = []
        for sigma, length, longitudinal in ((sigma_u, lu, True), (sigma_u, lu, False), (sigma_w, lw, False)):
            tau = length / v
            if longitudinal:  # H_u(s) = sigma sqrt(2L/(pi V)) / (1 + tau s)
                num, den = [sigma * math.sqrt(2.0 * length / (math.pi * v))], [tau, 1.0]
            else:  # H_v(s) = sigma sqrt(L/(pi V)) (1 + sqrt(3) tau s) / (1 + tau s)^2
                k = sigma * math.sqrt(length / (math.pi * v))
                num, den = [k * math.sqrt(3.0) * tau, k], [tau * tau, 2.0 * tau, 1.0]
            b, a, _ = signal.cont2discrete((num, den), dt, method="bilinear")
            b = np.ravel(b)
            filters.append((b, np.ravel(a), np.zeros(max(len(a), len(b)) - 1)))
        self.filters = filters
        # MIL-F-8785C's forms take white noise of PSD pi (rad/s convention): sampled at dt, std sqrt(pi/dt)
        self.noise_scale = math.sqrt(math.pi / dt)
        self.rng = rng
        self.block: list[tuple[float, float, float]] = []
        self.pos = 0

    def next(self) -> Vec3:
        if self.pos >= len(self.block):
            cols = []
            new_filters = []
            for b, a, zi in self.filters:
                white = self.rng.standard_normal(self.BLOCK) * self.noise_scale
                y, zf = self._lfilter(b, a, white, zi=zi)
                cols.append(y)
                new_filters.append((b, a, zf))
            self.filters = new_filters
            self.block = list(zip(*(c.tolist() for c in cols)))
            self.pos = 0
        out = self.block[self.pos]
        self.pos += 1
        return out


class Disturbances:
    """All disturbances of a scenario, evaluated per physics step."""

    def __init__(self, configs: tuple[DisturbanceConfig, ...], dt: float, seed_seq: np.random.SeedSequence) -> None:
        self.dt = dt
        self._random = []
        self._steps = []
        self._sines = []
        self._winds = []
        children = seed_seq.spawn(len(configs))
        for cfg, child in zip(configs, children):
            rng = np.random.default_rng(child)
            if isinstance(cfg, PaperRandomConfig):
                self._random.append(_PaperRandom(cfg, rng))
            elif isinstance(cfg, StepConfig):
                self._steps.append(cfg)
            elif isinstance(cfg, SineConfig):
                self._sines.append(cfg)
            else:
                self._winds.append((cfg, _Dryden(cfg, dt, rng) if cfg.turbulence_w20_m_s > 0 else None))
        self.empty = not configs
        self.only_random = bool(self._random) and not (self._steps or self._sines or self._winds)
        self.bound_L = max((r.cfg.bound_L for r in self._random), default=0.0)
        self._zero = DisturbanceSample()
        self._last = self._zero
        self._held = (0, 0)  # only_random: the steps [first, end) over which _last is what acts

    def _keys(self, step: int) -> tuple[int, ...]:
        t = step * self.dt
        return tuple(r.key(t) for r in self._random)

    def _held_until(self, step: int) -> int:
        """The first step after `step` at which a random value changes (keys only grow: a doubling search,
        then bisection); only_random's sample is reused up to it without evaluating each step."""
        here = self._keys(step)
        lo, stride = step, 1
        while self._keys(step + stride) == here:
            lo = step + stride
            if stride > HOLD_SEARCH_MAX:
                return lo
            stride *= 2
        hi = step + stride
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if self._keys(mid) == here:
                lo = mid
            else:
                hi = mid
        return hi

    def same_until(self, step: int) -> int:
        """A step up to which (exclusive) at() returns at(step)'s very sample, as called after at(step), without
        evaluating or changing anything: the end of a held random value; step + 1 where every step must be
        evaluated (sines and winds, whose turbulence advances per call); a step never reached when empty."""
        if self.empty:
            return NEVER_STEP
        if self.only_random and self._held[0] <= step < self._held[1]:
            return self._held[1]
        return step + 1

    def at(self, step: int) -> DisturbanceSample:
        """The disturbance acting over physics step `step` (t = step * dt)."""
        if self.empty:
            return self._zero
        if self.only_random and self._held[0] <= step < self._held[1]:
            return self._last
        t = step * self.dt
        gx = gy = 0.0
        for r in self._random:
            ax, ay = r.gamma(t)
            gx += ax
            gy += ay
        if self.only_random:  # the common case: held values, so the same sample object is reused
            last = self._last
            if last.gamma_m_s4[0] != gx or last.gamma_m_s4[1] != gy:
                self._last = last = DisturbanceSample((gx, gy))
            try:
                self._held = (step, self._held_until(step))
            except (OverflowError, ValueError):  # a look-ahead where a step-by-step gamma would not yet be:
                self._held = (step, step + 1)  # the next step is evaluated afresh (and raises where it always did)
            return last
        f = [0.0, 0.0, 0.0]
        m = [0.0, 0.0, 0.0]
        for c in self._steps:
            if _active(c, t):
                target = f if c.type == "force_step" else m
                for i in range(3):
                    target[i] += c.value[i]
        for c in self._sines:
            if _active(c, t):
                s = math.sin(2.0 * math.pi * c.frequency_hz * t + c.phase_rad)
                target = f if c.type == "force_sine" else m
                for i in range(3):
                    target[i] += c.amplitude[i] * s
        w = [0.0, 0.0, 0.0]
        for c, dryden in self._winds:
            gust = dryden.next() if dryden is not None else ZERO3  # advance even when inactive
            if _active(c, t):
                for i in range(3):
                    w[i] += c.mean_ned_m_s[i] + gust[i]
        return DisturbanceSample((gx, gy), (f[0], f[1], f[2]), (m[0], m[1], m[2]), (w[0], w[1], w[2]))
