"""The plant simulation without I/O: physics, motors, disturbances and sensors, frame by frame.

`Simulator` owns simulation time as an integer physics-step count. A frame is `steps_per_frame`
physics steps; the server exchanges one sensor frame and one set of controls per frame. Sensors are
sampled at physics-step boundaries, so a sample taken inside a frame carries its exact time.
"""

from __future__ import annotations

import math
from operator import attrgetter

import numpy as np

from quadsitl.plant.config import PlantConfig
from quadsitl.plant.disturbance import DisturbanceSample, Disturbances
from quadsitl.common.vehicle import GRAVITY_M_S2
from quadsitl.plant.dynamics import BodyInputs, RigidBody, RotorSet, _rk4, initial_state
from quadsitl.plant.failures import Failures
from quadsitl.plant.sensors import Truth, build_sensors
from quadsitl.common.vehicle import Vehicle


def clamp_controls(raw: list[float], n: int) -> tuple[list[float], int]:
    """PX4 rotor controls clamped to [0, 1] (NaN -> 0); returns them and how many were out of range."""
    if len(raw) >= n:  # the usual answer: all in range (NaN fails the test), taken as they are
        out = raw[:n]
        for u in out:
            if not 0.0 <= u <= 1.0:
                break
        else:
            return out, 0
    out = []
    bad = 0
    for i in range(n):
        u = raw[i] if i < len(raw) else 0.0
        if u != u:  # NaN
            out.append(0.0)
            bad += 1
        elif u < 0.0:
            out.append(0.0)
            bad += 1
        elif u > 1.0:
            out.append(1.0)
            bad += 1
        else:
            out.append(u)
    return out, bad


_SAMPLE_TIME = attrgetter("time_us")  # (a sort key in C)
NO_SAMPLE_STEPS = 1 << 62  # (steps to the next sample when the plant has no sensor: a run then ends with the frame)


class Simulator:
    """Frame-stepped quadrotor simulation; deterministic for a seed."""

    def __init__(self, vehicle: Vehicle, cfg: PlantConfig, seed: int = 0) -> None:
        self.vehicle = vehicle
        self.cfg = cfg
        self.dt_s = 1.0 / cfg.physics_rate_hz
        self.dt_us = int(round(1e6 / cfg.physics_rate_hz))
        self.steps_per_frame = cfg.steps_per_frame
        root = np.random.SeedSequence(seed)
        dist_seed, sensor_seed, self.link_seed, timing_seed, failure_seed = root.spawn(5)  # (spawn keys: earlier streams unchanged)
        self.timing = cfg.timing
        self._timing_rng = np.random.default_rng(timing_seed)
        self._frames = 0
        self._pending: list[tuple[int, list[float], bool]] = []  # (effect step, controls, armed), by effect step
        self._latency_on = self.timing.latency_s > 0.0 or self.timing.latency_jitter_s > 0.0
        self.body = RigidBody(vehicle)
        self.rotors = RotorSet(vehicle, self.dt_s)
        self.disturbances = Disturbances(cfg.disturbances, self.dt_s, dist_seed)
        self.sensors = build_sensors(cfg.sensors, cfg.physics_rate_hz, sensor_seed, cfg.home)
        self.failures = Failures(cfg.failures, self.rotors.n, failure_seed)
        for s in self.sensors:
            s.failure = self.failures.sensors[s.name]
        # which sensors sample at step k depends on k mod the periods' least common multiple
        cycle = math.lcm(*(s.period_steps for s in self.sensors)) if self.sensors else 1
        self._due_table = [[s for s in self.sensors if k % s.period_steps == 0] for k in range(cycle)]
        self._due_sf = [any(s.needs_specific_force for s in due) for due in self._due_table]  # (per step: an IMU)
        self._cycle = cycle
        # per step of the cycle: how many steps on the next sensor sample is due (at least 1; NO_SAMPLE_STEPS
        # with no sensors): how far one run of steps in C may go before a sample (_advance_frame_c)
        self._to_next_due = [next((r for r in range(1, cycle + 1) if self._due_table[(k + r) % cycle]), NO_SAMPLE_STEPS)
                             for k in range(cycle)]
        self._j = [float(v) for v in vehicle.inertia_matrix.ravel()]
        self.state = initial_state(cfg.initial.position_ned_m, math.radians(cfg.initial.yaw_deg))
        self.step_index = 0
        self.time_us = 0  # step_index * dt_us, kept with it (read many times a frame)
        self.commanded_rad_s = [0.0] * self.rotors.n
        self.controls = [0.0] * self.rotors.n
        self.armed = False
        self.last_disturbance = DisturbanceSample()
        self.max_abs_gamma = 0.0  # the largest |gamma| applied in any physics step so far [m/s^4]
        self.last_inputs = BodyInputs()
        self._dm_for = None
        self._dm = (0.0, 0.0, 0.0)
        self._sf_at = -1
        self._sf = (0.0, 0.0, 0.0)
        # samples taken in this frame that no delivery before the next frame can need (a delay past the frame's
        # end, no specific force): measured by sample_later(), once the frame is sent (plant/server.py)
        self._later: list[tuple] = []
        self._frame_end_us = 0  # (the first frame, at 0, is what the constructor samples now)
        self.defer_samples = True  # False: every sample measured as it is taken (the reference, for tests)
        self._sample_sensors()

    @property
    def time_s(self) -> float:
        return self.step_index * self.dt_s

    def set_controls(self, controls: list[float], armed: bool) -> None:
        """Hold these (clamped) rotor controls until the next call."""
        self.controls = controls
        self.armed = armed
        w = self.rotors.command_speeds(controls, armed)
        off = self.failures.motor_off
        if True in off:
            w = [0.0 if dead else v for v, dead in zip(w, off)]  # a failed motor: no speed, no thrust
        self.commanded_rad_s = w

    def command(self, controls: list[float], armed: bool) -> None:
        """The fc's answer to the frame just sent: applied now, or after the configured latency."""
        if not self._latency_on:
            self.set_controls(controls, armed)
            return
        t = self.timing
        # (t.latency_jitter_s * random(): rng.uniform(0, jitter)'s value, without its cost)
        delay_s = t.latency_s + (t.latency_jitter_s * self._timing_rng.random() if t.latency_jitter_s > 0.0 else 0.0)
        effect = self.step_index + int(round(delay_s / self.dt_s))
        if self._pending:
            effect = max(effect, self._pending[-1][0])  # a later answer never overtakes an earlier one
        if effect <= self.step_index:
            self.set_controls(controls, armed)
        else:
            self._pending.append((effect, controls, armed))

    def _apply_due_controls(self) -> int | None:
        """Apply latency-delayed controls whose step has come; the step the next one is due at."""
        pending = self._pending
        while pending and pending[0][0] <= self.step_index:
            _, controls, armed = pending.pop(0)
            self.set_controls(controls, armed)
        return pending[0][0] if pending else None

    def frame_steps(self) -> int:
        """Physics steps in the next frame: the nominal count, or with the fc's sample time jittered."""
        n = self.steps_per_frame
        self._frames += 1
        j = self.timing.loop_jitter
        if j <= 0.0:
            return n
        if self.timing.loop_jitter_distribution == "uniform":
            frac = (j + j) * self._timing_rng.random() - j  # rng.uniform(-j, j): low + (high - low) * random()
        else:
            frac = min(max(self._timing_rng.normal(0.0, j), -0.49), 0.49)
        end = self._frames * n + int(round(frac * n))  # the frame's sample instant, around its nominal time
        return max(end - self.step_index, 1)

    def _disturbance_moment(self, d: DisturbanceSample) -> tuple[float, float, float]:
        """External torque plus J * (the paper gamma as angular acceleration), cached per sample."""
        if d is self._dm_for:
            return self._dm
        ax, ay, az = d.angular_accel_frd_rad_s2
        j = self._j
        tq = d.torque_frd_nm
        self._dm = (
            tq[0] + j[0] * ax + j[1] * ay + j[2] * az,
            tq[1] + j[3] * ax + j[4] * ay + j[5] * az,
            tq[2] + j[6] * ax + j[7] * ay + j[8] * az,
        )
        self._dm_for = d
        return self._dm

    def _inputs(self, d: DisturbanceSample, wrench: tuple[float, tuple[float, float, float]]) -> BodyInputs:
        thrust, m = wrench
        dm = self._disturbance_moment(d)
        return BodyInputs(thrust, (m[0] + dm[0], m[1] + dm[1], m[2] + dm[2]), d.force_ned_n, d.wind_ned_m_s)

    def _sample_sensors(self) -> None:
        k = self.step_index % self._cycle
        due = self._due_table[k]
        if not due:
            return
        sf = self.specific_force_frd() if self._due_sf[k] else None
        # Truth(state, sf) without its Python-level __new__ (the state list is replaced each step, never changed)
        truth = tuple.__new__(Truth, (self.state, sf))
        t_us = self.time_us
        end = self._frame_end_us
        for s in due:
            if t_us + s.delay_us > end and not s.needs_specific_force and self.defer_samples:
                self._later.append((s, t_us, truth))  # not deliverable in this frame: after it is sent
            else:
                s.sample(t_us, truth)

    def sample_later(self) -> None:
        """Measure the samples _sample_sensors left for after the frame was sent, in the order they were taken
        (each sensor draws from its own random streams, so when they are measured changes no value)."""
        later, self._later = self._later, []
        for s, t_us, truth in later:
            s.sample(t_us, truth)

    def specific_force_frd(self) -> tuple[float, float, float]:
        """What an ideal accelerometer reads now (computed once per step, however often asked)."""
        if self._sf_at != self.step_index:
            self._sf = self.body.specific_force_frd(self.state, self.last_inputs)
            self._sf_at = self.step_index
        return self._sf

    def advance_frame(self) -> None:
        """Integrate one frame of physics steps, sampling sensors at each step boundary.

        Injected failures due by now (scheduled or requested) take effect first.
        """
        if self._later:  # before anything (a failure) can change what those sensors would have read
            self.sample_later()
        if self.failures.pending and self.failures.apply_due(self.time_us):
            self.set_controls(self.controls, self.armed)
        if self.body.use_c and self.rotors.use_c:
            self._advance_frame_c()
            return
        body, rotors, dist = self.body, self.rotors, self.disturbances
        dt = self.dt_s
        steps = self.frame_steps()
        self._frame_end_us = (self.step_index + steps) * self.dt_us
        for _ in range(steps):
            if self._pending:
                self._apply_due_controls()
            cmd = self.commanded_rad_s
            d = dist.at(self.step_index)
            if d is not self.last_disturbance:  # a new value: keep the bound actually applied, per step
                g = max(abs(d.gamma_m_s4[0]), abs(d.gamma_m_s4[1]))
                if g > self.max_abs_gamma:
                    self.max_abs_gamma = g
            u = self._inputs(d, rotors.advance(cmd))
            self.state = body.step(self.state, u, dt)
            self.step_index += 1
            self.time_us = self.step_index * self.dt_us
            self.last_disturbance = d
            self.last_inputs = u
            self._sample_sensors()

    def _advance_frame_c(self) -> None:
        """The same frame through the C build: runs of steps with one disturbance, no sensor sample and no
        delayed controls taking effect in between go to C in one call (plant/_rk4.c `integrate`: rotors, moment
        sum, floor, RK4, and the specific force at the state reached, which the IMU and the ground truth read)."""
        body, rotors, dist = self.body, self.rotors, self.disturbances
        to_next_due, cycle = self._to_next_due, self._cycle
        dt = self.dt_s
        left = self.frame_steps()
        self._frame_end_us = (self.step_index + left) * self.dt_us
        d = dist.at(self.step_index)
        while left:
            next_effect = self._apply_due_controls() if self._pending else None
            cmd = self.commanded_rad_s
            if d is not self.last_disturbance:  # a new value: keep the bound actually applied, per step
                g = max(abs(d.gamma_m_s4[0]), abs(d.gamma_m_s4[1]))
                if g > self.max_abs_gamma:
                    self.max_abs_gamma = g
            # one run: the steps up to the frame's end, the next sensor sample or the next delayed controls,
            # whichever comes first, cut short where the disturbance changes
            si = self.step_index
            end = si + min(left, to_next_due[si % cycle])
            if next_effect is not None and next_effect < end:
                end = next_effect  # (> si: _apply_due_controls applied every effect due by now)
            nxt = None
            same = dist.same_until(si)  # before it, at() is d without being asked (what at() is asked, in order)
            while same < end:
                nxt = dist.at(same)
                if nxt is not d:
                    end = same
                    break
                nxt = None
                same = dist.same_until(same)
            run = end - si
            dm = self._disturbance_moment(d)
            f, w = d.force_ned_n, d.wind_ned_m_s
            self.state, rotors.speed_rad_s, thrust, moment, sf = _rk4.integrate(
                self.state, rotors.speed_rad_s, cmd, run, dt, rotors._decay_up, rotors._decay_down, rotors._kf,
                rotors._arm_x, rotors._arm_y, rotors._arm_z, dm[0], dm[1], dm[2], f[0], f[1], f[2],
                w[0], w[1], w[2], body._drag, body._inv_m, GRAVITY_M_S2, body._j, body._jinv,
            )
            self.step_index += run
            self.time_us = self.step_index * self.dt_us
            left -= run
            self.last_disturbance = d
            self.last_inputs = tuple.__new__(BodyInputs, (thrust, moment, f, w))  # BodyInputs(...), one frame less
            if sf is not None:  # specific_force_frd()'s value, computed in C as it would (None: a NaN, its turn)
                self._sf, self._sf_at = sf, self.step_index
            self._sample_sensors()
            if left:
                d = nxt if nxt is not None else dist.at(self.step_index)

    def deliveries(self) -> list:
        """Sensor samples due for delivery now, in order of sample time."""
        now = self.time_us
        out = []
        for s in self.sensors:
            if s.queue and s.queue[0][0] <= now:
                out.extend(s.due(now))
        if len(out) > 1:
            out.sort(key=_SAMPLE_TIME)
        return out
