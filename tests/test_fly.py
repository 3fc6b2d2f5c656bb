"""End to end: the closed loop in one process, and `quadsitl fly` as a user runs it."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from quadsitl.common.scenario import read_scenario
from tests.procs import ROOT
from quadsitl.tools.recorder import McapRecorder, read_mcap

SHORT = [  # the paper's cubic form over 20 m and 15 s, with short holds: about 30 s of flight
    "flight.trajectory.type=cubic", "flight.trajectory.duration_s=15", "flight.trajectory.to_ned_m=[20, 5, 0]",
    "flight.takeoff_duration_s=3", "flight.hold_before_s=1", "flight.hold_after_s=1", "flight.land_duration_s=3",
]


def quadsitl(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "quadsitl.tools.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def in_process(name, overrides=(), seed=1):
    from quadsitl.tools.inprocess import InProcessFlight

    flight = InProcessFlight.from_scenario(read_scenario(name, list(overrides)), seed)
    rows = []

    def record(f):
        s, r = f.plant.sim.state, f.fc.last
        if r.setpoint.phase == "trajectory":
            rows.append((r.setpoint.trajectory_time_s, s[0] - r.setpoint.ref.pos[0], s[1] - r.setpoint.ref.pos[1]))

    flight.run(200.0, record)
    return flight, np.array(rows)


def test_closed_loop_in_one_process_tracks_and_lands():
    flight, rows = in_process("paper-case1", SHORT)
    assert flight.fc.fc.commander.done  # landed and disarmed
    window = rows[rows[:, 0] >= 10.0]
    rms = np.sqrt(np.mean(window[:, 1] ** 2 + window[:, 2] ** 2))
    assert rms < 0.05
    assert flight.plant.sim.state[2] == 0.0  # on the floor


def test_case2_error_grows_without_bound():
    _, rows = in_process("paper-case2")
    err = np.hypot(rows[:, 1], rows[:, 2])
    assert err[-1] > 1.0
    thirds = np.array_split(err, 3)
    assert thirds[0].mean() < thirds[1].mean() < thirds[2].mean()  # still growing


def test_tilt_stays_within_the_limit_on_a_large_step():
    """A 60 m diagonal step in 6 s asks for more than pi/6 of total tilt; the limit holds it."""
    import math

    from quadsitl.tools.inprocess import InProcessFlight

    sc = read_scenario("paper-case1", ["flight.trajectory.type=cubic", "flight.trajectory.to_ned_m=[45, 45, 0]",
                                       "flight.trajectory.duration_s=6", "flight.hold_after_s=8"])
    flight = InProcessFlight.from_scenario(sc, 0)
    worst = [0.0]

    def record(f):
        q = f.plant.sim.state[6:10]
        worst[0] = max(worst[0], math.acos(1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2)))  # true tilt of body z

    flight.run(60.0, record)
    assert worst[0] <= math.pi / 6 + 0.03
    assert worst[0] > math.pi / 6 - 0.1  # it did need the limit


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fly") / "run"
    res = quadsitl("fly", "paper-case1", "--out", str(out), "--seed", "3", *sum((["--set", s] for s in SHORT), []))
    assert res.returncode == 0, res.stdout + res.stderr
    return out, res


def test_fly_writes_a_readable_mcap_metrics_and_figures(short_run):
    out, res = short_run
    assert "Hurwitz" in res.stdout
    m = json.loads((out / "metrics.json").read_text())
    tr = m["tracking"]
    line = next(x for x in res.stdout.splitlines() if "tracking error" in x)
    for figure in (tr["transient"]["peak_m"]["horizontal"], tr["steady"]["rms_m"]["horizontal"],
                   tr["whole"]["rms_m"]["horizontal"]):  # the summary line reads them from metrics.json
        assert f"{figure:.4f} m" in line
    assert tr["transient"]["peak_m"]["horizontal"] > tr["steady"]["peak_m"]["horizontal"]  # the cubic's start
    assert m["chattering"]["switching_rate_hz"]["x"] > 1.0 and m["chattering"]["actuator_activity_per_s"] > 0.0
    topics = {}
    for topic, t_ns, msg in read_mcap(out / "flight.mcap"):
        topics.setdefault(topic, []).append((t_ns, msg))
    for needed in ("/sim/plant_to_fc/HIL_SENSOR", "/sim/plant_to_fc/HIL_STATE_QUATERNION", "/sim/plant_to_fc/ODOMETRY",
                   "/sim/plant_to_fc/HIL_GPS", "/sim/plant_to_fc/DEBUG_VECT", "/sim/fc_to_plant/HIL_ACTUATOR_CONTROLS",
                   "/gcs/fc_to_gcs/ATTITUDE", "/gcs/fc_to_gcs/LOCAL_POSITION_NED",
                   "/gcs/fc_to_gcs/POSITION_TARGET_LOCAL_NED", "/fc/internals", "/plant/truth"):
        assert needed in topics, needed
    controls = topics["/sim/fc_to_plant/HIL_ACTUATOR_CONTROLS"]
    # every frame answered, stamped with the frame's own time
    assert all(t_ns == m["time_usec"] * 1000 for t_ns, m in controls)
    assert len(controls) >= len(topics["/sim/plant_to_fc/HIL_STATE_QUATERNION"]) - 1
    hs = topics["/sim/plant_to_fc/HIL_SENSOR"][0][1]
    assert hs["zacc"] == pytest.approx(-9.81, abs=0.5)
    gammas = [abs(m["x"]) for _, m in topics["/sim/plant_to_fc/DEBUG_VECT"] if m["name"] == "gamma"]
    assert gammas and max(gammas) <= 1.0 + 1e-6
    internals = topics["/fc/internals"][100][1]
    assert {"s_x", "e1_x", "e4_y", "sw_x", "roll_acc_cmd"} <= internals.keys()
    # schemas are JSON Schema, one per message type; Foxglove's well-known ones are the SDK's protobuf
    from mcap.reader import make_reader

    with open(out / "flight.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert {s.encoding for s in summary.schemas.values()} == {"jsonschema", "protobuf"}
    assert {s.name for s in summary.schemas.values() if s.encoding == "protobuf"} == {
        "foxglove.FrameTransform", "foxglove.PoseInFrame", "foxglove.LocationFix", "foxglove.SceneUpdate"}
    assert {c.message_encoding for c in summary.channels.values()} == {"json", "protobuf"}
    m = json.loads((out / "metrics.json").read_text())
    assert m["tracking_rms_m"]["horizontal"] < 0.05 and not m["diverged"]
    assert m["max_tilt_rad"] < 0.5236
    assert m["disturbance"]["max_abs_gamma_applied"] <= m["disturbance"]["bound_L"]
    for name in ("fig3_disturbance", "fig4_tracking", "fig5_zoom", "fig6_control", "tracking_error", "sliding_surface"):
        png = (out / f"{name}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def _tlog(path) -> tuple[dict[str, list], list[float]]:
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="common")
    messages: dict[str, list] = {}
    stamps = []
    while (m := log.recv_match()) is not None:
        messages.setdefault(m.get_type(), []).append(m)
        stamps.append(m._timestamp)
    return messages, stamps


def test_fly_writes_the_ground_link_and_the_sim_link_as_tlogs_that_pymavlink_reads(short_run):
    """flight.tlog: the telemetry a ground station would have heard, in pymavlink's format (MAVExplorer, MAVProxy
    and QGroundControl replay it); sim.tlog: the sim link, the same HIL_ACTUATOR_CONTROLS the MCAP has."""
    out, _ = short_run
    ground, stamps = _tlog(out / "flight.tlog")
    assert "BAD_DATA" not in ground
    assert {m.get_srcSystem() for m in ground["HEARTBEAT"]} == {1} and len(ground["HEARTBEAT"]) > 20
    mcap = sum(1 for topic, _, _ in read_mcap(out / "flight.mcap") if topic == "/gcs/fc_to_gcs/GLOBAL_POSITION_INT")
    positions = ground["GLOBAL_POSITION_INT"]
    assert len(positions) == mcap > 100
    assert max(m.relative_alt for m in positions) > 1500  # mm: the vehicle took off, as the ground saw it
    moved_m = (max(m.lat for m in positions) - min(m.lat for m in positions)) * 1e-7 * 111_000
    assert moved_m > 15.0, moved_m  # the 20 m trajectory north, on the map
    assert stamps == sorted(stamps) and 1.7e9 < stamps[0] and stamps[-1] - stamps[0] > 10.0  # Unix time, simulated span
    sim, stamps = _tlog(out / "sim.tlog")
    assert "BAD_DATA" not in sim
    mcap = sum(1 for topic, _, _ in read_mcap(out / "flight.mcap") if topic == "/sim/fc_to_plant/HIL_ACTUATOR_CONTROLS")
    assert len(sim["HIL_ACTUATOR_CONTROLS"]) == mcap > 1000 and len(sim["HIL_SENSOR"]) > 1000
    assert stamps == sorted(stamps) and 1.7e9 < stamps[0] and stamps[-1] - stamps[0] > 10.0


def _protobuf_messages(path) -> dict[str, list]:
    """The MCAP's protobuf channels decoded with the schemas stored in it, as Foxglove decodes them."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from mcap.reader import make_reader

    classes, out = {}, {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding != "protobuf":
                continue
            cls = classes.get(schema.name)
            if cls is None:
                pool = descriptor_pool.DescriptorPool()
                for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                    pool.Add(fd)
                cls = classes[schema.name] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            out.setdefault(channel.topic, []).append((message.log_time, cls.FromString(message.data)))
    return out


def test_the_mcap_has_foxglove_channels_and_the_shipped_layout_finds_its_topics(short_run):
    out, _ = short_run
    fox = _protobuf_messages(out / "flight.mcap")
    tf = fox["/tf"]
    assert {m.child_frame_id for _, m in tf} == {"vehicle", "vehicle_estimate"} and all(m.parent_frame_id == "world" for _, m in tf)
    truth = {}
    for topic, t, m in read_mcap(out / "flight.mcap"):
        if topic == "/plant/truth":
            truth[t] = m
    t, m = next((t, m) for t, m in tf if m.child_frame_id == "vehicle" and t > 5e9)
    p = truth[t]
    assert (m.translation.x, m.translation.y, m.translation.z) == pytest.approx((p["p_e"], p["p_n"], -p["p_d"]))
    from quadsitl.tools.foxglove_view import flu_to_enu

    q = flu_to_enu((p["q_w"], p["q_x"], p["q_y"], p["q_z"]))  # FRD -> NED turned into FLU -> ENU
    assert (m.rotation.w, m.rotation.x, m.rotation.y, m.rotation.z) == pytest.approx(q)
    # and that conversion is right: the body's forward axis in ENU is the NED forward axis with x and y swapped
    from quadsitl.common.rotation import rotate_body_to_ned

    fwd_ned = rotate_body_to_ned((p["q_w"], p["q_x"], p["q_y"], p["q_z"]), (1.0, 0.0, 0.0))
    fwd_enu = rotate_body_to_ned(q, (1.0, 0.0, 0.0))
    assert fwd_enu == pytest.approx((fwd_ned[1], fwd_ned[0], -fwd_ned[2]), abs=1e-9)
    fixes = [m for _, m in fox["/vehicle/location"]]
    assert len(fixes) > 50 and all(abs(f.latitude - 47.397742) < 0.01 and abs(f.longitude - 8.545594) < 0.01 for f in fixes)
    (_, path), = fox["/planned_path"]
    assert len(path.entities[0].lines[0].points) > 10 and len(fox["/reference"]) > 100
    layout = json.loads((ROOT / "tools" / "foxglove-layout.json").read_text())
    fields = next(m for topic, _, m in read_mcap(out / "flight.mcap") if topic == "/fc/internals")
    for panel in layout["configById"].values():
        for path_ in panel.get("paths", []):
            topic, _, field = path_["value"].partition(".")
            assert topic == "/fc/internals" and field in fields, path_["value"]
        for topic in panel.get("topics", {}):
            assert topic in fox, topic
    assert layout["configById"]["map!location"]["followTopic"] in fox


def test_same_seed_same_truth_and_metrics(short_run, tmp_path):
    out1, _ = short_run
    out2 = tmp_path / "again"
    res = quadsitl("fly", "paper-case1", "--out", str(out2), "--seed", "3", "--no-figures",
                   *sum((["--set", s] for s in SHORT), []))
    assert res.returncode == 0, res.stderr
    from quadsitl.tools.metrics import load_floats

    a, b = load_floats(out1 / "plant.cap", "plant/truth"), load_floats(out2 / "plant.cap", "plant/truth")
    assert a.t_us.size > 5000 and np.array_equal(a.t_us, b.t_us) and np.array_equal(a.values, b.values)
    ma, mb = (json.loads((o / "metrics.json").read_text()) for o in (out1, out2))
    ma.pop("wall"), mb.pop("wall")
    assert ma == mb


TIMING_FAULTS = ["plant.timing.loop_jitter=0.3", "plant.timing.latency_s=0.002", "plant.timing.latency_jitter_s=0.002",
                 "fc.timing.missed_tick_probability=0.05"]


def _truth_rows(mcap_path):
    return [(t_ns, msg) for topic, t_ns, msg in read_mcap(mcap_path) if topic == "/plant/truth"]


def test_in_process_flight_has_the_udp_flights_truth_and_metrics(tmp_path):
    """`fly --in-process` and the two-process UDP `fly`: paper-case1 with timing faults on, the same seed;
    the MCAPs' truth channels agree sample by sample and metrics.json agrees but for wall-clock figures."""
    outs = {}
    for how in ("udp", "in-process"):
        outs[how] = tmp_path / how
        res = quadsitl("fly", "paper-case1", "--seed", "7", "--out", str(outs[how]), "--no-figures",
                       *sum((["--set", s] for s in TIMING_FAULTS), []), *(["--in-process"] if how != "udp" else []))
        assert res.returncode == 0, res.stdout + res.stderr
    a, b = (_truth_rows(outs[h] / "flight.mcap") for h in ("udp", "in-process"))
    assert len(a) > 15_000 and a == b
    ma, mb = (json.loads((outs[h] / "metrics.json").read_text()) for h in ("udp", "in-process"))
    assert (ma["wall"]["processes"], mb["wall"]["processes"]) == (2, 1)
    assert ma["loop"]["skipped"] > 100  # the missed ticks happened, in both
    ma.pop("wall"), mb.pop("wall")
    assert ma == mb
    assert "flight done" in (outs["in-process"] / "flight.log").read_text()


def test_in_process_refuses_realtime(tmp_path):
    res = quadsitl("fly", "--in-process", "--realtime", "--out", str(tmp_path / "r"))
    assert res.returncode == 2 and "lockstep only" in res.stderr


def test_paper_gains_are_named_as_not_hurwitz(tmp_path):
    res = quadsitl("fly", "paper-gains", "--out", str(tmp_path / "g"), "--no-figures", *sum((["--set", s] for s in SHORT), []))
    assert res.returncode == 0
    assert "s^3 + 0.8 s^2 + 0.8 s + 0.8" in res.stdout and "NOT Hurwitz" in res.stdout
    assert "0.050+0.942j" in res.stdout


def test_bad_scenario_is_refused_before_anything_starts(tmp_path):
    res = quadsitl("fly", "paper-case1", "--out", str(tmp_path / "bad"), "--set", "flight.altitude_m=-3")
    assert res.returncode == 2
    assert "flight.altitude_m: must be > 0.2, got -3" in res.stderr
    res = quadsitl("fly", "paper-case1", "--set", "fc.params.SMC_RHO=.nan")
    assert res.returncode == 2 and "SMC_RHO: must be finite" in res.stderr


def test_truncated_mcap_reads_back_to_its_last_chunk(short_run, tmp_path):
    out, _ = short_run
    rec = McapRecorder(tmp_path / "full.mcap", [out / "plant.cap", out / "fc.cap"], flush_every=500)
    rec.finish()
    data = (tmp_path / "full.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 6 // 10])
    n = sum(1 for _ in read_mcap(cut, tolerate_truncation=True))
    assert 0.3 * rec.messages < n < rec.messages  # every complete chunk, and nothing past the cut
    with pytest.raises(Exception):
        list(read_mcap(cut))


def test_killed_fly_leaves_captures_that_rebuild_into_an_mcap(tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "quadsitl.tools.cli", "fly", "paper-case1", "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if (out / "plant.cap").exists() and (out / "plant.cap").stat().st_size > 2_000_000:
                break
            time.sleep(0.05)
        else:
            pytest.fail("the flight never got going")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    list(read_mcap(out / "flight.mcap", tolerate_truncation=True))  # the partial file reads without error
    res = quadsitl("mcap", str(out))
    assert res.returncode == 0, res.stdout
    from quadsitl.tools.metrics import load_floats

    truth = load_floats(out / "plant.cap", "plant/truth")
    rebuilt = sum(1 for topic, _, _ in read_mcap(out / "flight.mcap") if topic == "/plant/truth")
    assert rebuilt == truth.t_us.size > 1000


def test_fc_and_plant_over_tcp(tmp_path):
    """PX4's own transport: the plant listens on tcpin:, the fc connects with tcp:."""
    from tests.procs import Part

    plant = Part("plant", "--link", "tcpin:127.0.0.1:0", "--scenario", "paper-case1",
                 *sum((["--set", s] for s in SHORT), []))
    port = plant.port("tcpin")
    fc = subprocess.run([sys.executable, "-m", "quadsitl.tools.cli", "fc", "--scenario", "paper-case1", "--sim-link",
                         f"tcp:127.0.0.1:{port}", "--exit-when-done", *sum((["--set", s] for s in SHORT), [])],
                        cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert plant.stop() == 0
    assert fc.returncode == 0, fc.stderr
    assert "flight done" in fc.stderr and "bad_packets=0" in fc.stderr
    assert "controls=" in plant.stderr and "stale_controls=0" in plant.stderr


def test_realtime_flight_keeps_its_deadlines(tmp_path):
    out = tmp_path / "rt"
    quick = ["flight.trajectory.type=cubic", "flight.trajectory.duration_s=4", "flight.trajectory.to_ned_m=[0.5, 0, 0]",
             "flight.takeoff_duration_s=2", "flight.hold_before_s=0.5", "flight.hold_after_s=0.5",
             "flight.land_duration_s=2", "flight.arm_delay_s=0.2", "flight.altitude_m=2"]
    res = quadsitl("fly", "paper-case1", "--realtime", "--out", str(out), "--no-figures",
                   *sum((["--set", s] for s in quick), []), timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["clock"] == "realtime"
    assert 0.3 < m["wall"]["real_time_factor"] < 1.2  # paced to the wall clock, never ahead of it
    assert m["loop"]["ticks"] > 0.5 * 250 * m["sim_seconds"]  # most deadlines kept, even on a loaded machine
    assert m["tracking_max_m"]["horizontal"] < 0.3
    assert 7 in m["phases_reached"]  # landed
    assert m["wall"]["loop"]["period_err_p50_us"] < 2000


def test_loop_rate_sets_the_frame_rate_and_a_faster_loop_is_refused():
    from quadsitl.common.config import ConfigError
    from quadsitl.tools.fly import reconcile_rates

    sc = read_scenario("paper-case1", ["fc.params.LOOP_RATE=500"])
    reconcile_rates(sc)
    assert sc["plant"]["frame_rate_hz"] == 500
    sc = read_scenario("paper-case1", ["fc.params.LOOP_RATE=1000", "plant.frame_rate_hz=250"])
    with pytest.raises(ConfigError, match=r"fc.params.LOOP_RATE: 1000 Hz is faster than plant.frame_rate_hz 250 Hz"):
        reconcile_rates(sc)


def test_fly_at_500_hz(tmp_path):
    flight, rows = in_process("paper-case1", SHORT + ["fc.params.LOOP_RATE=500", "plant.frame_rate_hz=500"])
    assert flight.fc.stats.ticks > 0 and flight.plant.sim.cfg.frame_rate_hz == 500
    assert flight.fc.fc.commander.done


def test_paper_case1_full_trajectory_tracks_within_5_cm():
    """The paper's whole 60 s r(t) (249.6 m, peak 6.24 m/s), true position against reference."""

    flight, rows = in_process("paper-case1")
    window = rows[(rows[:, 0] >= 10.0) & (rows[:, 0] <= 60.0)]
    rms = float(np.sqrt(np.mean(window[:, 1] ** 2 + window[:, 2] ** 2)))
    assert rms <= 0.05, rms
    assert rows[:, 0].max() == pytest.approx(60.0, abs=0.01)


def test_truth_fed_controller_flies():
    flight, rows = in_process("paper-case1", SHORT + ["fc.params.EST_SOURCE=1"])
    assert flight.fc.fc.use_truth and flight.fc.fc.commander.done
    window = rows[rows[:, 0] >= 7.5]
    assert np.sqrt(np.mean(window[:, 1] ** 2 + window[:, 2] ** 2)) < 0.05


def test_flies_through_link_loss_duplication_and_reordering():
    faults = ["plant.link_impairments.loss_probability=0.2", "plant.link_impairments.duplicate_probability=0.1",
              "plant.link_impairments.reorder_probability=0.1"]
    flight, rows = in_process("paper-case1", SHORT + faults)
    imp = flight.plant.impair
    assert imp.lost > 1000 and imp.duplicated > 500 and imp.reordered > 500
    assert flight.fc.fc.commander.done  # lockstep never stalls: the frame marker is never dropped
    window = rows[rows[:, 0] >= 7.5]
    assert np.sqrt(np.mean(window[:, 1] ** 2 + window[:, 2] ** 2)) < 0.1
