"""One fc tick without I/O: estimator -> flight logic -> controller -> mixer.

`FlightComputer` takes typed sensor readings as they arrive and, once per control tick, `step(t_us)`
returns the rotor controls and the internals to log. `health` (fc/health.py) watches the readings on
their way into the estimator; each tick its report goes to the commander (sensor failsafes) and out
with the tick (SYS_STATUS bits, which position telemetry is fresh). The loop that calls it (lockstep or
realtime, fc/server.py with fc/scheduler.py) owns time; this class only receives it.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import NamedTuple

from quadsitl.common.config import ConfigError, build, spec
from quadsitl.common.geodesy import Home, Origin
from quadsitl.common.rotation import euler_from_quat
from quadsitl.fc.controller import AttitudeGains, ControlOutput, PaperController
from quadsitl.fc.controllers import controller_class, make_controller
from quadsitl.fc.controllers.interface import ControllerModel, FlatReference, GainVerdict, finite, read_command
from quadsitl.fc.estimator import Estimate, Estimator, EstimatorConfig
from quadsitl.fc.battery import Battery
from quadsitl.fc.commander import LANDED_IN_AIR, LANDED_ON_GROUND, Commander
from quadsitl.fc.flight import PHASES, FlightConfig, Setpoint
from quadsitl.fc.gains import GainCheck
from quadsitl.fc.health import Health, HealthReport
from quadsitl.fc.mixer import Mixer
from quadsitl.fc.rate_observer import RateObserver
from quadsitl.fc.thrust_effectiveness import ThrustEffectiveness
from quadsitl.fc.params import ParameterStore
from quadsitl.fc.simsensors import SimulatedSensorsConfig
from quadsitl.fc.smc import SmcOutput
from quadsitl.common.vehicle import GRAVITY_M_S2, Vehicle, VehicleScale, load_vehicle

_new = tuple.__new__  # _new(T, (...)): NamedTuple T without its Python-level __new__ (every field given, defaults too)

log = logging.getLogger("quadsitl.fc")
NAN_SMC = SmcOutput(math.nan, math.nan, math.nan)  # the internals of a controller that has no sliding surface
NAN4 = (math.nan,) * 4
_isfinite = math.isfinite
FALLBACK_AFTER_FAULTS = 12  # a position controller failing this many ticks in a row (48 ms at 250 Hz): smc flies

INTERNAL_FIELDS = (
    "phase", "traj_t",
    "ref_n", "ref_e", "ref_d", "ref_vn", "ref_ve", "ref_vd", "ref_an", "ref_ae", "ref_ad",
    "est_n", "est_e", "est_d", "est_vn", "est_ve", "est_vd",
    "roll", "pitch", "yaw",
    "s_x", "e1_x", "e2_x", "e3_x", "e4_x", "sw_x", "snap_x",
    "s_y", "e1_y", "e2_y", "e3_y", "e4_y", "sw_y", "snap_y",
    "roll_acc_cmd", "pitch_acc_cmd", "yaw_acc_cmd", "c1", "thrust",
    "u0", "u1", "u2", "u3", "tilt_limited",
)


@dataclass(frozen=True)
class FcTimingConfig:
    """Timing faults of the fc's own loop (seeded with the run's seed; off by default)."""

    missed_tick_probability: float = spec(0.0, ge=0.0, le=0.9, doc="a tick is skipped (as an overrun would): the previous controls stand")


@dataclass(frozen=True)
class FcConfig:
    """A scenario's `fc:` section (controller gains and limits live in `params`)."""

    vehicle: str = spec("", doc="the fc's vehicle model (mixer geometry, mass, inertia): a shipped vehicle name or "
                                "a vehicle YAML path; default: the scenario's top-level vehicle (the plant's)")
    params: dict | None = spec(None, doc="parameter overrides, e.g. {SMC_RHO: 0.4}")
    home: Home | None = spec(None, doc="the geodetic origin of the fc's local NED, fixed; default: learnt from the "
                                       "first good fix the plant sends (GPS or HIL_STATE_QUATERNION), as PX4 does")
    timing: FcTimingConfig = spec(default_factory=FcTimingConfig)
    simulated_sensors: SimulatedSensorsConfig = spec(default_factory=SimulatedSensorsConfig)
    model: VehicleScale = spec(default_factory=VehicleScale, doc="the fc's model against its vehicle file: e.g. "
                                                                   "mass_scale 1.2 for a model 20 % heavier than the vehicle")
    controller: str = spec("smc", doc="the position controller: smc (the paper's), px4-pid, se3, or a user's "
                                      "package.module:Class / file.py:Class (fc/controllers/interface.py)")

    def __post_init__(self) -> None:
        if isinstance(self.controller, str):
            object.__setattr__(self, "controller", self.controller.strip())  # " smc" is smc, in logs and metrics too
        if self.model.motor_time_constant_scale != 1.0:
            raise ConfigError("fc.model.motor_time_constant_scale: the fc's model has no motor lag (the paper's motors "
                              "answer at once); make the plant's motors slower with "
                              "plant.vehicle_scale.motor_time_constant_scale")


def build_fc_config(section) -> FcConfig:
    data = dict(section or {})
    params = data.pop("params", None)
    if params is not None and not isinstance(params, dict):
        raise ConfigError("fc.params: must be a mapping of NAME: value")
    cfg = build(FcConfig, data, "fc")
    return dataclasses.replace(cfg, params=params)


class TickResult(NamedTuple):
    controls: list[float]
    armed: bool
    setpoint: Setpoint
    control: ControlOutput | None
    estimate: Estimate
    health: HealthReport | None = None  # what the fc received and what its estimate is worth, this tick

    @property
    def internals(self) -> tuple[float, ...]:
        """The values of INTERNAL_FIELDS (built on demand, off the control path)."""
        return internals_of(self)


class FlightComputer:
    def __init__(self, vehicle: Vehicle, params: ParameterStore, flight: FlightConfig, home: Origin,
                 timing: FcTimingConfig | None = None, simulated_sensors: SimulatedSensorsConfig | None = None,
                 controller: str = "smc", controller_cls: type | None = None) -> None:
        self.vehicle = vehicle
        self.params = params
        self._pv = params.values  # the store's own dict (PARAM_SET changes it in place): read per tick without a call
        self.home = home
        cutoff, imu_hz = params["IMU_GYRO_CUTOFF"], params["EST_IMU_RATE"]
        if cutoff >= 0.5 * imu_hz:  # a digital low-pass cannot cut above half its sample rate
            raise ConfigError(f"fc.params.IMU_GYRO_CUTOFF: {cutoff:g} Hz is not below half the IMU rate "
                              f"(EST_IMU_RATE {imu_hz:g} Hz); 0 turns the filter off")
        self.estimator = Estimator(EstimatorConfig(
            imu_rate_hz=params["EST_IMU_RATE"], att_gain=params["EST_ATT_GAIN"], mag_declination_rad=math.radians(params["EST_MAG_DECL"]),
            gps_pos_noise_m=params["EST_GPS_P_NOISE"], gps_vel_noise_m_s=params["EST_GPS_V_NOISE"],
            gyro_cutoff_hz=params["IMU_GYRO_CUTOFF"],
        ))
        if params["EST_RATE_OBS"]:
            self.estimator.rate_observer = RateObserver(tuple(vehicle.inertia_kgm2), vehicle.motor_time_constant_up_s)
        self.mixer = Mixer(vehicle)
        self.thrust_gain = ThrustEffectiveness()  # MPC_USE_HTE: the vehicle's thrust against the model's
        self._produced_thrust_n: float | None = None  # the model's collective of the last tick's mix
        self._hte_t_us = -1
        inertia = [float(v) for v in vehicle.inertia_matrix.ravel()]
        # offboard attitude and rates (SET_ATTITUDE_TARGET) fly the same PD whatever the position controller
        self.attitude_law = PaperController(vehicle.mass_kg, inertia, params.controller_gains())
        self.controller_name = controller
        log.info("position controller: %s", controller)
        self.controller = make_controller(controller, self.controller_model(), params, controller_cls)
        # the fallback is built now: handing over mid-flight must not be able to fail
        self._fallback = self.controller if controller == "smc" else make_controller("smc", self.controller_model(), params)
        self._controller_faults = 0
        self._faults_in_a_row = 0
        self._last_ctrl_us = -1
        self._nav_with_prearm: tuple | None = None  # (health's report, prearm, that report with it)
        self._last_ctrl: ControlOutput | None = None
        self._drain: tuple[int, list[float], bool] | None = None  # a tick's battery drain left for finish_tick
        self.commander = Commander(flight, params, plan=flight.auto_start)
        self.health = Health(self.estimator, self.commander.events)  # its texts go out with the commander's
        self.truth_msg = None  # the latest HIL_STATE_QUATERNION, for EST_SOURCE = 1
        self.timing = timing or FcTimingConfig()  # faults the server injects into this loop
        self.simulated_sensors = simulated_sensors or SimulatedSensorsConfig()  # models for SENS_EN_*SIM
        self.battery = Battery(params, vehicle)
        self.gain_check: GainCheck = self.apply_params()

    def controller_model(self) -> ControllerModel:
        """The fc's vehicle model as a controller sees it (mass, inertia, thrust and torque ranges)."""
        v = self.vehicle
        return ControllerModel(
            mass_kg=v.mass_kg, inertia_kgm2=tuple(float(x) for x in v.inertia_matrix.ravel()),
            max_thrust_n=v.max_thrust_n, hover_thrust=v.hover_thrust_fraction, rotor_max_thrust_n=self.mixer.f_max,
            allocation=tuple(tuple(float(x) for x in row) for row in v.allocation_matrix()))

    def apply_params(self) -> GainCheck | GainVerdict:
        """Push the parameters into the controllers (start-up and every change) and check the gains."""
        self.attitude_law.set_gains(self.params.controller_gains())
        if hasattr(self.controller, "set_params"):
            self.controller.set_params(self.params)
        if hasattr(self.controller, "gain_check"):
            check = self.controller.gain_check()
        else:
            check = GainVerdict(True, f"{self.controller_name}: no gain check")
        if check.ok:
            log.info("%s", check.describe())
        elif isinstance(check, GainCheck):
            log.warning("%s: motion on s = 0 diverges", check.describe())
        else:
            log.warning("%s", check.describe())
        self.gain_check = check
        return check

    def set_param(self, name: str, value: float) -> GainCheck:
        """Change one parameter live: validated, pushed through the start-up path, gains re-checked.

        Raises ConfigError (naming the parameter and the reason) and keeps the old value if refused.
        """
        old = self.params[name]
        self.params.set(name, value)
        try:
            return self.apply_params()
        except Exception as exc:  # the controller's set_params or gain_check refused it: the old value stands
            self.params.values[name] = old
            try:
                self.apply_params()
            except Exception:  # it refuses the old value too now: say so, keep flying what it has
                log.exception("%s: %s refused the old value %r again", name, self.controller_name, old)
            raise ConfigError(f"{name}: {self.controller_name} refused {value!r}: {type(exc).__name__}: {exc}") from None

    @property
    def use_truth(self) -> bool:
        return self._pv["EST_SOURCE"] == 1

    def state(self) -> Estimate:
        """What the controller uses: the estimate, or ground truth when EST_SOURCE = 1."""
        if self.use_truth:
            from quadsitl.fc.wire import truth_estimate

            if self.truth_msg is None:
                return Estimate(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), False)
            # truth means attitude, position and velocity; rates come from the gyro, as PX4 takes them (a
            # plant may send HIL_STATE_QUATERNION's rates in another frame than its FRD gyro)
            return truth_estimate(self.truth_msg, self.home)._replace(rates_frd=self.estimator.rates)
        return self.estimator.estimate()

    def step(self, t_us: int, drain_later: bool = False) -> TickResult:
        """One control tick at t_us: the setpoint, the controls and what the tick saw.

        `drain_later`: the battery's drain for this tick is left for finish_tick(), which the server calls
        once the controls are sent (nothing this tick returns depends on it: the level it may change acts
        from the next tick on); without it, or if finish_tick() was not called, it runs here."""
        if self._drain is not None:
            self.finish_tick()
        nav = self.health.update(t_us)
        if self.use_truth and self.truth_msg is not None:  # the truth is the estimate: valid while it comes
            nav = nav._replace(attitude_valid=True, altitude_valid=True, position_valid=True,
                               attitude_invalid_since_us=-1, altitude_invalid_since_us=-1, position_invalid_since_us=-1)
        est = self.state()
        t = t_us * 1e-6
        sp = self.commander.update(t, est, nav)
        self.estimator.at_rest = self.commander.landed_state == LANDED_ON_GROUND
        prearm = self.commander.can_arm(t).ok
        if prearm != nav.prearm_ok:  # the same report as last tick (health caches it): the same answer
            said = self._nav_with_prearm
            if said is not None and said[0] is nav and said[1] == prearm:
                nav = said[2]
            else:
                self._nav_with_prearm = (nav, prearm, nav._replace(prearm_ok=prearm))
                nav = self._nav_with_prearm[2]
        if not sp.armed:
            controls = [0.0] * self.mixer.n
            ctrl = None
        else:
            if sp.attitude is not None:  # offboard attitude or rates
                gains = AttitudeGains(self.params["OFFB_ATT_KP"], self.params["OFFB_ATT_KD"])
                ctrl = self.attitude_law.attitude(est, sp.attitude, self.mixer.f_max * self.mixer.n, gains)
                self._last_ctrl_us = -1  # the position controller starts afresh when it takes over again
            else:
                ctrl = self._position_control(est, sp, t_us)
            thrust = ctrl.thrust_n
            if self._pv["MPC_USE_HTE"]:
                self._learn_thrust(t_us)
                thrust /= self.thrust_gain.r  # what the vehicle makes is then what the model meant
            mixed = self.mixer.mix(thrust, ctrl.torque_frd_nm, self._pv["MIX_MODE"])
            if self.estimator.rate_observer is not None:
                self.estimator.rate_observer.torque_cmd = ctrl.torque_frd_nm
            controls = mixed.controls
            self._produced_thrust_n = mixed.thrust_n
        if not sp.armed:
            self._last_ctrl_us = -1  # the next flight starts its controller afresh
            self._produced_thrust_n = None
            if self.estimator.rate_observer is not None:
                self.estimator.rate_observer.torque_cmd = (0.0, 0.0, 0.0)
        self._drain = (t_us, controls, sp.armed)
        if not drain_later:
            self.finish_tick()
        return _new(TickResult, (controls, sp.armed, sp, ctrl, est, nav))

    def finish_tick(self) -> None:
        """The battery's drain at the last tick's controls (see step); its level, if changed, to the commander."""
        if self._drain is None:
            return
        (t_us, controls, armed), self._drain = self._drain, None
        level = self.battery.state.level
        if self.battery.step(t_us, controls, armed).level != level:
            self.commander.battery_level(self.battery.state.level, t_us * 1e-6)

    def _position_control(self, est: Estimate, sp: Setpoint, t_us: int) -> ControlOutput:
        """The chosen controller's tick, as the ControlOutput the fc logs. Its answer is checked first: one that
        raises or is not finite flies the last good command, logged; after FALLBACK_AFTER_FAULTS in a row the
        fc flies the paper's controller instead, says so and lands (a held torque would tip the vehicle)."""
        period = 1.0 / self._pv["LOOP_RATE"]
        if self._last_ctrl_us < 0:  # armed now (or after attitude offboard): integrators from zero
            dt_s = period
            self._last_ctrl = None
            if hasattr(self.controller, "reset"):
                self.controller.reset()
        else:  # a missed tick doubles it; never more than 10 periods (integrators must not leap)
            dt_s = min(max((t_us - self._last_ctrl_us) * 1e-6, 0.0), 10.0 * period)
        self._last_ctrl_us = t_us
        ref = FlatReference.of(sp.ref, sp.yaw_rad, sp.yaw_rate_rad_s)
        try:
            out = self.controller.update(est, ref, dt_s)
            if type(out) is ControlOutput:  # the built-in's answer: only its numbers need checking
                tq = out.torque_frd_nm
                if not (_isfinite(out.thrust_n) and _isfinite(tq[0]) and _isfinite(tq[1]) and _isfinite(tq[2])):
                    raise ValueError(f"non-finite command {out.thrust_n}, {tq}")
            else:
                cmd = read_command(out, type(self.controller).__name__)
                if not finite(cmd):
                    raise ValueError(f"non-finite command {cmd[:2]}")
        except Exception as exc:  # a user's controller must not take the fc down mid-flight
            return self._controller_fault(est, sp, t_us, exc)
        self._faults_in_a_row = 0
        if type(out) is ControlOutput:
            ctrl = out
        else:
            ctrl = ControlOutput(cmd.thrust_n, cmd.torque_frd_nm, math.nan, (math.nan,) * 3, NAN_SMC, NAN_SMC, NAN4,
                                 NAN4, bool(cmd.internals.get("tilt_limited", 0.0)), euler_from_quat(est.quat))
        self._last_ctrl = ctrl
        return ctrl

    def _controller_fault(self, est: Estimate, sp: Setpoint, t_us: int, exc: Exception) -> ControlOutput:
        self._controller_faults += 1
        self._faults_in_a_row += 1
        if self._controller_faults == 1 or self._controller_faults % 250 == 0:
            log.error("%s: tick %d failed (%d so far): %s: %s; the last good command stands", self.controller_name,
                      t_us, self._controller_faults, type(exc).__name__, exc)
        if self._faults_in_a_row >= FALLBACK_AFTER_FAULTS and self.controller is not self._fallback:
            log.error("controller %s failed %d ticks in a row: flying smc, landing", self.controller_name,
                      self._faults_in_a_row)
            self.controller_name = "smc"
            self.controller = self._fallback
            self.apply_params()
            self.commander.controller_failed("Controller failed: flying smc, landing", t_us * 1e-6)  # 50 chars at most
            self._faults_in_a_row = 0
            self._last_ctrl_us = -1
            return self._position_control(est, sp, t_us)
        if self._faults_in_a_row >= FALLBACK_AFTER_FAULTS:  # the fallback itself fails (an estimate gone bad)
            if self._faults_in_a_row == FALLBACK_AFTER_FAULTS:
                self.commander.controller_failed("Controller failed: level, landing", t_us * 1e-6)
            self._last_ctrl = None  # no held torque: level thrust, no torque, until it answers again
        if self._last_ctrl is not None:
            return self._last_ctrl
        level = euler_from_quat(est.quat)
        return ControlOutput(self.vehicle.mass_kg * GRAVITY_M_S2, (0.0, 0.0, 0.0), math.nan, (math.nan,) * 3, NAN_SMC,
                             NAN_SMC, NAN4, NAN4, False, level)

    def _learn_thrust(self, t_us: int) -> None:
        """The accelerometer's specific force against what the last tick's collective should have made
        (fc/thrust_effectiveness.py); airborne only."""
        accel = self.estimator.accel_frd
        last, self._hte_t_us = self._hte_t_us, t_us
        if (accel is None or self._produced_thrust_n is None or last < 0
                or self.commander.landed_state != LANDED_IN_AIR):
            return
        self.thrust_gain.update(-accel[2], self._produced_thrust_n / self.vehicle.mass_kg, (t_us - last) * 1e-6)


_PHASE_INDEX = {name: float(i) for i, name in enumerate(PHASES)}  # the "phase" column: PHASES.index, as a float
_NO_CONTROL = (math.nan,) * 22  # roll .. thrust of a tick with no controller output


def internals_of(tick: TickResult) -> tuple[float, ...]:
    """A tick's internals in the order of INTERNAL_FIELDS (one tuple, built at once: it runs every tick)."""
    sp, est, c, u = tick.setpoint, tick.estimate, tick.control, tick.controls
    r = sp.ref
    tt = sp.trajectory_time_s
    if len(u) != 4:
        u = (list(u) + [0.0] * 4)[:4]
    if c is None:
        return (_PHASE_INDEX[sp.phase], tt if math.isfinite(tt) else -1.0, *r.pos, *r.vel, *r.acc, *est.position_ned,
                *est.velocity_ned, *_NO_CONTROL, *u, 0.0)
    f, q = c.smc_f, c.smc_r
    return (_PHASE_INDEX[sp.phase], tt if math.isfinite(tt) else -1.0, *r.pos, *r.vel, *r.acc, *est.position_ned,
            *est.velocity_ned, *c.euler, f.s, *c.errors_f, f.switching, f.snap_cmd, q.s, *c.errors_r, q.switching,
            q.snap_cmd, *c.euler_accel_cmd, c.c1, c.thrust_n, *u, 1.0 if c.tilt_limited else 0.0)


def fc_vehicle(scenario: dict, vehicle_arg: str | None = None) -> Vehicle:
    """The fc's vehicle model: `--vehicle`, else the scenario's `fc.vehicle`, else its top-level `vehicle`
    (the plant's), else paper-plus; then scaled by `fc.model`. A refusal names the key it came from."""
    fc_cfg = build_fc_config(scenario.get("fc"))
    if vehicle_arg:
        vehicle = load_vehicle(vehicle_arg, "--vehicle")
    elif fc_cfg.vehicle:
        vehicle = load_vehicle(fc_cfg.vehicle, "fc.vehicle")
    else:
        vehicle = load_vehicle(scenario.get("vehicle") or "paper-plus", "vehicle")
    return fc_cfg.model.apply(vehicle, "fc.model")


def make_flight_computer(scenario: dict, vehicle_arg: str | None = None) -> FlightComputer:
    """The FlightComputer a scenario describes (validating its fc and flight sections).

    `vehicle_arg` (`quadsitl fc --vehicle`) overrides the scenario's `fc.vehicle`.
    """
    fc_cfg = build_fc_config(scenario.get("fc"))
    flight = build(FlightConfig, scenario.get("flight") or {}, "flight")
    vehicle = fc_vehicle(scenario, vehicle_arg)
    controller_cls = controller_class(fc_cfg.controller)  # resolved once: its PARAMS and the class flown agree
    params = ParameterStore(fc_cfg.params, extra=getattr(controller_cls, "PARAMS", ()))
    home = Origin(fc_cfg.home, fixed=True) if fc_cfg.home is not None else Origin()
    if "EST_IMU_RATE" not in (fc_cfg.params or {}):  # the scenario's IMU (as the vehicle, the plant's by default)
        imu_hz = (((scenario.get("plant") or {}).get("sensors") or {}).get("imu") or {}).get("rate_hz")
        if imu_hz is not None:
            try:
                params.set("EST_IMU_RATE", imu_hz)
            except ConfigError as exc:
                raise ConfigError(f"plant.sensors.imu.rate_hz, as the fc's EST_IMU_RATE: {exc}") from None
    if "MPC_THR_HOVER" not in (fc_cfg.params or {}):  # the model's hover thrust, unless the scenario says otherwise
        # set before the controllers read their parameters (px4-pid scales its thrust by it)
        params.set("MPC_THR_HOVER", min(max(round(vehicle.hover_thrust_fraction, 4), 0.1), 0.8))
    return FlightComputer(vehicle, params, flight, home, fc_cfg.timing, fc_cfg.simulated_sensors, fc_cfg.controller,
                          controller_cls)
