"""Vehicle and plant configuration refusals name the key and the reason."""

import pytest
import yaml

from quadsitl.common.config import ConfigError
from quadsitl.common.scenario import apply_override, read_scenario
from quadsitl.plant.config import build_plant_config
from quadsitl.common.vehicle import load_vehicle
from tests.procs import ROOT


def write_vehicle(tmp_path, **changes):
    data = yaml.safe_load((ROOT / "common" / "vehicles" / "paper-plus.yaml").read_text())
    for k, v in changes.items():
        if v is None:
            del data[k]
        else:
            data[k] = v
    p = tmp_path / "v.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_builtin_vehicles_load():
    paper = load_vehicle("paper-plus")
    assert paper.mass_kg == 1.0 and len(paper.rotors) == 4
    quad = load_vehicle("px4-quad-x")
    assert [r.spin for r in quad.rotors] == ["ccw", "ccw", "cw", "cw"]
    assert quad.rotors[0].position_frd_m[0] > 0 and quad.rotors[0].position_frd_m[1] > 0  # motor 1 front right


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"mass_kg": -1.0}, r"mass_kg: must be > 0.0, got -1.0"),
        ({"mass_kg": None}, r"mass_kg: missing key"),
        ({"wingspan_m": 2.0}, r"wingspan_m: unknown key"),
        ({"mass_kg": "heavy"}, r"mass_kg: must be a number"),
        ({"mass_kg": 5.0}, r"maximum thrust 28.27 N does not exceed the weight 49.05 N"),
        ({"inertia_kgm2": [0.01, 0.01, 0.5]}, r"triangle inequality"),
        ({"rotors": [{"position_frd_m": [0.2, 0, 0], "spin": "ccw"}]}, r"at least 3 rotors"),
        ({"rotors": [{"position_frd_m": [0.2, 0, 0], "spin": "left"}] * 4}, r"rotors\[0\].spin: must be one of 'ccw', 'cw'"),
        ({"max_rotor_speed_rad_s": float("nan")}, r"max_rotor_speed_rad_s: must be a finite number"),
    ],
)
def test_bad_vehicle_is_refused_with_key_and_reason(tmp_path, changes, message):
    with pytest.raises(ConfigError, match=message):
        load_vehicle(write_vehicle(tmp_path, **changes))


def test_bad_plant_sections_are_refused():
    with pytest.raises(ConfigError, match=r"frame_rate_hz: 400 Hz does not divide physics_rate_hz 1000 Hz"):
        build_plant_config({"frame_rate_hz": 400})
    with pytest.raises(ConfigError, match=r"plant.sensors.imu.noise: unknown key"):
        build_plant_config({"sensors": {"imu": {"noise": 1}}})
    with pytest.raises(ConfigError, match=r"plant.link_impairments.loss_probability: must be <= 0.5"):
        build_plant_config({"link_impairments": {"loss_probability": 0.9}})
    with pytest.raises(ConfigError, match=r"initial.position_ned_m: p_d must be <= 0"):
        build_plant_config({"initial": {"position_ned_m": [0, 0, 1]}})


def test_scenarios_and_overrides(tmp_path):
    s = read_scenario("paper-case1", ["plant.disturbances.0.bound_L=2.0", "plant.physics_rate_hz=500"])
    assert s["plant"]["disturbances"][0]["bound_L"] == 2.0
    assert build_plant_config(s["plant"]).physics_rate_hz == 500
    bad = tmp_path / "bad.yaml"
    bad.write_text("plant: {}\nautopilot: {}\n")
    with pytest.raises(ConfigError, match=r"autopilot: unknown section"):
        read_scenario(bad)
    with pytest.raises(ConfigError, match=r"no such file and not a shipped scenario"):
        read_scenario(tmp_path / "missing.yaml")
    with pytest.raises(ConfigError, match=r"expected KEY=VALUE"):
        apply_override({}, "novalue")
    (tmp_path / "syntax.yaml").write_text("plant: [\n")
    with pytest.raises(ConfigError, match=r"not valid YAML"):
        read_scenario(tmp_path / "syntax.yaml")
