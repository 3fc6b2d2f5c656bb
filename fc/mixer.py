"""The mixer: (collective thrust, body torques) -> PX4 rotor-speed fractions, two ways to saturate.

It inverts the rotor geometry (the allocation matrix of the fc's vehicle model). When the rotors
cannot give everything asked, parameter MIX_MODE chooses what gives way:

- 0, thrust priority (the default): collective thrust is kept, then roll and pitch torque (scaled down
  together so the tilt direction is kept), then yaw torque. The paper's altitude loop computes the
  collective its PD needs, and this keeps it.
- 1, PX4's airmode off (its default, MC_AIRMODE = 0, ControlAllocationSequentialDesaturation's
  mixAirmodeDisabled): collective thrust is only ever lowered to make room for roll and pitch, then
  roll and pitch are reduced, then yaw is fitted with 15 % headroom above full thrust and the
  collective lowered again if needed. Attitude authority is kept at the cost of altitude.

Rotor thrusts become speed fractions controls[i] = sqrt(f_i / k) / w_max, the PX4 / jMAVSim / Gazebo
convention.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from quadsitl.common.native import optional_extension, wanted
from quadsitl.common.vehicle import Vehicle

_control = optional_extension("quadsitl.fc._control")  # Mixer.mix's thrust priority in C (same numbers)


class MixerOutput(NamedTuple):
    controls: list[float]  # rotor-speed fractions in [0, 1]
    thrust_n: float  # collective thrust actually produced
    torque_scale_rp: float  # 1 when roll/pitch torque fit, less when scaled down
    torque_scale_yaw: float


if _control is not None:
    _control.set_type("MixerOutput", MixerOutput)

THRUST_PRIORITY = 0
REDUCE_THRUST = 1  # PX4's airmode off
YAW_HEADROOM = 0.15  # PX4's mixYaw: yaw may use this much of the range above full thrust, then thrust gives way


def desaturation_gain(direction: list[float], sp: list[float], lo: float, hi: float) -> float:
    """PX4's computeDesaturationGain: the move along `direction` that brings the outputs back in [lo, hi]
    (the most negative and the most positive move needed, summed)."""
    k_min = k_max = 0.0
    for d, v in zip(direction, sp):
        if abs(d) < 1e-12:
            continue
        if v < lo:
            k = (lo - v) / d
            k_min, k_max = min(k_min, k), max(k_max, k)
        if v > hi:
            k = (hi - v) / d
            k_min, k_max = min(k_min, k), max(k_max, k)
    return k_min + k_max


def desaturate(sp: list[float], direction: list[float], lo: float, hi: float, only_lower: bool = False) -> list[float]:
    """PX4's desaturateActuators: move along `direction` by the desaturation gain, then by half the gain
    still needed (`only_lower`: never a positive move, i.e. never more thrust along a thrust direction)."""
    gain = desaturation_gain(direction, sp, lo, hi)
    if only_lower and gain > 0.0:
        return sp
    sp = [v + gain * d for v, d in zip(sp, direction)]
    gain = 0.5 * desaturation_gain(direction, sp, lo, hi)
    return [v + gain * d for v, d in zip(sp, direction)]


class Mixer:
    """Allocation of one vehicle model, fixed at construction; `use_c` False runs the Python reference."""

    def __init__(self, vehicle: Vehicle, use_c: bool | None = None) -> None:
        a = vehicle.allocation_matrix()  # 4 x n: f -> (T, Mx, My, Mz)
        self._alloc = a
        b = np.linalg.pinv(a)  # n x 4
        self.n = a.shape[1]
        self._col_t = b[:, 0].tolist()
        self._col_x = b[:, 1].tolist()
        self._col_y = b[:, 2].tolist()
        self._col_z = b[:, 3].tolist()
        self.kf = vehicle.thrust_coefficient_n_per_rad2_s2
        self.w_max = vehicle.max_rotor_speed_rad_s
        self.f_max = self.kf * self.w_max**2
        self.f_min = self.kf * vehicle.min_rotor_speed_rad_s**2
        self._col_xy = list(zip(self._col_x, self._col_y))
        self._inv_full = 1.0 / (self.kf * self.w_max * self.w_max)
        self.use_c = wanted(_control) and (use_c is None or use_c)
        # what fc/_control.c's mix_thrust_priority reads (floats only: anything else is the Python's to answer)
        self._consts = (self.f_min, self.f_max, self._inv_full, *(tuple(c) for c in (self._col_t, self._col_x,
                                                                                  self._col_y, self._col_z)))
        if any(type(v) is not float for v in (*self._consts[:3], *self._col_t, *self._col_x, *self._col_y, *self._col_z)):
            self.use_c = False

    @staticmethod
    def _fit(base: list[float], extra: list[float], lo: float, hi: float) -> float:
        """Largest k in [0, 1] with lo <= base + k * extra <= hi."""
        k = 1.0
        for b, e in zip(base, extra):
            if e > 0.0:
                if b + e > hi:
                    k = min(k, max(0.0, (hi - b) / e))
            elif e < 0.0 and b + e < lo:
                k = min(k, max(0.0, (lo - b) / e))
        return k

    def mix(self, thrust_n: float, torque_frd_nm: tuple[float, float, float], mode: int = THRUST_PRIORITY) -> MixerOutput:
        """Rotor-speed fractions for a collective thrust [N] and body FRD torque [N m]; `mode` is MIX_MODE."""
        if mode == REDUCE_THRUST:
            return self._mix_reduce_thrust(thrust_n, torque_frd_nm)
        if self.use_c:
            out = _control.mix_thrust_priority(self._consts, thrust_n, torque_frd_nm)
            if out is not None:  # None: an input only the Python answers (not finite)
                return out
        return self.mix_thrust_priority_python(thrust_n, torque_frd_nm)

    def mix_thrust_priority_python(self, thrust_n: float, torque_frd_nm: tuple[float, float, float]) -> MixerOutput:
        """MIX_MODE 0, the reference (fc/_control.c does the same arithmetic in the same order)."""
        lo, hi = self.f_min, self.f_max
        t = min(max(thrust_n, lo * self.n), hi * self.n)
        mx, my, mz = torque_frd_nm
        base = [t * c for c in self._col_t]
        rp = [mx * cx + my * cy for cx, cy in self._col_xy]
        k_rp = self._fit(base, rp, lo, hi)
        if k_rp != 1.0:
            rp = [k_rp * e for e in rp]
        base = [b + e for b, e in zip(base, rp)]
        yaw = [mz * c for c in self._col_z]
        k_y = self._fit(base, yaw, lo, hi)
        inv = self._inv_full
        sqrt = math.sqrt
        controls = []
        total = 0.0
        for b, e in zip(base, yaw):
            f = b + k_y * e
            f = lo if f < lo else hi if f > hi else f
            total += f
            controls.append(sqrt(f * inv))
        return MixerOutput(controls, total, k_rp, k_y)

    def _mix_reduce_thrust(self, thrust_n: float, torque_frd_nm: tuple[float, float, float]) -> MixerOutput:
        """PX4's mixAirmodeDisabled, in rotor thrusts: lower the collective for roll and pitch, then yaw."""
        lo, hi = self.f_min, self.f_max
        t = min(max(thrust_n, lo * self.n), hi * self.n)
        mx, my, mz = torque_frd_nm
        sp = [t * ct + mx * cx + my * cy for ct, (cx, cy) in zip(self._col_t, self._col_xy)]
        sp = desaturate(sp, self._col_t, lo, hi, only_lower=True)
        sp = desaturate(sp, self._col_x, lo, hi)
        sp = desaturate(sp, self._col_y, lo, hi)
        sp = [v + mz * cz for v, cz in zip(sp, self._col_z)]
        sp = desaturate(sp, self._col_z, lo, hi + (hi - lo) * YAW_HEADROOM)
        sp = desaturate(sp, self._col_t, lo, hi, only_lower=True)
        inv = self._inv_full
        fs = [lo if f < lo else hi if f > hi else f for f in sp]
        controls = [math.sqrt(f * inv) for f in fs]
        # how much of the roll/pitch and yaw torque asked was produced (1: all of it)
        got = self._torque_of(fs)
        asked_rp = math.hypot(mx, my)
        k_rp = min(1.0, math.hypot(got[0], got[1]) / asked_rp) if asked_rp > 0.0 else 1.0
        k_y = min(1.0, max(0.0, got[2] / mz)) if mz != 0.0 else 1.0
        return MixerOutput(controls, sum(fs), k_rp, k_y)

    def _torque_of(self, thrusts: list[float]) -> tuple[float, float, float]:
        """Body FRD torque [N m] of rotor thrusts [N] (the allocation matrix's moment rows)."""
        return tuple(float(v) for v in (self._alloc[1:] @ np.array(thrusts)))

    def thrust_of(self, controls: list[float]) -> list[float]:
        """Rotor thrusts [N] of speed fractions (the inverse map, for tests and telemetry)."""
        return [self.kf * (u * self.w_max) ** 2 for u in controls]
