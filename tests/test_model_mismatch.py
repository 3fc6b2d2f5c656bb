"""A model that is not the plant: fc.model scales the fc's vehicle model, plant.vehicle_scale the vehicle
flown; paper-mismatch flies Case I with both, with and without the thrust learnt in flight (MPC_USE_HTE)."""

import pytest

from quadsitl.common.config import ConfigError
from quadsitl.common.scenario import read_scenario
from quadsitl.fc.core import make_flight_computer
from quadsitl.plant.app import build_simulator
from quadsitl.tools.fly import flight_metrics


def test_the_scales_reach_only_their_own_side():
    sc = read_scenario("paper-case1", ["fc.model.mass_scale=1.2", "fc.model.inertia_scale=1.3",
                                       "fc.model.thrust_coefficient_scale=0.9",
                                       "plant.vehicle_scale.motor_time_constant_scale=2"])
    fc, sim = make_flight_computer(sc), build_simulator(None, sc, 0)
    base = build_simulator(None, read_scenario("paper-case1"), 0).vehicle
    assert fc.vehicle.mass_kg == pytest.approx(1.2 * base.mass_kg) and sim.vehicle.mass_kg == base.mass_kg
    assert fc.vehicle.inertia_kgm2 == pytest.approx(tuple(1.3 * i for i in base.inertia_kgm2))
    assert fc.controller.law.mass_kg == pytest.approx(1.2 * base.mass_kg)  # the controller flies the model
    assert fc.mixer.kf == pytest.approx(0.9 * base.thrust_coefficient_n_per_rad2_s2)
    assert sim.vehicle.motor_time_constant_up_s == pytest.approx(2 * base.motor_time_constant_up_s)
    assert fc.vehicle.motor_time_constant_up_s == base.motor_time_constant_up_s


@pytest.mark.parametrize("override,message", [
    ("fc.model.motor_time_constant_scale=2", "has no motor lag"),
    ("fc.model.mass_scale=-1", "mass_scale"),
    ("fc.model.mass_scale=4", "not a vehicle that flies"),
    ("plant.vehicle_scale.thrust_coefficient_scale=0.1", "plant.vehicle_scale"),
])
def test_a_bad_scale_is_refused_with_its_key(override, message):
    sc = read_scenario("paper-case1", [override])
    with pytest.raises(ConfigError, match=message):
        make_flight_computer(sc)
        build_simulator(None, sc, 0)


def test_paper_mismatch_without_and_with_the_thrust_learnt_in_flight():
    bare, _ = flight_metrics("paper-mismatch", ["fc.params.MPC_USE_HTE=0"], 0)
    learnt, _ = flight_metrics("paper-mismatch", [], 0)  # the scenario learns the thrust
    # eq. 17 with the model's mass and thrust: the vehicle climbs by 1.33 of what the PD asks, which has no
    # integral, and settles well above its reference; the horizontal model's G is off by as much
    assert bare["tracking_rms_m"]["z"] > 0.3 and bare["tracking_rms_m"]["horizontal"] > 0.05
    assert learnt["tracking_rms_m"]["z"] < 0.02 and learnt["tracking_rms_m"]["horizontal"] < 0.05
    assert not learnt["diverged"]
