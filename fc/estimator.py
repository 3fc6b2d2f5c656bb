"""State estimation: attitude, position and velocity from the simulated sensors, pure.

Design (the fc uses this estimate by default; `EST_SOURCE = 1` feeds ground truth instead):

- **Attitude**: a quaternion complementary filter. Gyro rates (less an estimated bias) are
  integrated at each IMU sample. With a pose source (motion capture `ODOMETRY`) the measured
  attitude corrects it: the error between the measured attitude and the *stored* estimate at the
  measurement's own sample time is applied to the current estimate (gain `att_gain` per
  measurement) and, through a smaller gain, to the gyro bias. Without a pose source the gravity
  direction from the accelerometer (only while the specific force is close to g) and the
  magnetometer heading correct it instead (Mahony-style).
- **Position and velocity**: per NED axis a steady-state Kalman filter with state
  (position, velocity, accelerometer bias), propagated at each IMU sample with the accelerometer
  rotated to NED plus gravity. Its gains are the fixed point of the Riccati recursion for each
  measurement kind (computed once at start-up from the configured noise and rates), so an update
  costs a few multiply-adds.
- **Delayed measurements are fused at their own sample time**: the filter keeps its recent states
  and IMU inputs (`HISTORY_S`); a measurement stamped t_m rewinds to the stored state at t_m,
  corrects it, and replays the stored IMU inputs up to the newest sample. A motion-capture sample
  5 ms old costs a replay of one or two IMU steps; a GPS fix 100 ms old, of 25.
- **Innovation gates, EKF2-style**: every fused measurement (pose position, velocity and attitude,
  GPS, baro, mag heading) is compared with the prediction at its sample time first; one outside its
  gate is rejected and counted (`rejected`). A source rejected without a break for its reset time,
  by measurements that agree with each other, resets the state to it (a moved motion-capture origin,
  GPS back after a long outage), as EKF2 resets after persistent rejection; random garbage never
  agrees with itself and so never resets anything. A reading stamped more than `max_lead_s` after
  the newest IMU sample is refused: one future stamp must not make a source look fresh for good.

- **The controller's rates** are the gyro less its bias, raw, low-passed (fc/rate_filter.py,
  IMU_GYRO_CUTOFF) or observed from the gyro and the commanded torque (fc/rate_observer.py,
  EST_RATE_OBS = 1, as the paper scenarios fly); propagation integrates the raw gyro.

Where Case I's error comes from (paper-case1, steady horizontal RMS; `quadsitl fly paper-case1 --set ...`).
The controller on the true state and the true rates flies 0.81 cm at seed 0 (measured with the fc patched
to take the truth's rates; no key offers that). The rates are what cost most: on the raw gyro
(EST_RATE_OBS = 0) 2.31 cm, fed the true state but the gyro's rates (EST_SOURCE = 1, as PX4 takes rates from
the gyro) 2.25 cm: the gyro's noise, through the rates the SMC's jerk error e4 is built from, costs 1.4 cm.
Low-passing them trades that noise for lag: 10 Hz 1.75 cm, 15 Hz 1.56, 20 Hz 1.51, 30 Hz 1.53, 40 Hz (PX4's
default) 1.60, 60 Hz 1.75. The rate observer has no lag and filters the noise through the model: 0.73 cm.

The estimator's own suspects, each switched alone with the observer's rates (seeds 0-4, mean steady RMS;
the baseline is 0.644 cm, per seed 0.726 0.731 0.588 0.600 0.573; `python -m quadsitl.tools.estimator_suspects`
patches the methods named and prints these figures):
- pose latency compensation (`on_pose` fusing at the sample time): fused at arrival instead, 4.57 cm. It
  is what keeps 5-7 ms of motion-capture latency from costing centimetres; kept.
- replay with the stored NED accelerations (`_fuse`) rather than ones recomputed from the attitudes the
  pose correction just rotated: recomputed, 0.647 cm (each correction is EST_ATT_GAIN = 0.05 of a small
  error); kept as is.
- the attitude error against the stored IMU-step attitude up to 4 ms before the pose's sample time:
  interpolated to the sample time, 0.643 cm; kept.
- the accelerometer bias as NED states: held fixed in body axes instead (rotated with the attitude each
  IMU step), 0.645 cm (Case I tilts under 4 degrees and holds its heading); kept.
- tuning: the pose noise the gains assume x0.3 0.715 cm, x3 0.757 cm; EST_ATT_GAIN 0.02 0.641 cm, 0.2
  1.071 cm (0.05 is kept). Fed the true state instead of this estimate (EST_SOURCE = 1): 0.815 cm, so with
  clean rates the estimate costs nothing measurable. (That the true state with the observer's rates flies
  worse than the estimate, at every seed, is not traced: the estimate may agree better with the rates.)

Inputs are typed samples (`ImuReading`, `PoseReading`, ...) that the wire layer makes from MAVLink;
nothing here knows about sockets or clocks.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from quadsitl.common.rotation import (
    euler_from_quat,
    quat_from_euler,
    quat_from_rotation_vector,
    quat_multiply,
    quat_normalize,
    rotate_body_to_ned,
    rotate_ned_to_body,
    wrap_pi,
)
from quadsitl.common.native import optional_extension, wanted
from quadsitl.common.vehicle import GRAVITY_M_S2
from quadsitl.fc.rate_filter import RateFilter

_new = tuple.__new__  # _new(T, (...)): NamedTuple T without its Python-level __new__ (every field given, defaults too)

_estimation = optional_extension("quadsitl.fc._estimation")  # on_imu's arithmetic and the pose fusion's walks in C (fc/_estimation.c)

HISTORY_S = 0.5
GPS_NOISE_GRID_M = (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0)  # the GPS noise levels gains are computed for
BARO_ALIGN_READINGS = 25  # the baro offset is the mean of this many readings (0.5 s at 50 Hz) before it is fused
ALIGN_SAMPLES = 25  # the first levelling averages this many accelerometer samples (0.1 s at 250 Hz)
SOURCES = ("imu", "pose", "gps", "baro", "mag")


class ImuReading(NamedTuple):
    time_us: int
    accel_frd: tuple[float, float, float]
    gyro_frd: tuple[float, float, float]


class PoseReading(NamedTuple):
    """Motion capture: NED position, attitude, body FRD velocity."""

    time_us: int
    position_ned: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    velocity_frd: tuple[float, float, float]


class GpsReading(NamedTuple):
    time_us: int
    position_ned: tuple[float, float, float]
    velocity_ned: tuple[float, float, float]
    eph_m: float = math.nan  # the receiver's horizontal accuracy (NaN: it did not say)


class BaroReading(NamedTuple):
    time_us: int
    altitude_m: float  # AMSL


class MagReading(NamedTuple):
    time_us: int
    field_frd: tuple[float, float, float]


class Gate:
    """Innovation gate with EKF2's recovery: reject outliers; reset after persistent, self-consistent rejection."""

    FUSE, REJECT, RESET = 0, 1, 2

    def __init__(self, limit: float, reset_after_s: float) -> None:
        self.limit = limit
        self.reset_after_us = reset_after_s * 1e6
        self._since_us: int | None = None  # first of the current run of consistent rejections
        self._last: tuple[float, ...] | None = None
        self.rejected = 0
        self.resets = 0

    def inside(self, innovation: float) -> bool:
        """The common case, cheaply: inside the gate (which ends any run of rejections)."""
        if innovation <= self.limit:
            self._since_us = self._last = None
            return True
        return False

    def test(self, innovation: float, t_us: int, measured: tuple[float, ...]) -> int:
        """FUSE when |innovation| is inside the gate, else REJECT, or RESET once the run is long enough."""
        if innovation <= self.limit:  # NaN fails here too, so it is rejected
            self._since_us = self._last = None
            return Gate.FUSE
        self.rejected += 1
        last, self._last = self._last, measured
        if last is None or not math.dist(last, measured) <= self.limit:
            self._since_us = t_us  # disagrees with the previous rejected one: a new run starts
            return Gate.REJECT
        if self._since_us is None:
            self._since_us = t_us
        if t_us - self._since_us >= self.reset_after_us:
            self._since_us = self._last = None
            self.resets += 1
            return Gate.RESET
        return Gate.REJECT


class Estimate(NamedTuple):
    time_us: int
    position_ned: tuple[float, float, float]
    velocity_ned: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    rates_frd: tuple[float, float, float]  # gyro less bias
    valid: bool


@dataclass(frozen=True)
class EstimatorConfig:
    imu_rate_hz: float = 250.0
    gyro_cutoff_hz: float = 0.0  # low-pass on the rates the controller sees (IMU_GYRO_CUTOFF; 0: none)
    accel_noise_m_s2: float = 0.07  # per IMU sample, as the filter assumes it
    accel_bias_walk: float = 0.006  # m/s^2/sqrt(s)
    pose_rate_hz: float = 100.0
    pose_pos_noise_m: float = 0.002
    pose_vel_noise_m_s: float = 0.02
    gps_rate_hz: float = 10.0
    gps_pos_noise_m: float = 0.01  # at least this; the fix's own eph when larger (PX4's EKF2_GPS_P_NOISE rule)
    gps_pos_noise_unknown_m: float = 0.5  # a fix that does not say its accuracy
    gps_vel_noise_m_s: float = 0.1
    baro_rate_hz: float = 50.0
    baro_noise_m: float = 0.1
    att_gain: float = 0.05  # fraction of the pose attitude error removed per pose sample
    att_bias_gain: float = 0.002
    accel_tilt_gain: float = 0.002  # per IMU sample, before any position source (on the ground)
    gps_tilt_gain: float = 0.02  # fraction of the GPS-seen tilt error removed per fix (GPS accelerations are noisy)
    gps_bias_gain: float = 0.002
    gps_bias_tilt_gain: float = 0.1  # fraction of the horizontal accel bias moved into the tilt per fix, airborne
    mag_yaw_gain: float = 0.005
    mag_declination_rad: float = 0.0473  # east of true north (PX4 SITL's home, Zurich: 2.71 deg)
    pose_timeout_s: float = 0.3  # no pose for this long: fall back to GPS, barometer and magnetometer
    # innovation gates (a mocap pose is mm-accurate, GPS 0.5 m; the gates sit far outside the noise so
    # manoeuvres never trip them) and the time of persistent rejection after which a source resets
    pose_pos_gate_m: float = 0.5
    pose_vel_gate_m_s: float = 2.0
    pose_att_gate_rad: float = 0.35
    pose_reset_s: float = 1.0
    gps_pos_gate_m: float = 5.0
    gps_vel_gate_m_s: float = 3.0
    gps_reset_s: float = 5.0
    baro_gate_m: float = 5.0
    baro_reset_s: float = 5.0
    mag_gate_rad: float = 1.0
    mag_reset_s: float = 2.0
    max_lead_s: float = 0.1  # a reading may be stamped at most this far after the newest IMU sample


@functools.lru_cache(maxsize=256)
def steady_state_gain(
    dt: float, steps_between: int, accel_noise: float, bias_walk: float, noises: tuple[float, ...], observe: tuple[int, ...]
) -> tuple[tuple[float, ...], ...]:
    """Kalman gain (3 x m) at the fixed point of predict^steps_between -> update, state (p, v, b).

    `observe` lists the measured state components (0 position, 1 velocity) with their noise std.
    """
    f = np.array([[1.0, dt, -0.5 * dt * dt], [0.0, 1.0, -dt], [0.0, 0.0, 1.0]])
    g = np.array([[0.5 * dt * dt], [dt], [0.0]])
    q = g @ g.T * accel_noise**2 + np.diag([0.0, 0.0, bias_walk**2 * dt])
    h = np.zeros((len(observe), 3))
    for row, col in enumerate(observe):
        h[row, col] = 1.0
    r = np.diag([n * n for n in noises])
    p = np.eye(3)
    k = np.zeros((3, len(observe)))
    f_n = np.linalg.matrix_power(f, steps_between)
    q_n = sum(np.linalg.matrix_power(f, i) @ q @ np.linalg.matrix_power(f, i).T for i in range(steps_between))
    for _ in range(20000):
        p = f_n @ p @ f_n.T + q_n
        k_new = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
        p = (np.eye(3) - k_new @ h) @ p
        if np.max(np.abs(k_new - k)) < 1e-10:
            k = k_new
            break
        k = k_new
    return tuple(tuple(row) for row in k.tolist())  # immutable: the cache hands the same one to every caller


class Estimator:
    """Attitude filter plus three per-axis position/velocity filters with delayed fusion."""

    def __init__(self, cfg: EstimatorConfig) -> None:
        self.cfg = cfg
        self.dt = 1.0 / cfg.imu_rate_hz
        self.rate_filter = RateFilter(cfg.imu_rate_hz, cfg.gyro_cutoff_hz)
        self.rate_observer = None  # fc/rate_observer.py, set by the fc when EST_RATE_OBS = 1
        self.use_c = wanted(_estimation)  # False: on_imu runs its Python reference (the same numbers)
        self.accel_frd: tuple[float, float, float] | None = None
        steps_pose = max(1, int(round(cfg.imu_rate_hz / cfg.pose_rate_hz)))
        steps_gps = max(1, int(round(cfg.imu_rate_hz / cfg.gps_rate_hz)))
        steps_baro = max(1, int(round(cfg.imu_rate_hz / cfg.baro_rate_hz)))
        an, bw = cfg.accel_noise_m_s2, cfg.accel_bias_walk
        self.k_pose = steady_state_gain(self.dt, steps_pose, an, bw, (cfg.pose_pos_noise_m, cfg.pose_vel_noise_m_s), (0, 1))
        self._steps_gps = steps_gps
        self.k_gps_vd = steady_state_gain(self.dt, steps_gps, an, bw, (cfg.gps_vel_noise_m_s,), (1,))
        self.k_baro = steady_state_gain(self.dt, steps_baro, an, bw, (cfg.baro_noise_m,), (0,))
        # health: the sample time of the newest reading fused per source (-1: never), how many were
        # refused (time stamp or gate), how often a gate reset the state; fc/health and SYS_STATUS read them
        self.last_fused_us: dict[str, int] = {k: -1 for k in SOURCES}
        self.rejected: dict[str, int] = {k: 0 for k in SOURCES}
        self.resets: dict[str, int] = {k: 0 for k in SOURCES}
        self.fused: dict[str, int] = {k: 0 for k in SOURCES}  # readings fused, per source
        self.reset()

    def reset(self) -> None:
        """Forget the state (the plant restarted); counters and gains stay."""
        cfg = self.cfg
        self.last_fused_us = {k: -1 for k in SOURCES}
        self.gates = {
            "pose_pos": Gate(cfg.pose_pos_gate_m, cfg.pose_reset_s), "pose_vel": Gate(cfg.pose_vel_gate_m_s, cfg.pose_reset_s),
            "pose_att": Gate(cfg.pose_att_gate_rad, cfg.pose_reset_s),
            "gps_pos": Gate(cfg.gps_pos_gate_m, cfg.gps_reset_s), "gps_vel": Gate(cfg.gps_vel_gate_m_s, cfg.gps_reset_s),
            "baro": Gate(cfg.baro_gate_m, cfg.baro_reset_s), "mag": Gate(cfg.mag_gate_rad, cfg.mag_reset_s),
        }
        self.quat = (1.0, 0.0, 0.0, 0.0)
        self.gyro_bias = [0.0, 0.0, 0.0]
        self.rates = (0.0, 0.0, 0.0)
        # x = [p_n, v_n, b_n, p_e, v_e, b_e, p_d, v_d, b_d]: per axis position, velocity, accel bias
        self.x = [0.0] * 9
        self.time_us = -1
        self.max_history = int(HISTORY_S * cfg.imu_rate_hz) + 2
        # (time_us, quat, x copy, accel_ned, dt, accel_frd); the oldest drops out as a new one comes
        self.history: deque = deque(maxlen=self.max_history)
        self.have_pose = False
        self.have_position = False
        self.have_attitude = False
        self._align = [0.0, 0.0, 0.0, 0]  # accel sum and count for the first levelling
        self.at_rest = False  # set by the fc: on the ground (gravity then shows the tilt)
        self.baro_offset_m: float | None = None
        self._baro_n = 0  # baro readings that went into the offset
        self.pose_count = 0
        self.last_pose_us = -(10**12)
        self._last_fix: GpsReading | None = None

    @property
    def pose_fresh(self) -> bool:
        """A pose source is present and recent (otherwise GPS, barometer and magnetometer are fused)."""
        return self.have_pose and self.time_us - self.last_pose_us <= self.cfg.pose_timeout_s * 1e6

    # ------------------------------------------------------------------ IMU

    @staticmethod
    def _propagate(x: list[float], a_ned: tuple[float, float, float], dt: float) -> None:
        h = 0.5 * dt * dt
        a = a_ned[0] - x[2]
        x[0] += x[1] * dt + h * a
        x[1] += a * dt
        a = a_ned[1] - x[5]
        x[3] += x[4] * dt + h * a
        x[4] += a * dt
        a = a_ned[2] - x[8]
        x[6] += x[7] * dt + h * a
        x[7] += a * dt

    def on_imu(self, r: ImuReading) -> None:
        """Propagate attitude and position with one IMU sample."""
        if self.time_us < 0:
            self.time_us = r.time_us
            dt = 0.0
        else:
            dt = (r.time_us - self.time_us) * 1e-6
            if dt <= 0.0:
                return  # duplicate or out of order: ignore
            dt = min(dt, 0.05)
        gb = self.gyro_bias
        wx, wy, wz = r.gyro_frd[0] - gb[0], r.gyro_frd[1] - gb[1], r.gyro_frd[2] - gb[2]
        if self.rate_observer is not None:  # the controller's rates; propagation uses the raw ones
            self.rates = self.rate_observer.update((wx, wy, wz), dt)
        else:
            self.rates = self.rate_filter.apply((wx, wy, wz))
        self.accel_frd = r.accel_frd  # the latest specific force (fc/thrust_effectiveness.py reads it)
        if dt > 0.0:  # q <- q * exp(w dt / 2)
            stepped = _estimation.quat_step(self.quat, wx, wy, wz, dt) if self.use_c else None
            self.quat = stepped if stepped is not None else self._quat_step_python(wx, wy, wz, dt)
        if not self.have_attitude or (self.at_rest and not self.pose_fresh) or (not self.have_pose and not self.have_position):
            # gravity shows the tilt only at rest: before any position source aids the attitude, and on the
            # ground (the fc says so, `at_rest`: a hovering multirotor's accelerometer reads level whatever
            # its tilt); motion capture's attitude beats it when fresh
            self._tilt_from_accel(r.accel_frd)
        a_ned = _estimation.propagate_ned(self.x, self.quat, r.accel_frd, dt, GRAVITY_M_S2) if self.use_c else None
        if a_ned is None:  # no C, or an input only the Python answers: the reference
            a_ned = self._imu_propagate_python(r.accel_frd, dt)
        self.time_us = r.time_us
        self._took("imu", r.time_us)
        self.history.append((r.time_us, self.quat, tuple(self.x), a_ned, dt, r.accel_frd))

    def _quat_step_python(self, wx: float, wy: float, wz: float, dt: float) -> tuple[float, float, float, float]:
        """The attitude one gyro sample on, written out (fc/_estimation.c's quat_step, the same numbers)."""
        qw, qx, qy, qz = self.quat
        angle = math.sqrt(wx * wx + wy * wy + wz * wz) * dt
        if angle > 1e-12:
            c, k = math.cos(0.5 * angle), math.sin(0.5 * angle) / angle * dt
        else:
            c, k = 1.0, 0.5 * dt
        dx, dy, dz = wx * k, wy * k, wz * k
        qw, qx, qy, qz = (qw * c - qx * dx - qy * dy - qz * dz, qw * dx + qx * c + qy * dz - qz * dy,
                          qw * dy - qx * dz + qy * c + qz * dx, qw * dz + qx * dy - qy * dx + qz * c)
        n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        return qw * n, qx * n, qy * n, qz * n

    def _imu_propagate_python(self, accel_frd: tuple[float, float, float], dt: float) -> tuple[float, float, float]:
        """R(q) f + g and the state carried dt ahead (fc/_estimation.c's propagate_ned, the same numbers)."""
        qw, qx, qy, qz = self.quat
        ax, ay, az = accel_frd
        a_ned = (  # R(q) f + g, written out (it runs at the IMU rate; common/rotation.py has it as a call)
            (1 - 2 * (qy * qy + qz * qz)) * ax + 2 * (qx * qy - qw * qz) * ay + 2 * (qx * qz + qw * qy) * az,
            2 * (qx * qy + qw * qz) * ax + (1 - 2 * (qx * qx + qz * qz)) * ay + 2 * (qy * qz - qw * qx) * az,
            2 * (qx * qz - qw * qy) * ax + 2 * (qy * qz + qw * qx) * ay + (1 - 2 * (qx * qx + qy * qy)) * az
            + GRAVITY_M_S2,
        )
        self._propagate(self.x, a_ned, dt)
        return a_ned

    def _tilt_from_accel(self, accel: tuple[float, float, float]) -> None:
        n = math.sqrt(accel[0] ** 2 + accel[1] ** 2 + accel[2] ** 2)
        if abs(n - GRAVITY_M_S2) > 0.5:
            return  # accelerating: the accelerometer does not show gravity's direction
        if not self.have_attitude:  # level from the mean gravity of the first ALIGN_SAMPLES, at once
            a = self._align
            a[0] += accel[0]
            a[1] += accel[1]
            a[2] += accel[2]
            a[3] += 1
            if a[3] < ALIGN_SAMPLES:
                return
            roll = math.atan2(-a[1], -a[2])
            pitch = math.atan2(a[0], math.hypot(a[1], a[2]))
            self.quat = quat_from_euler(roll, pitch, euler_from_quat(self.quat)[2])  # a heading learnt stays
            self.have_attitude = True
            return
        # Mahony: measured gravity direction v (down, in body) against the predicted one R^T e3;
        # rotating by k (v x v_pred) removes the difference
        vx, vy, vz = -accel[0] / n, -accel[1] / n, -accel[2] / n
        px, py, pz = rotate_ned_to_body(self.quat, (0.0, 0.0, 1.0))
        ex, ey, ez = (vy * pz - vz * py, vz * px - vx * pz, vx * py - vy * px)
        k = self.cfg.accel_tilt_gain
        self.quat = quat_normalize(quat_multiply(self.quat, quat_from_rotation_vector(k * ex, k * ey, k * ez)))

    # ------------------------------------------------------------------ delayed fusion

    def _rewind(self, t_us: int) -> int | None:
        """Index of the newest stored IMU step at or before t_us (None if too old or no history)."""
        h = self.history
        if not h or t_us < h[0][0]:
            return None
        for i in range(len(h) - 1, -1, -1):
            if h[i][0] <= t_us:
                return i
        return None

    def _fuse(self, t_us: int, corrections, i: int | None = -1) -> None:
        """Rewind to t_us, apply `corrections(x_at_t)` (in place), replay the IMU steps after it.

        `i`: the caller's `_rewind(t_us)` when it has it (the history has not changed since); -1: find it."""
        if i == -1:
            i = self._rewind(t_us)
        if i is None:
            return
        h = self.history
        t_i, q_i, x_i, a_i, dt_i, f_i = h[i]
        x = list(x_i)
        lead = (t_us - t_i) * 1e-6
        if lead > 0.0:
            self._propagate(x, a_i, lead)
        corrections(x)
        if lead > 0.0:  # back to the stored step's time so the replay grid stays the same
            self._propagate(x, a_i, -lead)
        h[i] = (t_i, q_i, tuple(x), a_i, dt_i, f_i)
        replayed = _estimation.replay(h, i, x) if self.use_c else None
        if replayed is not None:  # the loop below in C (None: an input only the Python answers; nothing changed)
            self.x = replayed
            return
        x0, x1, x2, x3, x4, x5, x6, x7, x8 = x
        for j in range(i + 1, len(h)):  # _propagate written out: the same operations, without a call per step
            tj, qj, _, aj, dt, fj = h[j]
            hh = 0.5 * dt * dt
            a = aj[0] - x2
            x0 += x1 * dt + hh * a
            x1 += a * dt
            a = aj[1] - x5
            x3 += x4 * dt + hh * a
            x4 += a * dt
            a = aj[2] - x8
            x6 += x7 * dt + hh * a
            x7 += a * dt
            h[j] = (tj, qj, (x0, x1, x2, x3, x4, x5, x6, x7, x8), aj, dt, fj)
        self.x = [x0, x1, x2, x3, x4, x5, x6, x7, x8]

    @staticmethod
    def _correct(x: list[float], axis: int, k: list[list[float]], *innovations: float) -> None:
        """x[axis] += K innovations (K is 3 x len(innovations))."""
        o = 3 * axis
        if len(innovations) == 1:
            e = innovations[0]
            x[o] += k[0][0] * e
            x[o + 1] += k[1][0] * e
            x[o + 2] += k[2][0] * e
        else:
            e0, e1 = innovations
            x[o] += k[0][0] * e0 + k[0][1] * e1
            x[o + 1] += k[1][0] * e0 + k[1][1] * e1
            x[o + 2] += k[2][0] * e0 + k[2][1] * e1

    def _took(self, source: str, t_us: int) -> None:
        """A reading of `source` was fused: count it; its sample time is the newest fused unless older."""
        self.fused[source] += 1
        if t_us > self.last_fused_us[source]:
            self.last_fused_us[source] = t_us

    def _too_new(self, t_us: int, source: str) -> bool:
        """A reading stamped after the newest IMU sample by more than max_lead_s: refused and counted."""
        if self.time_us >= 0 and t_us - self.time_us > self.cfg.max_lead_s * 1e6:
            self.rejected[source] += 1
            return True
        return False

    def _predicted(self, t_us: int, i: int | None = -1) -> list[float]:
        """The position/velocity state at t_us, from the stored history (the current state without one);
        `i` as for `_fuse`."""
        if i == -1:
            i = self._rewind(t_us)
        if i is None:
            return self.x
        t_i, _, x_i, a_i, _, _ = self.history[i]
        x = list(x_i)
        lead = (t_us - t_i) * 1e-6
        if lead > 0.0:
            self._propagate(x, a_i, lead)
        return x

    def _reset_position(self, t_us: int, p_ned, v_ned, axes: int = 3) -> None:
        """Position and velocity from a measurement, carried from its sample time to now; biases zeroed."""
        lag = max(0.0, (self.time_us - t_us) * 1e-6)
        for a in range(axes):
            self.x[3 * a: 3 * a + 3] = [p_ned[a] + v_ned[a] * lag, v_ned[a], 0.0]
        self.history.clear()
        self.have_position = True

    def on_pose(self, r: PoseReading) -> None:
        """Fuse a motion-capture pose (position, velocity, attitude) at its own sample time, gated."""
        if self._too_new(r.time_us, "pose"):
            return
        self.pose_count += 1
        # the same in C (None: an input only the Python answers; it reads only)
        seen = _estimation.pose_innovation(self.history, r.time_us, self.quat, self.x, r.quat, r.velocity_frd) \
            if self.use_c and self.have_pose else None
        if seen is not None:
            i, v_ned, ex, ey, ez, att_err, p_then, v_then = seen
        else:
            v_ned = rotate_body_to_ned(r.quat, r.velocity_frd)
            if not self.have_pose:
                self.have_pose = True
                self.have_attitude = True
                self.quat = r.quat
                self._reset_position(r.time_us, r.position_ned, v_ned)
                self.last_pose_us = r.time_us
                self._took("pose", r.time_us)
                return
            # attitude: error against the estimate stored at the sample time
            i = self._rewind(r.time_us)
            q_then = self.history[i][1] if i is not None else self.quat
            w, x, y, z = q_then
            q_err = quat_multiply((w, -x, -y, -z), r.quat)  # q_then^-1 * q_meas
            sgn = 1.0 if q_err[0] >= 0.0 else -1.0
            ex, ey, ez = 2.0 * sgn * q_err[1], 2.0 * sgn * q_err[2], 2.0 * sgn * q_err[3]
            x_then = self._predicted(r.time_us, i)
            att_err = math.sqrt(ex * ex + ey * ey + ez * ez)
            p_then, v_then = (x_then[0], x_then[3], x_then[6]), (x_then[1], x_then[4], x_then[7])
        g = self.gates
        pos_err = math.dist(r.position_ned, p_then)
        vel_err = math.dist(v_ned, v_then)
        if g["pose_att"].inside(att_err) & g["pose_pos"].inside(pos_err) & g["pose_vel"].inside(vel_err):
            att = pos = vel = Gate.FUSE
        else:
            att = g["pose_att"].test(att_err, r.time_us, tuple(r.quat))
            pos = g["pose_pos"].test(pos_err, r.time_us, tuple(r.position_ned))
            vel = g["pose_vel"].test(vel_err, r.time_us, tuple(v_ned))
        if Gate.RESET in (att, pos, vel):
            self.resets["pose"] += 1
            if att == Gate.RESET:
                self.quat = r.quat
            self._reset_position(r.time_us, r.position_ned, v_ned)
            self.last_pose_us = max(self.last_pose_us, r.time_us)
            self._took("pose", r.time_us)
            return
        if Gate.REJECT in (att, pos, vel):
            self.rejected["pose"] += 1  # an outlier: neither attitude nor position learns from it
            return
        self.last_pose_us = max(self.last_pose_us, r.time_us)
        self._took("pose", r.time_us)
        if self.use_c:  # the rest in C at once (None: an input only the Python answers; nothing changed)
            done = _estimation.pose_correct(self.quat, self.history, i, self.gyro_bias, r.time_us, ex, ey, ez,
                                            self.cfg.att_gain, self.cfg.att_bias_gain, self.k_pose, r.position_ned, v_ned)
            if done is not None:
                self.quat, x = done
                if x is not None:
                    self.x = x
                return
        k = self.cfg.att_gain
        self._rotate_attitude(quat_from_rotation_vector(k * ex, k * ey, k * ez), i, body=True)
        kb = self.cfg.att_bias_gain
        self.gyro_bias[0] -= kb * ex
        self.gyro_bias[1] -= kb * ey
        self.gyro_bias[2] -= kb * ez
        k = self.k_pose

        def correct(xs):
            for a in range(3):
                self._correct(xs, a, k, r.position_ned[a] - xs[3 * a], v_ned[a] - xs[3 * a + 1])

        self._fuse(r.time_us, correct, i)

    def _rotate_attitude(self, dq: tuple[float, float, float, float], since: int | None, body: bool) -> None:
        """Apply a correction to the attitude now and to the stored attitudes from index `since` on.

        Later corrections compare against stored attitudes, so those must carry this one too.
        body=True: q <- q * dq (dq in body axes); False: q <- dq * q (dq in NED axes).
        """
        if self.use_c:  # the same in C (None: an input only the Python answers; nothing changed)
            fixed = _estimation.rotate_attitudes(self.quat, self.history, since, dq, body)
            if fixed is not None:
                self.quat = fixed
                return

        def fix(q):
            return quat_normalize(quat_multiply(q, dq) if body else quat_multiply(dq, q))

        self.quat = fix(self.quat)
        if since is not None:
            h = self.history
            for j in range(since, len(h)):  # the entry compared against, and every later one
                t, q, x, a, dt, f = h[j]
                h[j] = (t, fix(q), x, a, dt, f)

    def _tilt_from_gps(self, r: GpsReading) -> None:
        """GPS-aided tilt: compare the specific force with the acceleration GPS saw, then and there.

        A multirotor's accelerometer shows gravity's direction only at rest; in flight it reads
        R^T (a - g). The difference of two fixes gives the mean acceleration a (NED) between them; the
        specific forces measured in that interval, rotated with the attitudes stored for their times
        (which carry every later correction) and averaged, should point along a - g e3. Their cross
        product is the tilt error.
        """
        prev = self._last_fix
        self._last_fix = r
        if prev is None or not 0.0 < (r.time_us - prev.time_us) <= 0.5e6:
            return
        dt = (r.time_us - prev.time_us) * 1e-6
        i0, i1 = self._rewind(prev.time_us), self._rewind(r.time_us)
        if i0 is None or i1 is None or i1 <= i0:
            return
        i = i0 + 1
        pn = pe = pd = 0.0
        h = self.history
        for j in range(i, i1 + 1):
            _, q, _, _, _, f = h[j]
            a = rotate_body_to_ned(q, f)
            pn += a[0]
            pe += a[1]
            pd += a[2]
        an = (r.velocity_ned[0] - prev.velocity_ned[0]) / dt
        ae = (r.velocity_ned[1] - prev.velocity_ned[1]) / dt
        ad = (r.velocity_ned[2] - prev.velocity_ned[2]) / dt - GRAVITY_M_S2
        np_ = math.sqrt(pn * pn + pe * pe + pd * pd)
        na = math.sqrt(an * an + ae * ae + ad * ad)
        if np_ < 1.0 or na < 1.0:
            return
        pn, pe, pd = pn / np_, pe / np_, pd / np_
        an, ae, ad = an / na, ae / na, ad / na
        # rotation taking the predicted direction onto the implied one (NED axes), horizontal part only
        en, ee = pe * ad - pd * ae, pd * an - pn * ad
        k = self.cfg.gps_tilt_gain
        self._rotate_attitude(quat_from_rotation_vector(k * en, k * ee, 0.0), i, body=False)
        # what a gyro bias would have built up, in body axes
        bx, by, _ = rotate_ned_to_body(self.quat, (en, ee, 0.0))
        kb = self.cfg.gps_bias_gain
        self.gyro_bias[0] -= kb * bx
        self.gyro_bias[1] -= kb * by

    def on_gps(self, r: GpsReading) -> None:
        """Fuse a GPS fix (horizontal position and velocity; vertical velocity) at its sample time."""
        if self.pose_fresh or self._too_new(r.time_us, "gps"):
            return  # motion capture is the better source when present
        v = r.velocity_ned
        if not self.have_position:
            self._reset_position(r.time_us, r.position_ned, v, axes=2)
            self.x[7] = v[2]
            self._took("gps", r.time_us)
            return
        x_then = self._predicted(r.time_us)
        g = self.gates
        pos = g["gps_pos"].test(math.hypot(r.position_ned[0] - x_then[0], r.position_ned[1] - x_then[3]), r.time_us,
                                tuple(r.position_ned[:2]))
        vel = g["gps_vel"].test(math.dist(v, (x_then[1], x_then[4], x_then[7])), r.time_us, tuple(v))
        if Gate.RESET in (pos, vel):
            self.resets["gps"] += 1
            self._reset_position(r.time_us, r.position_ned, v, axes=2)
            self.x[7] = v[2]
            self._last_fix = None
            self._took("gps", r.time_us)
            return
        if Gate.REJECT in (pos, vel):
            self.rejected["gps"] += 1
            return
        self._took("gps", r.time_us)
        k, kvd = self.gps_gain(r.eph_m), self.k_gps_vd
        self._tilt_from_gps(r)
        def correct(xs):
            for a in range(2):
                self._correct(xs, a, k, r.position_ned[a] - xs[3 * a], r.velocity_ned[a] - xs[3 * a + 1])
            self._correct(xs, 2, kvd, r.velocity_ned[2] - xs[7])

        self._fuse(r.time_us, correct)
        if not self.at_rest:
            self._bias_to_tilt(self.cfg.gps_bias_tilt_gain)

    def gps_gain(self, eph_m: float) -> tuple[tuple[float, ...], ...]:
        """The GPS fix's Kalman gain for the noise it is worth: its eph, at least gps_pos_noise_m, rounded up
        to GPS_NOISE_GRID_M (so a few gains serve every fix; each is computed once per process)."""
        cfg = self.cfg
        noise = cfg.gps_pos_noise_unknown_m if not math.isfinite(eph_m) or eph_m <= 0.0 else eph_m
        noise = max(noise, cfg.gps_pos_noise_m)
        level = next((g for g in GPS_NOISE_GRID_M if g >= noise - 1e-9), GPS_NOISE_GRID_M[-1])
        return steady_state_gain(self.dt, self._steps_gps, cfg.accel_noise_m_s2, cfg.accel_bias_walk,
                                 (level, cfg.gps_vel_noise_m_s), (0, 1))

    def _bias_to_tilt(self, k: float) -> None:
        """Move a fraction k of the horizontal accel-bias estimate into the attitude, as a tilt.

        Airborne, the accelerometer cannot show tilt (it reads the thrust axis whatever the tilt), so an
        attitude tilted by phi shows up in the position filters as a horizontal NED accel bias b = g (phi_e,
        -phi_n). The controller computes acceleration from the attitude and the thrust, so it needs the tilt
        that explains what GPS sees: each fix rotates the attitude by k b / g and takes k b out of the bias
        states, the stored history included, so the replays of later delayed fixes stay consistent.
        """
        x = self.x
        dbn, dbe = k * x[2], k * x[5]
        if dbn == 0.0 and dbe == 0.0:
            return
        self._rotate_attitude(quat_from_rotation_vector(-dbe / GRAVITY_M_S2, dbn / GRAVITY_M_S2, 0.0),
                              0 if self.history else None, body=False)
        x[2] -= dbn
        x[5] -= dbe
        h = self.history
        for j in range(len(h)):
            tj, qj, xj, aj, dtj, fj = h[j]
            xs = list(xj)
            xs[2] -= dbn
            xs[5] -= dbe
            h[j] = (tj, qj, tuple(xs), (aj[0] - dbn, aj[1] - dbe, aj[2]), dtj, fj)

    def on_baro(self, r: BaroReading) -> None:
        """Fuse barometric altitude (down = offset - altitude) when there is no pose source."""
        if self._too_new(r.time_us, "baro"):
            return
        if self.pose_fresh or self._baro_n < BARO_ALIGN_READINGS:
            # the offset of baro altitude from local down: the mean of the first BARO_ALIGN_READINGS (one
            # reading carries its noise into the height for good), then kept current, smoothed as much, as a
            # fallback while motion capture gives the height
            self._baro_n += 1
            sample = r.altitude_m + self.x[6]
            off = self.baro_offset_m
            self.baro_offset_m = sample if off is None else off + (sample - off) / min(self._baro_n, BARO_ALIGN_READINGS)
            self._took("baro", r.time_us)
            return
        down = self.baro_offset_m - r.altitude_m
        verdict = self.gates["baro"].test(abs(down - self._predicted(r.time_us)[6]), r.time_us, (r.altitude_m,))
        if verdict == Gate.REJECT:
            self.rejected["baro"] += 1
            return
        self._took("baro", r.time_us)
        if verdict == Gate.RESET:  # EKF2's height reset: the barometer is the altitude reference now
            self.resets["baro"] += 1
            self.x[6] = down
            self.history.clear()
            return
        k = self.k_baro
        self._fuse(r.time_us, lambda xs: self._correct(xs, 2, k, down - xs[6]))

    def on_mag(self, r: MagReading) -> None:
        """Correct heading from the magnetometer when there is no pose source."""
        if self.pose_fresh or not self.have_attitude or self._too_new(r.time_us, "mag"):
            return  # (before the levelling the field's horizontal part is not known: wait for it)
        b = rotate_body_to_ned(self.quat, r.field_frd)
        heading_err = math.atan2(b[1], b[0]) - self.cfg.mag_declination_rad  # field points to magnetic north
        heading_err = wrap_pi(heading_err)
        # the gate compares the heading the field implies; a persistent, consistent one resets the yaw
        yaw = euler_from_quat(self.quat)[2] - heading_err
        verdict = self.gates["mag"].test(abs(heading_err), r.time_us, (math.cos(yaw), math.sin(yaw)))
        if self.last_fused_us["mag"] < 0 and verdict == Gate.REJECT:
            verdict = Gate.RESET  # the first heading: align to it at once, as EKF2's yaw alignment does
        if verdict == Gate.REJECT:
            self.rejected["mag"] += 1
            return
        self._took("mag", r.time_us)
        k = 1.0 if verdict == Gate.RESET else self.cfg.mag_yaw_gain
        self.resets["mag"] += verdict == Gate.RESET
        # a rotation about NED down expressed in body: R^T (0, 0, -k err)
        bx, by, bz = rotate_ned_to_body(self.quat, (0.0, 0.0, -k * heading_err))
        self.quat = quat_normalize(quat_multiply(self.quat, quat_from_rotation_vector(bx, by, bz)))

    def estimate(self) -> Estimate:
        x = self.x
        return _new(Estimate, (self.time_us, (x[0], x[3], x[6]), (x[1], x[4], x[7]), self.quat, self.rates,
                               self.have_position and self.have_attitude))
