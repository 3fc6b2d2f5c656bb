"""A ground station on the fc's in-memory ground link, plant and fc in lockstep in one process.

Deterministic: no sleeps, no wall clock; time advances only in `Station.run`.
"""

import math

from common.mav import codec, mavlink
from common.scenario import read_scenario
from tools.inprocess import InProcessFlight

RATE = 250  # frames per simulated second (LOOP_RATE)
NAN7 = (math.nan,) * 7


class Station:
    """A ground station (255/190) on the fc's in-memory ground link; time advances only in `run`."""

    def __init__(self, *overrides: str) -> None:
        sc = read_scenario("paper-case1", ["flight.auto_start=false", *overrides])
        self.flight = InProcessFlight.from_scenario(sc, seed=3, ground=True)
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
        assert len(acks) == 1, acks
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
        assert self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mavlink.MAV_RESULT_ACCEPTED

    def take_off(self) -> None:
        self.run(1.0)
        assert self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        assert self.command(mavlink.MAV_CMD_NAV_TAKEOFF, *NAN7) == mavlink.MAV_RESULT_ACCEPTED
        assert self.run(15.0, until=lambda: self.commander.mode == "hold")
