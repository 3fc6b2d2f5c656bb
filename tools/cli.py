"""The `quadsitl` command line: start the parts, fly scenarios, benchmark."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    from quadsitl.fc import app as fc_app
    from quadsitl.gcs_bridge import app as bridge_app
    from quadsitl.plant import app as plant_app
    from quadsitl.tools import bench, fly, fuzz, logcmd, report, runs, send_trajectory, sweep, up

    parser = argparse.ArgumentParser(prog="quadsitl", description="Quadrotor SITL: plant, fc, ground bridge and tools")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, module, text in (
        ("fly", fly, "fly a scenario: plant + fc processes, MCAP log, metrics, figures"),
        ("plant", plant_app, "run the 6-DOF plant simulator (PX4 simulator protocol)"),
        ("fc", fc_app, "run the flight controller (SMC/PD autopilot) against a plant"),
        ("up", up, "plant, fc and gcs_bridge in realtime for ground stations (Ctrl-C stops)"),
        ("bridge", bridge_app, "route the fc's ground link to QGroundControl, MAVSDK and MAVProxy endpoints"),
        ("send-trajectory", send_trajectory, "stream the paper's r(t) to a flying vehicle as offboard setpoints"),
        ("sweep", sweep, "fly a grid of lockstep runs on Dask: results.csv, heatmaps, summary.md"),
        ("runs", runs, "list the runs under ./runs ($QUADSITL_RUNS): scenario, date, outcome, headline figures"),
        ("report", report, "re-print a run's summary and regenerate its figures"),
        ("mcap", logcmd, "rebuild a run's flight.mcap from its captures (after a crash)"),
        ("fuzz", fuzz, "send hostile input to a ground or sim link (loopback only) and report what it did"),
        ("bench", bench, "print speed and memory figures"),
    ):
        p = sub.add_parser(name, help=text)
        module.add_arguments(p)
        p.set_defaults(run=module.main)
    return parser


def main(argv: list[str] | None = None) -> int:
    from quadsitl.common.imports import guard_bare_imports

    guard_bare_imports()  # run from the repository folder, `import fc` would load a second copy of everything
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.run(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
