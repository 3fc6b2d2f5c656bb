"""The in-process ground station the tests fly with (tools/inprocess.py): plant and fc in lockstep in one
process, a ground station on the fc's in-memory ground link. Deterministic: time advances only in `run`."""

from quadsitl.tools.inprocess import NAN7, RATE, Station  # noqa: F401 (re-exported for the tests)

__all__ = ["NAN7", "RATE", "Station"]
