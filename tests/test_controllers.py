"""Issue 15: the controller interface (fc/controllers), its built-ins and a user's class from outside the package.

Flights are in-process lockstep (tools/inprocess.py Station, tools/fly.py flight_metrics): deterministic."""

import math
import subprocess
import sys

import pytest

from quadsitl.common.config import ConfigError
from quadsitl.common.scenario import read_scenario
from quadsitl.fc.core import make_flight_computer
from tests.procs import ROOT
from quadsitl.tools.fly import flight_metrics
from quadsitl.tools.inprocess import Station

BUILT_INS = ("smc", "px4-pid", "se3")
USER = "examples.my_controller:MyController"
SHORT = [  # the paper's cubic form over 20 m in 15 s with the Case I disturbance: about 30 s of flight
    "flight.trajectory.type=cubic", "flight.trajectory.duration_s=15", "flight.trajectory.to_ned_m=[20, 5, 0]",
    "flight.takeoff_duration_s=3", "flight.hold_before_s=1", "flight.hold_after_s=1", "flight.land_duration_s=3",
]


@pytest.mark.parametrize("name", [*BUILT_INS, USER])
def test_hover_then_a_five_metre_position_step(name):
    st = Station(f"fc.controller={name}")
    assert st.flight.fc.fc.controller_name == name
    st.take_off()
    hover: list[float] = []
    st.run(3.0, until=lambda: hover.append(math.dist(st.truth[0:3], st.commander.ref.pos)) and False)
    assert max(hover) < 0.3, (name, max(hover))  # holds its take-off point (the paper's disturbance is on)
    here = tuple(st.truth[0:3])
    target = (here[0] + 5.0, here[1], here[2])
    st.start_offboard((1, 0x09F8, *target, 0, 0, 0, 0, 0, 0, 0.0, 0.0))
    north: list[float] = []
    st.run(10.0, until=lambda: north.append(st.truth[0]) and False)
    assert math.dist(st.truth[0:3], target) < 0.05, (name, tuple(st.truth[0:3]), target)  # got there and stays
    assert max(north) - target[0] < 0.5, (name, max(north) - target[0])  # no large overshoot (px4-pid: 0.32 m)


@pytest.mark.parametrize("name", BUILT_INS)
def test_each_built_in_tracks_the_papers_cubic_under_its_disturbance(name):
    m, _ = flight_metrics("paper-case1", [*SHORT, f"fc.controller={name}"], 0)
    assert not m["diverged"] and m["tracking_rms_m"]["horizontal"] < 0.05, (name, m["tracking_rms_m"])


def test_smc_is_the_default_and_unchanged():
    default, _ = flight_metrics("paper-case1", SHORT, 0)
    named, _ = flight_metrics("paper-case1", [*SHORT, "fc.controller=smc"], 0)
    assert default["tracking"] == named["tracking"] and default["controller"] == "smc"


def test_a_user_class_declares_its_own_parameters():
    fc = make_flight_computer(read_scenario("paper-case1", [f"fc.controller={USER}", "fc.params.MY_POS_KP=5"]))
    assert fc.params["MY_POS_KP"] == 5.0 and fc.controller.kp == 5.0
    fc.set_param("MY_POS_KP", 6.0)  # a live change reaches the controller, as a PARAM_SET does
    assert fc.controller.kp == 6.0
    assert fc.params.schema[-4].name == "MY_POS_KP"  # after the fc's own: PARAM_VALUE indices stay stable
    with pytest.raises(ConfigError, match="MY_POS_KP: 1e\\+06 is outside"):
        fc.set_param("MY_POS_KP", 1e6)


BROKEN = {
    "NoUpdate": ("class NoUpdate:\n    def __init__(self, model, params): pass\n", "has no update"),
    "WrongShape": ("class WrongShape:\n    def __init__(self, model, params): pass\n"
                   "    def update(self, e, r, dt): return 1.0\n", "must return \\(thrust_n, torque_frd_nm"),
    "ShortTorque": ("class ShortTorque:\n    def __init__(self, model, params): pass\n"
                    "    def update(self, e, r, dt): return 9.8, (0.0, 0.0)\n", "torque_frd_nm must be 3 numbers"),
    "Raises": ("class Raises:\n    def __init__(self, model, params): pass\n"
               "    def update(self, e, r, dt): return 1 / 0\n", "Raises raised ZeroDivisionError at start-up"),
    "RaisesInInit": ("class RaisesInInit:\n    def __init__(self, model, params): raise KeyError('MY_GAIN')\n"
                     "    def update(self, e, r, dt): return 9.8, (0, 0, 0)\n", "RaisesInInit raised KeyError"),
    "NotFinite": ("class NotFinite:\n    def __init__(self, model, params): pass\n"
                  "    def update(self, e, r, dt): return float('nan'), (0, 0, 0)\n", "non-finite command"),
    "BadParams": ("class BadParams:\n    PARAMS = ('MY_GAIN',)\n    def __init__(self, model, params): pass\n"
                  "    def update(self, e, r, dt): return 9.8, (0, 0, 0)\n", "PARAMS must be a tuple of quadsitl.fc.params.Param"),
}


@pytest.mark.parametrize("cls", BROKEN)
def test_a_broken_user_class_is_refused_at_start_up_with_its_name_and_the_reason(tmp_path, cls):
    source, reason = BROKEN[cls]
    path = tmp_path / "broken.py"
    path.write_text(source)
    with pytest.raises(ConfigError, match=f"fc.controller: .*broken.py:{cls}.*{reason}"):
        make_flight_computer(read_scenario("paper-case1", [f"fc.controller={path}:{cls}"]))


@pytest.mark.parametrize("spec, reason", [
    ("pid", "neither a built-in"), ("examples.nowhere:X", "no module examples.nowhere"),
    ("examples.my_controller:Nope", "has no Nope"), ("examples.my_controller:G", "G is not a class"),
])
def test_a_controller_that_is_not_there_is_refused(spec, reason):
    with pytest.raises(ConfigError, match=reason):
        make_flight_computer(read_scenario("paper-case1", [f"fc.controller={spec}"]))


def test_a_controller_that_fails_mid_flight_flies_its_last_good_command(tmp_path, caplog):
    path = tmp_path / "flaky.py"
    path.write_text("from quadsitl.fc.controllers.se3 import Se3Controller\n"
                    "class Flaky(Se3Controller):\n"
                    "    ticks = 0\n"
                    "    def update(self, e, r, dt):\n"
                    "        Flaky.ticks += 1\n"
                    "        if Flaky.ticks % 50 == 0:\n"
                    "            raise RuntimeError('every 50th tick')\n"
                    "        return super().update(e, r, dt)\n")
    m, _ = flight_metrics("paper-case1", [f"fc.controller={path}:Flaky"], 0)
    assert not m["diverged"] and m["tracking_rms_m"]["horizontal"] < 0.05
    assert any("every 50th tick" in r.getMessage() and "the last good command stands" in r.getMessage()
               for r in caplog.records)


def test_quadsitl_fly_flies_the_example_from_the_repository_folder(tmp_path):
    """As the README shows it: a user's class by import path, found from the folder quadsitl runs in."""
    done = subprocess.run([sys.executable, "-m", "quadsitl.tools.cli", "fly", "paper-case1", "--in-process", "--out",
                           str(tmp_path / "run"), "--set", f"fc.controller={USER}"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "tracking error, horizontal" in done.stdout and "my_controller" in (tmp_path / "run" / "flight.log").read_text()


def test_a_sweep_across_controllers_reports_them_side_by_side(tmp_path):
    from quadsitl.tools.compare import compare
    from quadsitl.tools.sweep import read_rows
    from quadsitl.tools.sweep import Axis

    out = tmp_path / "cmp"
    results = compare("paper-case1", ["smc", "se3"], [Axis.parse("smc.rho=1.2"),
                                                      Axis.parse("plant.timing.latency_s=0,0.04")], out, SHORT, workers=2)
    rows = read_rows(out / "results.csv")
    assert sorted((r["fc.controller"], r["plant.timing.latency_s"]) for r in rows) == [
        ("se3", "0.0"), ("se3", "0.04"), ("smc", "0.0"), ("smc", "0.04")]
    by = {(r["fc.controller"], float(r["plant.timing.latency_s"])): r for r in rows}
    assert by[("se3", 0.0)]["tracking_rms_m"] != by[("smc", 0.0)]["tracking_rms_m"]  # each flew its own controller
    assert float(by[("smc", 0.04)]["tracking_rms_m"]) < 0.05 and by[("se3", 0.04)]["diverged"] == "True"
    summary = (out / "summary.md").read_text()
    assert "| smc | 1.2 | 0, 0.04 | - | - |" in summary and "| se3 | 1.2 | 0 | - | 0.04 |" in summary, summary
    assert (out / "controllers_smc_rho__plant_timing_latency_s.png").stat().st_size > 10_000
    assert set(results) == {"smc", "se3"} and (out / "se3" / "results.csv").exists()
    # `quadsitl report` rebuilds the comparison from the folders alone
    from quadsitl.tools.report import report
    from quadsitl.tools.runs import describe

    (out / "controllers_smc_rho__plant_timing_latency_s.png").unlink()
    (out / "summary.md").write_text("")
    printed = []
    report(str(out), echo=printed.append)
    assert (out / "summary.md").read_text() == summary and printed == [summary]
    assert (out / "controllers_smc_rho__plant_timing_latency_s.png").stat().st_size > 10_000
    info = describe(out)
    assert info.kind == "compare" and info.scenario == "paper-case1" and info.outcome == "4 points, 0 failed", info


def test_a_sweep_names_an_unknown_controller_before_it_starts(tmp_path):
    done = subprocess.run([sys.executable, "-m", "quadsitl.tools.cli", "sweep", "paper-case1", "--vary", "fc.controller=smc,lqr",
                           "--vary", "smc.rho=1.2", "--out", str(tmp_path / "s")], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 2 and "fc.controller: 'lqr' is neither a built-in" in done.stderr, done.stderr
    assert not (tmp_path / "s").exists()


def test_a_controller_that_keeps_failing_hands_over_to_smc_and_lands(tmp_path):
    path = tmp_path / "dies.py"
    path.write_text("from quadsitl.fc.controllers.se3 import Se3Controller\n"
                    "class Dies(Se3Controller):\n"
                    "    ticks = 0\n"
                    "    def update(self, e, r, dt):\n"
                    "        Dies.ticks += 1\n"
                    "        if Dies.ticks > 3000:\n"
                    "            raise RuntimeError('gone')\n"
                    "        return super().update(e, r, dt)\n")
    st = Station(f"fc.controller={path}:Dies")
    st.take_off()
    fc = st.flight.fc.fc
    assert fc.controller_name.endswith(":Dies")
    st.run(30.0, until=lambda: st.commander.landed_state == 1)  # MAV_LANDED_STATE_ON_GROUND
    assert fc.controller_name == "smc" and st.commander.landed_state == 1
    assert "Controller failed: flying smc, landing" in st.texts(), st.texts()


def test_a_user_class_as_a_dataclass_in_a_file_loads(tmp_path):
    path = tmp_path / "dc.py"
    path.write_text("from __future__ import annotations\n"
                    "from dataclasses import dataclass, field\n"
                    "from quadsitl.fc.controllers.se3 import Se3Controller\n"
                    "@dataclass\n"
                    "class Gains:\n"
                    "    k: float = 1.0\n"
                    "class WithDataclass(Se3Controller):\n"
                    "    gains = Gains()\n")
    fc = make_flight_computer(read_scenario("paper-case1", [f"fc.controller={path}:WithDataclass"]))
    assert type(fc.controller).__name__ == "WithDataclass"


@pytest.mark.parametrize("param, reason", [
    ('Param("MY_GAIN_É", "float", 1.0, 0.0, 2.0, "", "x")', "1 to 16 ASCII"),
    ('Param("MY_GAIN", "float", 5.0, 0.0, 2.0, "", "x")', "within \\[lo, hi\\]"),
    ('Param("MY_GAIN", "bool", 1.0, 0.0, 2.0, "", "x")', "kind must be float or int"),
    ('Param("SMC_RHO", "float", 1.0, 0.0, 2.0, "", "x")', "SMC_RHO is the fc's own already"),
])
def test_a_user_parameter_that_cannot_join_the_table_is_refused(tmp_path, param, reason):
    path = tmp_path / "p.py"
    path.write_text("from quadsitl.fc.params import Param\nfrom quadsitl.fc.controllers.se3 import Se3Controller\n"
                    f"class P(Se3Controller):\n    PARAMS = ({param},)\n")
    with pytest.raises(ConfigError, match=reason):
        make_flight_computer(read_scenario("paper-case1", [f"fc.controller={path}:P"]))


def test_a_live_change_the_controller_refuses_keeps_the_old_value(tmp_path):
    path = tmp_path / "picky.py"
    path.write_text("from quadsitl.fc.params import Param\nfrom quadsitl.fc.controllers.se3 import Se3Controller\n"
                    "class Picky(Se3Controller):\n"
                    "    PARAMS = (Param('PICKY_K', 'float', 1.0, 0.0, 10.0, '', 'x'),)\n"
                    "    def set_params(self, p):\n"
                    "        if p['PICKY_K'] > 5: raise ValueError('too stiff')\n"
                    "        super().set_params(p)\n")
    fc = make_flight_computer(read_scenario("paper-case1", [f"fc.controller={path}:Picky"]))
    with pytest.raises(ConfigError, match="PICKY_K: .*refused 7.0: ValueError: too stiff"):
        fc.set_param("PICKY_K", 7.0)
    assert fc.params["PICKY_K"] == 1.0


def test_a_gain_check_that_answers_nonsense_is_refused_at_start_up(tmp_path):
    path = tmp_path / "g.py"
    path.write_text("from quadsitl.fc.controllers.se3 import Se3Controller\n"
                    "class G(Se3Controller):\n    def gain_check(self): return 'fine'\n")
    with pytest.raises(ConfigError, match="gain_check must return a GainVerdict"):
        make_flight_computer(read_scenario("paper-case1", [f"fc.controller={path}:G"]))


def test_px4_pid_uses_px4s_unit_torques_for_this_airframe():
    """PX4's allocation normalization on paper-plus's '+': a unit roll command drives each roll rotor by 1/sqrt(2)."""
    from quadsitl.common.vehicle import load_vehicle
    from quadsitl.fc.controllers.px4_pid import px4_unit_torques

    v = load_vehicle("paper-plus")
    f_max = v.thrust_coefficient_n_per_rad2_s2 * v.max_rotor_speed_rad_s ** 2
    roll, pitch, yaw = px4_unit_torques(v.allocation_matrix(), f_max)
    assert roll == pytest.approx(2 * 0.255 * f_max / math.sqrt(2)) and pitch == pytest.approx(roll)
    km = v.torque_coefficient_nm_per_rad2_s2 / v.thrust_coefficient_n_per_rad2_s2
    assert yaw == pytest.approx(4 * km * f_max)  # every rotor at full differential


def test_a_failed_tick_flies_exactly_the_previous_command(tmp_path):
    from quadsitl.fc.flight import Setpoint
    from quadsitl.fc.trajectory import hold

    path = tmp_path / "once.py"
    path.write_text("from quadsitl.fc.controllers.se3 import Se3Controller\n"
                    "class Once(Se3Controller):\n"
                    "    fail = False\n"
                    "    def update(self, e, r, dt):\n"
                    "        if Once.fail: raise RuntimeError('now')\n"
                    "        return super().update(e, r, dt)\n")
    fc = make_flight_computer(read_scenario("paper-case1", [f"fc.controller={path}:Once"]))
    from quadsitl.fc.estimator import Estimate

    est = Estimate(0, (0.1, 0.0, -5.0), (0.2, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.1, 0.0), True)
    sp = Setpoint("hold", True, hold((0.0, 0.0, -5.0)), 0.0, -1.0)
    good = fc._position_control(est, sp, 4000)
    type(fc.controller).fail = True
    held = fc._position_control(est._replace(position_ned=(3.0, 0.0, -5.0)), sp, 8000)
    assert held is good and fc._controller_faults == 1


def test_internals_that_are_not_numbers_are_refused_at_start_up(tmp_path):
    path = tmp_path / "odd.py"
    path.write_text("from quadsitl.fc.controllers.se3 import Se3Controller\n"
                    "class Odd(Se3Controller):\n"
                    "    def update(self, e, r, dt):\n"
                    "        f, t, _ = super().update(e, r, dt)\n"
                    "        return f, t, {'tilt_limited': [0, 1]}\n"
                    "class NanTilt(Se3Controller):\n"
                    "    def update(self, e, r, dt):\n"
                    "        f, t, _ = super().update(e, r, dt)\n"
                    "        return f, t, {'tilt_limited': float('nan')}\n")
    with pytest.raises(ConfigError, match="internals\\['tilt_limited'\\] must be a number"):
        make_flight_computer(read_scenario("paper-case1", [f"fc.controller={path}:Odd"]))
    with pytest.raises(ConfigError, match="internals\\['tilt_limited'\\] must be 0 or 1"):
        make_flight_computer(read_scenario("paper-case1", [f"fc.controller={path}:NanTilt"]))


def test_a_missing_dependency_of_a_user_module_is_named(tmp_path, monkeypatch):
    (tmp_path / "needs_dep.py").write_text("import quadsitl_no_such_dependency\nclass C: pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ConfigError, match="importing needs_dep raised ModuleNotFoundError: .*quadsitl_no_such_dependency"):
        make_flight_computer(read_scenario("paper-case1", ["fc.controller=needs_dep:C"]))


def test_the_adapter_passes_the_papers_law_through_unchanged():
    """smc through the interface gives the very ControlOutput of PaperController.update on the same inputs."""
    from quadsitl.fc.controller import PaperController
    from quadsitl.fc.controllers.interface import FlatReference
    from quadsitl.fc.estimator import Estimate
    from quadsitl.fc.trajectory import Reference

    fc = make_flight_computer(read_scenario("paper-case1"))
    law = PaperController(fc.vehicle.mass_kg, [float(v) for v in fc.vehicle.inertia_matrix.ravel()],
                          fc.params.controller_gains())
    est = Estimate(0, (0.3, -0.2, -4.8), (1.0, 0.5, -0.1), (0.99, 0.05, -0.08, 0.1), (0.1, -0.2, 0.05), True)
    ref = Reference((0.0, 0.0, -5.0), (1.2, 0.3, 0.0), (0.4, 0.0, 0.1), (-0.01, 0.02, 0.0), (0.001, 0.0, 0.0))
    assert fc.controller.update(est, FlatReference.of(ref, 0.3, 0.1), 0.004) == law.update(est, ref, 0.3, 0.1)


def test_a_user_module_importing_the_fc_by_its_bare_name_is_told_the_name_to_use(tmp_path):
    """From the repository folder `fc` is also reachable bare: a second copy whose Param fails every check.
    The loader refuses the import with the name to use (common/imports.py)."""
    path = tmp_path / "bare.py"
    path.write_text("from fc.controllers.se3 import Se3Controller\nclass Bare(Se3Controller):\n    pass\n")
    with pytest.raises(ConfigError, match=r"bare.py:Bare: importing .* raised ImportError: import quadsitl.fc, not fc"):
        make_flight_computer(read_scenario("paper-case1", [f"fc.controller={path}:Bare"]))
    # where `fc` is not reachable at all (an installed quadsitl, another folder), the message still says it
    done = subprocess.run([sys.executable, "-m", "quadsitl.tools.cli", "fly", "paper-case1", "--in-process",
                           "--set", f"fc.controller={path}:Bare"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 2 and "No module named 'fc'" in done.stderr, done.stderr
    assert "install under quadsitl: import quadsitl.fc)" in done.stderr, done.stderr
