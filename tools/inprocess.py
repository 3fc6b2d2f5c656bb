"""Plant and fc in one process over an in-memory link: the same servers, driven frame by frame.

For tests and quick studies only; the product path is two processes over real sockets
(`quadsitl fly`). Each exchange runs exactly what the lockstep loops run: the plant sends a frame,
the fc dispatches it, ticks and answers, the plant applies the controls and integrates.
"""

from __future__ import annotations

from dataclasses import dataclass

from common.transport import MemoryLink
from fc.core import make_flight_computer
from fc.server import FcServer
from plant.app import build_simulator
from plant.server import PlantServer


@dataclass
class InProcessFlight:
    plant: PlantServer
    fc: FcServer

    ground: MemoryLink | None = None  # the ground station's end of the fc's ground link, if asked for

    @classmethod
    def from_scenario(cls, scenario: dict, seed: int = 0, ground: bool = False) -> "InProcessFlight":
        plant_end, fc_end = MemoryLink.pair()
        sim = build_simulator(None, scenario, seed)
        plant = PlantServer(sim, plant_end)
        gcs_end, fc_gcs_end = MemoryLink.pair() if ground else (None, None)
        fc = FcServer(make_flight_computer(scenario), fc_end, fc_gcs_end, seed=seed)
        return cls(plant, fc, gcs_end)

    def exchange(self, on_answer=None) -> None:
        """One lockstep frame; `on_answer(self)` runs after the fc answered, before the plant integrates."""
        p, f = self.plant, self.fc
        p._send_frame()
        for data in f.sim_link.recv():
            f._dispatch(data, f.answerer(lambda t: True))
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
