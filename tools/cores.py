"""Lockstep parts that share the machine gracefully: one core for both while other programs load it.

In lockstep the plant and the fc take turns: one computes while the other waits for its answer.
On an idle machine each runs on its own core and polls its socket briefly, so an answer is seen
within microseconds (a cross-core wake-up from a blocking wait costs ~75 us here, a same-core one
~9 us). When other programs want a core, polling takes the time slice the partner needs (4.5x real
time instead of 28x, measured with one busy process on 2 cores). Then the two are better off on one
core, blocking: they never need it at the same time, and the other core is left to the other programs.

`CoreShare` watches the machine from the supervising `quadsitl fly` (not from the parts, so the two
always agree): every WINDOW_S it reads how much CPU time the machine spent outside the parts and this
process. Above BUSY_ABOVE_CORES it confines both parts to one core (the parts stop polling on their
own when they find themselves on one core: common/runtime.py SpinBudget); below IDLE_BELOW_CORES it
gives them all cores back.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field

log = logging.getLogger("quadsitl.cores")

WINDOW_S = 0.3
BUSY_ABOVE_CORES = 0.5  # others use more than half a core: confine the parts
IDLE_BELOW_CORES = 0.25  # others use less than a quarter of one: release them


def machine_busy_ticks() -> int:
    """Clock ticks all CPUs spent not idle since boot, steal (a hypervisor's other guests) included."""
    with open("/proc/stat") as f:
        fields = [int(v) for v in f.readline().split()[1:]]
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
    guest = sum(fields[8:10])  # guest time is already counted in user time
    return sum(fields) - idle - guest


def process_ticks(pid: int) -> tuple[int, int]:
    """(utime + stime in clock ticks, the CPU it last ran on) of one process."""
    with open(f"/proc/{pid}/stat") as f:
        rest = f.read().rsplit(")", 1)[1].split()
    return int(rest[11]) + int(rest[12]), int(rest[36])


@dataclass
class CoreShare:
    """Confine lockstep parts `pids` to one core while the rest of the machine is busy; `poll` often."""

    pids: list[int]
    allowed: set[int] = field(default_factory=lambda: set(os.sched_getaffinity(0)))
    confined_to: int | None = None
    switches: int = 0
    confined_s: float = 0.0
    _last: tuple[float, int, int] | None = None
    _confined_since: float | None = None

    @classmethod
    def start(cls, pids: list[int]) -> "CoreShare | None":
        """A watcher, or None where there is nothing to share (one core, no /proc, or no polling to stop)."""
        from quadsitl.common.runtime import spin_seconds

        if os.environ.get("QUADSITL_SHARE_CORES", "1") == "0" or spin_seconds() <= 0.0:
            return None
        try:
            if len(os.sched_getaffinity(0)) < 2:
                return None
            watcher = cls(list(pids))
            watcher._last = watcher._sample(time.monotonic())
        except (AttributeError, OSError, ValueError, IndexError):
            return None
        return watcher

    def _sample(self, now: float) -> tuple[float, int, int]:
        ours = sum(process_ticks(pid)[0] for pid in self.pids)
        t = os.times()
        ours += round((t.user + t.system) * os.sysconf("SC_CLK_TCK"))
        return now, machine_busy_ticks(), ours

    def poll(self, now: float) -> None:
        """Once per WINDOW_S: measure the others' load and confine or release the parts."""
        if self._last is None or now - self._last[0] < WINDOW_S:
            return
        try:
            sample = self._sample(now)
        except (OSError, ValueError, IndexError):  # a part has exited: nothing left to place
            return
        (t0, busy0, ours0), (t1, busy1, ours1) = self._last, sample
        self._last = sample
        others = ((busy1 - busy0) - (ours1 - ours0)) / os.sysconf("SC_CLK_TCK") / (t1 - t0)
        try:
            if self.confined_to is None and others > BUSY_ABOVE_CORES:
                cpu = process_ticks(self.pids[-1])[1]  # where the last part runs now: the kernel moves the rest
                cpu = cpu if cpu in self.allowed else min(self.allowed)
                self._place({cpu})
                self.confined_to, self._confined_since = cpu, now
                log.info("other programs use %.1f cores: plant and fc share core %d, blocking", others, self.confined_to)
            elif self.confined_to is not None and others < IDLE_BELOW_CORES:
                self._place(self.allowed)
                self.stop(now)
                log.info("the machine is quiet again (others %.2f cores): plant and fc on all cores", others)
        except OSError:  # a part has exited between the sample and the move
            return

    def _place(self, cpus: set[int]) -> None:
        for pid in self.pids:
            os.sched_setaffinity(pid, cpus)
        self.switches += 1

    def stop(self, now: float) -> None:
        """Account the confined time up to `now` (the parts keep their placement until they exit)."""
        if self._confined_since is not None:
            self.confined_s += now - self._confined_since
        self.confined_to = self._confined_since = None

    def report(self) -> dict:
        return {"switches": self.switches, "confined_s": round(self.confined_s, 3)}
