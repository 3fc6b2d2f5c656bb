"""PNG figures of a flight, after the paper's Fig. 3-8, plus tracking error and s(t)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from quadsitl.tools.metrics import Series, joined  # noqa: E402


def save_figure(fig, path: Path, dpi: float | None = 110) -> Path:
    """Laid out, written (dpi None: the figure's own) and closed."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def make_figures(truth: Series, internals: Series, out: Path, title: str, bound_L: float) -> list[Path]:
    t_us, ti, ii = joined(truth, internals)
    traj_t = internals["traj_t"][ii]
    on = internals["phase"][ii] == 4.0
    tt = traj_t[on]
    x, rx = truth["p_n"][ti][on], internals["ref_n"][ii][on]
    y, ry = truth["p_e"][ti][on], internals["ref_e"][ii][on]
    files = []

    fig, ax = plt.subplots(figsize=(8, 3.5))
    ts = truth.t_us * 1e-6
    ax.plot(ts, truth["gamma_x"], lw=0.8, label="gamma_x")
    ax.plot(ts, truth["gamma_y"], lw=0.8, label="gamma_y", alpha=0.7)
    if bound_L > 0:
        for v in (bound_L, -bound_L):
            ax.axhline(v, color="k", ls="--", lw=0.7)
    ax.set(xlabel="simulation time [s]", ylabel="gamma [m/s^4]", title=f"{title}: injected disturbance (Fig. 3), |gamma| <= L = {bound_L:g}")
    ax.legend(loc="upper right")
    files.append(save_figure(fig, out / "fig3_disturbance.png"))

    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(tt, rx, "k--", lw=1.2, label="r(t)")
    ax.plot(tt, x, lw=1.0, label="x(t)")
    ax.set(xlabel="trajectory time [s]", ylabel="x north [m]", title=f"{title}: x(t) against r(t) (Fig. 4 / 7)")
    ax.legend()
    files.append(save_figure(fig, out / "fig4_tracking.png"))

    fig, ax = plt.subplots(figsize=(8, 4))
    if tt.size:
        mid = 0.5 * (tt.min() + tt.max())
        z = (tt > mid - 2.0) & (tt < mid + 2.0)
        ax.plot(tt[z], rx[z], "k--", lw=1.2, label="r(t)")
        ax.plot(tt[z], x[z], lw=1.0, label="x(t)")
    ax.set(xlabel="trajectory time [s]", ylabel="x north [m]", title=f"{title}: zoom on the tracking (Fig. 5)")
    ax.legend()
    files.append(save_figure(fig, out / "fig5_zoom.png"))

    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    axes[0].plot(tt, internals["snap_x"][ii][on], lw=0.5)
    axes[0].set(ylabel="commanded x'''' [m/s^4]", title=f"{title}: sliding-mode control signal (Fig. 6 / 8)")
    axes[1].plot(tt, internals["sw_x"][ii][on], lw=0.5, color="C1")
    axes[1].set(xlabel="trajectory time [s]", ylabel="-rho sw(s_x) [m/s^4]")
    files.append(save_figure(fig, out / "fig6_control.png"))

    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(tt, x - rx, lw=0.8, label="x - r_x")
    ax.plot(tt, y - ry, lw=0.8, label="y - r_y")
    ax.plot(tt, np.hypot(x - rx, y - ry), lw=1.0, color="k", label="horizontal")
    ax.set(xlabel="trajectory time [s]", ylabel="tracking error [m]", title=f"{title}: tracking error, true position")
    ax.legend()
    files.append(save_figure(fig, out / "tracking_error.png"))

    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(tt, internals["s_x"][ii][on], lw=0.6, label="s_x")
    ax.plot(tt, internals["s_y"][ii][on], lw=0.6, label="s_y", alpha=0.7)
    ax.set(xlabel="trajectory time [s]", ylabel="s [m/s^3]", title=f"{title}: sliding variable s(t)")
    ax.legend()
    files.append(save_figure(fig, out / "sliding_surface.png"))
    return files
