"""A foreign plant: the simulator side of PX4's simulator protocol, written apart from our plant.

A test double for issue 10 (item 7). It plays what a third-party simulator does towards PX4 SITL, as
PX4's SimulatorMavlink.cpp expects it and as Gazebo-classic's mavlink_interface plugin
(gazebo_mavlink_interface.cpp, mavlink_interface.cpp) and jMAVSim (MAVLinkHILSystem.java,
Simulator.java, DynamicObject.java) do it, so that `quadsitl fc` can be tried against a plant
nobody here wrote. It imports nothing from plant/ or fc/ (nor from common/: its own geodesy, its own
physics) so that it shares no mistake with them.

What it sends, per lockstep frame k at t_k = k * 4 ms (250 Hz, MAVLink 2, system 1 component 200 as
Gazebo's plugin uses; every message its own datagram or TCP send, as both simulators do):

- HIL_SENSOR, id 0, time_usec t_k: accel = specific force in body FRD [m/s^2] (about (0, 0, -9.81) at
  rest), gyro [rad/s] body FRD, both with seeded white noise at the densities of PX4's Gazebo IMU
  (0.004 m/s^2/sqrt(Hz), 3.39e-4 rad/s/sqrt(Hz), per sample at 250 Hz). fields_updated as PX4's
  SensorSource enum: accel 0b111, gyro 0b111000, mag 0b111000000, baro 0b1101000000000 (abs_pressure,
  pressure_alt, temperature). Fields without their bit are zero.
- HIL_STATE_QUATERNION (ground truth) every frame, as Gazebo sends it at full rate: attitude NED -> body
  FRD [w, x, y, z], body rates, lat/lon [degE7] and alt [mm AMSL] about the plant's own home, NED
  velocity [cm/s], and x/y/zacc = NED acceleration x 1000 (what both simulators put there).
  Body rates: both Gazebo (it rotates the model's body FLU angular velocity into FRD before sending) and
  jMAVSim (its rotation rate is integrated in the body frame of a NED world) send body FRD rates, so that
  is the default; `hsq_rates="flu"` sends them in body FLU (roll, -pitch, -yaw rate), the plant of issue 10's
  report, to show an fc that takes its rates from HIL_STATE_QUATERNION instead of the gyro.
- Noise, seeded (one `random.Random(seed)`, so a lockstep run repeats exactly): white noise on the IMU
  (above) and, small, on mag (1 mG), baro (0.005 hPa, about 4 cm), GPS (1 cm / 2 cm, 2 cm/s) and
  ODOMETRY (0.5 mm, 0.5 mrad): a live sensor never repeats itself exactly, and PX4's DataValidator (as
  our fc's health monitor) takes a baro, mag, GPS or pose that does as stuck.
- Mag: a fixed NED field at any home, jMAVSim's DEFAULT_MAG_FIELD (0.21506, 0.01021, 0.42974) G
  (declination 2.7 deg, PX4 SITL's home), as jMAVSim uses it unless asked to look the field up.
- Baro: ISA pressure at the true altitude AMSL (+ noise), pressure_alt the altitude that pressure means.
- Sensor sets: "imu-only" (accel + gyro bits only, mag and pressure zero, no HIL_GPS, no ODOMETRY);
  "full" (+ mag and baro at 50 Hz in HIL_SENSOR with their bits, + HIL_GPS at 10 Hz, fix 3, degE7, mm
  AMSL, cm/s NED, cog cdeg, 10 satellites, eph/epv its noise std in cm, as Gazebo's GPS plugin reports its own); "mocap" (full + ODOMETRY at 100 Hz, frame LOCAL_NED, child
  BODY_FRD: NED position about home, attitude, body FRD velocity and rates, unknown covariance, the
  way the Gazebo plugin forwards a vision/odometry source).
- Order: `hil_sensor="first"` (Gazebo: HIL_SENSOR, then HIL_STATE_QUATERNION, then the rest) or
  "last" (the others first, HIL_SENSOR closing the frame).
- HEARTBEAT at 1 Hz of simulated time (MAV_TYPE_GENERIC, MAV_AUTOPILOT_INVALID, as Gazebo's plugin).

Lockstep, PX4's handshake: nothing is sent until the autopilot has spoken (jMAVSim starts on the
autopilot's first HEARTBEAT; PX4 sends one as soon as it connects so that the simulator starts). Then
frame k goes out and the plant waits for the HIL_ACTUATOR_CONTROLS whose time_usec equals t_k (PX4
stamps its answer with its clock, which in lockstep is the HIL_SENSOR time it was set to); only then
does it apply controls[0..3] and integrate to t_k+1. Answers for other times are counted and
dropped. With no answer for 0.5 s of wall time the frame is sent again, so a slow start never
deadlocks. Mode without bit 128 (armed) stops the rotors, as jMAVSim does.

Physics: PX4's SIH quad-x (sih.cpp) in rotor-speed form: rotor i turns at w_i -> controls[i] w_max
through a first-order lag tau; thrust k_T w_i^2 along body -z; reaction torque k_Q w_i^2 about body z,
+ for a CCW rotor (PX4 quad-x order: 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right
CW, the order of common/vehicles/px4-sih-quadx.yaml); optionally SIH's linear drag (SIH_KDV) and
angular damper (SIH_KDW), off by default; gravity 9.81 m/s^2; ground contact as jMAVSim's (at or below
the ground with a net downward force the body rests: no sinking, velocity and rates zero, attitude
kept). Each 4 ms frame is four 1 ms RK4 steps. Ground is the home altitude; the vehicle starts on it,
at home, facing `heading_deg`.

Its own record of the true state (position NED about its home, velocity, attitude, rates, the
controls and armed bit it applied) is what the tests judge.
"""

from __future__ import annotations

import math
import os
import random
import select
import socket
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

PX4_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's (and jMAVSim's DEFAULT_ORIGIN_POS) home
JMAVSIM_MAG_FIELD_NED_G = (0.21506, 0.01021, 0.42974)  # jMAVSim's DEFAULT_MAG_FIELD (gauss, NED), used at any home
GRAVITY = 9.81
FRAME_US = 4000
SUBSTEPS = 4
RESEND_S = 0.5
ARMED_BIT = 128
ACCEL_BITS, GYRO_BITS, MAG_BITS, BARO_BITS = 0b111, 0b111000, 0b111000000, 0b1101000000000
SENSOR_SETS = ("imu-only", "full", "mocap")
GPS_EVERY_US, BARO_EVERY_US, MAG_EVERY_US, ODOM_EVERY_US = 100_000, 20_000, 20_000, 10_000
ACCEL_NOISE = 0.004 / math.sqrt(FRAME_US * 1e-6)  # m/s^2 per sample (Gazebo iris IMU noise density)
GYRO_NOISE = 3.394e-4 / math.sqrt(FRAME_US * 1e-6)  # rad/s per sample
# The other sensors carry small white noise too: a live sensor never repeats itself exactly (PX4's
# DataValidator, and our fc's health monitor, take a baro, mag, GPS or pose that does as stuck).
MAG_NOISE_G = 0.001
BARO_NOISE_HPA = 0.005  # about 4 cm of altitude
GPS_NOISE_M = (0.01, 0.02)  # horizontal, vertical
GPS_VEL_NOISE = 0.02  # m/s
ODOM_NOISE = (0.0005, 0.0005, 0.005, 0.002)  # m, rad (attitude), m/s, rad/s

_A = 6378137.0  # WGS-84
_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class QuadX:
    """PX4's SIH quad-x as issue 10 gives it (SIH's defaults for mass, inertia, tau, drag)."""

    mass: float = 1.0
    inertia: tuple[float, float, float] = (0.025, 0.025, 0.03)
    arm: float = 0.17  # m, at 45 deg
    k_thrust: float = 5e-6  # N/(rad/s)^2
    k_torque: float = 1e-7  # N m/(rad/s)^2
    w_max: float = 1000.0  # rad/s
    tau: float = 0.05  # s
    # SIH's drag and angular damper (SIH_KDV 1.0 N/(m/s), SIH_KDW 0.025 N m/(rad/s)) are options, off
    # by default: issue 10's vehicle has none, and the fc's controller has no term for them
    linear_drag: float = 0.0  # N/(m/s)
    angular_damping: float = 0.0  # N m/(rad/s)

    def rotors(self) -> list[tuple[float, float, float]]:
        """(x, y, spin) per motor in PX4 order; spin +1 = CCW seen from above (reaction torque +z FRD)."""
        c = self.arm * math.cos(math.radians(45.0))
        return [(c, c, 1.0), (-c, -c, 1.0), (c, -c, -1.0), (-c, c, -1.0)]


# ---------------------------------------------------------------- small math (quaternions [w, x, y, z])

def _qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def _rot(q, v):
    """Body -> NED: R(q) v."""
    w, x, y, z = q
    vx, vy, vz = v
    return ((1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
            2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz,
            2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (1 - 2 * (x * x + y * y)) * vz)


def _rot_t(q, v):
    """NED -> body: R(q)^T v."""
    w, x, y, z = q
    return _rot((w, -x, -y, -z), v)


def _unit(q):
    n = math.sqrt(sum(c * c for c in q))
    return tuple(c / n for c in q)


def euler(q) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of a NED -> FRD quaternion (ZYX)."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - x * z))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def tilt_deg(q) -> float:
    """Angle between body down and NED down [deg]."""
    w, x, y, z = q
    return math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y)))))


# ---------------------------------------------------------------- geodesy (local tangent plane, WGS-84)

def ned_to_geodetic(home, n, e, d):
    lat0, lon0, alt0 = home
    s = math.sin(math.radians(lat0))
    w = math.sqrt(1 - _E2 * s * s)
    r_n = _A * (1 - _E2) / w**3
    r_e = _A / w * math.cos(math.radians(lat0))
    return lat0 + math.degrees(n / r_n), lon0 + math.degrees(e / r_e), alt0 - d


def isa_pressure_hpa(alt_m: float) -> float:
    return 1013.25 * (1.0 - 2.25577e-5 * alt_m) ** 5.25588


def _clamp_int(v: float, lo: int, hi: int) -> int:
    return lo if v < lo else hi if v > hi else int(round(v))


# ---------------------------------------------------------------- the rigid body

class Body:
    """13-state rigid body + four rotor speeds; ground at d = 0."""

    def __init__(self, vehicle: QuadX, heading_deg: float) -> None:
        self.v = vehicle
        self.rotors = vehicle.rotors()
        self.pos = (0.0, 0.0, 0.0)
        self.vel = (0.0, 0.0, 0.0)
        h = math.radians(heading_deg) / 2
        self.q = (math.cos(h), 0.0, 0.0, math.sin(h))
        self.w = (0.0, 0.0, 0.0)
        self.speeds = [0.0] * 4
        self.grounded = True

    def thrust_torque(self):
        kt, kq = self.v.k_thrust, self.v.k_torque
        t = mx = my = mz = 0.0
        for (x, y, spin), s in zip(self.rotors, self.speeds):
            f = kt * s * s
            t += f
            mx += -y * f
            my += x * f
            mz += spin * kq * s * s
        return t, (mx, my, mz)

    def _deriv(self, pos, vel, q, w, thrust, torque):
        m, (ixx, iyy, izz), kdv, kdw = self.v.mass, self.v.inertia, self.v.linear_drag, self.v.angular_damping
        f = _rot(q, (0.0, 0.0, -thrust))
        acc = ((f[0] - kdv * vel[0]) / m, (f[1] - kdv * vel[1]) / m, GRAVITY + (f[2] - kdv * vel[2]) / m)
        dq = _qmul(q, (0.0, w[0], w[1], w[2]))
        dq = (0.5 * dq[0], 0.5 * dq[1], 0.5 * dq[2], 0.5 * dq[3])
        p, qq, r = w
        dw = ((torque[0] - kdw * p - (izz - iyy) * qq * r) / ixx,
              (torque[1] - kdw * qq - (ixx - izz) * r * p) / iyy,
              (torque[2] - kdw * r - (iyy - ixx) * p * qq) / izz)
        return vel, acc, dq, dw

    def specific_force_frd(self):
        """What an accelerometer reads now [m/s^2, body FRD]."""
        if self.grounded:
            return _rot_t(self.q, (0.0, 0.0, -GRAVITY))
        thrust, _ = self.thrust_torque()
        kdv, m = self.v.linear_drag, self.v.mass
        drag = _rot_t(self.q, (-kdv * self.vel[0], -kdv * self.vel[1], -kdv * self.vel[2]))
        return drag[0] / m, drag[1] / m, (drag[2] - thrust) / m

    def step(self, controls, dt: float) -> None:
        target = [min(max(u, 0.0), 1.0) * self.v.w_max for u in controls]
        decay = math.exp(-dt / self.v.tau)
        self.speeds = [t + (s - t) * decay for s, t in zip(self.speeds, target)]
        thrust, torque = self.thrust_torque()
        if self.grounded:
            down = GRAVITY - _rot(self.q, (0.0, 0.0, thrust))[2] / self.v.mass
            if down >= 0.0:  # resting: the ground carries the rest
                return
            self.grounded = False
        s0 = (self.pos, self.vel, self.q, self.w)

        def add(s, k, h):
            return tuple(tuple(a + h * b for a, b in zip(x, dx)) for x, dx in zip(s, k))

        k1 = self._deriv(*s0, thrust, torque)
        k2 = self._deriv(*add(s0, k1, dt / 2), thrust, torque)
        k3 = self._deriv(*add(s0, k2, dt / 2), thrust, torque)
        k4 = self._deriv(*add(s0, k3, dt), thrust, torque)
        new = tuple(tuple(x + dt / 6 * (a + 2 * b + 2 * c + d) for x, a, b, c, d in zip(*z))
                    for z in zip(s0, k1, k2, k3, k4))
        self.pos, self.vel, q, self.w = new
        self.q = _unit(q)
        if self.pos[2] >= 0.0:  # touched the ground: it stops there (jMAVSim's contact)
            self.pos = (self.pos[0], self.pos[1], 0.0)
            self.vel = (0.0, 0.0, 0.0)
            self.w = (0.0, 0.0, 0.0)
            self.grounded = True


# ---------------------------------------------------------------- the record

@dataclass
class Record:
    """One row per lockstep frame: the true state at t_k and the answer applied from t_k on."""

    t_us: list = field(default_factory=list)
    pos: list = field(default_factory=list)
    vel: list = field(default_factory=list)
    quat: list = field(default_factory=list)
    rates: list = field(default_factory=list)
    grounded: list = field(default_factory=list)
    controls: list = field(default_factory=list)
    armed: list = field(default_factory=list)
    resends: int = 0
    stale_answers: int = 0
    fc_heartbeats: int = 0
    fc_messages: dict = field(default_factory=dict)
    ended: str = ""  # why the run stopped

    def rows(self):
        return list(zip(self.t_us, self.pos, self.vel, self.quat, self.rates, self.grounded, self.controls, self.armed))


# ---------------------------------------------------------------- the plant

class ForeignPlant:
    """A PX4-protocol simulator on loopback. `fc_url` is what to give `quadsitl fc --sim-link`."""

    def __init__(self, *, transport: str = "tcpin", hil_sensor: str = "last", sensors: str = "full",
                 heading_deg: float = 0.0, home: tuple[float, float, float] = PX4_HOME, hsq_rates: str = "frd",
                 seed: int = 0, imu_noise: bool = True, sensor_noise: bool = True,
                 mag_field_ned_g=JMAVSIM_MAG_FIELD_NED_G,
                 vehicle: QuadX = QuadX(), system: tuple[int, int] = (1, 200)) -> None:
        if transport not in ("tcpin", "udpin") or hil_sensor not in ("first", "last") or sensors not in SENSOR_SETS \
                or hsq_rates not in ("frd", "flu"):
            raise ValueError("transport tcpin|udpin, hil_sensor first|last, sensors imu-only|full|mocap, hsq_rates frd|flu")
        self.transport, self.hil_sensor_first, self.sensors = transport, hil_sensor == "first", sensors
        self.home, self.hsq_flu, self.mag_ned = home, hsq_rates == "flu", mag_field_ned_g
        self.rng = random.Random(seed)
        self.imu_noise = imu_noise
        self.noise = sensor_noise
        self.body = Body(vehicle, heading_deg)
        self.mav = mavlink.MAVLink(None, srcSystem=system[0], srcComponent=system[1])
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.record = Record()
        self.peer = None
        self.conn: socket.socket | None = None
        kind = socket.SOCK_STREAM if transport == "tcpin" else socket.SOCK_DGRAM
        self.sock = socket.socket(socket.AF_INET, kind)
        if transport == "tcpin":
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", 0))
        if transport == "tcpin":
            self.sock.listen(1)
        self.port = self.sock.getsockname()[1]
        self.sock.setblocking(False)

    @property
    def fc_url(self) -> str:
        return f"{'tcp' if self.transport == 'tcpin' else 'udpout'}:127.0.0.1:{self.port}"

    # ---------------------------------------------------------------- link

    def _send(self, msg) -> None:
        data = msg.pack(self.mav)
        if self.conn is not None:
            self.conn.sendall(data)
        else:
            self.sock.sendto(data, self.peer)

    def _receive(self, timeout_s: float) -> list | None:
        """Messages from the fc within timeout_s (at once if some are waiting); None if it hung up."""
        s = self.conn if self.conn is not None else self.sock
        r, _, _ = select.select([s], [], [], max(0.0, timeout_s))
        if not r:
            return []
        out = []
        while True:
            try:
                if self.conn is not None:
                    data = self.conn.recv(65536)
                    if not data:
                        return None
                else:
                    data, addr = self.sock.recvfrom(65536)
                    if self.peer is None:
                        self.peer = addr  # PX4's rule the other way round: answer whoever spoke first
                    elif addr != self.peer:
                        continue
            except (BlockingIOError, InterruptedError):
                break
            except (ConnectionResetError, BrokenPipeError):
                return None
            out.extend(self.rx.parse_buffer(data) or [])
        for m in out:
            name = m.get_type()
            self.record.fc_messages[name] = self.record.fc_messages.get(name, 0) + 1
            if name == "HEARTBEAT":
                self.record.fc_heartbeats += 1
        return out

    def _await_fc(self, deadline: float, stop=None) -> bool:
        """Accept the fc's connection (TCP) and wait for its first message (jMAVSim starts on it)."""
        if self.transport == "tcpin":
            while self.conn is None:
                left = deadline - time.monotonic()
                if left <= 0 or (stop is not None and stop()):
                    return False
                r, _, _ = select.select([self.sock], [], [], min(left, 0.2))
                if r:
                    self.conn, _ = self.sock.accept()
                    self.conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    self.conn.setblocking(False)
        while time.monotonic() < deadline and not (stop is not None and stop()):
            got = self._receive(min(0.2, deadline - time.monotonic()))
            if got is None:
                return False
            if got:
                return True
        return False

    # ---------------------------------------------------------------- frames

    def _gauss(self, sigma: float) -> float:
        return sigma * self.rng.gauss(0.0, 1.0) if self.noise else 0.0

    def _frame(self, t_us: int) -> list:
        b = self.body
        acc = b.specific_force_frd()
        gyro = b.w
        if self.imu_noise:
            g = self.rng.gauss
            acc = tuple(a + ACCEL_NOISE * g(0.0, 1.0) for a in acc)
            gyro = tuple(w + GYRO_NOISE * g(0.0, 1.0) for w in gyro)
        bits = ACCEL_BITS | GYRO_BITS
        mag = (0.0, 0.0, 0.0)
        pressure = alt = temp = 0.0
        n, e, d = b.pos
        lat, lon, amsl = ned_to_geodetic(self.home, n, e, d)
        full = self.sensors != "imu-only"
        if full and t_us % MAG_EVERY_US == 0:
            bits |= MAG_BITS
            mag = tuple(c + self._gauss(MAG_NOISE_G) for c in _rot_t(b.q, self.mag_ned))
        if full and t_us % BARO_EVERY_US == 0:
            bits |= BARO_BITS
            pressure = isa_pressure_hpa(amsl) + self._gauss(BARO_NOISE_HPA)
            alt = 44330.8 * (1.0 - (pressure / 1013.25) ** (1.0 / 5.25588))  # the altitude that pressure means
            temp = 15.0 - 0.0065 * amsl
        sensor = self.mav.hil_sensor_encode(t_us, *acc, *gyro, *mag, pressure, 0.0, alt, temp, bits, 0)
        others = [self._truth(t_us, lat, lon, amsl)]
        if full and t_us % GPS_EVERY_US == 0:
            sh, sv = GPS_NOISE_M
            glat, glon, galt = ned_to_geodetic(self.home, n + self._gauss(sh), e + self._gauss(sh), d + self._gauss(sv))
            vn, ve, vd = (v + self._gauss(GPS_VEL_NOISE) for v in b.vel)
            others.append(self.mav.hil_gps_encode(
                t_us, 3, round(glat * 1e7), round(glon * 1e7), round(galt * 1000), round(sh * 100), round(sv * 100),
                _clamp_int(math.hypot(vn, ve) * 100, 0, 65534), _clamp_int(vn * 100, -32767, 32767),
                _clamp_int(ve * 100, -32767, 32767), _clamp_int(vd * 100, -32767, 32767),
                _clamp_int(math.degrees(math.atan2(ve, vn)) % 360.0 * 100, 0, 35999), 10))
        if self.sensors == "mocap" and t_us // ODOM_EVERY_US != (t_us - FRAME_US) // ODOM_EVERY_US:
            sp, sa, sv, sw = ODOM_NOISE
            da = [self._gauss(sa) / 2 for _ in range(3)]
            q = _unit(_qmul(b.q, (1.0, *da)))
            vb = tuple(v + self._gauss(sv) for v in _rot_t(b.q, b.vel))
            w = tuple(x + self._gauss(sw) for x in b.w)
            nan_cov = [math.nan] + [0.0] * 20
            others.append(self.mav.odometry_encode(
                t_us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                n + self._gauss(sp), e + self._gauss(sp), d + self._gauss(sp), list(q), *vb, *w,
                nan_cov, nan_cov, 0, mavlink.MAV_ESTIMATOR_TYPE_VISION, 100))
        return [sensor, *others] if self.hil_sensor_first else [*others, sensor]

    def _truth(self, t_us, lat, lon, amsl):
        b = self.body
        p, q, r = b.w
        rates = (p, -q, -r) if self.hsq_flu else (p, q, r)
        vn, ve, vd = b.vel
        if b.grounded:
            acc = (0.0, 0.0, 0.0)
        else:
            f = _rot(b.q, b.specific_force_frd())
            acc = (f[0], f[1], f[2] + GRAVITY)
        speed = math.sqrt(vn * vn + ve * ve + vd * vd)
        return self.mav.hil_state_quaternion_encode(
            t_us, list(b.q), *rates, round(lat * 1e7), round(lon * 1e7), round(amsl * 1000),
            _clamp_int(vn * 100, -32767, 32767), _clamp_int(ve * 100, -32767, 32767), _clamp_int(vd * 100, -32767, 32767),
            _clamp_int(speed * 100, 0, 65535), _clamp_int(speed * 100, 0, 65535),
            *(_clamp_int(a * 1000, -32767, 32767) for a in acc))

    # ---------------------------------------------------------------- the run

    def run(self, *, max_sim_s: float, wall_timeout_s: float, stop=None, connect_timeout_s: float = 30.0) -> Record:
        """Fly in lockstep until the fc hangs up or `stop()` says so (checked while waiting), max_sim_s of
        simulated time, or wall_timeout_s of wall time. Returns the record (also `self.record`)."""
        rec = self.record
        start = time.monotonic()
        if not self._await_fc(start + connect_timeout_s, stop):
            rec.ended = "the fc never connected or spoke"
            return rec
        deadline = start + wall_timeout_s
        k = 0
        next_hb_us = 0
        while True:
            t_us = k * FRAME_US
            if t_us > max_sim_s * 1e6:
                rec.ended = "max_sim_s"
                break
            frame = self._frame(t_us)
            if t_us >= next_hb_us:
                frame.insert(0, self.mav.heartbeat_encode(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
                next_hb_us += 1_000_000
            answer, why = self._exchange(frame, t_us, deadline, stop)
            if answer is None:
                rec.ended = why
                break
            armed = bool(answer.mode & ARMED_BIT)
            controls = [c if math.isfinite(c) else 0.0 for c in answer.controls[:4]] if armed else [0.0] * 4
            b = self.body
            rec.t_us.append(t_us)
            rec.pos.append(b.pos)
            rec.vel.append(b.vel)
            rec.quat.append(b.q)
            rec.rates.append(b.w)
            rec.grounded.append(b.grounded)
            rec.controls.append(tuple(controls))
            rec.armed.append(armed)
            for _ in range(SUBSTEPS):
                b.step(controls, FRAME_US * 1e-6 / SUBSTEPS)
            k += 1
        return rec

    def _exchange(self, frame, t_us, deadline, stop):
        """Send the frame; the HIL_ACTUATOR_CONTROLS answering t_us, or (None, why)."""
        try:
            for m in frame:
                self._send(m)
            resend_at = time.monotonic() + RESEND_S
            while True:
                now = time.monotonic()
                if now > deadline:
                    return None, "wall_timeout_s"
                if now >= resend_at:
                    if stop is not None and stop():
                        return None, "stop"
                    self.record.resends += 1
                    for m in frame:
                        self._send(m)
                    resend_at = now + RESEND_S
                got = self._receive(min(resend_at, deadline) - now)
                if got is None:
                    return None, "the fc hung up"
                for m in got:
                    if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                        if m.time_usec == t_us:
                            return m, ""
                        self.record.stale_answers += 1
        except (BrokenPipeError, ConnectionResetError):
            return None, "the fc hung up"

    def close(self) -> None:
        for s in (self.conn, self.sock):
            if s is not None:
                s.close()
