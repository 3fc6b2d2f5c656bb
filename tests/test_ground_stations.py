"""Real ground-station clients against `quadsitl up` (plant, fc and bridge in realtime, real sockets):
MAVSDK (the PyPI binding, version 4) on UDP, MAVProxy over TCP, and a QGroundControl-style client
written from QGroundControl's documented connect sequence. Ports are picked free per run.

These run in realtime, so they wait on conditions with generous timeouts; nothing asserts on speed
except the QGroundControl connect budget the issue names (5 s, normally done in well under 1 s).
"""

import asyncio
import socket
import subprocess
import sys
import time

import pytest

from quadsitl.common.mav import codec, mavlink
from quadsitl.fc.commander import PX4_POSCTL
from quadsitl.fc.params import PARAMS
from tests.mavsdk3_flows import wait_for as _wait
from tests.procs import ROOT, MavProxy


def test_mavsdk_flies_take_off_offboard_land(up):
    pytest.importorskip("mavsdk")
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw, VelocityNedYaw
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async def fly():
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{up.mavsdk}")
            system = await sdk.first_autopilot(timeout_s=20.0)
            assert system is not None
            tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

            async def healthy():
                h = await tel.health()
                return (h.is_global_position_ok and h.is_home_position_ok and h.is_local_position_ok
                        and h.is_armable and h.is_gyrometer_calibration_ok)

            await _wait("health ok and armable", healthy, 20.0)
            assert not await tel.armed() and not await tel.in_air()
            await act.set_takeoff_altitude(3.0)
            assert abs(await act.get_takeoff_altitude() - 3.0) < 1e-6
            await act.arm()
            await _wait("armed", tel.armed, 5.0)
            await act.takeoff()

            async def at_altitude():
                p = await tel.position()
                return await tel.in_air() and abs(p.relative_altitude_m - 3.0) < 0.2

            await _wait("3 m up", at_altitude, 20.0)
            await _wait("hold after take-off", lambda: _mode_is(tel, "HOLD"), 10.0)
            p = await tel.position()
            assert abs(p.latitude_deg - 47.397742) < 1e-5 and abs(p.longitude_deg - 8.545594) < 1e-5

            await off.set_position_ned(PositionNedYaw(2.0, 0.0, -3.0, 0.0))
            await off.start()
            await _wait("offboard", lambda: _mode_is(tel, "OFFBOARD"), 5.0)

            async def at_point():
                pv = await tel.position_velocity_ned()
                still = abs(pv.velocity.north_m_s) < 0.05  # (at 3 m/s^2 it brakes hard until the last few cm)
                return abs(pv.position.north_m - 2.0) < 0.15 and abs(pv.position.down_m + 3.0) < 0.15 and still

            await _wait("the offboard position", at_point, 25.0)
            att = await tel.attitude_euler()
            assert abs(att.roll_deg) < 5.0 and abs(att.pitch_deg) < 5.0
            await off.set_velocity_ned(VelocityNedYaw(0.0, 0.5, 0.0, 0.0))

            async def moving_east():
                pv = await tel.position_velocity_ned()
                return abs(pv.velocity.east_m_s - 0.5) < 0.1 and pv.position.east_m > 0.3

            await _wait("0.5 m/s east", moving_east, 15.0)
            await off.stop()
            await act.land()
            await _wait("land mode", lambda: _mode_is(tel, "LAND"), 5.0)

            async def on_ground():
                return not await tel.in_air()

            await _wait("landed", on_ground, 30.0)
            await act.disarm()
            await _wait("disarmed", lambda: _not(tel.armed), 5.0)

    asyncio.run(fly())


async def _mode_is(tel, name: str) -> bool:
    return (await tel.flight_mode()).name == name


async def _not(coro_fn) -> bool:
    return not await coro_fn()


def test_mavproxy_detects_fetches_parameters_and_changes_mode(up, tmp_path):
    mp = MavProxy(f"tcp:127.0.0.1:{up.tcp}", tmp_path, "param,mode,arm,cmdlong,misc")
    try:
        mp.expect("Detected vehicle 1:1", 30.0)
        assert f"Received {len(PARAMS)} parameters" in mp.expect("Received ", 30.0)
        mp.say("param show MIS_TAKEOFF_ALT")
        mp.expect("MIS_TAKEOFF_ALT", 30.0)
        # MAVProxy 1.8.75's `mode POSCTL` breaks on PX4 (it passes its mode tuple as a float); the
        # command it is meant to send, DO_SET_MODE with PX4's main mode 3, is what we send
        mp.say("long DO_SET_MODE 1 3 0")
        mp.expect("POSCTL>", 30.0)
        mp.say("long DO_SET_MODE 1 4 3")
        mp.expect("LOITER>", 30.0)
    finally:
        mp.close()


def test_qgroundcontrol_style_connect_in_under_5_s(up):
    """QGroundControl's PX4 connect order: heartbeat, AUTOPILOT_VERSION, AVAILABLE_MODES (all 8),
    every parameter (re-reading missing ones), the mission, then SET_MODE and the heartbeat showing it."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", up.qgc))
    sock.settimeout(0.1)
    mav, rx = codec(255, 190), codec(255, 190)
    vehicle = None
    inbox: list = []

    def pump(want, timeout_s: float = 5.0):
        nonlocal vehicle
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                data, addr = sock.recvfrom(65536)
            except socket.timeout:
                continue
            vehicle = addr
            got = rx.parse_buffer(data) or []
            inbox.extend(got)
            match = next((m for m in got if want(m)), None)
            if match is not None:
                return match
        raise AssertionError("timed out")

    def send(msg):
        sock.sendto(msg.pack(mav), vehicle)

    try:
        pump(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.get_srcComponent() == 1, 20.0)
        start = time.monotonic()
        send(mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE))
        send(mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0))
        version = pump(lambda m: m.get_type() == "AUTOPILOT_VERSION")
        assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        send(mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 435, 0, 0, 0, 0, 0, 0))
        ack = pump(lambda m: m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_REQUEST_MESSAGE
                   and m.get_srcSystem() == 1)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED  # the standard modes protocol: every mode, then on
        def last_mode(m):
            return m.get_type() == "AVAILABLE_MODES" and m.mode_index == m.number_modes

        last = next((m for m in inbox if last_mode(m)), None) or pump(last_mode)
        assert last.number_modes == 8
        inbox.clear()
        send(mav.param_request_list_encode(1, 1))
        values: dict[int, object] = {}
        first = pump(lambda m: m.get_type() == "PARAM_VALUE")
        values[first.param_index] = first
        count = first.param_count
        end = time.monotonic() + 3.0
        while len(values) < count and time.monotonic() < end:
            try:
                m = pump(lambda m: m.get_type() == "PARAM_VALUE", 0.3)
                values[m.param_index] = m
            except AssertionError:  # QGC re-requests what did not arrive, by index
                for i in set(range(count)) - set(values):
                    send(mav.param_request_read_encode(1, 1, b"", i))
        assert sorted(values) == list(range(count)) and count == len(PARAMS)
        send(mav.mission_request_list_encode(1, 1, 0))
        n = pump(lambda m: m.get_type() == "MISSION_COUNT").count
        for seq in range(n):
            send(mav.mission_request_int_encode(1, 1, seq, 0))
            pump(lambda m: m.get_type() == "MISSION_ITEM_INT" and m.seq == seq)
        if n:
            send(mav.mission_ack_encode(1, 1, 0, 0))
        send(mav.set_mode_encode(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_POSCTL))
        pump(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.custom_mode == PX4_POSCTL)
        elapsed = time.monotonic() - start
        assert elapsed < 5.0, f"connect took {elapsed:.2f} s"
        sys.stdout.write(f"QGroundControl-style connect: {elapsed:.3f} s\n")
    finally:
        sock.close()


def test_send_trajectory_streams_the_papers_r_of_t_in_offboard(up):
    """`quadsitl send-trajectory paper` over TCP: take-off, 60 s of r(t) with r' and r'', land."""
    run = subprocess.run([sys.executable, "-m", "quadsitl.tools.cli", "send-trajectory", "paper", "--endpoint",
                          f"tcp:127.0.0.1:{up.tcp}", "--altitude", "4", "--land"],
                         cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stdout + run.stderr
    fc_line = next(x for x in run.stdout.splitlines() if "fc tracking" in x)
    rms = float(fc_line.split("horizontal RMS ")[1].split()[0])
    assert rms < 0.25, fc_line  # loose: realtime on a shared machine (lockstep tests hold the 5 cm)
    assert "landed and disarmed" in run.stdout
    sent = int(run.stdout.split("sent ")[1].split()[0])
    assert sent > 40 * 60  # about 50 Hz over 62 s


def test_up_stops_on_ctrl_c_and_leaves_one_mcap_with_the_ground_links(up):
    """Last in this module: Ctrl-C stops all three parts; the run's MCAP holds what the clients said. It was
    written as the session went (the stop converts only its last moments): it holds chunks before Ctrl-C."""
    from quadsitl.tools.recorder import read_mcap

    assert (up.out / "run.mcap").stat().st_size > 50_000  # MCAP's header is 50-odd bytes; a chunk per 4000 messages
    rc, out = up.stop()
    assert rc == 0, out
    topics = {topic for topic, _, _ in read_mcap(up.out / "run.mcap")}
    assert any(t.startswith("/ground/udp") and t.endswith("/SET_POSITION_TARGET_LOCAL_NED") for t in topics)
    assert any(t.startswith("/ground/tcp") and t.endswith("/PARAM_REQUEST_LIST") for t in topics)
    assert "/gcs/gcs_to_fc/COMMAND_LONG" in topics and "/gcs/fc_to_gcs/HEARTBEAT" in topics
    assert any(t.startswith("/sim/") for t in topics)
    log = (up.out / "fc.log").read_text()
    assert "mode offboard" in log and "Armed" in log


def test_up_left_a_tlog_that_pymavlink_reads_back(up):
    """After the Ctrl-C above: ground.tlog (pymavlink's format, as MAVProxy writes and MAVExplorer and
    QGroundControl replay) holds the vehicle's telemetry and what the clients sent, stamped in wall time."""
    import time

    from pymavlink import mavutil

    if up.proc.poll() is None:
        up.stop()
    path = up.out / "ground.tlog"
    log = mavutil.mavlink_connection(str(path), dialect="common")
    stamps, kinds, sources = [], set(), set()
    while (m := log.recv_match()) is not None:
        if m.get_type() == "BAD_DATA":
            continue
        stamps.append(m._timestamp)
        kinds.add(m.get_type())
        sources.add((m.get_srcSystem(), m.get_type()))
    assert len(stamps) > 1000, len(stamps)
    assert (1, "HEARTBEAT") in sources and (1, "ATTITUDE") in sources  # the vehicle's telemetry
    assert (1, "GLOBAL_POSITION_INT") in sources  # what MAVExplorer and QGroundControl's replay put on the map
    assert "SET_POSITION_TARGET_LOCAL_NED" in kinds and "PARAM_REQUEST_LIST" in kinds  # the clients' side
    assert 1.7e9 < stamps[0] <= stamps[-1] <= time.time() + 1.0  # Unix time, as pymavlink's readers expect
    assert all(b >= a - 0.5 for a, b in zip(stamps, stamps[1:]))  # wall time, in the order heard
