"""The fc's parameters, declared once with type, default, range, unit and meaning (PX4's habit).

Every gain and limit of the controller is a parameter. A scenario sets them under `fc.params`; a
live change goes through `FlightComputer.set_param`, which calls the same `ParameterStore.set`
(refusing non-finite and out-of-range values with the reason) and then pushes the gains into the
controller through `controller_gains()` and runs the gain check again, as start-up does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

from quadsitl.common.config import ConfigError
from quadsitl.fc.controller import ControlGains
from quadsitl.fc.gains import pole_placement

# default sliding-surface poles: s^3 + k3 s^2 + k2 s + k1 with roots -1, -1.5, -2
DEFAULT_POLES = (-1.0, -1.5, -2.0)
_K1, _K2, _K3 = pole_placement(DEFAULT_POLES)
SWITCHING = ("sign", "saturation", "tanh")


@dataclass(frozen=True)
class Param:
    name: str  # <= 16 characters, as MAVLink carries it
    kind: Literal["float", "int"]
    default: float
    lo: float
    hi: float
    unit: str
    doc: str


PARAMS: tuple[Param, ...] = (
    Param("SMC_K1", "float", round(_K1, 6), 0.0, 1000.0, "1/s^3", "sliding surface s = k1 e1 + k2 e2 + k3 e3 + e4"),
    Param("SMC_K2", "float", round(_K2, 6), 0.0, 1000.0, "1/s^2", "sliding surface gain on the velocity error"),
    Param("SMC_K3", "float", round(_K3, 6), 0.0, 1000.0, "1/s", "sliding surface gain on the acceleration error"),
    Param("SMC_RHO", "float", 1.2, 0.0, 100.0, "m/s^4", "switching gain rho (Table I: 1.2); needs rho > L"),
    Param("SMC_SWITCH", "int", 0, 0, 2, "", "switching function: 0 sign (the paper's), 1 saturation, 2 tanh"),
    Param("EST_IMU_RATE", "float", 250.0, 10.0, 8000.0, "Hz", "the IMU rate the estimator's gains and the rate "
          "filter are designed for, read at start (default: the scenario's plant.sensors.imu.rate_hz)"),
    Param("IMU_GYRO_CUTOFF", "float", 0.0, 0.0, 1000.0, "Hz", "low-pass cutoff of the body rates the controller "
          "sees (PX4's; fc/rate_filter.py), read at start; 0: unfiltered"),
    Param("EST_RATE_OBS", "int", 0, 0, 1, "", "the controller's rates from the gyro and the commanded torque "
          "(fc/rate_observer.py) instead of the low-passed gyro; read at start"),
    Param("MPC_USE_HTE", "int", 0, 0, 1, "", "learn the thrust the vehicle makes against the model's in flight "
          "(PX4's hover-thrust estimation, fc/thrust_effectiveness.py); 0: the paper's eq. 17 as it stands"),
    Param("MIX_MODE", "int", 0, 0, 1, "", "mixer saturation: 0 thrust priority (collective kept), "
          "1 PX4's airmode off (collective lowered to keep roll/pitch authority)"),
    Param("SMC_PHI", "float", 0.05, 1e-4, 100.0, "m/s^3", "boundary-layer width phi for saturation and tanh"),
    Param("ALT_KP", "float", 4.0, 0.0, 100.0, "1/s^2", "altitude PD: k_Pz (eq. 18)"),
    Param("ALT_KD", "float", 4.0, 0.0, 100.0, "1/s", "altitude PD: k_Dz (eq. 18)"),
    Param("YAW_KP", "float", 16.0, 0.0, 400.0, "1/s^2", "yaw PD: a_psi2 (eq. 20)"),
    Param("YAW_KD", "float", 8.0, 0.0, 100.0, "1/s", "yaw PD: a_psi1 (eq. 20)"),
    Param("TILT_MAX", "float", round(math.pi / 6, 6), 0.05, 1.2, "rad", "tilt limit (the paper's |phi|, |theta| < pi/6)"),
    Param("ANG_ACC_MAX", "float", 30.0, 0.5, 500.0, "rad/s^2", "limit on commanded Euler-angle acceleration"),
    Param("ALT_ACC_MIN", "float", -5.0, -9.0, 0.0, "m/s^2", "lowest commanded vertical acceleration c1"),
    Param("ALT_ACC_MAX", "float", 8.0, 0.0, 30.0, "m/s^2", "highest commanded vertical acceleration c1"),
    Param("LOOP_RATE", "int", 250, 50, 1000, "Hz", "fixed control-loop rate"),
    Param("EST_SOURCE", "int", 0, 0, 1, "", "state the controller uses: 0 estimator, 1 ground truth (HIL_STATE_QUATERNION; rates still from the gyro)"),
    Param("EST_ATT_GAIN", "float", 0.05, 0.0, 1.0, "", "pose attitude correction per sample"),
    Param("EST_GPS_P_NOISE", "float", 0.01, 0.01, 10.0, "m", "GPS position noise the estimator assumes at least (a fix's own eph when larger; PX4's EKF2_GPS_P_NOISE)"),
    Param("EST_GPS_V_NOISE", "float", 0.1, 0.01, 5.0, "m/s", "GPS velocity noise the estimator assumes (PX4's EKF2_GPS_V_NOISE)"),
    Param("SENS_EN_GPSSIM", "int", 0, 0, 2, "", "GPS simulated from the plant's ground truth: 0 never, 1 always (the plant's own ignored), 2 when the plant sends none (fc/simsensors.py)"),
    Param("SENS_EN_BAROSIM", "int", 0, 0, 2, "", "barometer simulated from ground truth: 0 never, 1 always, 2 when the plant sends none"),
    Param("SENS_EN_MAGSIM", "int", 0, 0, 2, "", "magnetometer simulated from ground truth: 0 never, 1 always, 2 when the plant sends none"),
    Param("EST_MAG_DECL", "float", 2.71, -180.0, 180.0, "deg", "magnetic declination (PX4 SITL home: 2.71)"),
    # PX4's names for what ground stations read and set (fc/commander.py gives each its effect)
    Param("MIS_TAKEOFF_ALT", "float", 2.5, 0.5, 100.0, "m", "take-off altitude above home (NAV_TAKEOFF without one)"),
    Param("MPC_XY_VEL_MAX", "float", 5.0, 0.5, 20.0, "m/s", "horizontal speed limit of shaped moves"),
    Param("MPC_Z_VEL_MAX_UP", "float", 3.0, 0.5, 8.0, "m/s", "climb-rate limit of shaped moves"),
    Param("MPC_Z_VEL_MAX_DN", "float", 1.5, 0.5, 4.0, "m/s", "descent-rate limit of shaped moves"),
    Param("MPC_ACC_HOR", "float", 3.0, 0.1, 10.0, "m/s^2", "horizontal acceleration limit of shaped moves (fc/moves.py)"),
    Param("MPC_ACC_UP_MAX", "float", 4.0, 0.5, 10.0, "m/s^2", "upward acceleration limit of shaped moves"),
    Param("MPC_ACC_DOWN_MAX", "float", 3.0, 0.5, 10.0, "m/s^2", "downward acceleration limit of shaped moves"),
    Param("MPC_JERK_AUTO", "float", 4.0, 0.5, 80.0, "m/s^3", "jerk limit of the moves the fc makes itself (take-off, land, goto, mission, return)"),
    Param("MPC_JERK_MAX", "float", 8.0, 0.5, 80.0, "m/s^3", "jerk limit of offboard velocity changes and position steps"),
    Param("MPC_LAND_SPEED", "float", 0.7, 0.2, 3.0, "m/s", "descent speed of a landing"),
    Param("NAV_ACC_RAD", "float", 2.0, 0.05, 200.0, "m", "waypoint acceptance radius"),
    Param("RTL_RETURN_ALT", "float", 60.0, 0.0, 500.0, "m", "return climbs to at least this height above home"),
    Param("RTL_TYPE", "int", 0, 0, 1, "", "return to: 0 the nearest of home and the rally points, 1 home"),
    Param("GF_ACTION", "int", 2, 0, 5, "", "geofence breach: 0 none, 1 warning, 2 Hold, 3 Return, 4 terminate, 5 Land"),
    Param("GF_MAX_HOR_DIST", "float", 0.0, 0.0, 10000.0, "m", "geofence: farthest from home (0: off)"),
    Param("GF_MAX_VER_DIST", "float", 0.0, 0.0, 1000.0, "m", "geofence: highest above home (0: off)"),
    Param("COM_DISARM_LAND", "float", 2.0, 0.0, 20.0, "s", "disarm this long after landing (0: at once)"),
    Param("COM_DISARM_PRFLT", "float", 10.0, 0.0, 60.0, "s", "disarm when armed on the ground this long without taking off (0: never)"),
    Param("MPC_THR_HOVER", "float", 0.5, 0.1, 0.8, "", "hover thrust, a fraction of the rotors' maximum: set from the fc's vehicle model at start (what SET_ATTITUDE_TARGET's thrust needs to hold height; informational)"),
    Param("OFFB_ATT_KP", "float", 36.0, 0.0, 1000.0, "1/s^2", "offboard attitude (SET_ATTITUDE_TARGET): angle error -> angular acceleration"),
    Param("OFFB_ATT_KD", "float", 12.0, 0.0, 200.0, "1/s", "offboard attitude and rates: rate error -> angular acceleration"),
    Param("COM_OF_LOSS_T", "float", 1.0, 0.0, 60.0, "s", "offboard setpoints older than this: offboard lost"),
    Param("COM_OBL_RC_ACT", "int", 0, 0, 5, "", "offboard loss: 0 Position, 1 Altitude, 2 Manual (all hold here), 3 Return, 4 Land, 5 Hold"),
    Param("COM_DL_LOSS_T", "float", 10.0, 5.0, 300.0, "s", "no ground-station heartbeat this long: data link lost"),
    Param("NAV_DLL_ACT", "int", 0, 0, 3, "", "data-link loss while flying: 0 nothing, 1 Hold, 2 Return, 3 Land"),
    Param("COM_POS_FS_DELAY", "float", 1.0, 1.0, 100.0, "s", "position (or altitude) estimate invalid this long in the air: Land (or Descend)"),
    Param("SYS_FAILURE_EN", "int", 0, 0, 1, "", "MAV_CMD_INJECT_FAILURE: 0 refused, 1 forwarded to the simulator"),
    # the simulated battery (fc/battery.py): PX4's names where PX4 has one
    Param("BAT1_CAPACITY", "float", 5000.0, 100.0, 100000.0, "mAh", "battery capacity"),
    Param("BAT1_N_CELLS", "int", 4, 1, 14, "", "cells in series"),
    Param("BAT1_V_CHARGED", "float", 4.05, 3.0, 5.0, "V", "cell voltage when full"),
    Param("BAT1_V_EMPTY", "float", 3.6, 2.5, 4.0, "V", "cell voltage when empty"),
    Param("BAT1_R_INTERNAL", "float", 0.01, 0.0, 1.0, "Ohm", "pack internal resistance (voltage sag under load)"),
    Param("BAT_LOW_THR", "float", 0.15, 0.12, 0.5, "", "remaining charge at which the battery is low (warning)"),
    Param("BAT_CRIT_THR", "float", 0.07, 0.05, 0.5, "", "remaining charge at which it is critical (COM_LOW_BAT_ACT)"),
    Param("BAT_EMERGEN_THR", "float", 0.05, 0.03, 0.5, "", "remaining charge at which it is an emergency (land)"),
    Param("COM_LOW_BAT_ACT", "int", 0, 0, 3, "", "battery failsafe: 0 warning, 2 Land at critical, 3 Return at critical and Land at emergency"),
    Param("BAT_SIM_EFF", "float", 0.75, 0.1, 1.0, "", "motor and ESC efficiency (electric power = shaft power / this)"),
    Param("BAT_SIM_IDLE_W", "float", 5.0, 0.0, 500.0, "W", "power drawn by the electronics"),
    Param("SIM_BAT_DRAIN", "float", 0.0, 0.0, 86400.0, "s", "0: drain by the rotors' power; > 0: the full capacity in this many armed seconds (PX4's simulator)"),
    Param("SIM_BAT_MIN_PCT", "float", 50.0, 0.0, 100.0, "%", "SIM_BAT_DRAIN stops at this charge (PX4's simulator)"),
    # (after the fc's own, so their PARAM_VALUE indices stay where they were)
    # fc.controller: px4-pid (fc/controllers/px4_pid.py): PX4's names and defaults
    Param("MPC_XY_P", "float", 0.95, 0.0, 2.0, "1/s", "px4-pid: horizontal position error -> velocity"),
    Param("MPC_Z_P", "float", 1.0, 0.1, 1.5, "1/s", "px4-pid: vertical position error -> velocity"),
    Param("MPC_XY_VEL_P_ACC", "float", 1.8, 1.2, 5.0, "1/s", "px4-pid: horizontal velocity error -> acceleration"),
    Param("MPC_XY_VEL_I_ACC", "float", 0.4, 0.0, 60.0, "1/s^2", "px4-pid: horizontal velocity integral gain"),
    Param("MPC_XY_VEL_D_ACC", "float", 0.2, 0.1, 2.0, "", "px4-pid: horizontal velocity derivative gain"),
    Param("MPC_Z_VEL_P_ACC", "float", 4.0, 2.0, 15.0, "1/s", "px4-pid: vertical velocity error -> acceleration"),
    Param("MPC_Z_VEL_I_ACC", "float", 2.0, 0.2, 3.0, "1/s^2", "px4-pid: vertical velocity integral gain"),
    Param("MPC_Z_VEL_D_ACC", "float", 0.0, 0.0, 2.0, "", "px4-pid: vertical velocity derivative gain"),
    Param("MPC_VELD_LP", "float", 5.0, 0.0, 10.0, "Hz", "px4-pid: low-pass of the velocity derivative (D term)"),
    Param("MPC_TILTMAX_AIR", "float", 45.0, 20.0, 89.0, "deg", "px4-pid: tilt limit"),
    Param("MPC_THR_MIN", "float", 0.12, 0.05, 0.5, "", "px4-pid: lowest collective, a fraction of the rotors' maximum"),
    Param("MPC_THR_MAX", "float", 1.0, 0.0, 1.0, "", "px4-pid: highest collective, a fraction of the rotors' maximum"),
    Param("MPC_THR_XY_MARG", "float", 0.3, 0.0, 0.5, "", "px4-pid: horizontal thrust kept when the vertical saturates"),
    Param("MC_ROLL_P", "float", 6.5, 0.0, 12.0, "1/s", "px4-pid: roll angle error -> roll rate"),
    Param("MC_PITCH_P", "float", 6.5, 0.0, 12.0, "1/s", "px4-pid: pitch angle error -> pitch rate"),
    Param("MC_YAW_P", "float", 2.8, 0.0, 5.0, "1/s", "px4-pid: yaw angle error -> yaw rate"),
    Param("MC_YAW_WEIGHT", "float", 0.4, 0.0, 1.0, "", "px4-pid: yaw's weight in the attitude error (tilt first)"),
    Param("MC_ROLLRATE_P", "float", 0.15, 0.01, 0.5, "", "px4-pid: roll rate P (normalized torque per rad/s)"),
    Param("MC_ROLLRATE_I", "float", 0.2, 0.0, 10.0, "", "px4-pid: roll rate I"),
    Param("MC_ROLLRATE_D", "float", 0.003, 0.0, 0.01, "", "px4-pid: roll rate D"),
    Param("MC_ROLLRATE_FF", "float", 0.0, 0.0, 1.0, "", "px4-pid: roll rate feed-forward"),
    Param("MC_ROLLRATE_K", "float", 1.0, 0.01, 5.0, "", "px4-pid: roll rate controller gain (scales P, I, D)"),
    Param("MC_PITCHRATE_P", "float", 0.15, 0.01, 0.6, "", "px4-pid: pitch rate P"),
    Param("MC_PITCHRATE_I", "float", 0.2, 0.0, 10.0, "", "px4-pid: pitch rate I"),
    Param("MC_PITCHRATE_D", "float", 0.003, 0.0, 0.01, "", "px4-pid: pitch rate D"),
    Param("MC_PITCHRATE_FF", "float", 0.0, 0.0, 1.0, "", "px4-pid: pitch rate feed-forward"),
    Param("MC_PITCHRATE_K", "float", 1.0, 0.01, 5.0, "", "px4-pid: pitch rate controller gain"),
    Param("MC_YAWRATE_P", "float", 0.2, 0.0, 0.6, "", "px4-pid: yaw rate P"),
    Param("MC_YAWRATE_I", "float", 0.1, 0.0, 10.0, "", "px4-pid: yaw rate I"),
    Param("MC_YAWRATE_D", "float", 0.0, 0.0, 0.01, "", "px4-pid: yaw rate D"),
    Param("MC_YAWRATE_FF", "float", 0.0, 0.0, 1.0, "", "px4-pid: yaw rate feed-forward"),
    Param("MC_YAWRATE_K", "float", 1.0, 0.01, 5.0, "", "px4-pid: yaw rate controller gain"),
    Param("MC_RR_INT_LIM", "float", 0.3, 0.0, 1.0, "", "px4-pid: roll rate integral limit"),
    Param("MC_PR_INT_LIM", "float", 0.3, 0.0, 1.0, "", "px4-pid: pitch rate integral limit"),
    Param("MC_YR_INT_LIM", "float", 0.3, 0.0, 1.0, "", "px4-pid: yaw rate integral limit"),
    Param("MC_ROLLRATE_MAX", "float", 220.0, 0.0, 1800.0, "deg/s", "px4-pid: roll rate limit"),
    Param("MC_PITCHRATE_MAX", "float", 220.0, 0.0, 1800.0, "deg/s", "px4-pid: pitch rate limit"),
    Param("MC_YAWRATE_MAX", "float", 200.0, 0.0, 1800.0, "deg/s", "px4-pid: yaw rate limit"),
    Param("IMU_DGYRO_CUTOFF", "float", 20.0, 0.0, 1000.0, "Hz", "px4-pid: 2-pole low-pass of the rates' derivative (D term); 0: none"),
    # fc.controller: se3 (fc/controllers/se3.py): RotorPy's SE3Control defaults, per unit mass and inertia
    Param("SE3_KX_XY", "float", 6.5, 0.0, 500.0, "1/s^2", "se3: horizontal position gain kx"),
    Param("SE3_KX_Z", "float", 15.0, 0.0, 500.0, "1/s^2", "se3: vertical position gain kx"),
    Param("SE3_KV_XY", "float", 4.0, 0.0, 100.0, "1/s", "se3: horizontal velocity gain kv"),
    Param("SE3_KV_Z", "float", 9.0, 0.0, 100.0, "1/s", "se3: vertical velocity gain kv"),
    Param("SE3_KR", "float", 544.0, 0.0, 10000.0, "1/s^2", "se3: attitude gain kR"),
    Param("SE3_KW", "float", 46.64, 0.0, 1000.0, "1/s", "se3: body-rate gain kW"),
    Param("SE3_TILT_MAX", "float", 45.0, 5.0, 89.0, "deg", "se3: tilt limit (not Lee's or RotorPy's: an autopilot needs one)"),
)
BY_NAME = {p.name: p for p in PARAMS}


class ParameterStore:
    """Current parameter values; changes are checked against the declared schema."""

    def __init__(self, overrides: dict[str, Any] | None = None, where: str = "fc.params",
                 extra: tuple[Param, ...] = ()) -> None:
        """`extra`: a user controller's own parameters (its class's PARAMS), after the fc's."""
        self.schema: tuple[Param, ...] = PARAMS + tuple(extra)
        self.by_name: dict[str, Param] = dict(BY_NAME)
        for p in extra:
            if p.name in self.by_name:
                raise ConfigError(f"fc.controller: parameter {p.name} is the fc's own already")
            if len(p.name) > 16:
                raise ConfigError(f"fc.controller: parameter {p.name}: longer than MAVLink's 16 characters")
            self.by_name[p.name] = p
        self.values: dict[str, float] = {p.name: p.default for p in self.schema}
        for name, value in (overrides or {}).items():
            try:
                self.set(name, value)
            except ConfigError as exc:
                raise ConfigError(f"{where}.{exc}") from None

    def set(self, name: str, value: Any) -> float:
        """Set one parameter, or raise ConfigError naming it and the reason."""
        p = self.by_name.get(name)
        if p is None:
            raise ConfigError(f"{name}: unknown parameter")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{name}: must be a number, got {value!r}")
        v = float(value)
        if not math.isfinite(v):
            raise ConfigError(f"{name}: must be finite, got {value!r}")
        if p.kind == "int":
            if v != int(v):
                raise ConfigError(f"{name}: must be an integer, got {value!r}")
            v = float(int(v))
        if not p.lo <= v <= p.hi:
            raise ConfigError(f"{name}: {v:g} is outside [{p.lo:g}, {p.hi:g}] {p.unit}".rstrip())
        self.values[name] = v
        return v

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def index(self, name: str) -> int:
        """The parameter's index in PARAM_VALUE's numbering."""
        return self.schema.index(self.by_name[name])

    def controller_gains(self) -> ControlGains:
        v = self.values
        return ControlGains(
            k1=v["SMC_K1"], k2=v["SMC_K2"], k3=v["SMC_K3"], rho=v["SMC_RHO"],
            switching=SWITCHING[int(v["SMC_SWITCH"])], boundary=v["SMC_PHI"],
            alt_kp=v["ALT_KP"], alt_kd=v["ALT_KD"], yaw_kp=v["YAW_KP"], yaw_kd=v["YAW_KD"],
            tilt_max_rad=v["TILT_MAX"], max_angular_accel=v["ANG_ACC_MAX"],
            c1_min=v["ALT_ACC_MIN"], c1_max=v["ALT_ACC_MAX"],
        )
