"""`quadsitl bridge`: route the fc's ground link to QGroundControl, MAVSDK and MAVProxy endpoints."""

from __future__ import annotations

import argparse
import logging

from quadsitl.common.capture import CaptureWriter
from quadsitl.common.tlog import TlogWriter
from quadsitl.common.runtime import on_stop_signal, setup_logging
from quadsitl.common.signing import SigningError, read_key_file
from quadsitl.common.transport import LinkError
from quadsitl.gcs_bridge.server import BridgeServer

log = logging.getLogger("quadsitl.bridge")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", default="udpin:127.0.0.1:14580", help="where the fc sends (its --gcs-link udpout: ...)")
    p.add_argument("--udp", action="append", default=None, metavar="HOST:PORT",
                   help="a UDP ground endpoint (default 127.0.0.1:14550 and 127.0.0.1:14540)")
    p.add_argument("--tcp", default="127.0.0.1:5760", help="TCP listen address for ground clients ('' for none)")
    p.add_argument("--capture", default=None, help="record every link's traffic to this capture file")
    p.add_argument("--tlog", default=None, help="write every valid frame of every link to this .tlog (pymavlink's "
                                                 "format: MAVProxy, MAVExplorer and QGroundControl replay it)")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing on the ground links: FILE holds a passphrase (key = its SHA-256, as "
                        "MAVProxy's 'signing setup'); unsigned or badly signed ground messages are dropped")
    p.add_argument("--log-file", default=None, help="also write the log here")


def main(args: argparse.Namespace) -> int:
    setup_logging("bridge", args.log_file)
    udp = args.udp if args.udp is not None else ["127.0.0.1:14550", "127.0.0.1:14540"]
    try:
        key = read_key_file(args.signing_key) if args.signing_key else None
        server = BridgeServer(args.vehicle, udp, args.tcp or None, CaptureWriter(args.capture) if args.capture else None,
                              signing_key=key, tlog=TlogWriter(args.tlog) if args.tlog else None)
    except (LinkError, SigningError, OSError) as exc:
        log.error("%s", exc)
        return 2

    def stop(name: str) -> None:
        log.info("%s received: stopping", name)
        server.stop_requested = True

    on_stop_signal(stop)
    print(f"bridge: vehicle {server.vehicle.local_url}; udp {', '.join(udp)}; tcp "
          f"{args.tcp.split(':')[0] + ':' + str(server.tcp_port) if server.tcp_port else 'off'}; "
          f"signing {'on' if key is not None else 'off'}", flush=True)
    try:
        server.run()
    finally:
        server.close()
    return 0
