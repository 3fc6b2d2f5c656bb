"""The fc's vehicle model apart from the plant's (`quadsitl fc --vehicle`, `fc.vehicle`), the shipped
PX4 SIH quad-x, and the heading the fc holds when none is given (issue 10, items 8 and 5).

Flights run in one process, in lockstep (tools/inprocess.py), judged from the plant's true state.
"""

import math
import subprocess
import sys

import numpy as np
import pytest

from quadsitl.common.config import ConfigError
from quadsitl.common.mav import mavlink
from quadsitl.common.rotation import euler_from_quat
from quadsitl.common.scenario import read_scenario
from quadsitl.common.vehicle import BUILTIN_VEHICLES, load_vehicle
from quadsitl.fc.core import make_flight_computer
from quadsitl.fc.mixer import Mixer
from tests.procs import ROOT
from tests.station import NAN7, Station
from quadsitl.tools.inprocess import InProcessFlight

# a short plan: climb to 2 m, hold 5 s, a 1 m cubic step, hold, land (no disturbance: the model is on trial)
HOVER = ["plant.disturbances=[]", "flight.altitude_m=2", "flight.takeoff_duration_s=3", "flight.hold_before_s=5",
         "flight.trajectory.type=cubic", "flight.trajectory.to_ned_m=[1, 0, 0]", "flight.trajectory.duration_s=4",
         "flight.hold_after_s=2", "flight.land_duration_s=3"]
SIH_PLANT = ["vehicle=px4-sih-quadx"]
NO_YAW = ["flight.yaw_deg=null"]  # the paper's scenarios hold yaw 0 (as the paper does); these tests are about the default


def fly(overrides, seed=1, max_sim_s=100.0):
    """Fly the plan in one process; per frame (t, phase, true position, setpoint position, true yaw, setpoint yaw, tilt)."""
    flight = InProcessFlight.from_scenario(read_scenario("paper-case1", [*NO_YAW, *overrides]), seed)
    rows = []

    def record(f):
        s, sp = f.plant.sim.state, f.fc.last.setpoint
        q = s[6:10]
        tilt = math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2))))
        rows.append((f.plant.sim.time_s, sp.phase, tuple(s[0:3]), sp.ref.pos, euler_from_quat(q)[2], sp.yaw_rad, tilt))

    flight.run(max_sim_s, record)
    return flight, rows


def hover_error(rows, last_s=2.0):
    """Worst true distance to the held point over the last `last_s` of the hold before the trajectory."""
    hold = [r for r in rows if r[1] == "hold_before"]
    end = hold[-1][0]
    return max(math.dist(r[2], r[3]) for r in hold if r[0] >= end - last_s)


# ---------------------------------------------------------------------------------------- the vehicle file


def test_sih_quadx_is_shipped_with_px4s_constants_order_and_spins():
    v = load_vehicle("px4-sih-quadx")
    assert "px4-sih-quadx" in BUILTIN_VEHICLES
    assert v.mass_kg == 1.0 and v.inertia_kgm2 == (0.025, 0.025, 0.03)  # SIH_MASS, SIH_IXX/IYY/IZZ
    w = v.max_rotor_speed_rad_s
    assert w == 1000.0
    assert v.thrust_coefficient_n_per_rad2_s2 * w**2 == pytest.approx(5.0)  # SIH_T_MAX per propeller
    assert v.torque_coefficient_nm_per_rad2_s2 * w**2 == pytest.approx(0.1)  # SIH_Q_MAX
    assert v.motor_time_constant_up_s == v.motor_time_constant_down_s == 0.05  # SIH_T_TAU
    for r in v.rotors:  # arm 0.17 m at 45 deg
        x, y, _ = r.position_frd_m
        assert math.hypot(x, y) == pytest.approx(0.17, abs=1e-4)
        assert abs(x) == pytest.approx(abs(y))
    # the sign pattern of SIH's quadcopter moments (sih.cpp): roll (-u0 + u1 + u2 - u3),
    # pitch (+u0 - u1 + u2 - u3), yaw (+u0 + u1 - u2 - u3): PX4's quad-x order and spins
    a = v.allocation_matrix()
    assert list(np.sign(a[1])) == [-1, 1, 1, -1]
    assert list(np.sign(a[2])) == [1, -1, 1, -1]
    assert list(np.sign(a[3])) == [1, 1, -1, -1]
    # the same order and spins as our other PX4-ordered quad-x
    assert [r.spin for r in v.rotors] == [r.spin for r in load_vehicle("px4-quad-x").rotors]


def test_fc_model_is_its_own_vehicle_while_the_plant_keeps_the_scenarios():
    sc = read_scenario("paper-case1", ["fc.vehicle=px4-sih-quadx"])
    flight = InProcessFlight.from_scenario(sc, 0)
    fc, plant = flight.fc.fc, flight.plant.sim
    assert plant.vehicle.name == "paper-plus"  # the top-level vehicle still configures our plant
    assert fc.vehicle.name == "px4-sih-quadx"
    assert fc.controller.law.mass_kg == 1.0
    assert fc.controller.law.inertia == [0.025, 0.0, 0.0, 0.0, 0.025, 0.0, 0.0, 0.0, 0.03]
    sih = Mixer(load_vehicle("px4-sih-quadx"))
    out = fc.mixer.mix(12.0, (0.05, -0.02, 0.01))
    assert out.controls == sih.mix(12.0, (0.05, -0.02, 0.01)).controls
    assert out.controls != Mixer(plant.vehicle).mix(12.0, (0.05, -0.02, 0.01)).controls
    # without fc.vehicle the fc takes the top-level vehicle, as before
    assert make_flight_computer(read_scenario("paper-case1", ["vehicle=px4-quad-x"])).vehicle.name == "px4-quad-x"
    # --vehicle wins over fc.vehicle; a path works as well as a name
    path = ROOT / "common" / "vehicles" / "px4-quad-x.yaml"
    assert make_flight_computer(sc, str(path)).vehicle.name == "px4-quad-x"


@pytest.mark.parametrize("overrides, vehicle_arg, message", [
    (["fc.vehicle=nope"], None, r"^fc\.vehicle: 'nope': no such file and not a shipped vehicle \(shipped: .*px4-sih-quadx"),
    (["fc.vehicle=/no/such/dir/v.yaml"], None, r"^fc\.vehicle: '/no/such/dir/v.yaml': no such file"),
    ([], "nope.yaml", r"^--vehicle: 'nope.yaml': no such file"),
    (["fc.vehicle=3"], None, r"^fc\.vehicle: must be a string"),
    (["fc.vehical=px4-sih-quadx"], None, r"^fc\.vehical: unknown key"),
    (["vehicle=nope"], None, r"^vehicle: 'nope': no such file"),
])
def test_a_bad_vehicle_name_or_key_is_refused_with_its_key(overrides, vehicle_arg, message):
    with pytest.raises(ConfigError, match=message):
        make_flight_computer(read_scenario("paper-case1", overrides), vehicle_arg)


def test_a_bad_vehicle_file_is_refused_with_the_key_the_file_and_the_reason(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text((ROOT / "common" / "vehicles" / "px4-sih-quadx.yaml").read_text() + "wingspan_m: 2.0\n")
    with pytest.raises(ConfigError, match=rf"^fc\.vehicle: vehicle {bad}: wingspan_m: unknown key"):
        make_flight_computer(read_scenario("paper-case1", [f"fc.vehicle={bad}"]))
    bad.write_text("mass_kg: [1, \n")
    with pytest.raises(ConfigError, match=rf"^--vehicle: {bad}: not valid YAML"):
        make_flight_computer(read_scenario("paper-case1"), str(bad))


def test_quadsitl_fc_refuses_a_bad_vehicle_before_it_connects():
    # the sim link names a TCP port nobody listens on: the refusal must come first, with its key
    res = subprocess.run([sys.executable, "-m", "quadsitl.tools.cli", "fc", "--scenario", "paper-case1", "--vehicle", "nope",
                          "--sim-link", "tcp:127.0.0.1:9"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert "--vehicle: 'nope': no such file and not a shipped vehicle" in res.stderr


# ---------------------------------------------------------------------------------------- flights


def test_sih_plant_with_the_matching_fc_model_hovers_and_lands():
    flight, rows = fly(HOVER + SIH_PLANT + ["fc.vehicle=px4-sih-quadx"])
    assert flight.plant.sim.vehicle.name == flight.fc.fc.vehicle.name == "px4-sih-quadx"
    assert flight.fc.fc.commander.done and not flight.fc.fc.commander.plan.gave_up
    assert flight.plant.sim.state[2] == 0.0  # on the floor
    assert hover_error(rows) < 0.02
    assert max(r[6] for r in rows) < math.radians(10.0)


def test_sih_plant_with_a_mismatched_fc_model():
    """What a wrong model does on the SIH quad-x plant, documented.

    px4-quad-x (the same motor order and spins, but 1.5 kg and the iris's rotors): it flies and lands;
    the altitude PD has no integral, so the thrust it computes for 1.5 kg holds the 1 kg vehicle about
    12 cm high. paper-plus (a "+" layout whose rotor 2 spins the other way): roll, pitch and yaw reach
    the wrong motors, it flips over at once and the run ends when no landing comes (motors off).
    """
    flight, rows = fly(HOVER + SIH_PLANT + ["fc.vehicle=px4-quad-x"])
    assert flight.fc.fc.commander.done and not flight.fc.fc.commander.plan.gave_up
    assert flight.plant.sim.state[2] == 0.0
    hold = [r for r in rows if r[1] == "hold_before"][-100:]
    offset = np.mean([r[3][2] - r[2][2] for r in hold])  # reference below the vehicle: it flies high
    assert 0.08 < offset < 0.2

    flight, rows = fly(HOVER + SIH_PLANT + ["fc.vehicle=paper-plus"])
    assert max(r[6] for r in rows) > math.radians(90.0)  # lost: upside down
    assert flight.fc.fc.commander.plan.gave_up


# ---------------------------------------------------------------------------------------- heading


def test_take_off_keeps_the_heading_the_vehicle_has():
    """A plant starting at 90 deg (east): take-off and holds stay at ~90 deg, without a yaw transient."""
    flight, rows = fly(HOVER + ["plant.initial.yaw_deg=90"])
    assert flight.fc.fc.commander.done
    yaws = [math.degrees(r[4]) for r in rows]
    assert min(yaws) > 88.0 and max(yaws) < 92.0
    flown = [r for r in rows if r[1] not in ("preflight", "spinup")]
    assert all(math.degrees(r[5]) == pytest.approx(90.0, abs=1.0) for r in flown)  # the target, latched
    assert len({r[5] for r in flown}) == 1


def test_take_off_keeps_a_heading_across_the_wrap():
    flight, rows = fly(HOVER + ["plant.initial.yaw_deg=180"])
    assert flight.fc.fc.commander.done
    assert all(abs(math.remainder(r[4] - math.pi, math.tau)) < math.radians(2.0) for r in rows)


@pytest.mark.parametrize("start_deg", [0.0, 90.0])
def test_an_explicit_yaw_deg_still_wins(start_deg):
    flight, rows = fly(HOVER + ["flight.yaw_deg=30", f"plant.initial.yaw_deg={start_deg}"])
    assert flight.fc.fc.commander.done
    hold = [r for r in rows if r[1] == "hold_before"]
    assert math.degrees(hold[-1][4]) == pytest.approx(30.0, abs=1.0)
    assert all(r[5] == pytest.approx(math.radians(30.0)) for r in rows)


def test_ground_station_take_off_and_hold_keep_the_heading_and_yaw_parameters_still_work():
    st = Station("plant.initial.yaw_deg=90", *NO_YAW)
    st.take_off()  # NAV_TAKEOFF with param4 NaN: keep the heading it has
    st.run(3.0)
    yaw = euler_from_quat(st.truth[6:10])[2]
    assert math.degrees(yaw) == pytest.approx(90.0, abs=2.0)
    assert math.degrees(st.commander.yaw) == pytest.approx(90.0, abs=1.0)
    # DO_REPOSITION with a yaw (param4, deg) and no position (stay): turns to it; Hold afterwards keeps it
    assert st.command(mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, 45.0, math.nan, math.nan, math.nan) == \
        mavlink.MAV_RESULT_ACCEPTED
    st.run(8.0)
    assert st.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3) == mavlink.MAV_RESULT_ACCEPTED  # AUTO_LOITER
    st.run(3.0)
    assert math.degrees(euler_from_quat(st.truth[6:10])[2]) == pytest.approx(45.0, abs=2.0)
    # land, disarm, re-arm and take off again with no yaw: the heading it has now (45 deg)
    assert st.command(mavlink.MAV_CMD_NAV_LAND, *NAN7) == mavlink.MAV_RESULT_ACCEPTED
    assert st.run(30.0, until=lambda: not st.commander.armed)
    st.take_off()
    assert math.degrees(st.commander.yaw) == pytest.approx(45.0, abs=2.0)
    # an explicit NAV_TAKEOFF yaw (param4) is taken
    assert st.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, -60.0, math.nan, math.nan, math.nan) == \
        mavlink.MAV_RESULT_ACCEPTED
    st.run(5.0)
    assert math.degrees(euler_from_quat(st.truth[6:10])[2]) == pytest.approx(-60.0, abs=2.0)


def test_yaw_deg_defaults_to_none_and_is_range_checked():
    fc = make_flight_computer(read_scenario("paper-case1", NO_YAW))
    assert fc.commander.plan.cfg.yaw_deg is None and not fc.commander.yaw_given
    assert make_flight_computer(read_scenario("paper-case1")).commander.plan.cfg.yaw_deg == 0.0  # the paper's own
    with pytest.raises(ConfigError, match=r"flight.yaw_deg: must be <= 180"):
        make_flight_computer(read_scenario("paper-case1", ["flight.yaw_deg=200"]))
    with pytest.raises(ConfigError, match=r"flight.yaw_deg: .*must be a number"):
        make_flight_computer(read_scenario("paper-case1", ["flight.yaw_deg=east"]))
