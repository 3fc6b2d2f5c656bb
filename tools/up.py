"""`quadsitl up`: plant, fc and gcs_bridge in realtime, for ground stations; Ctrl-C stops all three.

The vehicle waits on the ground for a ground station, as PX4 SITL does (`--plan` flies the scenario's
own plan instead, as `fly` does); its ground link goes through the bridge to QGroundControl (udp 14550),
MAVSDK (udp 14540) and MAVProxy (tcp 5760). Every part's capture (the sim link, the fc's ground link,
every ground link of the bridge) becomes one MCAP, `run.mcap` in the run folder, written as the parts
capture (on idle CPU time) and finished when it stops.
With `--signing-key FILE` the bridge signs and checks every ground link (gcs_bridge/server.py). When a
part stops on its own, `up` names it and its exit code, and stops the others.
"""

from __future__ import annotations

import argparse
import re
import signal
import sys
import time
from pathlib import Path

from quadsitl.common.config import ConfigError
from quadsitl.common.scenario import read_scenario
from quadsitl.common.signing import SigningError, read_key_file
from quadsitl.tools.fly import (FlightError, _first_line, _hold_interrupts, _raise_interrupt, _restore_cpu, _start,
                               _stop, _yield_cpu, validate)
from quadsitl.tools.foxglove_live import LiveViewError, port_arg
from quadsitl.tools.runs import new_run_dir

VEHICLE_PORT = 14580


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default="paper-case1", help="scenario (default paper-case1)")
    p.add_argument("--config", default=None, help="alias of the scenario argument: a scenario YAML")
    p.add_argument("--out", default=None, help="folder for logs and captures (default runs/up-<time>)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    p.add_argument("--udp", action="append", default=None, metavar="HOST:PORT", help="UDP ground endpoint(s)")
    p.add_argument("--tcp", default="127.0.0.1:5760", help="TCP listen address for ground clients")
    p.add_argument("--speed", type=float, default=1.0, help="realtime speed factor of the plant")
    p.add_argument("--vehicle-port", type=int, default=VEHICLE_PORT, help="local UDP port between fc and bridge")
    p.add_argument("--plan", action="store_true", help="fly the scenario's plan at once instead of waiting for commands")
    p.add_argument("--foxglove", nargs="?", const=8765, type=port_arg, default=None, metavar="PORT",
                   help="serve the run live to the Foxglove app on ws://127.0.0.1:PORT (default 8765); run.mcap is "
                        "then written as it flies")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing on the ground links, enforced by the bridge: FILE holds a passphrase")


def main(args: argparse.Namespace) -> int:
    from quadsitl.common.runtime import setup_logging

    setup_logging("up")
    try:
        overrides = list(args.set) if args.plan else ["flight.auto_start=false", *args.set]
        scenario = read_scenario(args.config or args.scenario, overrides)
        validate(scenario)
        if args.signing_key:
            read_key_file(args.signing_key)  # refuse a missing or empty file before anything starts
    except (ConfigError, SigningError) as exc:
        print(f"quadsitl up: {exc}", file=sys.stderr)
        return 2
    live = None
    if args.foxglove is not None:  # the port is taken before anything starts, or refused at once
        from quadsitl.tools.foxglove_live import FoxgloveLive

        try:
            live = FoxgloveLive(port=args.foxglove)
        except LiveViewError as exc:
            print(f"quadsitl up: {exc}", file=sys.stderr)
            return 2
    import yaml

    out = Path(args.out).resolve() if args.out else new_run_dir("up")
    out.mkdir(parents=True, exist_ok=True)
    scenario_file = out / "scenario.yaml"
    scenario_file.write_text(yaml.safe_dump(scenario, sort_keys=False))
    udp = args.udp if args.udp is not None else ["127.0.0.1:14550", "127.0.0.1:14540"]
    parts = []
    live_rec = None  # run.mcap, following the captures once the parts run
    names: dict[int, str] = {}  # pid -> part, for saying which one stopped
    signing = ["--signing-key", str(Path(args.signing_key).resolve())] if args.signing_key else []
    try:
        bridge = _start(["bridge", "--vehicle", f"udpin:127.0.0.1:{args.vehicle_port}", *sum((["--udp", u] for u in udp), []),
                         "--tcp", args.tcp, "--capture", str(out / "bridge.cap"), "--tlog", str(out / "ground.tlog"), *signing],
                        out / "bridge.log")
        parts.append(bridge)
        names[bridge.pid] = "bridge"
        if not _first_line(bridge, 30.0):
            raise FlightError(f"the bridge did not start: {(out / 'bridge.log').read_text()}")
        plant = _start(["plant", "--scenario", str(scenario_file), "--link", "udpin:127.0.0.1:0", "--realtime",
                        "--speed", str(args.speed), "--capture", str(out / "plant.cap")], out / "plant.log")
        parts.append(plant)
        names[plant.pid] = "plant"
        m = re.search(r"udpin:127\.0\.0\.1:(\d+)", _first_line(plant, 30.0))
        if not m:
            raise FlightError(f"the plant did not start: {(out / 'plant.log').read_text()}")
        fc = _start(["fc", "--scenario", str(scenario_file), "--sim-link", f"udpout:127.0.0.1:{m.group(1)}",
                     "--gcs-link", f"udpout:127.0.0.1:{args.vehicle_port}", "--realtime", "--capture", str(out / "fc.cap"),
                     "--params-file", str(out / "params.json")], out / "fc.log")
        parts.append(fc)
        names[fc.pid] = "fc"
        print(f"quadsitl up: vehicle 1/1 (PX4 flavour) on udp {', '.join(udp)} and tcp {args.tcp}"
              f"{' (signed)' if signing else ''}"
              f"{f'; Foxglove live view on ws://127.0.0.1:{live.port}' if live is not None else ''}"
              f"; logs in {out}; Ctrl-C stops", flush=True)
        signal.signal(signal.SIGTERM, _raise_interrupt)
        signal.signal(signal.SIGINT, _raise_interrupt)
        # run.mcap follows the captures as they grow, on CPU time the parts leave idle, so stopping converts
        # only the last moments however long the session was (converting it all at the end took ~1 s per
        # 20 s of session)
        live_rec = _live_recorder(out, live)
        _yield_cpu()
        while all(p.poll() is None for p in parts):
            if live_rec is not None:
                live_rec = _follow(live_rec, out)
            time.sleep(0.05 if live is not None else 0.2)
        dead = next(p for p in parts if p.returncode is not None)
        print(f"quadsitl up: the {names[dead.pid]} stopped (exit code {dead.returncode}); stopping the others "
              f"(see {out / (names[dead.pid] + '.log')})", file=sys.stderr, flush=True)
        return 1
    except KeyboardInterrupt:
        print("quadsitl up: stopping", flush=True)
        return 0
    except FlightError as exc:
        print(f"quadsitl up: {exc}", file=sys.stderr)
        return 1
    finally:
        _hold_interrupts()  # a second Ctrl-C must not cut the stop (and run.mcap) short
        _restore_cpu()
        for p in reversed(parts):
            _stop(p)
        if parts:
            _write_mcap(out, live_rec)
        if live is not None and live_rec is None:  # stopped before the recorder followed the parts
            live.close()


def _live_recorder(out: Path, live):
    """run.mcap written as the parts capture; with `live`, every message also served to Foxglove
    (tools/foxglove_live.py). None, said on stderr, when it cannot be (run.mcap is then tried at the stop)."""
    from quadsitl.tools.recorder import McapRecorder

    try:
        return McapRecorder(out / "run.mcap", [out / "plant.cap", out / "fc.cap", out / "bridge.cap"], live=live)
    except OSError as exc:
        print(f"quadsitl up: run.mcap cannot be written as it flies ({exc}); the captures are kept, and it is "
              f"tried again at the stop", file=sys.stderr, flush=True)
        return None


def _follow(rec, out: Path):
    """One poll of the recorder (Ctrl-C held until it returns); on an error the session flies on: the
    recorder is dropped (its run.mcap removed), said on stderr, and run.mcap is made from the captures at the stop."""
    try:
        rec.poll_held()
        return rec
    except Exception as exc:
        print(f"quadsitl up: following the captures into run.mcap failed ({type(exc).__name__}: {exc}); the "
              f"captures are kept in {out}, and run.mcap is made from them at the stop", file=sys.stderr, flush=True)
        rec.live = None  # (a live view is closed at the stop, with the session)
        try:
            rec.abandon()
        except OSError:
            pass
        return None


def _write_mcap(out: Path, live_rec=None) -> None:
    """The run's captures as one MCAP (also after a crash: `quadsitl mcap` can redo it)."""
    from quadsitl.tools.recorder import McapRecorder

    captures = [c for c in (out / "plant.cap", out / "fc.cap", out / "bridge.cap") if c.exists()]
    if not captures:
        return
    try:
        if live_rec is not None:
            rec = live_rec
            if rec.live is not None:
                rec.live.close()
                rec.live = None
        else:
            rec = McapRecorder(out / "run.mcap", captures)
        rec.finish()
        print(f"quadsitl up: wrote {out / 'run.mcap'} ({rec.messages} messages)", flush=True)
    except Exception as exc:  # the captures stay; say so rather than lose the stop
        print(f"quadsitl up: could not write run.mcap ({exc}); captures kept in {out}", file=sys.stderr)
