"""What a position controller is to the fc: pure, no I/O and no clock, one call per control tick.

    controller = Class(model, params)        # the fc's vehicle model, the live parameter store
    out = controller.update(estimate, reference, dt_s)
    out: (thrust_n, torque_frd_nm) or (thrust_n, torque_frd_nm, internals) or a fc.controller.ControlOutput

- `estimate` is fc.estimator.Estimate (NED position and velocity, FRD->NED quaternion, FRD body rates);
- `reference` is a FlatReference: the flat outputs position .. snap (NED) with yaw and yaw rate;
- `dt_s` is the time since the previous tick (the loop period, longer after a missed tick);
- `thrust_n` is the collective thrust in N along the body's -z, `torque_frd_nm` the body torque in N m;
- `internals` (optional) is a mapping of name -> float worth logging (`tilt_limited` is read if present).

Optional members: `PARAMS` (a tuple of quadsitl.fc.params.Param: the class's own parameters, added to the fc's table and
settable over MAVLink like any other), `set_params(params)` (called after any parameter change),
`gain_check() -> GainVerdict` (the fc logs it at start and after changes, and warns when not ok), `reset()`
(called on the first tick after arming, or after offboard attitude control gave the vehicle back; `dt_s` is
then the loop period, and never more than ten periods otherwise).
The mixer, estimator, commander, telemetry and logs are the fc's, shared by every controller.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any, Mapping, NamedTuple, Protocol

from quadsitl.fc.controller import ControlOutput
from quadsitl.fc.estimator import Estimate
from quadsitl.fc.trajectory import Reference

_new = tuple.__new__  # _new(T, (...)): NamedTuple T without its Python-level __new__ (every field given, defaults too)


class FlatReference(NamedTuple):
    """The reference as flat outputs: NED position through snap, yaw and its rate."""

    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    acc: tuple[float, float, float]
    jerk: tuple[float, float, float]
    snap: tuple[float, float, float]
    yaw_rad: float
    yaw_rate_rad_s: float = 0.0

    @classmethod
    def of(cls, ref: Reference, yaw_rad: float, yaw_rate_rad_s: float = 0.0) -> "FlatReference":
        return _new(cls, (ref.pos, ref.vel, ref.acc, ref.jerk, ref.snap, yaw_rad, yaw_rate_rad_s))

    @property
    def reference(self) -> Reference:
        return Reference(self.pos, self.vel, self.acc, self.jerk, self.snap)


@dataclass(frozen=True)
class ControllerModel:
    """The fc's model of the vehicle, as a controller needs it (the fc's, which may differ from the plant's)."""

    mass_kg: float
    inertia_kgm2: tuple[float, ...]  # 3 x 3 by rows, body FRD
    max_thrust_n: float  # all rotors at full speed
    hover_thrust: float  # fraction of max_thrust_n that holds the model's weight
    rotor_max_thrust_n: float  # one rotor at full speed
    allocation: tuple[tuple[float, ...], ...]  # 4 x n: rotor thrusts (N) -> collective (N), body torque FRD (N m)


@dataclass(frozen=True)
class GainVerdict:
    """A controller's own gain check: ok, and one line saying why."""

    ok: bool
    line: str

    def describe(self) -> str:
        return self.line

    @property
    def warning(self) -> str:
        return f"gains: {self.line}"


class Controller(Protocol):
    def update(self, estimate: Estimate, reference: FlatReference, dt_s: float) -> Any: ...


class Command(NamedTuple):
    """A controller's answer, checked: finite collective thrust (N) and body torque (N m, FRD)."""

    thrust_n: float
    torque_frd_nm: tuple[float, float, float]
    internals: Mapping[str, float]


def read_command(out: Any, who: str) -> Command:
    """A controller's return value as a Command, or ValueError naming `who` and what is wrong with it."""
    if isinstance(out, ControlOutput):
        return Command(out.thrust_n, out.torque_frd_nm, {"tilt_limited": float(out.tilt_limited)})
    if not isinstance(out, (tuple, list)) or len(out) not in (2, 3):
        raise ValueError(f"{who}.update must return (thrust_n, torque_frd_nm[, internals]), got {_shape(out)}")
    thrust, torque = out[0], out[1]
    internals = out[2] if len(out) == 3 else {}
    if not _is_number(thrust):
        raise ValueError(f"{who}.update: thrust_n must be a number, got {_shape(thrust)}")
    try:
        torque = tuple(torque)
    except TypeError:
        raise ValueError(f"{who}.update: torque_frd_nm must be 3 numbers, got {_shape(out[1])}") from None
    if len(torque) != 3 or not all(_is_number(v) for v in torque):
        raise ValueError(f"{who}.update: torque_frd_nm must be 3 numbers, got {_shape(out[1])}")
    if not isinstance(internals, Mapping):
        raise ValueError(f"{who}.update: internals must be a mapping of name -> number, got {_shape(internals)}")
    for k, v in internals.items():
        if not _is_number(v):
            raise ValueError(f"{who}.update: internals[{k!r}] must be a number, got {_shape(v)}")
    tilt = internals.get("tilt_limited", 0.0)
    if not math.isfinite(tilt):
        raise ValueError(f"{who}.update: internals['tilt_limited'] must be 0 or 1, got {tilt!r}")
    return Command(float(thrust), (float(torque[0]), float(torque[1]), float(torque[2])),
                   {**internals, "tilt_limited": 1.0 if tilt else 0.0})


def _is_number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _shape(v: Any) -> str:
    if isinstance(v, (tuple, list)):
        return f"a {type(v).__name__} of {len(v)}"
    return f"{type(v).__name__} {v!r}"[:80]


def finite(cmd: Command) -> bool:
    return math.isfinite(cmd.thrust_n) and all(math.isfinite(v) for v in cmd.torque_frd_nm)
