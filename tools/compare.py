"""Controllers side by side: `quadsitl sweep SCENARIO --vary fc.controller=smc,px4-pid,se3 [--vary ...]`.

The grid of the other axes is flown once per controller (each a sweep of its own in OUT/<controller>/, so each
resumes on its own), then reported together in OUT: results.csv with a `fc.controller` column, one figure per
pair of axes with a map per controller on one colour scale, and summary.md with, per controller, the figures
at every cell and the stability boundary.
"""

from __future__ import annotations

import csv
import itertools
import math
from pathlib import Path

import numpy as np

from quadsitl.tools.sweep import METRIC_COLUMNS, Axis, SweepResult, sweep
from quadsitl.tools.sweep_report import TRACKS_M, boundary, draw_grid, grid, plain_log_labels, rms_colorbar, rms_norm, slug

KEY = "fc.controller"


def controller_axis(vary: list[str]) -> tuple[list[str] | None, list[str]]:
    """The controllers of a `--vary fc.controller=a,b` (None without one) and the other --vary texts."""
    controllers, rest = None, []
    for text in vary:
        key, _, spec = text.partition("=")
        if key.strip() != KEY:
            rest.append(text)
            continue
        names = [c.strip() for c in spec.split(",") if c.strip()]
        if controllers is not None or not names or len(set(names)) != len(names):
            raise ValueError(f"--vary {text!r}: name each controller once, in one --vary {KEY}=a,b,...")
        folders = [slug(c) for c in names]
        if len(set(folders)) != len(folders):  # each sweeps into OUT/<its folder>: two must not share one
            raise ValueError(f"--vary {text!r}: two controllers would share a folder ({', '.join(folders)})")
        controllers = names
    return controllers, rest


def compare(scenario: str, controllers: list[str], axes: list[Axis], out: Path, extra: list[str] = (),
            **options) -> dict[str, SweepResult]:
    """One sweep per controller (OUT/<controller>/), then the side-by-side report in OUT."""
    out = Path(out)
    results = {}
    for c in controllers:
        results[c] = sweep(scenario, axes, out=out / slug(c), extra=[*extra, f"{KEY}={c}"], **options)
    write_rows(results, axes, out / "results.csv")
    figures = side_by_side(results, axes, out)
    write_comparison(results, axes, scenario, out, figures)
    return results


def write_rows(results: dict[str, SweepResult], axes: list[Axis], path: Path) -> None:
    columns = [KEY] + [a.key for a in axes] + ["seed", "status", "reason", *METRIC_COLUMNS]
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, columns, extrasaction="ignore")
        w.writeheader()
        for c, r in results.items():
            for row in r.rows:
                w.writerow({**row, KEY: c})


def side_by_side(results: dict[str, SweepResult], axes: list[Axis], out: Path) -> list[Path]:
    """Per pair of axes one figure: a map per controller, all on one colour scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from quadsitl.tools.figures import save_figure

    files = []
    for i, j in itertools.combinations(range(len(axes)), 2):
        grids = {c: grid(r, axes, i, j) for c, r in results.items()}
        norm = rms_norm([g[2] for g in grids.values()])
        nx, ny = len(axes[i].values), len(axes[j].values)
        fig, axs = plt.subplots(1, len(grids), figsize=(len(grids) * (2.2 + 0.9 * nx) + 1.5, 2.4 + 0.7 * ny),
                                dpi=100, squeeze=False, layout="constrained")
        im = None
        for k, (ax, (c, (_, _, rms, div, bad))) in enumerate(zip(axs[0], grids.items())):
            im = draw_grid(ax, axes[i], axes[j], rms, div, bad, norm)
            ax.set_title(c, fontsize=10)
            if k:
                ax.set_ylabel("")
        if im is not None:
            rms_colorbar(fig, im, list(axs[0]))
        fig.suptitle("RMS in cm, one colour scale; x diverged, ! failed", fontsize=9)
        path = out / f"controllers_{slug(axes[i].key)}__{slug(axes[j].key)}.png"
        fig.savefig(path)
        plt.close(fig)
        files.append(path)
    if len(axes) == 1:
        fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
        for c, r in results.items():
            xs = axes[0].values
            ys = [_mean(r, {axes[0].key: x}) for x in xs]
            ax.semilogy(xs, ys, "o-", label=c)
        plain_log_labels(ax.yaxis)
        ax.axhline(TRACKS_M, color="grey", ls="--", lw=1)
        ax.set_xlabel(axes[0].key)
        ax.set_ylabel("horizontal tracking RMS [m]")
        ax.legend(fontsize=8)
        files.append(save_figure(fig, out / f"controllers_{slug(axes[0].key)}.png", dpi=None))
    return files


def _mean(result: SweepResult, at: dict[str, float], column: str = "tracking_rms_m") -> float:
    rows = [r for r in result.rows if r.get(column) not in (None, "")
            and all(abs(float(r[k]) - v) < 1e-9 for k, v in at.items())]
    return float(np.mean([float(r[column]) for r in rows])) if rows else math.nan


def _cell(result: SweepResult, at: dict[str, float]) -> str:
    rows = [r for r in result.rows if all(abs(float(r[k]) - v) < 1e-9 for k, v in at.items())]
    ok = [r for r in rows if r["status"] == "ok"]
    if not ok:
        return "failed" if rows else "-"
    if any(str(r["diverged"]) == "True" for r in ok):
        return "div"
    return f"{_mean(result, at) * 100:.1f}"


def write_comparison(results: dict[str, SweepResult], axes: list[Axis], scenario: str, out: Path,
                     figures: list[Path]) -> Path:
    names = list(results)
    lines = [f"# Controllers compared on {scenario}", "",
             f"Controllers: {', '.join(f'`{c}`' for c in names)}; varied: "
             + (", ".join(f"`{a.key}` = {list(a.values)}" for a in axes) or "nothing else") + ".", "",
             "Steady horizontal RMS in cm (t = 10..60 s of the trajectory, mean over seeds; div: diverged).", ""]
    # every cell of the grid, a column per controller
    lines += ["| " + " | ".join([a.key for a in axes] + names) + " |", "| " + " | ".join(["---"] * (len(axes) + len(names))) + " |"]
    for values in itertools.product(*(a.values for a in axes)):
        at = {a.key: v for a, v in zip(axes, values)}
        lines.append("| " + " | ".join([f"{v:g}" for v in values] + [_cell(results[c], at) for c in names]) + " |")
    lines.append("")
    # the grid's first point in full (with no other axis: the one point)
    first = {a.key: a.values[0] for a in axes}
    lines += [("At " + ", ".join(f"{k} = {v:g}" for k, v in first.items()) if first else "The flight") + ":", "",
              "| figure | " + " | ".join(names) + " |", "| --- | " + " | ".join(["---"] * len(names)) + " |"]
    for column, label, scale in (("tracking_rms_m", "steady RMS (10..60 s) [cm]", 100.0),
                                 ("transient_peak_m", "transient peak (0..10 s) [cm]", 100.0),
                                 ("whole_rms_m", "whole-trajectory RMS [cm]", 100.0),
                                 ("actuator_activity_per_s", "actuator activity [1/s]", 1.0),
                                 ("max_tilt_deg", "max tilt [deg]", 1.0)):
        lines.append(f"| {label} | " + " | ".join(f"{_mean(results[c], first, column) * scale:.2f}" for c in names) + " |")
    lines.append("")
    for i, j in itertools.combinations(range(len(axes)), 2):
        lines += [f"## Stability boundary per controller: {axes[j].key} against {axes[i].key}", "",
                  f"Tracks: not diverged and RMS <= {TRACKS_M * 100:g} cm; bounded: above; diverges: grows or ends above 1 m.",
                  "", f"| controller | {axes[i].key} | tracks at {axes[j].key} | bounded at | diverges at |",
                  "| --- | --- | --- | --- | --- |"]
        for c in names:
            for x, cls in boundary(results[c], axes, i, j):
                cells = [", ".join(f"{v:g}" for v in cls[k]) or "-" for k in ("tracks", "bounded", "diverged")]
                lines.append(f"| {c} | {x:g} | " + " | ".join(cells) + " |")
        lines.append("")
    lines.append("Rows: `results.csv` (and each controller's folder); maps: " + (", ".join(f"`{p.name}`" for p in figures) or "none"))
    path = out / "summary.md"
    path.write_text("\n".join(lines) + "\n")
    return path
