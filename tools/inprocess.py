"""Plant and fc in one process over an in-memory link: the same servers, driven frame by frame.

For tests and quick studies only; the product path is two processes over real sockets
(`quadsitl fly`). Each exchange runs exactly what the lockstep loops run: the plant sends a frame,
the fc dispatches it, ticks and answers, the plant applies the controls and integrates.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from quadsitl.common.mav import codec, mavlink
from quadsitl.common.scenario import read_scenario
from quadsitl.common.transport import MemoryLink
from quadsitl.fc.core import make_flight_computer
from quadsitl.fc.scheduler import LockstepTicker
from quadsitl.fc.server import FcServer
from quadsitl.plant.app import build_simulator
from quadsitl.plant.server import PlantServer


@dataclass
class InProcessFlight:
    plant: PlantServer
    fc: FcServer

    ground: MemoryLink | None = None  # the ground station's end of the fc's ground link, if asked for
    _answer: object = None  # what answers each frame (FcServer.answerer on a LockstepTicker), set by from_scenario

    @classmethod
    def from_scenario(cls, scenario: dict, seed: int = 0, ground: bool = False, plant_capture=None,
                      fc_capture=None, exit_when_done: bool = False) -> "InProcessFlight":
        """The parts `quadsitl plant` and `quadsitl fc` build from this scenario and seed, linked in memory."""
        plant_end, fc_end = MemoryLink.pair()
        sim = build_simulator(None, scenario, seed)
        plant = PlantServer(sim, plant_end, capture=plant_capture)
        gcs_end, fc_gcs_end = MemoryLink.pair() if ground else (None, None)
        fc = FcServer(make_flight_computer(scenario), fc_end, fc_gcs_end, capture=fc_capture,
                      exit_when_done=exit_when_done, seed=seed)
        fc.ticker = LockstepTicker(fc.rate_hz)  # as FcServer._run_lockstep ticks
        flight = cls(plant, fc, gcs_end)
        flight._answer = fc.answerer(fc.ticker.due)
        return flight

    def exchange(self, on_answer=None) -> None:
        """One lockstep frame; `on_answer(self)` runs after the fc answered, before the plant integrates."""
        p, f = self.plant, self.fc
        p._send_frame()
        for data in f.sim_link.recv():
            f._dispatch(data, self._answer)
        p._handle_incoming()
        if p._pending_controls is None:
            raise RuntimeError(f"no controls answered frame t={p.sim.time_us} us")
        if on_answer is not None:
            on_answer(self)
        controls, armed = p._pending_controls
        p._pending_controls = None
        p.sim.command(controls, armed)
        p.sim.advance_frame()

    def run(self, max_sim_s: float = 600.0, on_frame=None) -> None:
        """Fly until the scenario is done (landed) or max_sim_s; on_frame sees state and tick at one time."""
        while not self.fc.fc.commander.done and self.plant.sim.time_s < max_sim_s:
            self.exchange(on_frame)

    def fly_to_end(self, timeout_s: float, clock=time.monotonic) -> bool:
        """What `quadsitl fly` runs over UDP, in one process: frames until the fc is finished (landed, then
        fc/server.py's LINGER_S), then the frame the plant shows before it is stopped; False on timeout_s."""
        start = clock()
        f = self.fc
        f.sim_link.send(f.telemetry.heartbeat(f.status()))  # the fc's hello, as FcServer.run sends it
        self.plant._handle_incoming()
        frames = 0
        while not f._finished():
            self.exchange()
            frames += 1
            if frames % 1000 == 0 and clock() - start > timeout_s:
                return False
        self.plant._send_frame()
        return True


RATE = 250  # frames per simulated second (LOOP_RATE)
NAN7 = (math.nan,) * 7


class Station:
    """A ground station (255/190) on the fc's in-memory ground link, paper-case1's vehicle waiting on the
    ground; deterministic: no sleeps, no wall clock, time advances only in `run`."""

    def __init__(self, *overrides: str, seed: int = 3) -> None:
        sc = read_scenario("paper-case1", ["flight.auto_start=false", *overrides])
        self.flight = InProcessFlight.from_scenario(sc, seed=seed, ground=True)
        self.mav = codec(255, 190)
        self.rx = codec(255, 190)
        self.heard: list = []
        self.stream = None  # repeated at 20 Hz: a SET_POSITION_TARGET_LOCAL_NED's fields, or a message
        self.refs: list = []

    @property
    def t(self) -> float:
        return self.flight.plant.sim.time_s

    @property
    def truth(self):
        return self.flight.plant.sim.state

    @property
    def commander(self):
        return self.flight.fc.fc.commander

    def send(self, msg) -> None:
        self.flight.ground.send(msg.pack(self.mav))

    def command(self, cmd: int, *params: float) -> int:
        """COMMAND_LONG, then the result of its one COMMAND_ACK."""
        p = (list(params) + [0.0] * 7)[:7]
        start = len(self.heard)
        self.send(self.mav.command_long_encode(1, 1, cmd, 0, *p))
        self.run(0.1)
        acks = [m for m in self.heard[start:] if m.get_type() == "COMMAND_ACK" and m.command == cmd]
        if len(acks) != 1:
            raise RuntimeError(f"command {cmd}: {len(acks)} acks, not one: {acks}")
        return acks[0].result

    def run(self, seconds: float, until=None) -> bool:
        for i in range(round(seconds * RATE)):
            if self.stream is not None and i % (RATE // 20) == 0:
                if isinstance(self.stream, tuple):
                    self.send(self.mav.set_position_target_local_ned_encode(0, 1, 1, *self.stream))
                else:
                    self.send(self.stream)  # a message to repeat (a SET_ATTITUDE_TARGET)
            self.flight.exchange()
            self.refs.append(self.commander.ref)
            for data in self.flight.ground.recv():
                self.heard.extend(self.rx.parse_buffer(data) or [])
            if until is not None and until():
                return True
        return until is None

    def last(self, kind: str):
        return next((m for m in reversed(self.heard) if m.get_type() == kind), None)

    def mode(self) -> int:
        return self.last("HEARTBEAT").custom_mode

    def texts(self) -> list[str]:
        return [m.text for m in self.heard if m.get_type() == "STATUSTEXT"]

    def start_offboard(self, stream: tuple) -> None:
        """Stream a setpoint at 20 Hz, then ask for offboard (PX4's order) and expect it accepted."""
        self.stream = stream
        self.run(0.5)
        self._expect(self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0), "offboard")

    def take_off(self) -> None:
        self.run(1.0)
        self._expect(self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), "arm")
        self._expect(self.command(mavlink.MAV_CMD_NAV_TAKEOFF, *NAN7), "takeoff")
        if not self.run(15.0, until=lambda: self.commander.mode == "hold"):
            raise RuntimeError("take-off: not holding 15 s after it was accepted")

    @staticmethod
    def _expect(result: int, what: str) -> None:
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"{what}: MAV_RESULT {result}")
