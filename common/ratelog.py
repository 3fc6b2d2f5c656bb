"""Rate-limited warnings for refused input: a flood of bad packets must not become a flood of log lines.

Each kind of refusal is counted; a line is written for the first few of a kind and then at every
power of ten (1, 2, 3, 10, 100, 1000, ...), each line carrying the running count. Counting needs no
clock, so the log of a lockstep run stays deterministic. Text taken from the wire goes in as `repr`
(`wire_text`), never raw: a ground station's bytes cannot forge log lines.
"""

from __future__ import annotations

import logging

FIRST_LINES = 3


def wire_text(value, limit: int = 64) -> str:
    """Bytes or text from the wire, safe for a log line (repr, cut to `limit` characters)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class Throttle:
    """Counts refusals per kind and logs only some of them (first few, then each power of ten)."""

    def __init__(self, logger: logging.Logger, level: int = logging.WARNING) -> None:
        self.logger = logger
        self.level = level
        self.counts: dict[str, int] = {}

    def __call__(self, kind: str, fmt: str, *args) -> bool:
        """Count one refusal of `kind`; log `fmt % args` with the count when it is this one's turn."""
        n = self.counts.get(kind, 0) + 1
        self.counts[kind] = n
        if n <= FIRST_LINES or _power_of_ten(n):
            self.logger.log(self.level, "%s (%s #%d)", fmt % args if args else fmt, kind, n)
            return True
        return False

    def total(self) -> int:
        return sum(self.counts.values())

    def summary(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in sorted(self.counts.items())) or "none"


def _power_of_ten(n: int) -> bool:
    while n >= 10 and n % 10 == 0:
        n //= 10
    return n == 1
