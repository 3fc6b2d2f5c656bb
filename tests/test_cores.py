"""Core sharing: lockstep parts stop polling on one core, and `quadsitl fly`'s watcher confines them while
others load the machine (tools/cores.py). The load is fed in, so nothing here depends on how busy the
machine really is; the placement is real (sched_setaffinity on real child processes)."""

import os
import subprocess
import sys

import pytest

from quadsitl.common.runtime import SpinBudget
from quadsitl.tools import cores
from quadsitl.tools.cores import CoreShare

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                                reason="needs Linux and two cores")


def test_spin_budget_is_zero_on_one_core_and_back_on_two():
    allowed = os.sched_getaffinity(0)
    budget = SpinBudget(0.0005)
    try:
        assert budget.seconds(0.0) == 0.0005
        os.sched_setaffinity(0, {min(allowed)})
        assert budget.seconds(0.1) == 0.0005  # re-read only every RECHECK_S
        assert budget.seconds(0.0 + SpinBudget.RECHECK_S) == 0.0
    finally:
        os.sched_setaffinity(0, allowed)
    assert budget.seconds(1.0) == 0.0005
    assert SpinBudget(0.0).seconds(0.0) == 0.0  # QUADSITL_SPIN_S=0: never


def test_watcher_confines_parts_while_others_are_busy_and_releases_them(monkeypatch):
    parts = [subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"]) for _ in range(2)]
    tck = os.sysconf("SC_CLK_TCK")
    load = {"busy": 0, "ours": 0, "cpu": max(os.sched_getaffinity(0))}
    monkeypatch.setattr(cores, "machine_busy_ticks", lambda: load["busy"])
    monkeypatch.setattr(cores, "process_ticks", lambda pid: (load["ours"] // 2, load["cpu"]))
    monkeypatch.setattr(os, "times", lambda: os.times_result((0.0, 0.0, 0.0, 0.0, 0.0)))
    try:
        share = CoreShare.start([p.pid for p in parts])
        assert share is not None

        t = share._last[0]
        step = cores.WINDOW_S + 0.01

        def window(k, others_cores, ours_cores=1.0):
            """The k-th window: the parts use ours_cores, everything else others_cores."""
            load["busy"] += round((others_cores + ours_cores) * tck * step)
            load["ours"] += round(ours_cores * tck * step) // 2 * 2
            share.poll(t + k * step)

        share.poll(t + 0.1)  # not a whole window yet: nothing measured
        assert share._last[0] == t
        window(1, 0.1)  # quiet
        assert share.confined_to is None
        window(2, 0.9)  # another program takes most of a core
        assert share.confined_to == load["cpu"]
        assert all(os.sched_getaffinity(p.pid) == {load["cpu"]} for p in parts)
        window(3, 0.4)  # between the thresholds: stays (hysteresis)
        assert share.confined_to == load["cpu"]
        window(4, 0.05)
        assert share.confined_to is None
        assert all(os.sched_getaffinity(p.pid) == share.allowed for p in parts)
        assert share.report() == {"switches": 2, "confined_s": pytest.approx(2 * step, abs=1e-3)}
    finally:
        for p in parts:
            p.kill()
            p.wait()


def test_no_watcher_when_parts_never_poll(monkeypatch):
    monkeypatch.setenv("QUADSITL_SPIN_S", "0")
    assert CoreShare.start([os.getpid()]) is None
    monkeypatch.setenv("QUADSITL_SPIN_S", "0.0005")
    monkeypatch.setenv("QUADSITL_SHARE_CORES", "0")
    assert CoreShare.start([os.getpid()]) is None


def test_the_one_core_bench_flies_on_one_core_and_gives_the_cores_back(monkeypatch):
    """`bench fly --busy N`'s ceiling: inside `_one_core` this process and its children (the parts) see one
    core, and every core is this process's again afterwards, also when a flight raises."""
    from quadsitl.tools import bench

    allowed = os.sched_getaffinity(0)
    with bench._one_core() as confined:
        assert confined
        assert os.sched_getaffinity(0) == {max(allowed)}
        child = subprocess.run([sys.executable, "-c", "import os; print(len(os.sched_getaffinity(0)))"],
                               capture_output=True, text=True, check=True)
        assert int(child.stdout) == 1
    assert os.sched_getaffinity(0) == allowed

    with pytest.raises(RuntimeError):
        with bench._one_core():
            raise RuntimeError("the flight failed")
    assert os.sched_getaffinity(0) == allowed

    def refused(pid, cpus):
        raise PermissionError("not allowed here")

    monkeypatch.setattr(bench.os, "sched_setaffinity", refused)  # a container that forbids it: no figure, no error
    with bench._one_core() as confined:
        assert not confined
