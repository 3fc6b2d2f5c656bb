"""`quadsitl plant`: load vehicle and scenario, open the link, run the server until stopped."""

from __future__ import annotations

import argparse
import logging
import sys

from quadsitl.common.capture import CaptureWriter
from quadsitl.common.config import ConfigError
from quadsitl.common.runtime import on_stop_signal, setup_logging
from quadsitl.common.scenario import read_scenario
from quadsitl.common.transport import Link, LinkError, parse_url
from quadsitl.plant.config import build_plant_config
from quadsitl.plant.server import PlantServer
from quadsitl.plant.sim import Simulator
from quadsitl.common.vehicle import BUILTIN_VEHICLES, load_vehicle

DEFAULT_LINK = "udpin:127.0.0.1:4560"
log = logging.getLogger("quadsitl.plant")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="VEHICLE.yaml", help=f"vehicle file or shipped name ({', '.join(BUILTIN_VEHICLES)})")
    p.add_argument("--scenario", metavar="SCENARIO", help="scenario YAML or shipped name (its plant: section)")
    p.add_argument("--link", default=DEFAULT_LINK, help=f"link URL (default {DEFAULT_LINK}; tcpin: too)")
    p.add_argument("--peer", default=None, metavar="HOST:PORT",
                   help="udpin: talk only to the fc sending from this address (default: the first fc that speaks)")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="realtime", action="store_false", help="lockstep clock (default)")
    clock.add_argument("--realtime", dest="realtime", action="store_true", help="pace to the wall clock")
    p.set_defaults(realtime=False)
    p.add_argument("--speed", type=float, default=1.0, help="realtime speed factor (default 1)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    p.add_argument("--duration", type=float, default=None, help="stop after this many simulated seconds")
    p.add_argument("--log-file", default=None, help="also write the log here")
    p.add_argument("--capture", default=None, help="record the sim link and ground truth to this capture file")


def build_simulator(vehicle_arg: str | None, scenario: dict, seed: int) -> Simulator:
    """The Simulator a scenario describes (vehicle from --config, else the scenario's, else paper-plus)."""
    vehicle = (load_vehicle(vehicle_arg, "--config") if vehicle_arg
               else load_vehicle(scenario.get("vehicle") or "paper-plus", "vehicle"))
    cfg = build_plant_config(scenario.get("plant"))
    return Simulator(cfg.vehicle_scale.apply(vehicle, "plant.vehicle_scale"), cfg, seed)


def main(args: argparse.Namespace) -> int:
    setup_logging("plant", args.log_file)
    if args.speed <= 0:
        log.error("--speed: must be > 0, got %g", args.speed)
        return 2
    try:
        scenario = read_scenario(args.scenario, args.set)
        sim = build_simulator(args.config, scenario, args.seed)
        peer = None
        if args.peer:
            try:
                u = parse_url(f"udpout:{args.peer}")  # the same HOST:PORT checks as a link URL
            except LinkError:
                raise LinkError(f"--peer {args.peer!r}: expected HOST:PORT (e.g. 127.0.0.1:4561)") from None
            peer = (u.host, u.port)
        link = Link(args.link, peer=peer)
    except (ConfigError, LinkError) as exc:
        log.error("%s", exc)
        return 2
    capture = CaptureWriter(args.capture) if args.capture else None
    server = PlantServer(sim, link, lockstep=not args.realtime, speed=args.speed, capture=capture)

    def stop(name: str) -> None:
        log.info("%s received: stopping", name)
        server.stop_requested = True

    on_stop_signal(stop)
    print(
        f"plant: listening on {link.local_url} ({'realtime x%g' % args.speed if args.realtime else 'lockstep'}, "
        f"physics {sim.cfg.physics_rate_hz:g} Hz, frames {sim.cfg.frame_rate_hz:g} Hz, "
        f"vehicle {sim.vehicle.name}, seed {args.seed})",
        flush=True,
    )
    try:
        server.run(args.duration)
    except Exception:
        log.exception("plant crashed at t=%.3f s", sim.time_s)
        server.close()
        return 1
    server.close()
    return 0


if __name__ == "__main__":  # pragma: no cover
    parser = argparse.ArgumentParser(prog="python -m quadsitl.plant.app", description="the 6-DOF plant simulator")
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
