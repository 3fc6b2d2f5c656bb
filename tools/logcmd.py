"""`quadsitl mcap RUN_DIR`: (re)build a run's flight.mcap from its capture files.

A run whose `fly` or `up`, or one of whose parts, was killed keeps its captures (each part flushes
them as it goes); this turns whatever they hold into a complete MCAP. A record cut short by the kill
is dropped with a note (exit 0); a capture holding bytes that are no record (garbage, a bad CRC) is
converted up to them, named on stderr, and the exit code is 1: the MCAP is still written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from quadsitl.tools.recorder import McapRecorder


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", metavar="RUN_DIR", help="run folder holding plant.cap, fc.cap (and bridge.cap)")
    p.add_argument("--out", default=None, help="MCAP file to write (default RUN/flight.mcap)")


def main(args: argparse.Namespace) -> int:
    run = Path(args.run_dir)
    captures = [p for p in (run / "plant.cap", run / "fc.cap", run / "bridge.cap") if p.exists()]
    if not captures:
        print(f"quadsitl mcap: no captures in {run}")
        return 2
    out = Path(args.out) if args.out else run / "flight.mcap"
    rec = McapRecorder(out, captures)
    rec.finish()
    for problem in rec.problems():
        print(f"quadsitl mcap: {problem}", file=sys.stderr)
    print(f"wrote {out}: {rec.messages} messages from {', '.join(p.name for p in captures)}")
    return 1 if any(r.error for r in rec.readers) else 0
