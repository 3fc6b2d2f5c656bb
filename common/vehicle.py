"""Vehicle physical parameters as validated data (`common/vehicles/*.yaml`).

Shared by the parts as data: the plant simulates this vehicle; the fc uses one as its model (mixer
geometry, mass, inertia), as PX4 takes its CA_ROTOR parameters: the scenario's top-level `vehicle`
for both, unless `fc.vehicle` (or `quadsitl fc --vehicle`) gives the fc another, to match a plant
that is not ours. Only physics lives here; controller
gains belong to the fc. Every constant carries its unit in the field name and its source in the
YAML file's comments.
"""

from __future__ import annotations

import dataclasses

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np

from quadsitl.common.config import ConfigError, build, load_yaml, spec

GRAVITY_M_S2 = 9.81  # the paper's Table I value, used throughout


@dataclass(frozen=True)
class Rotor:
    """One rotor: where it sits in the body FRD frame and which way it spins seen from above."""

    position_frd_m: tuple[float, float, float] = spec(unit="m", doc="rotor hub in body FRD")
    spin: Literal["ccw", "cw"] = spec(doc="turning direction seen from above")

    @property
    def spin_sign(self) -> float:
        """+1 for CCW: a CCW rotor's reaction torque yaws the body clockwise (+z FRD)."""
        return 1.0 if self.spin == "ccw" else -1.0


@dataclass(frozen=True)
class Vehicle:
    """Mass, inertia and rotor model of a multirotor."""

    name: str = spec(doc="short name")
    mass_kg: float = spec(unit="kg", gt=0.0)
    inertia_kgm2: tuple[float, float, float] = spec(unit="kg m^2", doc="Ixx, Iyy, Izz about body FRD axes")
    rotors: tuple[Rotor, ...] = spec(doc="rotor i answers HIL_ACTUATOR_CONTROLS.controls[i]")
    thrust_coefficient_n_per_rad2_s2: float = spec(unit="N/(rad/s)^2", gt=0.0, doc="f = k w^2")
    torque_coefficient_nm_per_rad2_s2: float = spec(unit="N m/(rad/s)^2", ge=0.0, doc="reaction torque = k_m w^2")
    max_rotor_speed_rad_s: float = spec(unit="rad/s", gt=0.0)
    motor_time_constant_up_s: float = spec(unit="s", gt=0.0, doc="first-order lag, speeding up")
    motor_time_constant_down_s: float = spec(unit="s", gt=0.0, doc="first-order lag, slowing down")
    inertia_products_kgm2: tuple[float, float, float] = spec(
        (0.0, 0.0, 0.0), unit="kg m^2", doc="Ixy, Ixz, Iyz (products of inertia)"
    )
    min_rotor_speed_rad_s: float = spec(0.0, unit="rad/s", ge=0.0, doc="speed at controls = 0 while armed")
    linear_drag_n_per_m_s: float = spec(0.0, unit="N/(m/s)", ge=0.0, doc="isotropic drag on air-relative velocity")

    def __post_init__(self) -> None:
        if len(self.rotors) < 3:
            raise ConfigError(f"rotors: a multirotor needs at least 3 rotors, got {len(self.rotors)}")
        if len(self.rotors) > 16:
            raise ConfigError(f"rotors: HIL_ACTUATOR_CONTROLS carries 16 controls, got {len(self.rotors)}")
        if any(i <= 0.0 for i in self.inertia_kgm2):
            raise ConfigError(f"inertia_kgm2: principal moments must be > 0, got {self.inertia_kgm2}")
        if np.any(np.linalg.eigvalsh(self.inertia_matrix) <= 0.0):
            raise ConfigError("inertia_products_kgm2: the inertia matrix is not positive definite")
        ixx, iyy, izz = self.inertia_kgm2
        if ixx + iyy < izz or iyy + izz < ixx or izz + ixx < iyy:
            raise ConfigError(f"inertia_kgm2: violates the triangle inequality of a rigid body: {self.inertia_kgm2}")
        if self.min_rotor_speed_rad_s >= self.max_rotor_speed_rad_s:
            raise ConfigError("min_rotor_speed_rad_s: must be below max_rotor_speed_rad_s")
        if self.max_thrust_n <= self.mass_kg * GRAVITY_M_S2:
            raise ConfigError(
                f"thrust_coefficient_n_per_rad2_s2: maximum thrust {self.max_thrust_n:.2f} N does not "
                f"exceed the weight {self.mass_kg * GRAVITY_M_S2:.2f} N; the vehicle cannot fly"
            )
        for i, r in enumerate(self.rotors):
            if math.hypot(r.position_frd_m[0], r.position_frd_m[1]) == 0.0:
                raise ConfigError(f"rotors[{i}].position_frd_m: a rotor on the centre of mass gives no moment")

    @property
    def inertia_matrix(self) -> np.ndarray:
        """3x3 inertia tensor about body FRD axes."""
        ixx, iyy, izz = self.inertia_kgm2
        ixy, ixz, iyz = self.inertia_products_kgm2
        return np.array([[ixx, -ixy, -ixz], [-ixy, iyy, -iyz], [-ixz, -iyz, izz]])

    @property
    def max_thrust_n(self) -> float:
        """All rotors at full speed."""
        return len(self.rotors) * self.thrust_coefficient_n_per_rad2_s2 * self.max_rotor_speed_rad_s**2

    @property
    def hover_thrust_fraction(self) -> float:
        """Fraction of max_thrust_n that holds the weight (PX4's MPC_THR_HOVER for this vehicle)."""
        return self.mass_kg * GRAVITY_M_S2 / self.max_thrust_n

    @property
    def hover_control(self) -> float:
        """Rotor-speed fraction that holds the weight with all rotors equal."""
        f_hover = self.mass_kg * GRAVITY_M_S2 / len(self.rotors)
        return math.sqrt(f_hover / self.thrust_coefficient_n_per_rad2_s2) / self.max_rotor_speed_rad_s

    def allocation_matrix(self) -> np.ndarray:
        """4 x n map from rotor thrusts f_i [N] to (total thrust [N], roll, pitch, yaw moment [N m])."""
        ratio = self.torque_coefficient_nm_per_rad2_s2 / self.thrust_coefficient_n_per_rad2_s2
        cols = []
        for r in self.rotors:
            x, y, _ = r.position_frd_m
            cols.append([1.0, -y, x, r.spin_sign * ratio])
        return np.array(cols).T


def shipped_vehicles() -> tuple[str, ...]:
    """Names of the vehicle files that ship with quadsitl (`common/vehicles/*.yaml`)."""
    folder = resources.files("quadsitl.common") / "vehicles"
    return tuple(sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".yaml")))


BUILTIN_VEHICLES = shipped_vehicles()


@dataclass(frozen=True)
class VehicleScale:
    """Factors on a vehicle file's values. As `fc.model`: the fc's model of the vehicle is not the vehicle
    (its mass, inertia and rotor coefficients are off, as a real model's are); as `plant.vehicle_scale`:
    the vehicle flown is not its file (motors slower than the datasheet, say)."""

    mass_scale: float = spec(1.0, gt=0.0, le=10.0, doc="mass")
    inertia_scale: float = spec(1.0, gt=0.0, le=10.0, doc="inertia tensor (principal moments and products)")
    thrust_coefficient_scale: float = spec(1.0, gt=0.0, le=10.0, doc="rotor thrust coefficient k_f")
    torque_coefficient_scale: float = spec(1.0, ge=0.0, le=10.0, doc="rotor reaction torque coefficient k_m")
    motor_time_constant_scale: float = spec(1.0, gt=0.0, le=100.0, doc="motor lag, speeding up and slowing down")

    @property
    def identity(self) -> bool:
        return all(getattr(self, f.name) == 1.0 for f in dataclasses.fields(self))

    def apply(self, v: "Vehicle", where: str) -> "Vehicle":
        """The vehicle with these factors applied; ConfigError naming `where` if the result cannot fly."""
        if self.identity:
            return v
        i = self.inertia_scale
        try:
            return dataclasses.replace(
                v, name=f"{v.name} (scaled by {where})", mass_kg=v.mass_kg * self.mass_scale,
                inertia_kgm2=tuple(x * i for x in v.inertia_kgm2),
                inertia_products_kgm2=tuple(x * i for x in v.inertia_products_kgm2),
                thrust_coefficient_n_per_rad2_s2=v.thrust_coefficient_n_per_rad2_s2 * self.thrust_coefficient_scale,
                torque_coefficient_nm_per_rad2_s2=v.torque_coefficient_nm_per_rad2_s2 * self.torque_coefficient_scale,
                motor_time_constant_up_s=v.motor_time_constant_up_s * self.motor_time_constant_scale,
                motor_time_constant_down_s=v.motor_time_constant_down_s * self.motor_time_constant_scale,
            )
        except ConfigError as exc:
            raise ConfigError(f"{where}: {v.name} scaled so is not a vehicle that flies: {exc}") from None


def load_vehicle(name_or_path: str | Path, key: str = "vehicle") -> Vehicle:
    """Load a shipped vehicle by name or a vehicle YAML file by path.

    `key` is where the name came from (the scenario's `vehicle`, `fc.vehicle`, a command-line flag):
    every refusal starts with it, then names the file and the reason.
    """
    if not isinstance(name_or_path, (str, Path)) or not str(name_or_path):
        raise ConfigError(f"{key}: must be a shipped vehicle name or a vehicle YAML path, got {name_or_path!r}")
    text_name = str(name_or_path)
    if text_name in BUILTIN_VEHICLES:
        source = resources.files("quadsitl.common") / "vehicles" / f"{text_name}.yaml"
        with resources.as_file(source) as p:
            data = _read(p, key)
    else:
        p = Path(name_or_path)
        if not p.is_file():
            raise ConfigError(
                f"{key}: {text_name!r}: no such file and not a shipped vehicle "
                f"(shipped: {', '.join(BUILTIN_VEHICLES)})"
            )
        data = _read(p, key)
    try:
        return build(Vehicle, data)
    except ConfigError as exc:
        raise ConfigError(f"{key}: vehicle {text_name}: {exc}") from None


def _read(path: Path, key: str):
    try:
        return load_yaml(path)
    except ConfigError as exc:  # it names the file
        raise ConfigError(f"{key}: {exc}") from None
