"""`quadsitl sweep`'s report: heatmaps (a line plot for one key), the stability boundary and summary.md,
all read back from the rows in results.csv (tools/sweep.py runs the points)."""

from __future__ import annotations

import itertools
import threading
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from quadsitl.tools.sweep import Axis, SweepResult


def grid(result: SweepResult, axes: list[Axis], i: int, j: int):
    """Mean tracking RMS and divergence over seeds (and over other axes) on the (i, j) plane."""
    xs, ys = axes[i].values, axes[j].values
    rms = np.full((len(ys), len(xs)), np.nan)
    div = np.zeros((len(ys), len(xs)), dtype=bool)
    bad = np.zeros((len(ys), len(xs)), dtype=bool)
    for a, x in enumerate(xs):
        for b, y in enumerate(ys):
            cell = [r for r in result.rows if abs(float(r[axes[i].key]) - x) < 1e-9 and abs(float(r[axes[j].key]) - y) < 1e-9]
            ok = [r for r in cell if r.get("tracking_rms_m") not in (None, "")]
            if ok:
                rms[b, a] = float(np.mean([float(r["tracking_rms_m"]) for r in ok]))
                div[b, a] = any(str(r["diverged"]) == "True" for r in ok)
            bad[b, a] = any(r["status"] != "ok" for r in cell) and not ok
    return xs, ys, rms, div, bad


def line_of(result: SweepResult, axis: Axis):
    """Mean RMS and any divergence per value of one axis (over seeds)."""
    rms, div = [], []
    for x in axis.values:
        ok = [r for r in result.rows if abs(float(r[axis.key]) - x) < 1e-9 and r.get("tracking_rms_m") not in (None, "")]
        rms.append(float(np.mean([float(r["tracking_rms_m"]) for r in ok])) if ok else np.nan)
        div.append(any(str(r["diverged"]) == "True" for r in ok))
    return list(axis.values), rms, div


def _import_plotting():
    """matplotlib (Agg), pyplot and the figure saver: half a second of imports on this machine."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from quadsitl.tools.figures import save_figure

    return plt, save_figure


def import_plotting_in_background() -> threading.Thread:
    """Start the plotting imports in a thread, for a moment a core would idle anyway (a sweep's last
    points, when a worker has nothing left to fly); `heatmaps` then finds them done, or waits for them
    on the import lock. A failure there is left for `heatmaps` to meet and report."""
    def run() -> None:
        try:
            _import_plotting()
        except Exception:  # pragma: no cover - heatmaps imports again and raises it where it is handled
            pass

    thread = threading.Thread(target=run, name="quadsitl-plot-imports", daemon=True)
    thread.start()
    return thread


def heatmaps(result: SweepResult, axes: list[Axis]) -> list[Path]:
    """One PNG per pair of varied keys: tracking RMS (log colour), diverged cells marked x, failed ones !."""
    plt, save_figure = _import_plotting()

    files = []
    for i in range(len(axes)) if len(axes) == 1 else ():  # one key: RMS against it
        xs, rms, div = line_of(result, axes[i])
        fig, ax = plt.subplots(figsize=(5.5, 3.5), dpi=100)
        ax.semilogy(xs, rms, "o-")
        plain_log_labels(ax.yaxis)
        for x, r, d in zip(xs, rms, div):
            if d:
                ax.plot(x, r, "x", color="red", markersize=12, mew=3)
        ax.axhline(TRACKS_M, color="grey", ls="--", lw=1)
        ax.set_xlabel(axes[i].key)
        ax.set_ylabel("horizontal tracking RMS [m]")
        ax.set_title(f"{result.out.name}: x diverged; dashed: {TRACKS_M * 100:g} cm", fontsize=9)
        files.append(save_figure(fig, result.out / f"rms_{slug(axes[i].key)}.png", dpi=None))
    for i, j in itertools.combinations(range(len(axes)), 2):
        xs, ys, rms, div, bad = grid(result, axes, i, j)
        fig, ax = plt.subplots(figsize=(3.2 + 0.9 * len(xs), 2.2 + 0.7 * len(ys)), dpi=100)
        im = draw_grid(ax, axes[i], axes[j], rms, div, bad, rms_norm([rms]))
        rms_colorbar(fig, im, ax)
        ax.set_title(f"{result.out.name}: RMS in cm; x diverged, ! failed", fontsize=9)
        files.append(save_figure(fig, result.out / f"heatmap_{slug(axes[i].key)}__{slug(axes[j].key)}.png", dpi=None))
    return files


def rms_norm(grids: list[np.ndarray]):
    """One logarithmic colour scale for every grid given (so maps side by side compare), or None."""
    from matplotlib.colors import LogNorm

    finite = np.concatenate([g[np.isfinite(g) & (g > 0)] for g in grids]) if grids else np.array([])
    return LogNorm(vmin=max(finite.min(), 1e-4), vmax=max(finite.max(), finite.min() * 10)) if finite.size else None


def plain_log_labels(axis) -> None:
    """A log axis labelled in plain numbers (0.01, 0.02) rather than matplotlib's 10^-2 in mathtext, whose
    every new label costs a parse of about 15 ms here: seven of them were a third of a sweep report's figure.
    (LogFormatter keeps matplotlib's choice of which minor ticks to label; only the text is ours.)"""
    from matplotlib.ticker import LogFormatter

    class Plain(LogFormatter):
        def _num_to_string(self, x, vmin, vmax):
            return f"{x:g}"

    axis.set_major_formatter(Plain())
    axis.set_minor_formatter(Plain(labelOnlyBase=False))


def rms_colorbar(fig, im, ax) -> None:
    """The colour bar of RMS maps drawn by `draw_grid` (`ax`: one axes or a list), its log scale in plain numbers."""
    from matplotlib.colors import LogNorm

    bar = fig.colorbar(im, ax=ax, label="horizontal tracking RMS [m]")
    if isinstance(im.norm, LogNorm):
        plain_log_labels(bar.ax.yaxis)


def draw_grid(ax, x_axis: Axis, y_axis: Axis, rms: np.ndarray, div: np.ndarray, bad: np.ndarray, norm):
    """One RMS map on `ax`: cells in cm, x where diverged, ! where the point failed; the image, for a colour bar."""
    xs, ys = x_axis.values, y_axis.values
    im = ax.imshow(np.where(rms > 0, rms, np.nan), origin="lower", cmap="viridis", norm=norm, aspect="auto")
    ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs])
    ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
    ax.set_xlabel(x_axis.key)
    ax.set_ylabel(y_axis.key)
    for b in range(len(ys)):
        for a in range(len(xs)):
            if div[b, a]:
                ax.text(a, b, "x", ha="center", va="center", color="red", fontsize=14, fontweight="bold")
            elif bad[b, a]:
                ax.text(a, b, "!", ha="center", va="center", color="orange", fontsize=14)
            elif np.isfinite(rms[b, a]):
                ax.text(a, b, f"{rms[b, a] * 100:.1f}", ha="center", va="center", color="white", fontsize=8)
    return im


def slug(key: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in key)


TRACKS_M = 0.05  # "tracks": not diverged and a horizontal RMS within this (the paper's Case I scale)


def _classes(result: SweepResult, axes: list[Axis], i: int, j: int, tol: float):
    """Per cell of the (i, j) plane: 'tracks' (RMS <= tol), 'bounded' (above tol), 'diverged', or None."""
    xs, ys, rms, div, _ = grid(result, axes, i, j)
    cls = [[None if not np.isfinite(rms[b, a]) else "diverged" if div[b, a] else "tracks" if rms[b, a] <= tol
            else "bounded" for a in range(len(xs))] for b in range(len(ys))]
    return xs, ys, cls


def boundary(result: SweepResult, axes: list[Axis], i: int, j: int, tol: float = TRACKS_M) -> list[tuple[float, dict]]:
    """For each value of axis i: the values of axis j in each class."""
    xs, ys, cls = _classes(result, axes, i, j, tol)
    return [(x, {c: [y for b, y in enumerate(ys) if cls[b][a] == c] for c in ("tracks", "bounded", "diverged")})
            for a, x in enumerate(xs)]


def _edges(result: SweepResult, axes: list[Axis], i: int, j: int, tol: float = TRACKS_M) -> list[str]:
    """Neighbouring cells (along either axis) where one tracks and the other does not."""
    xs, ys, cls = _classes(result, axes, i, j, tol)
    out = []
    for b in range(len(ys)):
        for a in range(len(xs)):
            for db, da in ((0, 1), (1, 0)):
                b2, a2 = b + db, a + da
                if b2 < len(ys) and a2 < len(xs) and None not in (cls[b][a], cls[b2][a2]) \
                        and (cls[b][a] == "tracks") != (cls[b2][a2] == "tracks"):
                    out.append(f"({xs[a]:g}, {ys[b]:g}) {cls[b][a]} | ({xs[a2]:g}, {ys[b2]:g}) {cls[b2][a2]}")
    return out


def write_summary(result: SweepResult, axes: list[Axis], scenario: str) -> Path:
    rows = result.rows
    n_ok = sum(r["status"] == "ok" for r in rows)
    lines = [f"# Sweep of {scenario}", "", f"{len(rows)} runs: {n_ok} flown, {len(rows) - n_ok} failed or timed out.",
             f"Varied: {', '.join(f'`{a.key}` = {list(a.values)}' for a in axes)}.", ""]
    diverged = [r for r in rows if str(r.get("diverged")) == "True"]
    lines.append(f"Diverged: {len(diverged)} of {n_ok} flown.")
    lines.append("")
    if len(axes) == 1:
        xs, rms, div = line_of(result, axes[0])
        lines += [f"| {axes[0].key} | horizontal RMS [m] | outcome |", "| --- | --- | --- |"]
        for x, r, d in zip(xs, rms, div):
            outcome = "-" if not np.isfinite(r) else "diverged" if d else "tracks" if r <= TRACKS_M else "bounded"
            lines.append(f"| {x:g} | {r:.4f} | {outcome} |")
        lines.append("")
    for i, j in itertools.combinations(range(len(axes)), 2):
        lines.append(f"## Stability boundary: {axes[j].key} against {axes[i].key}")
        lines.append("")
        lines.append(f"Tracks: not diverged and horizontal RMS <= {TRACKS_M * 100:g} cm; bounded: above that; "
                     "diverged: the error grows or ends above 1 m.")
        lines.append("")
        lines.append(f"| {axes[i].key} | tracks at {axes[j].key} | bounded at | diverges at |")
        lines.append("| --- | --- | --- | --- |")
        for x, c in boundary(result, axes, i, j):
            cells = [", ".join(f"{v:g}" for v in c[k]) or "-" for k in ("tracks", "bounded", "diverged")]
            lines.append(f"| {x:g} | " + " | ".join(cells) + " |")
        lines.append("")
        edges = _edges(result, axes, i, j)
        lines.append(f"The boundary (as ({axes[i].key}, {axes[j].key})) lies between: "
                     + ("; ".join(edges) if edges else "nowhere in this grid (one outcome only)") + ".")
        lines.append("")
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        lines.append("## Failed points")
        lines.append("")
        for r in failed:
            lines.append(f"- {', '.join(f'{a.key}={r[a.key]}' for a in axes)}, seed {r['seed']}: {r['status']}: {r['reason']}")
        lines.append("")
    lines.append("Rows: `results.csv`; maps: " + ", ".join(f"`{p.name}`" for p in result.figures))
    path = result.out / "summary.md"
    path.write_text("\n".join(lines) + "\n")
    return path
