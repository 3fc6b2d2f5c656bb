"""`quadsitl fc`: load the scenario's fc and flight sections, connect to the plant, fly."""

from __future__ import annotations

import argparse
import logging

from quadsitl.common.capture import CaptureWriter
from quadsitl.common.config import ConfigError
from quadsitl.common.runtime import on_stop_signal, setup_logging
from quadsitl.common.scenario import read_scenario
from quadsitl.common.transport import Link, LinkError
from quadsitl.common.vehicle import BUILTIN_VEHICLES
from quadsitl.fc.core import make_flight_computer
from quadsitl.fc.server import FcServer

DEFAULT_SIM_LINK = "udpout:127.0.0.1:4560"
log = logging.getLogger("quadsitl.fc")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FC.yaml", help="scenario-style YAML whose fc/flight sections configure the fc")
    p.add_argument("--scenario", metavar="SCENARIO", help="alias of --config: a shipped scenario name or a YAML file")
    p.add_argument("--vehicle", metavar="VEHICLE", default=None,
                   help="the fc's vehicle model (mass, inertia, rotor geometry): a shipped name "
                        f"({', '.join(BUILTIN_VEHICLES)}) or a vehicle YAML file; overrides the scenario's fc.vehicle "
                        "(default: the scenario's vehicle, which configures our plant)")
    p.add_argument("--sim-link", default=DEFAULT_SIM_LINK, help=f"plant link URL (default {DEFAULT_SIM_LINK}; tcp: too)")
    p.add_argument("--gcs-link", default=None, help="ground link URL for telemetry (e.g. udpout:127.0.0.1:14580)")
    p.add_argument("--realtime", action="store_true", help="deadline-scheduled loop on the wall clock (default lockstep)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    p.add_argument("--capture", default=None, help="record internals and telemetry to this capture file")
    p.add_argument("--exit-when-done", action="store_true", help="exit once the scenario flight has landed")
    p.add_argument("--log-file", default=None, help="also write the log here")
    p.add_argument("--seed", type=int, default=0, help="seed of the fc's injected timing faults (fly passes the run's)")
    p.add_argument("--params-file", default=None, help="parameters changed over MAVLink are saved here and reloaded")


def main(args: argparse.Namespace) -> int:
    setup_logging("fc", args.log_file)
    try:
        scenario = read_scenario(args.scenario or args.config, args.set)
        fc = make_flight_computer(scenario, args.vehicle)
        sim_link = Link(args.sim_link)
        gcs_link = Link(args.gcs_link) if args.gcs_link else None
    except (ConfigError, LinkError) as exc:
        log.error("%s", exc)
        return 2
    check = fc.gain_check
    print(f"fc: {check.describe()}", flush=True)
    log.info("vehicle model %s (mass %.3g kg, %d rotors)", fc.vehicle.name, fc.vehicle.mass_kg, len(fc.vehicle.rotors))
    capture = CaptureWriter(args.capture) if args.capture else None
    server = FcServer(fc, sim_link, gcs_link, lockstep=not args.realtime, capture=capture,
                      exit_when_done=args.exit_when_done, params_file=args.params_file, seed=args.seed)

    def stop(name: str) -> None:
        log.info("%s received: stopping", name)
        server.stop_requested = True

    on_stop_signal(stop)
    try:
        server.run()
    except LinkError as exc:
        log.error("%s", exc)
        server.close()
        return 2
    except Exception:
        log.exception("fc crashed at t=%.3f s", server.decoder.clock_us * 1e-6)
        server.close()
        return 1
    server.close()
    return 0
