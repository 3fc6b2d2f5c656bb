"""The fc's parameter and command services, over a real UDP ground link during a lockstep flight."""

import json
import math
import socket
import subprocess
import sys
import time

import pytest

from quadsitl.common.mav import codec, mavlink
from quadsitl.fc.params import PARAMS
from quadsitl.fc.services import decode_param, encode_param
from tests.procs import ROOT, Part


class Ground:
    """A ground station on a UDP socket (255/190, as QGroundControl)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.mav = codec(255, 190)
        self.rx = codec(255, 190)
        self.vehicle = None

    def receive(self, seconds: float, want=None) -> list:
        out, deadline = [], time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                data, addr = self.sock.recvfrom(65536)
            except socket.timeout:
                continue
            self.vehicle = addr
            out.extend(self.rx.parse_buffer(data) or [])
            if want is not None and want(out):
                return out
        return out

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.vehicle)


@pytest.fixture
def flying(tmp_path):
    ground = Ground()
    plant = Part("plant", "--link", "udpin:127.0.0.1:0", "--scenario", "paper-case1")
    params_file = tmp_path / "params.json"
    fc = subprocess.Popen(
        [sys.executable, "-m", "quadsitl.tools.cli", "fc", "--scenario", "paper-case1", "--sim-link",
         f"udpout:127.0.0.1:{plant.port()}", "--gcs-link", f"udpout:127.0.0.1:{ground.port}",
         "--params-file", str(params_file)],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    assert ground.receive(10.0, want=lambda ms: any(m.get_type() == "HEARTBEAT" for m in ms))
    yield ground, params_file
    fc.terminate()
    fc.wait(10)
    plant.stop()


def test_bytewise_encoding_round_trips():
    wire, kind = encode_param("int", 250)
    assert kind == mavlink.MAV_PARAM_TYPE_INT32 and decode_param("int", wire, kind) == 250.0
    assert encode_param("float", 1.2) == (1.2, mavlink.MAV_PARAM_TYPE_REAL32)


def test_parameter_protocol(flying):
    ground, params_file = flying
    ground.send(ground.mav.param_request_list_encode(1, 1))
    values = ground.receive(5.0, want=lambda ms: len([m for m in ms if m.get_type() == "PARAM_VALUE"]) >= len(PARAMS))
    values = [m for m in values if m.get_type() == "PARAM_VALUE"]
    assert sorted(m.param_index for m in values) == list(range(len(PARAMS)))
    assert {m.param_count for m in values} == {len(PARAMS)}
    assert all(len(m.param_id) <= 16 for m in values)
    rate = next(m for m in values if m.param_id == "LOOP_RATE")
    assert rate.param_type == mavlink.MAV_PARAM_TYPE_INT32 and decode_param("int", rate.param_value, 6) == 250

    def answer(name):
        got = ground.receive(3.0, want=lambda ms: any(m.get_type() == "PARAM_VALUE" and m.param_id == name for m in ms))
        return [m for m in got if m.get_type() in ("PARAM_VALUE", "STATUSTEXT")]

    ground.send(ground.mav.param_set_encode(1, 1, b"SMC_RHO", 0.8, mavlink.MAV_PARAM_TYPE_REAL32))
    got = answer("SMC_RHO")
    # the echo (a STATUSTEXT of the same tick may come after it in the same read)
    assert [m.param_value for m in got if m.get_type() == "PARAM_VALUE" and m.param_id == "SMC_RHO"][-1] == \
        pytest.approx(0.8)
    assert json.loads(params_file.read_text()) == {"SMC_RHO": pytest.approx(0.8)}  # persisted: only what was set
    ground.send(ground.mav.param_set_encode(1, 1, b"SMC_RHO", math.nan, mavlink.MAV_PARAM_TYPE_REAL32))
    got = answer("SMC_RHO")
    assert [m.param_value for m in got if m.get_type() == "PARAM_VALUE"][-1] == pytest.approx(0.8)  # old value echoed
    assert any(m.get_type() == "STATUSTEXT" and "finite" in m.text for m in got)
    assert json.loads(params_file.read_text()) == {"SMC_RHO": pytest.approx(0.8)}  # a refusal stores nothing
    for k in ("SMC_K1", "SMC_K2", "SMC_K3"):
        ground.send(ground.mav.param_set_encode(1, 1, k.encode(), 0.8, mavlink.MAV_PARAM_TYPE_REAL32))
        got = answer(k)
    assert any(m.get_type() == "STATUSTEXT" and "not Hurwitz" in m.text for m in got)  # the gain check ran again
    ground.send(ground.mav.param_request_read_encode(1, 1, b"SMC_K1", -1))
    assert answer("SMC_K1")[-1].param_value == pytest.approx(0.8)


def test_every_command_gets_exactly_one_ack_and_duplicates_are_not_rerun(flying):
    ground, _ = flying
    cmd = ground.mav.command_long_encode(1, 1, 31999, 0, 1, 2, 3, 4, 5, 6, 7)  # nobody's command
    ground.send(cmd)
    ground.send(cmd)  # MAVSDK-style resend
    acks = [m for m in ground.receive(2.0) if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 2 and {a.command for a in acks} == {31999}
    assert {a.result for a in acks} == {mavlink.MAV_RESULT_UNSUPPORTED}
    assert {(a.target_system, a.target_component) for a in acks} == {(255, 190)}
    other = ground.mav.command_long_encode(7, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)  # for system 7
    ground.send(other)
    assert not [m for m in ground.receive(1.0) if m.get_type() == "COMMAND_ACK"]


def test_identity_streams_and_time_services(flying):
    ground, _ = flying
    got = ground.receive(3.0)
    kinds = {m.get_type() for m in got}
    for stream in ("HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "POSITION_TARGET_LOCAL_NED",
                   "SYS_STATUS", "BATTERY_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION", "VFR_HUD", "GPS_RAW_INT",
                   "ALTITUDE", "SYSTEM_TIME", "NAMED_VALUE_FLOAT", "DEBUG_VECT"):
        assert stream in kinds, stream
    hb = next(m for m in got if m.get_type() == "HEARTBEAT")
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
    home = next(m for m in got if m.get_type() == "HOME_POSITION")
    assert home.latitude == 473977420 and home.altitude == 488000
    status = next(m for m in got if m.get_type() == "SYS_STATUS")
    assert status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK  # estimator ready

    # REQUEST_MESSAGE: ACK first, then the message; AVAILABLE_MODES is not implemented, so UNSUPPORTED
    ground.send(ground.mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                               mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
    got = ground.receive(2.0, want=lambda ms: any(m.get_type() == "AUTOPILOT_VERSION" for m in ms))
    order = [m.get_type() for m in got if m.get_type() in ("COMMAND_ACK", "AUTOPILOT_VERSION")]
    assert order[:2] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    version = next(m for m in got if m.get_type() == "AUTOPILOT_VERSION")
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT  # the mission protocol exists now
    ground.send(ground.mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 259, 0, 0, 0, 0, 0, 0))
    acks = [m for m in ground.receive(1.0) if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [mavlink.MAV_RESULT_UNSUPPORTED]  # CAMERA_INFORMATION: no camera here
    ground.send(ground.mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 435, 0, 0, 0, 0, 0, 0))
    got = ground.receive(1.0)
    assert [a.result for a in got if a.get_type() == "COMMAND_ACK"] == [mavlink.MAV_RESULT_ACCEPTED]
    assert len([m for m in got if m.get_type() == "AVAILABLE_MODES"]) == 8  # tests/test_standard_modes.py

    # SET_MESSAGE_INTERVAL: EXTENDED_SYS_STATE from 1 Hz to 10 Hz (of simulation time, here lockstep)
    ground.send(ground.mav.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                               mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 100_000, 0, 0, 0, 0, 0))
    got = ground.receive(1.0)
    assert [a.result for a in got if a.get_type() == "COMMAND_ACK"] == [mavlink.MAV_RESULT_ACCEPTED]
    got = ground.receive(1.0)
    hsq_like = [m for m in got if m.get_type() == "ATTITUDE"]  # 20 Hz stream as a clock
    ext = [m for m in got if m.get_type() == "EXTENDED_SYS_STATE"]
    assert len(ext) >= len(hsq_like) / 2 - 2  # about 10 Hz against 20 Hz

    # TIMESYNC answered with our time (and answers never answered); PING answered to its sender
    ground.send(ground.mav.timesync_encode(0, 123456789))
    ground.send(ground.mav.timesync_encode(5, 42))
    ground.send(ground.mav.ping_encode(1000, 7, 0, 0))
    got = ground.receive(1.0)
    syncs = [m for m in got if m.get_type() == "TIMESYNC"]
    assert len(syncs) == 1 and syncs[0].ts1 == 123456789 and syncs[0].tc1 > 0
    pings = [m for m in got if m.get_type() == "PING"]
    assert len(pings) == 1 and (pings[0].seq, pings[0].target_system, pings[0].target_component) == (7, 255, 190)
