"""A stand-in fc that plays PX4's side of the simulator protocol by PX4's rules (a test double).

PX4 itself cannot run here, so this double behaves on the wire as PX4's simulator module
(SimulatorMavlink.cpp in PX4-Autopilot, src/modules/simulation/simulator_mavlink) does, and flies with
our own pure flight-computer library (fc/core.py FlightComputer, fc/estimator.py readings), fed only
from what it decodes here. It never uses fc/wire.py or fc/server.py: the point is that the wire
behaviour is PX4's, not ours.

PX4's rules, as this double follows them:
- Connecting. By default PX4 is the TCP *client* of the simulator (port 4560 + instance; it retries
  until the simulator listens), so our plant is `tcpin:` and this double `connect_tcp()`s to it. On
  connecting PX4 asks for HIL_STATE_QUATERNION every 5 ms (COMMAND_LONG SET_MESSAGE_INTERVAL) and its
  sender sends a HEARTBEAT (system MAV_SYS_ID 1, component MAV_COMP_ID 1, autopilot PX4, base_mode bit
  128 when armed). PX4 sends that heartbeat once; this double repeats it every second of lockstep time.
  UDP (`connect_udp()`) talks to our plant's `udpin:` from an ephemeral port and speaks first. That
  is NOT what PX4's UDP mode does: there PX4 binds the port and waits for the simulator to speak
  first, which our plant (udpin: or udpout:) never does.
- Clock and frame. Every HIL_SENSOR with id 0 sets the lockstep clock to its time_usec (whatever its
  fields_updated bits say); every such HIL_SENSOR is answered with one HIL_ACTUATOR_CONTROLS stamped
  with that same time (PX4 stamps its controls with its clock, which that HIL_SENSOR has just set).
  The 250 Hz control step runs when the clock reaches the next tick; between ticks the held controls
  are sent again. Nothing else moves the clock or gets an answer.
- Controls. controls[0..3] are the motor outputs in [0, 1] (all zero while disarmed); mode is
  MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1) plus MAV_MODE_FLAG_SAFETY_ARMED (128) when armed; flags bit 0
  says lockstep.
- Sensors. HIL_SENSOR parts are used when their fields_updated bits are set (accel 0b111 and gyro
  0b111000 make an IMU reading, mag 0b111000000, baro 0b1101000000000: abs_pressure turned into an ISA
  altitude as PX4 does, pressure_alt is not read); only instance 0 is fused (our estimator has one
  of each). Every reading is stamped with PX4's clock when it is received, not with the message's
  own time_usec; HIL_GPS and ODOMETRY then go back by a configured delay, as EKF2 does with
  EKF2_GPS_DELAY and EKF2_EV_DELAY / EKF2_MOCAP_DELAY (here: the plant's configured delays, as a user
  who tuned those parameters would have). HIL_GPS needs fix_type >= 3. ODOMETRY is used in frame
  LOCAL_NED with velocity in BODY_FRD or LOCAL_NED and an estimator type PX4 accepts; other frames
  and types are counted and dropped.
- Ground truth. HIL_STATE_QUATERNION is never flown on: it is recorded (`truth`), with its local
  position projected about the first one received, as PX4 republishes it as *_groundtruth topics.

Everything here is deterministic for a given message sequence; the wall clock is read only for the
bounded waits (`fly`'s deadlines).
"""

from __future__ import annotations

import math
import select
import socket
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import NamedTuple

from quadsitl.common.geodesy import Home
from quadsitl.common.mav import codec, mavlink
from quadsitl.fc.core import FlightComputer, make_flight_computer
from quadsitl.fc.estimator import BaroReading, GpsReading, ImuReading, MagReading, PoseReading

PX4_SYSTEM, PX4_COMPONENT = 1, 1  # MAV_SYS_ID, MAV_COMP_ID defaults
PX4_SIM_TCP_PORT = 4560  # + instance
MODE_CUSTOM, MODE_ARMED = 1, 128
FLAG_LOCKSTEP = 1
ACCEL_BITS, GYRO_BITS, MAG_BITS = 0b111, 0b111000, 0b111000000
BARO_BITS = 0b1101000000000  # abs_pressure, pressure_alt, temperature
TRUTH_INTERVAL_US = 5000  # what PX4 asks for HIL_STATE_QUATERNION
HEARTBEAT_PERIOD_US = 1_000_000
ODOMETRY_TYPES = frozenset({
    mavlink.MAV_ESTIMATOR_TYPE_UNKNOWN, mavlink.MAV_ESTIMATOR_TYPE_NAIVE, mavlink.MAV_ESTIMATOR_TYPE_VISION,
    mavlink.MAV_ESTIMATOR_TYPE_VIO, mavlink.MAV_ESTIMATOR_TYPE_MOCAP,
})
# ISA with the standard sea-level pressure (PX4's SENS_BARO_QNH default 1013.25 hPa)
QNH_HPA, T0_K, LAPSE_K_M = 1013.25, 288.15, 0.0065
BARO_EXP = 8.31446 * LAPSE_K_M / (9.80665 * 0.0289644)  # R L / (g M)


def pressure_altitude_m(abs_pressure_hpa: float) -> float:
    """ISA altitude (m AMSL) of a static pressure."""
    return T0_K / LAPSE_K_M * (1.0 - (abs_pressure_hpa / QNH_HPA) ** BARO_EXP)


class TruthSample(NamedTuple):
    """One HIL_STATE_QUATERNION: its own time, local NED about the first one, NED velocity, attitude."""

    time_us: int
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]


class Tick(NamedTuple):
    """One control step: the clock, the phase of the plan, the reference and estimated positions, the controls."""

    time_us: int
    phase: str
    ref_ned_m: tuple[float, float, float]
    est_ned_m: tuple[float, float, float]
    armed: bool
    controls: tuple[float, ...]


@dataclass
class Counts:
    hil_sensor: int = 0
    hil_sensor_other_ids: int = 0
    imu: int = 0
    baro: int = 0
    mag: int = 0
    gps: int = 0
    odometry: int = 0
    refused: Counter = field(default_factory=Counter)  # dropped by PX4's rules, by reason
    truth: int = 0
    answers: int = 0
    ticks: int = 0
    skipped_ticks: int = 0
    heartbeats: int = 0
    clock_back: int = 0
    bad_data: int = 0
    ignored: Counter = field(default_factory=Counter)  # message types PX4's simulator module does not handle


def _rotate_ned_to_body(q: tuple[float, float, float, float],
                        v: tuple[float, float, float]) -> tuple[float, float, float]:
    """v (NED) in the body frame of the body-to-NED rotation q (w, x, y, z)."""
    w, x, y, z = q
    r = ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
         (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
         (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))
    return tuple(r[0][i] * v[0] + r[1][i] * v[1] + r[2][i] * v[2] for i in range(3))


class Px4RulesFc:
    """PX4's simulator-link behaviour around a FlightComputer built from a scenario."""

    def __init__(self, scenario: dict, *, gps_delay_s: float | None = None, ev_delay_s: float | None = None,
                 heartbeat_period_us: int = HEARTBEAT_PERIOD_US) -> None:
        self.fc: FlightComputer = make_flight_computer(scenario)
        if self.fc.use_truth:
            raise ValueError("EST_SOURCE = 1 (fly on ground truth): PX4 never flies on HIL_STATE_QUATERNION")
        self.home = self.fc.home  # PX4 takes its origin from the first GPS fix; here the scenario's home
        self.period_us = int(round(1e6 / self.fc.params["LOOP_RATE"]))
        sensors = _plant_sensors(scenario)
        # EKF2_GPS_DELAY / EKF2_EV_DELAY tuned to the plant's sensors, as a PX4 user would set them
        self.gps_delay_us = int(round(1e6 * (sensors.gps.delay_s + sensors.gps.delay_jitter_s / 2)
                                      if gps_delay_s is None else 1e6 * gps_delay_s))
        self.ev_delay_us = int(round(1e6 * (sensors.odometry.delay_s + sensors.odometry.delay_jitter_s / 2)
                                     if ev_delay_s is None else 1e6 * ev_delay_s))
        self.heartbeat_period_us = heartbeat_period_us
        self.tx = codec(PX4_SYSTEM, PX4_COMPONENT)
        self.rx = codec(PX4_SYSTEM, PX4_COMPONENT)
        self.rx.robust_parsing = True
        self.sock: socket.socket | None = None
        self.addr: tuple[str, int] | None = None
        self.stream = False
        self.closed = False  # the simulator closed the TCP connection
        self.clock_us = -1  # PX4's lockstep clock: the last HIL_SENSOR id 0 time_usec
        self._tick0_us: int | None = None
        self.next_tick_us: int | None = None
        self.next_heartbeat_us = 0
        self.controls: tuple[float, ...] = (0.0,) * self.fc.mixer.n
        self.armed = False
        self.counts = Counts()
        self.truth: list[TruthSample] = []
        self.ticks: list[Tick] = []
        self.answered: list[int] = []  # time_usec of every HIL_ACTUATOR_CONTROLS sent
        self._truth_ref: Home | None = None

    # ------------------------------------------------------------------ connecting

    def connect_tcp(self, host: str, port: int = PX4_SIM_TCP_PORT, timeout_s: float = 10.0) -> None:
        """PX4's default: a TCP client of the simulator, retrying until it accepts."""
        deadline = time.monotonic() + timeout_s
        while True:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            try:
                s.connect((host, port))
                break
            except OSError:
                s.close()
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.01)
        s.setblocking(False)
        self.sock, self.stream = s, True
        self._hello()

    def connect_udp(self, host: str, port: int) -> None:
        """UDP to a plant that listens (our `udpin:`); this double speaks first (PX4 would wait)."""
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        self.sock, self.addr, self.stream = s, (host, port), False
        self._hello()

    def _hello(self) -> None:
        self._heartbeat()
        self._send(self.tx.command_long_encode(0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                               mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, TRUTH_INTERVAL_US,
                                               0, 0, 0, 0, 0))

    def _send(self, msg) -> None:
        data = msg.pack(self.tx)
        if self.stream:
            self.sock.setblocking(True)  # a full send buffer waits rather than losing a packet
            try:
                self.sock.sendall(data)
            finally:
                self.sock.setblocking(False)
        else:
            self.sock.sendto(data, self.addr)

    def _heartbeat(self) -> None:
        self.counts.heartbeats += 1
        self._send(self.tx.heartbeat_encode(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_PX4,
                                            MODE_ARMED if self.armed else 0, 0, 0))

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    # ------------------------------------------------------------------ the loop

    def fly(self, *, max_sim_s: float = 120.0, wall_timeout_s: float = 120.0, quiet_s: float = 3.0) -> str:
        """Serve the link until it ends; returns why: 'closed' (TCP closed by the plant), 'quiet' (nothing to
        answer for a second, or quiet_s if shorter, after the plan was done), 'stalled' (nothing to answer for quiet_s before it was
        done: the plant waits for an answer to a frame this fc was never asked), 'max_sim', 'timeout'."""
        deadline = time.monotonic() + wall_timeout_s
        last_answer = time.monotonic()
        answers = self.counts.answers
        while True:
            now = time.monotonic()
            if now > deadline:
                return "timeout"
            if self.clock_us >= max_sim_s * 1e6:
                return "max_sim"
            done = self.fc.commander.done
            if now - last_answer > (min(quiet_s, 1.0) if done else quiet_s):
                return "quiet" if done else "stalled"
            readable, _, _ = select.select([self.sock], [], [], 0.1)
            if readable:
                for data in self._read():
                    self.feed(data)
                if self.closed:
                    return "closed"
            if self.counts.answers != answers:
                answers, last_answer = self.counts.answers, time.monotonic()

    def _read(self) -> list[bytes]:
        out = []
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionResetError:
                data = b""
            if not data:
                if self.stream:
                    self.closed = True
                return out
            out.append(data)

    def feed(self, data: bytes) -> None:
        """Handle the bytes of one datagram or stream chunk, message by message, in order."""
        for m in self.rx.parse_buffer(data) or []:
            self.handle(m)

    def handle(self, m) -> None:
        t = m.get_type()
        if t == "BAD_DATA":
            self.counts.bad_data += 1
        elif t == "HIL_SENSOR":
            self._hil_sensor(m)
        elif t == "HIL_GPS":
            self._hil_gps(m)
        elif t == "ODOMETRY":
            self._odometry(m)
        elif t == "HIL_STATE_QUATERNION":
            self._ground_truth(m)
        else:
            self.counts.ignored[t] += 1

    # ------------------------------------------------------------------ messages

    def _feed(self, source: str, reading) -> None:
        """A reading into the estimator through fc/health.py, as the fc's own sensor path does."""
        fc = self.fc
        if fc.health.admit(source, reading):
            before = fc.estimator.fused[source]
            getattr(fc.estimator, f"on_{source}")(reading)
            if fc.estimator.fused[source] != before:
                fc.health.fused(source)

    def _hil_sensor(self, m) -> None:
        self.counts.hil_sensor += 1
        if m.id == 0:
            if 0 <= m.time_usec < self.clock_us:
                self.counts.clock_back += 1
            self.clock_us = m.time_usec
        else:
            self.counts.hil_sensor_other_ids += 1
        if self.clock_us < 0:
            return  # no clock yet: nothing can be stamped
        if m.id == 0:
            now = self.clock_us
            bits = m.fields_updated
            if bits & ACCEL_BITS == ACCEL_BITS and bits & GYRO_BITS == GYRO_BITS:
                self.counts.imu += 1
                self._feed("imu", ImuReading(now, (m.xacc, m.yacc, m.zacc), (m.xgyro, m.ygyro, m.zgyro)))
            if bits & MAG_BITS == MAG_BITS:
                self.counts.mag += 1
                self._feed("mag", MagReading(now, (m.xmag, m.ymag, m.zmag)))
            if bits & BARO_BITS == BARO_BITS:
                if m.abs_pressure > 0.0 and math.isfinite(m.abs_pressure):
                    self.counts.baro += 1
                    self._feed("baro", BaroReading(now, pressure_altitude_m(m.abs_pressure)))
                else:
                    self.counts.refused["baro_pressure"] += 1
            self._answer(m.time_usec)

    def _answer(self, t_us: int) -> None:
        """The controls answering the HIL_SENSOR at t_us (the control step first, if one is due)."""
        if self.next_tick_us is None or t_us >= self.next_tick_us:
            if self._tick0_us is None or t_us < self._tick0_us:
                self._tick0_us = t_us
            elif self.next_tick_us is not None:
                self.counts.skipped_ticks += (t_us - self.next_tick_us) // self.period_us
            r = self.fc.step(t_us)
            self.controls, self.armed = tuple(r.controls), r.armed
            self.counts.ticks += 1
            self.ticks.append(Tick(t_us, r.setpoint.phase, tuple(r.setpoint.ref.pos), tuple(r.estimate.position_ned),
                                   r.armed, self.controls))
            self.next_tick_us = self._tick0_us + ((t_us - self._tick0_us) // self.period_us + 1) * self.period_us
        c = list(self.controls) if self.armed else [0.0] * len(self.controls)
        c += [0.0] * (16 - len(c))
        mode = MODE_CUSTOM | (MODE_ARMED if self.armed else 0)
        self._send(self.tx.hil_actuator_controls_encode(t_us, c, mode, FLAG_LOCKSTEP))
        self.counts.answers += 1
        self.answered.append(t_us)
        if t_us >= self.next_heartbeat_us:
            self._heartbeat()
            self.next_heartbeat_us = t_us + self.heartbeat_period_us

    def _hil_gps(self, m) -> None:
        if self.clock_us < 0:
            self.counts.refused["gps_before_clock"] += 1
            return
        if m.fix_type < 3:
            self.counts.refused["gps_no_3d_fix"] += 1
            return
        self.counts.gps += 1
        n, e, d = self.home.to_ned(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)
        stamp = max(0, self.clock_us - self.gps_delay_us)
        self._feed("gps", GpsReading(stamp, (n, e, d), (m.vn * 0.01, m.ve * 0.01, m.vd * 0.01)))

    def _odometry(self, m) -> None:
        if self.clock_us < 0:
            self.counts.refused["odometry_before_clock"] += 1
            return
        if m.estimator_type not in ODOMETRY_TYPES:
            self.counts.refused["odometry_estimator_type"] += 1  # PX4: "estimator_type unsupported"
            return
        q = tuple(m.q)
        values = (m.x, m.y, m.z, m.vx, m.vy, m.vz, *q)
        if not all(math.isfinite(v) for v in values) or abs(sum(c * c for c in q) - 1.0) > 0.01:
            self.counts.refused["odometry_values"] += 1
            return
        if m.frame_id != mavlink.MAV_FRAME_LOCAL_NED:
            self.counts.refused["odometry_frame"] += 1  # ENU/FRD/FLU: not a frame our estimator fuses
            return
        v = (m.vx, m.vy, m.vz)
        if m.child_frame_id == mavlink.MAV_FRAME_LOCAL_NED:
            v = _rotate_ned_to_body(q, v)
        elif m.child_frame_id not in (mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_BODY_NED,
                                      mavlink.MAV_FRAME_BODY_OFFSET_NED):
            self.counts.refused["odometry_child_frame"] += 1
            return
        self.counts.odometry += 1
        stamp = max(0, self.clock_us - self.ev_delay_us)
        self._feed("pose", PoseReading(stamp, (m.x, m.y, m.z), q, v))

    def _ground_truth(self, m) -> None:
        self.counts.truth += 1
        lat, lon, alt = m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3
        if self._truth_ref is None:
            self._truth_ref = Home(lat, lon, alt)
        n, e, d = self._truth_ref.to_ned(lat, lon, alt)
        self.truth.append(TruthSample(m.time_usec, (n, e, d), (m.vx * 0.01, m.vy * 0.01, m.vz * 0.01),
                                      tuple(m.attitude_quaternion)))


def _plant_sensors(scenario: dict):
    from quadsitl.plant.config import build_plant_config

    return build_plant_config(scenario.get("plant")).sensors
