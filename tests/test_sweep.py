"""`quadsitl sweep` on a real Dask LocalCluster with 2 workers: rows, heatmaps, failures, resume, seeds."""

import csv

import matplotlib.image as mpimg
import numpy as np
import pytest

from tests.test_fly import SHORT
from quadsitl.tools.metrics import load_floats
from quadsitl.tools.sweep import Axis, overrides_for, read_rows, run_point, sweep

pytest.importorskip("distributed")


def test_axes_parse_lists_ranges_and_aliases():
    assert Axis.parse("smc.rho=0.4,1.2").values == (0.4, 1.2)
    assert Axis.parse("plant.timing.loop_jitter=0:0.3:4").values == (0.0, 0.1, 0.2, 0.3)
    with pytest.raises(ValueError, match="KEY=V1"):
        Axis.parse("smc.rho")
    assert overrides_for("disturbance.L", 1.5) == ["plant.disturbances.0.bound_L=1.5", "plant.disturbances.0.offset=0.9"]


def test_small_sweep_on_two_workers_with_a_failure_and_a_resume(tmp_path):
    out = tmp_path / "sw"
    rho = Axis.parse("smc.rho=0.4,1.2")
    jitter = Axis.parse("plant.timing.loop_jitter=0,0.3")
    first = sweep("paper-case1", [rho, jitter], workers=2, out=out, extra=SHORT, timeout_s=300)
    assert first.ran == 4
    rows = read_rows(out / "results.csv")
    assert len(rows) == 4 and {r["status"] for r in rows} == {"ok"}
    by = {(float(r["smc.rho"]), float(r["plant.timing.loop_jitter"])): r for r in rows}
    assert by[(0.4, 0.0)]["diverged"] == "True" and by[(1.2, 0.0)]["diverged"] == "False"  # rho < L = 1 vs rho > L
    assert float(by[(1.2, 0.3)]["tracking_rms_m"]) < 0.05
    png = out / "heatmap_smc_rho__plant_timing_loop_jitter.png"
    assert mpimg.imread(png).shape[0] > 100
    summary = (out / "summary.md").read_text()
    assert "| 0.4 | - | - | 0, 0.3 |" in summary and "| 1.2 | 0, 0.3 | - | - |" in summary  # tracks | bounded | diverges
    assert "(0.4, 0) diverged | (1.2, 0) tracks" in summary
    # resume with a larger grid: only the new points run; a bad value is a row with its reason
    second = sweep("paper-case1", [Axis.parse("smc.rho=-1,0.4,1.2"), jitter], workers=2, out=out, extra=SHORT,
                   timeout_s=300)
    assert second.ran == 2
    rows = read_rows(out / "results.csv")
    assert len(rows) == 6
    bad = [r for r in rows if float(r["smc.rho"]) == -1.0]
    assert len(bad) == 2 and all(r["status"] == "failed" and "SMC_RHO" in r["reason"] for r in bad)
    with (out / "results.csv").open() as f:
        assert len(list(csv.reader(f))) == 7  # one header
    # `quadsitl report` rebuilds the heatmaps and summary.md from results.csv and sweep.json alone
    from quadsitl.tools.report import report
    from quadsitl.tools.runs import describe

    summary = (out / "summary.md").read_text()
    png.unlink()
    (out / "summary.md").unlink()
    printed = []
    report(str(out), echo=printed.append)
    assert (out / "summary.md").read_text() == summary and printed == [summary] and mpimg.imread(png).shape[0] > 100
    info = describe(out)
    assert info.kind == "sweep" and info.outcome == "6 of 6 points, 2 failed", info


def test_the_same_seed_gives_the_same_row(tmp_path):
    keys, values = ["plant.timing.loop_jitter", "fc.timing.missed_tick_probability"], [0.3, 0.05]
    a = run_point("paper-case1", keys, values, 4, str(tmp_path / "a"), 300, SHORT)
    b = run_point("paper-case1", keys, values, 4, str(tmp_path / "b"), 300, SHORT)
    assert a["status"] == "ok"
    for row in (a, b):
        row.pop("wall_seconds")
    assert a == b
    # what the fc saw, read back from the run's own log (fc.cap, the fc's internals, one row per tick)
    ticks = load_floats(tmp_path / "a" / "fc.cap", "fc/internals").t_us
    d = np.diff(ticks)
    assert d.min() >= 2000 and np.all(d % 1000 == 0)  # on the 1 ms physics grid, never closer than 4 - 2 ms
    offsets = ticks - 4000 * np.round(ticks / 4000)
    assert np.abs(offsets).max() <= 1000 and np.mean(offsets != 0) > 0.3  # sample times moved, by <= 0.3 T
    frames = round(ticks[-1] / 4000) - round(ticks[0] / 4000) + 1
    assert abs(1.0 - len(ticks) / frames - 0.05) < 0.015  # about 5 % of the ticks did not run


def test_summary_and_figures_from_rows(tmp_path):
    """The report side alone, from rows as results.csv holds them (one axis: a line plot and a table)."""
    from quadsitl.tools.sweep import SweepResult
    from quadsitl.tools.sweep_report import heatmaps, write_summary

    axis = Axis.parse("smc.rho=0.4,0.8,1.2")
    rows = [{"smc.rho": str(v), "seed": "0", "status": "ok", "reason": "", "tracking_rms_m": str(rms),
             "diverged": str(div)} for v, rms, div in ((0.4, 2.0, True), (0.8, 0.09, False), (1.2, 0.02, False))]
    rows.append({"smc.rho": "0.8", "seed": "1", "status": "failed", "reason": "boom"})
    result = SweepResult(tmp_path, rows)
    result.figures = heatmaps(result, [axis])
    assert [p.name for p in result.figures] == ["rms_smc_rho.png"] and mpimg.imread(result.figures[0]).size
    text = write_summary(result, [axis], "paper-case1").read_text()
    assert "| 0.4 | 2.0000 | diverged |" in text and "| 0.8 | 0.0900 | bounded |" in text
    assert "| 1.2 | 0.0200 | tracks |" in text and "seed 1: failed: boom" in text


FAULTS = ["fc.timing.missed_tick_probability=0.05"]


def test_in_process_and_process_isolation_give_the_same_rows(tmp_path):
    """The default (each point inside its Dask worker) and `--isolation process` (a `quadsitl fly` per point):
    the same rows, a refused value included; only the wall time differs. In-process writes no run folder."""
    axes = [Axis.parse("smc.rho=-1,1.2"), Axis.parse("plant.timing.loop_jitter=0.3")]
    rows = {}
    for iso in ("in-process", "process"):
        result = sweep("paper-case1", axes, workers=2, out=tmp_path / iso, extra=SHORT + FAULTS, timeout_s=300,
                       isolation=iso)
        assert result.ran == 2
        rows[iso] = sorted(({k: v for k, v in r.items() if k != "wall_seconds"} for r in result.rows),
                           key=lambda r: float(r["smc.rho"]))
    assert rows["in-process"] == rows["process"]
    ok, bad = rows["in-process"][1], rows["in-process"][0]
    assert ok["status"] == "ok" and float(ok["tracking_rms_m"]) < 0.05 and float(ok["sim_seconds"]) > 20
    assert bad["status"] == "failed" and "SMC_RHO" in bad["reason"]
    assert not (tmp_path / "in-process" / "runs").exists() and (tmp_path / "process" / "runs").is_dir()


def test_a_point_past_its_timeout_is_a_row(tmp_path):
    from quadsitl.tools.sweep import run_point_in_process

    row = run_point_in_process("paper-case1", ["smc.rho"], [1.2], 0, None, 0.05, [])
    assert row["status"] == "timeout" and "no landing after 0.05 s" in row["reason"]


def test_the_deadline_stops_a_python_loop_and_is_cancelled_when_the_block_ends():
    import time

    from quadsitl.tools.watchdog import PointTimeout, deadline

    with pytest.raises(PointTimeout):
        with deadline(0.2):
            while True:
                pass
    with deadline(0.2):  # ends in time: nothing is raised later
        pass
    time.sleep(0.4)


def test_the_deadline_ends_a_process_stuck_outside_python():
    import subprocess
    import sys

    from tests.procs import ROOT
    from quadsitl.tools.watchdog import WORKER_EXIT_CODE

    code = "import time\nfrom quadsitl.tools.watchdog import deadline\nwith deadline(0.2, 0.3):\n    time.sleep(30)\n"
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=20)
    assert run.returncode == WORKER_EXIT_CODE and "ending this worker process" in run.stderr


def test_a_point_that_kills_its_worker_is_retried_once_then_a_row(tmp_path):
    """A point that takes its worker down (as a crash in C would): Dask starts a new worker and retries the
    point once; the second death is a failed row, and the other points are flown."""
    import dask
    from distributed import Client, LocalCluster

    from quadsitl.tools.sweep import Point, _columns, _run_points

    tries = tmp_path / "tries"
    tries.mkdir()

    def runner(scenario, keys, values, seed, out_dir, timeout_s, extra):
        import os

        if values[0] == 2.0:
            (tries / f"{os.getpid()}").touch()
            os._exit(3)
        return {"smc.rho": values[0], "seed": seed, "status": "ok", "reason": ""}

    axes = [Axis.parse("smc.rho=1,2,3")]
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=50)
    try:
        with Client(cluster) as client:
            ran = _run_points(client, [Point((v,), 0) for v in (1.0, 2.0, 3.0)], axes, "paper-case1", tmp_path, 60,
                              [], "in-process", False, tmp_path / "r.csv", _columns(axes), True, None, runner)
    finally:
        cluster.close()
    rows = {float(r["smc.rho"]): r for r in read_rows(tmp_path / "r.csv")}
    assert ran == 3 and rows[1.0]["status"] == rows[3.0]["status"] == "ok"
    assert rows[2.0]["status"] == "failed" and "KilledWorker" in rows[2.0]["reason"]
    assert len(list(tries.iterdir())) == 2  # the first try and one retry, each on its own worker process


def test_the_tail_hook_runs_once_when_a_worker_has_nothing_left(tmp_path):
    """`_run_points(on_tail=...)` (the sweep starts its plotting imports there): called once, when fewer
    points are left than worker threads: after 9 of 10 rows on 2 workers, at once for a 1-point sweep."""
    from distributed import Client, LocalCluster

    from quadsitl.tools.sweep import Point, _columns, _run_points

    def runner(scenario, keys, values, seed, out_dir, timeout_s, extra):
        return {"smc.rho": values[0], "seed": seed, "status": "ok", "reason": ""}

    axes = [Axis.parse("smc.rho=1:10:10")]
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=50)
    try:
        with Client(cluster) as client:
            for n, rows_before_tail in ((10, 9), (1, 0)):
                csv_path = tmp_path / f"r{n}.csv"
                calls = []
                ran = _run_points(client, [Point((float(v),), 0) for v in range(1, n + 1)], axes, "paper-case1",
                                  tmp_path, 60, [], "in-process", False, csv_path, _columns(axes), True, None, runner,
                                  on_tail=lambda: calls.append(len(read_rows(csv_path))))
                assert ran == n and calls == [rows_before_tail]
    finally:
        cluster.close()


def test_the_cluster_closing_beside_the_report_hands_its_error_back(caplog):
    """sweep's `_Closing`: the client and then the cluster are closed in a thread; `wait` joins it and raises
    what closing raised, or (beside the report's own error) logs it instead. Stand-ins for the client and
    cluster record the calls (a unit test of the hand-over; the sweeps above close real clusters)."""
    import threading

    from quadsitl.tools.sweep import _Closing

    class Part:
        def __init__(self, calls, name, fails=False):
            self.calls, self.name, self.fails = calls, name, fails

        def close(self):
            self.calls.append((self.name, threading.current_thread().name))
            if self.fails:
                raise RuntimeError(f"{self.name} would not close")

    calls = []
    _Closing(Part(calls, "client"), Part(calls, "cluster")).wait()
    assert [c[0] for c in calls] == ["client", "cluster"] and calls[0][1] == "quadsitl-sweep-close"
    calls.clear()
    _Closing(Part(calls, "client"), None).wait()  # a remote scheduler: no cluster of ours
    assert [c[0] for c in calls] == ["client"]
    with pytest.raises(RuntimeError, match="cluster would not close"):
        _Closing(Part(calls, "client"), Part(calls, "cluster", fails=True)).wait()
    with caplog.at_level("WARNING", logger="quadsitl.sweep"):
        _Closing(Part(calls, "client", fails=True), Part(calls, "cluster")).wait(raising=False)
    assert "client would not close" in caplog.text


def test_log_scales_of_the_reports_are_labelled_in_plain_numbers():
    """The RMS maps' colour bars and RMS plots label their log scales as 0.01, 0.02 (not mathtext's 10^-2,
    a parse per new label), and still label minor ticks where a scale spans less than a decade."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from quadsitl.tools.sweep_report import draw_grid, plain_log_labels, rms_colorbar, rms_norm

    fig, ax = plt.subplots()
    ax.semilogy([0, 1], [0.006, 0.04])
    plain_log_labels(ax.yaxis)
    fig.canvas.draw()
    labels = [t.get_text() for t in ax.yaxis.get_majorticklabels() + ax.yaxis.get_minorticklabels() if t.get_text()]
    assert "0.01" in labels and "0.02" in labels and not any("$" in t for t in labels), labels
    plt.close(fig)

    fig, ax = plt.subplots()
    rms = np.array([[0.006, 0.03], [0.01, 0.04]])
    flags = np.zeros_like(rms, dtype=bool)
    im = draw_grid(ax, Axis.parse("smc.rho=0.8,1.2"), Axis.parse("smc.lambda=1,2"), rms, flags, flags, rms_norm([rms]))
    rms_colorbar(fig, im, ax)
    fig.canvas.draw()
    bar = fig.axes[-1].yaxis
    labels = [t.get_text() for t in bar.get_majorticklabels() + bar.get_minorticklabels() if t.get_text()]
    assert "0.01" in labels and not any("$" in t for t in labels), labels
    plt.close(fig)
