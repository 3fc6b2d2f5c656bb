"""Issue 10, first done-criterion: the unchanged `quadsitl fc` flies a plant nobody here wrote.

The plant is tests/foreign_plant.py, the simulator side of PX4's simulator protocol written from
PX4's, Gazebo's and jMAVSim's behaviour, with its own physics (PX4's SIH quad-x). The fc is the real
`quadsitl fc` process (paper-case1 with a short plan and `fc.vehicle=px4-sih-quadx`), linked over
loopback TCP or UDP; the plant runs in the test process. Every verdict comes from the plant's own
record of its true state and of the controls it was answered with, never from the fc's telemetry:

- take-off to the hold altitude; a hover within HOVER_TOL_M of the hover point (home, raised by the
  altitude) over the settled end of the hold;
- the 3-D cubic move tracked within RMS_TOL_M of r(t) = start + D (3 s^2 - 2 s^3), s = (t - t0) / T
  (the rest-to-rest cubic of fc/trajectory.py, computed here on its own), from the move's start, which
  follows from the first armed answer and the plan's durations;
- landed at the end: on the ground, and the last answers without the armed bit (128);
- deterministic: the same seed twice gives the same record, frame by frame.
"""

from __future__ import annotations

import math
import subprocess

import pytest

from tests.foreign_plant import FRAME_US, ForeignPlant, tilt_deg
from tests.procs import Part

ALTITUDE_M = 3.0
ARM_DELAY_S = 1.0
TAKEOFF_S = 4.0
HOLD_BEFORE_S = 5.0
MOVE_NED_M = (4.0, 3.0, -1.0)
MOVE_S = 10.0
HOLD_AFTER_S = 2.0
LAND_S = 4.0
SETTLED_S = 2.5  # the hover is judged over the last SETTLED_S of the hold before the move
HOVER_TOL_M = 0.05
RMS_TOL_M = 0.10
MAX_SIM_S = 60.0
WALL_S = 240.0
CAPTURE: list = []  # e.g. ["--capture", "/tmp/fc.cap"] to look inside the fc while debugging
LANDED_FRAMES = 25  # on the ground and answered without the armed bit for the last 0.1 s of the record
ANOTHER_HOME = (37.4, -122.1, 30.0)

PLAN = [
    "fc.vehicle=px4-sih-quadx",
    f"flight.altitude_m={ALTITUDE_M}", f"flight.arm_delay_s={ARM_DELAY_S}", f"flight.takeoff_duration_s={TAKEOFF_S}",
    f"flight.hold_before_s={HOLD_BEFORE_S}", "flight.trajectory.type=cubic",
    f"flight.trajectory.to_ned_m=[{MOVE_NED_M[0]}, {MOVE_NED_M[1]}, {MOVE_NED_M[2]}]",
    f"flight.trajectory.duration_s={MOVE_S}", f"flight.hold_after_s={HOLD_AFTER_S}", f"flight.land_duration_s={LAND_S}",
]


def fly(plant: ForeignPlant, extra=(), max_sim_s=MAX_SIM_S):
    """Run `quadsitl fc` against the plant until the fc exits (it does once landed); the record and the fc."""
    args = ["fc", "--scenario", "paper-case1", "--sim-link", plant.fc_url, "--exit-when-done", *CAPTURE]
    for item in [*PLAN, *extra]:
        args += ["--set", item]
    fc = Part(*args)
    try:
        rec = plant.run(max_sim_s=max_sim_s, wall_timeout_s=WALL_S, stop=lambda: fc.proc.poll() is not None)
    finally:
        plant.close()
        try:  # an fc that hung up is on its way out: let it finish before asking it to stop
            fc.proc.wait(5 if rec_ended(plant) == "the fc hung up" else 0.1)
            fc._t.join(5)
        except subprocess.TimeoutExpired:
            fc.stop()
    return rec, fc


def rec_ended(plant: ForeignPlant) -> str:
    return plant.record.ended


def cubic(t: float, t0: float, start, delta, duration: float):
    """The rest-to-rest cubic r(t) = start + delta (3 s^2 - 2 s^3), s = (t - t0) / T clamped to [0, 1]."""
    s = min(max((t - t0) / duration, 0.0), 1.0)
    f = 3.0 * s * s - 2.0 * s * s * s
    return tuple(a + d * f for a, d in zip(start, delta))


def judge(rec, fc, hover_tol_m: float = HOVER_TOL_M, rms_tol_m: float = RMS_TOL_M) -> dict:
    """The flight's figures from the plant's own record; asserts each part of the criterion."""
    log = "\n".join(fc.stderr.splitlines()[-25:])
    where = f"(plant run ended: {rec.ended!r}, frames {len(rec.t_us)}, resends {rec.resends}, " \
            f"stale answers {rec.stale_answers}, fc rc {fc.proc.returncode})\nfc log tail:\n{log}"
    armed_at = [i for i, a in enumerate(rec.armed) if a]
    assert armed_at, f"the fc never armed the plant {where}"
    t = [u * 1e-6 for u in rec.t_us]
    # the plan's clock: ticks are frames (LOOP_RATE 250 Hz = one per 4 ms frame); phases change on the
    # first tick at or after their time
    i_arm = armed_at[0]
    t_arm = t[i_arm]
    t_takeoff = _first_at(t, t_arm + ARM_DELAY_S)
    t_hold = _first_at(t, t_takeoff + TAKEOFF_S)
    t_move = _first_at(t, t_hold + HOLD_BEFORE_S)
    hover = (0.0, 0.0, -ALTITUDE_M)  # the vehicle starts at home on the ground: the hover point is above it
    figures = {"t_arm_s": t_arm, "t_move_s": t_move}
    peak = max(-p[2] for p in rec.pos)
    figures["peak_height_m"] = peak
    figures["max_tilt_deg"] = max(tilt_deg(q) for q in rec.quat[i_arm:]) if len(rec.quat) > i_arm else math.nan
    assert peak > ALTITUDE_M - 0.5, f"no take-off: peak height {peak:.2f} m {where}"

    settled = [i for i, x in enumerate(t) if t_move - SETTLED_S <= x < t_move]
    assert settled, f"the record ends before the hover {where}"
    hover_err = max(_dist(rec.pos[i], hover) for i in settled)
    figures["hover_max_err_m"] = hover_err

    delta = MOVE_NED_M
    moving = [i for i, x in enumerate(t) if t_move <= x <= t_move + MOVE_S]
    assert moving and t[moving[-1]] >= t_move + MOVE_S - 0.01, f"the record ends before the move does {where}"
    sq = [_dist(rec.pos[i], cubic(t[i], t_move, hover, delta, MOVE_S)) ** 2 for i in moving]
    rms = math.sqrt(sum(sq) / len(sq))
    figures["move_rms_m"] = rms
    figures["move_max_err_m"] = math.sqrt(max(sq))

    last = len(rec.t_us) - 1
    figures["end_height_m"] = -rec.pos[last][2]
    figures["end_grounded"] = rec.grounded[last]
    figures["end_armed"] = rec.armed[last]
    figures["end_t_s"] = t[last]
    print("foreign-plant flight:", {k: (round(v, 4) if isinstance(v, float) else v) for k, v in figures.items()})

    assert hover_err <= hover_tol_m, f"hover: {hover_err * 100:.1f} cm from the hover point (max over the settled hold) {where}"
    assert rms <= rms_tol_m, f"cubic move: {rms * 100:.1f} cm RMS {where}"
    tail = range(max(0, last - LANDED_FRAMES), last + 1)  # the fc lingers 0.5 s after its landing: 125 frames
    assert all(rec.grounded[i] and not rec.armed[i] for i in tail), \
        f"not landed at the end: grounded={rec.grounded[last]} armed={rec.armed[last]} height {-rec.pos[last][2]:.2f} m {where}"
    return figures


def _first_at(t: list[float], when: float) -> float:
    for x in t:
        if x >= when - 1e-9:
            return x
    return when


def _dist(a, b) -> float:
    return math.sqrt(sum((x - y) ** 2 for x, y in zip(a, b)))


# ---------------------------------------------------------------- the double on its own (no fc)

def test_double_rests_on_the_ground_and_holds_its_weight_at_the_hover_control():
    from tests.foreign_plant import Body, QuadX

    v = QuadX(linear_drag=1.0)  # SIH's KDV, so that the check below sees it act
    b = Body(v, 45.0)
    for _ in range(500):
        b.step([0.0] * 4, 0.001)
    assert b.pos == (0.0, 0.0, 0.0) and b.grounded  # no sinking
    assert b.specific_force_frd() == pytest.approx((0.0, 0.0, -9.81), abs=1e-9)
    u_hover = math.sqrt(v.mass * 9.81 / 4 / v.k_thrust) / v.w_max
    for _ in range(1000):
        b.step([u_hover + 0.05] * 4, 0.001)  # lift off, then hold the weight exactly
    assert not b.grounded
    vz = b.vel[2]
    for _ in range(2000):
        b.step([u_hover] * 4, 0.001)
    assert b.vel[2] == pytest.approx(vz * math.exp(-v.linear_drag / v.mass * 2.0), abs=0.02)  # only drag acts
    assert b.w == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_double_motor_order_and_spins_are_px4_quad_x():
    """More thrust on motors 2 and 3 (rear-left, front-left) rolls right; on 1 and 3 (the front) pitches up;
    faster CW rotors (3, 4) yaw the body anticlockwise seen from above (negative FRD yaw)."""
    from tests.foreign_plant import Body, QuadX

    for u, axis, sign in (([0.8, 0.85, 0.85, 0.8], 0, 1), ([0.85, 0.8, 0.85, 0.8], 1, 1), ([0.8, 0.8, 0.85, 0.85], 2, -1)):
        b = Body(QuadX(), 0.0)
        b.grounded = False
        b.pos = (0.0, 0.0, -10.0)
        b.speeds = [x * 1000.0 for x in u]
        b.step(u, 0.001)
        assert b.w[axis] * sign > 0 and all(abs(b.w[i]) < 1e-12 for i in range(3) if i != axis), (u, b.w)


# ---------------------------------------------------------------- the variants, flown by quadsitl fc

VARIANTS = {  # the plant of each variant of the done-criterion, and what the fc is told beyond the plan
    "a": (dict(transport="tcpin", hil_sensor="last", sensors="mocap", heading_deg=0.0), []),
    "b": (dict(transport="udpin", hil_sensor="first", sensors="full", heading_deg=90.0, home=ANOTHER_HOME), []),
    "c": (dict(transport="tcpin", hil_sensor="first", sensors="imu-only", heading_deg=45.0), []),
    "c-truth": (dict(transport="tcpin", hil_sensor="first", sensors="imu-only", heading_deg=45.0), ["fc.params.EST_SOURCE=1"]),
}
# item 3: the fc simulates GPS, baro and mag from the ground truth of an imu-only plant (SENS_EN_*SIM = 2, auto);
# its GPS model as good as variant b's receiver (the default model is a 0.3 m GPS: test_c_..._gps_grade)
SIM_AUTO = ["fc.params.SENS_EN_GPSSIM=2", "fc.params.SENS_EN_BAROSIM=2", "fc.params.SENS_EN_MAGSIM=2"]
SIM_GPS_CM = ["fc.simulated_sensors.gps.horizontal_noise_std_m=0.01", "fc.simulated_sensors.gps.vertical_noise_std_m=0.02",
              "fc.simulated_sensors.gps.velocity_noise_std_m_s=0.02", "fc.simulated_sensors.gps.position_bias_walk_m_sqrt_s=0.0"]
VARIANTS["c"] = (VARIANTS["c"][0], SIM_AUTO + SIM_GPS_CM)
VARIANTS["c-gps-grade"] = (VARIANTS["c"][0], SIM_AUTO)


def variant(name: str, seed: int, **more):
    kw, extra = VARIANTS[name]
    return ForeignPlant(**kw, **more, seed=seed), extra


def test_a_mocap_hil_sensor_last_tcp_heading_0_default_home():
    plant, extra = variant("a", 1)
    judge(*fly(plant, extra))


def test_b_full_sensors_hil_sensor_first_udp_heading_90_another_home():
    plant, extra = variant("b", 2)
    judge(*fly(plant, extra))


def test_c_imu_only_with_ground_truth_tcp_heading_45():
    """The fc's own estimator on accel + gyro + HIL_STATE_QUATERNION only: it simulates GPS, baro and mag from
    the ground truth (item 3), the GPS a centimetre receiver."""
    plant, extra = variant("c", 3)
    judge(*fly(plant, extra))


def test_c_imu_only_with_ground_truth_gps_grade():
    """The same with the default models (our plant's: a 0.3 m GPS with a 2 cm/sqrt(s) bias walk): a GPS flight,
    decimetres, not centimetres (seed 3: hover 27 cm, move 30 cm RMS)."""
    plant, extra = variant("c-gps-grade", 3)
    judge(*fly(plant, extra), hover_tol_m=0.6, rms_tol_m=0.6)


def test_c_imu_only_truth_fed_tcp_heading_45():
    """EST_SOURCE = 1 (ground truth) on the imu-only plant, its HIL_STATE_QUATERNION rates in body FRD as
    Gazebo's plugin and jMAVSim send them."""
    plant, extra = variant("c-truth", 3)
    judge(*fly(plant, extra))


def test_c_imu_only_truth_fed_rates_from_the_gyro_tcp_heading_45():
    """EST_SOURCE = 1 on the plant of issue 10's report: HIL_STATE_QUATERNION's rates in body FLU, the gyro
    in FRD. Truth means attitude, position and velocity; rates come from the gyro (item 2), so it flies."""
    plant, extra = variant("c-truth", 3, hsq_rates="flu")
    judge(*fly(plant, extra))


@pytest.mark.parametrize("name", ["a", "b", "c", "c-truth"])
def test_same_seed_same_flight_in_lockstep(name):
    """Two runs of a variant with one seed give the same record frame by frame; another seed gives another
    (the noise is real). The first 8 s (spin-up, take-off) are enough to tell."""
    records = []
    for seed in (7, 7, 8):
        plant, extra = variant(name, seed)
        rec, fc = fly(plant, extra, max_sim_s=8.0)
        assert len(rec.t_us) > 8.0 * 1e6 / FRAME_US - 2, f"short run: {rec.ended!r}\n{fc.stderr[-2000:]}"
        records.append(rec.rows())
    first, again, other = records
    assert any(row[7] for row in first), f"variant {name}: the fc never armed, so there is no flight to compare " \
                                         f"(see the variant's own test)\n{fc.stderr[-1500:]}"
    diff = next((i for i, (x, y) in enumerate(zip(first, again)) if x != y), None)
    assert diff is None, (f"variant {name}: the same seed gave another flight from frame {diff} "
                          f"(t = {first[diff][0] * 1e-6:.3f} s) on: controls {first[diff][6]} then {again[diff][6]}")
    assert first != other
