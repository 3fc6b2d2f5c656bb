"""Issue 11: what PX4 users do with MAVSDK-Python 3.x (gRPC, `from mavsdk import System`) and with MAVSDK 4 (the
native binding), against `quadsitl up`.

Each flow is written once (tests/mavsdk3_flows.py) and flown by both clients: MAVSDK 3 in its own venv
(tests/mavsdk3_env.py) with its own mavsdk_server, MAVSDK 4 in this environment (tests/mavsdk4_flows.py), each a
real client over real UDP to the gcs bridge; each prints what it saw and is judged here. Realtime: conditions
are waited on with generous timeouts, nothing asserts on speed.
"""

import json
import subprocess
import sys

import pytest

from quadsitl.fc.params import PARAMS
from tests.mavsdk3_env import python
from tests.procs import ROOT, Up, free_port


def run_flows(up: Up, *flows: str, timeout_s: float = 400.0, client: str = "mavsdk3") -> dict:
    """Fly `flows` with MAVSDK-Python 3 (its venv, tests/mavsdk3_flows.py) or MAVSDK 4 (this environment,
    tests/mavsdk4_flows.py: the same flows through MAVSDK 4's plugins); each flow's report by name."""
    if client == "mavsdk3":
        cmd = [str(python()), str(ROOT / "tests" / "mavsdk3_flows.py"), str(up.mavsdk), str(free_port(1))]
    else:
        cmd = [sys.executable, str(ROOT / "tests" / "mavsdk4_flows.py"), str(up.mavsdk)]
    done = subprocess.run([*cmd, *flows], capture_output=True, text=True, timeout=timeout_s)
    results = {}
    for line in done.stdout.splitlines():
        if line.startswith("{"):
            r = json.loads(line)
            results[r["flow"]] = r
    missing = [f for f in flows if f not in results]
    assert not missing, f"flows {missing} printed nothing (rc {done.returncode}):\n{done.stderr[-3000:]}"
    for f in flows:
        assert not results[f]["error"], f"{f}: {results[f]['error']}\n{done.stderr[-2000:]}"
    return results


CLIENTS = ("mavsdk3", "mavsdk4")


@pytest.fixture(scope="module")
def ups(up):
    """The vehicle each client flies: the module's one `quadsitl up`, in turn. (Each on its own `up`, at once,
    halved the wall time but starved this 2-core machine: two realtime stacks and two clients stalled a plant
    100 ms, and the fc's IMU-loss failsafe ended a flight.)"""
    return {c: up for c in CLIENTS}


def fly_both(ups: dict, *flows: str) -> dict:
    """The same flows by each client in turn: {client: {flow: report}}."""
    return {c: run_flows(ups[c], *flows, client=c) for c in CLIENTS}


def test_info_params_and_telemetry(ups):
    for client, r in fly_both(ups, "info", "params", "telemetry").items():
        assert r["info"]["flight_sw"] == [1, 15, 0], client  # AUTOPILOT_VERSION: reads as PX4 1.15.0
        p = r["params"]
        assert p["before"] == 5.0 and p["after"] == 4.0 and p["count"] == len(PARAMS), (client, p)
        assert p["refused"].startswith("ParamError"), (client, p)  # 1e6 m/s: the fc answers the old value
        t = r["telemetry"]
        assert abs(t["accel_frd"][2] + 9.81) < 0.5, (client, t)  # HIGHRES_IMU at rest: gravity along body down
        assert 90.0 < t["battery_remaining_percent"] <= 100.0 and 14.4 < t["battery_voltage_v"] < 16.3, (client, t)
        assert t["global_ok"] and t["home_ok"] and t["armable"], (client, t)


def test_mission_with_speeds_download_progress_and_return(ups):
    for client, r in fly_both(ups, "mission").items():
        m = r["mission"]
        assert m["uploaded"] == 3 and m["downloaded"] == 3, (client, m)
        assert m["download_speeds"] == [2.0, 1.0, 2.0], (client, m)  # MAVSDK reads its DO_CHANGE_SPEED items back
        assert m["progress"][-1] == [3, 3] and m["finished"], (client, m)
        # MAVSDK's speed_m_s is the speed after its item (it sends DO_CHANGE_SPEED after the waypoint), as PX4
        # flies it: the first leg at the default (10 m within MPC_ACC_HOR 3 and MPC_JERK_AUTO 4 peaks at 4 m/s),
        # the second at item 0's 2 m/s, the third at item 1's 1 m/s
        first, second, third = m["max_speed_per_leg"]
        assert 3.6 < first < 4.3 and 1.8 < second < 2.1 and 0.9 < third < 1.08, (client, m["max_speed_per_leg"])


def test_goto_orbit_and_return_to_launch(ups):
    for client, r in fly_both(ups, "goto_rtl").items():
        g = r["goto_rtl"]
        lo, hi = g["orbit_radius"]
        assert 4.7 < lo and hi < 5.3, (client, g)  # Action.do_orbit: radius 5 m (degE7 telemetry, about 1 cm)
        low, high = g["orbit_height"]
        assert 3.7 < low and high < 4.3, (client, g)  # the centre's altitude, given AMSL (MAVSDK marks it relative)
        assert g["ok"] and g["home_miss_m"] < 1.0, (client, g)  # landed at home (the estimate's GPS-grade noise)


def test_gps_failure_injection_and_the_failsafe(tmp_path):
    for client in CLIENTS:  # each on a fresh vehicle: the failure stays injected
        (tmp_path / client).mkdir()
        u = Up(tmp_path / client, "--set", "plant.sensors.odometry.enabled=false")  # GPS the only position source
        try:
            g = run_flows(u, "gps_failure", client=client)["gps_failure"]
        finally:
            u.stop()
        assert any("GPS" in t for t in g["texts"]), (client, g)
        assert "LAND" in g["modes"], (client, g)


def test_offboard_position_velocity_then_hold_velocities_and_attitude(ups):
    for client, r in fly_both(ups, "offboard").items():
        o = r["offboard"]
        assert o["hold_speed"] > 2.5 and o["hold_stop_m"] < 5.0, (client, o)  # stops from the vehicle, not 50 m on
        vn, ve, _ = o["velocity_ned"]
        assert abs(ve - 1.0) < 0.1 and abs(vn) < 0.1, (client, o)  # within 10 % of the commanded 1 m/s east
        vn, ve, _ = o["velocity_body"]
        assert abs(vn + 1.0) < 0.1 and abs(ve) < 0.1, (client, o)  # 1 m/s backwards at heading 0: south
        assert 0.3 < o["hover_thrust"] < 0.4, (client, o)  # MPC_THR_HOVER from the model (paper-plus: 0.347)
        roll, pitch = o["attitude_deg"]
        assert abs(pitch - 3.0) < 1.0 and abs(roll) < 1.0, (client, o)
        speed, turn = o["circle"]  # flies the commanded velocities within 10 %: 5 m/s, turning at 30 deg/s
        assert abs(speed - 5.0) < 0.5 and abs(turn - 30.0) < 3.0, (client, o)


def test_qgroundcontrol_plan_with_fence_and_rally_and_the_geofence_plugin(ups):
    for client, r in fly_both(ups, "plan_and_fence").items():
        g = r["plan_and_fence"]
        assert g["imported"] == [4, 5, 2], (client, g)  # 4 items; a circle and a 4-vertex polygon; 2 rally points
        assert g["downloaded"] == g["imported"], (client, g)
        assert g["geofence_back"] == [1, 1, 4], (client, g)
        assert g["cleared"] == 0, (client, g)
