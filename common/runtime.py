"""Process plumbing shared by the parts: logging set-up and clean stop on SIGINT/SIGTERM."""

from __future__ import annotations

import logging
import os
import signal
import sys
from typing import Callable


def setup_logging(part: str, log_file: str | None = None, verbose: bool = False) -> logging.Logger:
    """Log lines 'HH:MM:SS part LEVEL message' to stderr (and a file, flushed per line)."""
    root = logging.getLogger("quadsitl")
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    root.handlers.clear()
    fmt = logging.Formatter(f"%(asctime)s {part} %(levelname)s %(message)s", "%H:%M:%S")
    err = logging.StreamHandler(sys.stderr)
    err.setFormatter(fmt)
    root.addHandler(err)
    if log_file:
        fh = logging.FileHandler(log_file)
        fh.setFormatter(logging.Formatter(f"%(asctime)s {part} %(levelname)s %(message)s"))
        root.addHandler(fh)
    root.propagate = False
    return root


def on_stop_signal(callback: Callable[[str], None]) -> None:
    """Call callback(signal name) on SIGINT or SIGTERM instead of dying mid-write."""

    def handler(signum, _frame):
        callback(signal.Signals(signum).name)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def spin_seconds(default: float = 0.0005) -> float:
    """How long a lockstep part polls its socket before blocking (QUADSITL_SPIN_S overrides).

    Polling shaves the wake-up off each exchange, at the price of a busy core; `quadsitl sweep`
    sets 0 so that each flight keeps to about one core and parallel flights do not fight.
    """
    try:
        return max(0.0, float(os.environ.get("QUADSITL_SPIN_S", default)))
    except ValueError:
        return default


class SpinBudget:
    """The poll window a lockstep part may spin before it blocks: `spin_seconds()`, or 0 while the part
    is confined to one core.

    Polling pays only while the partner runs on another core: on a shared core the poller takes the
    very time slice its partner needs (3.5x real time instead of 18x, measured). Whoever confines the
    part (`quadsitl fly` does, when other programs load the machine: tools/cores.py) thus also turns
    its polling off. The affinity is re-read at most every RECHECK_S of wall time.
    """

    RECHECK_S = 0.25

    def __init__(self, spin_s: float | None = None) -> None:
        self.spin_s = spin_seconds() if spin_s is None else spin_s
        self._value = self.spin_s
        self._next_check = 0.0

    def seconds(self, now: float) -> float:
        """The budget at monotonic time `now`."""
        if now >= self._next_check:
            self._next_check = now + self.RECHECK_S
            self._value = 0.0 if self.spin_s <= 0.0 or _single_core() else self.spin_s
        return self._value


def _single_core() -> bool:
    try:
        return len(os.sched_getaffinity(0)) <= 1
    except (AttributeError, OSError):  # not Linux: no affinity to read, keep polling
        return False
