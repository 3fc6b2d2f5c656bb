"""`quadsitl sweep` on a real Dask LocalCluster with 2 workers: rows, heatmaps, failures, resume, seeds."""

import csv

import matplotlib.image as mpimg
import numpy as np
import pytest

from tests.test_fly import SHORT
from tools.metrics import load_floats
from tools.sweep import Axis, overrides_for, read_rows, run_point, sweep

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
    from tools.sweep import SweepResult, heatmaps, write_summary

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
