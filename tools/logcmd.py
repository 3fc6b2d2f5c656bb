"""`quadsitl mcap RUN_DIR`: (re)build a run's flight.mcap from its capture files.

A run whose `fly` process was killed keeps its captures (each part flushes them as it goes); this
turns whatever they hold into a complete MCAP.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tools.recorder import McapRecorder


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
    print(f"wrote {out}: {rec.messages} messages from {', '.join(p.name for p in captures)}")
    return 0
