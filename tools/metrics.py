"""Flight metrics from a run's captures: tracking error of the true position against the reference.

The error is reported over three windows of the trajectory: the whole of it, the transient (its first
SKIP_FIRST_S: the paper's cubic starts from rest with r''(0) = 2a, and the error peaks there) and the
steady part after it (the paper's figures). `tracking_rms_m` / `tracking_max_m` are the steady window's.

The plant's ground truth (full precision, at each frame time) and the fc's reference (its internals,
at each tick) are joined on simulation time. Wall-clock figures live under "wall" so that everything
else is identical between two lockstep runs with the same seed.

metrics.json is strict JSON: a number that is not finite (no trajectory flown, a run that blew up
to inf) is written as null by `write_metrics`, atomically, so a kill never leaves half a file.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quadsitl.common.capture import CaptureReader

SKIP_FIRST_S = 10.0  # the transient window: the paper's figures settle within the first seconds
DIVERGED_M = 1.0


@dataclass
class Series:
    t_us: np.ndarray
    fields: tuple[str, ...]
    values: np.ndarray  # rows = samples

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self.fields and not len(self.values):
            return np.zeros(0)  # a capture cut before its channel was declared: no samples
        return self.values[:, self.fields.index(name)]


def load_floats(path: str | Path, channel: str) -> Series:
    """Every record of a float channel of a capture."""
    r = CaptureReader(path)
    t, rows, fields = [], [], ()
    for ch, time_us, payload in r.read():
        if ch.name == channel:
            fields = ch.fields
            t.append(time_us)
            rows.append(r.floats(ch, payload))
    r.close()
    return Series(np.array(t, dtype=np.int64), fields, np.array(rows, dtype=float).reshape(len(rows), len(fields)))


def memory_floats(capture, channel: str) -> Series:
    """A float channel of an in-memory capture (common/capture.py FloatCapture), as load_floats reads a file."""
    fields, t_us, values = capture.arrays(channel)
    return Series(t_us, fields, values)


def _int(x: float) -> int | None:
    """A counter as an int; None if it is not finite (int(inf) would raise and lose metrics.json)."""
    return int(x) if math.isfinite(x) else None


def jsonable(obj):
    """obj with every non-finite float (numpy's too) as None: JSON has no NaN or infinity."""
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def write_metrics(path: str | Path, metrics: dict) -> None:
    """metrics.json as strict JSON (non-finite -> null), replaced atomically."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(jsonable(metrics), indent=2, allow_nan=False))
    os.replace(tmp, path)


def read_metrics(path: str | Path) -> dict:
    """metrics.json with every null back as NaN (the only nulls `write_metrics` writes are non-finite numbers)."""

    def nan(v):
        if isinstance(v, dict):
            return {k: nan(x) for k, x in v.items()}
        if isinstance(v, list):
            return [nan(x) for x in v]
        return math.nan if v is None else v

    return nan(json.loads(Path(path).read_text()))


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2))) if x.size else math.nan


def joined(truth: Series, internals: Series) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices into truth and internals at common times, and those times."""
    common, ti, ii = np.intersect1d(truth.t_us, internals.t_us, assume_unique=False, return_indices=True)
    return common, ti, ii


def _window(ex: np.ndarray, ey: np.ndarray, ez: np.ndarray, eh: np.ndarray, traj_t: np.ndarray,
            sel: np.ndarray) -> dict:
    """Tracking error over the samples `sel` picks: where it runs, its RMS and its peak, per axis."""
    w = np.nonzero(sel)[0]

    def peak(x: np.ndarray) -> float:
        return float(np.max(np.abs(x[w]))) if w.size else math.nan

    return {
        "from_trajectory_s": float(traj_t[w[0]]) if w.size else math.nan,
        "to_trajectory_s": float(traj_t[w[-1]]) if w.size else math.nan,
        "samples": int(w.size),
        "rms_m": {"x": _rms(ex[w]), "y": _rms(ey[w]), "z": _rms(ez[w]), "horizontal": _rms(eh[w])},
        "peak_m": {"x": peak(ex), "y": peak(ey), "z": peak(ez), "horizontal": peak(eh)},
    }


def chattering(internals: Series, ii: np.ndarray, sel: np.ndarray) -> dict:
    """How hard the switching works over the samples `sel` picks, to compare sign, saturation and tanh:
    sign changes of each axis's switching term sw(s) per second, and the mean rate of change of the
    rotor controls (mean over rotors of |du/dt|, controls as fractions of full speed, per second)."""
    w = ii[np.nonzero(sel)[0]]
    t = internals.t_us[w] * 1e-6
    span = float(t[-1] - t[0]) if t.size > 1 else 0.0
    out = {"switching_rate_hz": {}, "actuator_activity_per_s": math.nan}
    for axis in ("x", "y"):
        sw = np.sign(internals[f"sw_{axis}"][w])
        finite = np.isfinite(sw)  # none: a controller without a switching term (fc.controller other than smc)
        sw = sw[finite & (sw != 0.0)]
        flips = int(np.count_nonzero(sw[1:] != sw[:-1])) if sw.size > 1 else 0
        out["switching_rate_hz"][axis] = flips / span if span > 0.0 and finite.any() else math.nan
    if t.size > 1:
        u = np.stack([internals[f"u{k}"][w] for k in range(4)], axis=1)
        dt = np.diff(t)
        rates = np.abs(np.diff(u, axis=0)) / dt[:, None]
        ok = np.isfinite(rates).all(axis=1) & (dt > 0.0)
        out["actuator_activity_per_s"] = float(np.mean(rates[ok])) if ok.any() else math.nan
    return out


def compute_metrics(truth: Series, internals: Series, loop: Series | None, bound_L: float, rho: float) -> dict:
    """The numbers of metrics.json (deterministic part)."""
    t_us, ti, ii = joined(truth, internals)
    phase = internals["phase"][ii]
    traj_t = internals["traj_t"][ii]
    on_traj = phase == 4.0  # fc.flight.PHASES.index("trajectory")
    length = float(traj_t[on_traj].max()) if on_traj.any() else 0.0
    skip = min(SKIP_FIRST_S, 0.5 * length)  # a trajectory shorter than 20 s is judged on its second half
    window = on_traj & (traj_t >= skip)
    ex = truth["p_n"][ti] - internals["ref_n"][ii]
    ey = truth["p_e"][ti] - internals["ref_e"][ii]
    ez = truth["p_d"][ti] - internals["ref_d"][ii]
    eh = np.hypot(ex, ey)
    qw, qx, qy, qz = (truth[k] for k in ("q_w", "q_x", "q_y", "q_z"))
    tilt = np.arccos(np.clip(1.0 - 2.0 * (qx**2 + qy**2), -1.0, 1.0))
    gamma = truth["gamma_max"]  # running maximum over every physics step
    traj_idx = np.nonzero(on_traj)[0]
    final = float(eh[traj_idx[-1]]) if traj_idx.size else math.nan
    w = np.nonzero(window)[0]
    half = w.size // 2
    early = _rms(eh[w[: max(half, 1)]]) if w.size else math.nan
    late = _rms(eh[w[half:]]) if w.size else math.nan
    growing = bool(w.size and late > 2.0 * early and late > 0.05)
    m = {
        # tracking_rms_m and tracking_max_m are the steady window's; `tracking` has all three windows
        "window": {"from_trajectory_s": skip, "to_trajectory_s": float(traj_t[w[-1]]) if w.size else math.nan,
                   "samples": int(w.size)},
        "tracking": {
            "whole": _window(ex, ey, ez, eh, traj_t, on_traj),
            "transient": _window(ex, ey, ez, eh, traj_t, on_traj & (traj_t < skip)),
            "steady": _window(ex, ey, ez, eh, traj_t, window),
        },
        "chattering": chattering(internals, ii, on_traj),
        "tracking_rms_m": {"x": _rms(ex[w]), "y": _rms(ey[w]), "z": _rms(ez[w]), "horizontal": _rms(eh[w])},
        "tracking_max_m": {
            "x": float(np.max(np.abs(ex[w]))) if w.size else math.nan,
            "y": float(np.max(np.abs(ey[w]))) if w.size else math.nan,
            "z": float(np.max(np.abs(ez[w]))) if w.size else math.nan,
            "horizontal": float(np.max(eh[w])) if w.size else math.nan,
        },
        "final_error_m": final,
        "error_rms_first_half_m": early,
        "error_rms_second_half_m": late,
        "error_growing": growing,
        "diverged": bool(not math.isfinite(final) or final > DIVERGED_M or growing),
        "s_rms": {"x": _rms(internals["s_x"][ii][w]), "y": _rms(internals["s_y"][ii][w])},
        "max_tilt_rad": float(np.nanmax(tilt)) if tilt.size else math.nan,
        "disturbance": {"bound_L": bound_L, "max_abs_gamma_applied": float(gamma.max()) if gamma.size else 0.0,
                        "rho": rho, "rho_exceeds_L": rho > bound_L},
        "sim_seconds": float(truth.t_us[-1] * 1e-6) if truth.t_us.size else 0.0,
        "phases_reached": sorted({int(p) for p in internals["phase"] if math.isfinite(p)}),
    }
    if loop is not None and loop.t_us.size:
        last = loop.values[-1]
        m["loop"] = {"ticks": _int(last[loop.fields.index("ticks")]), "skipped": _int(last[loop.fields.index("skipped")])}
        m["wall"] = {"loop": {f: float(last[loop.fields.index(f)]) for f in loop.fields if f not in ("ticks", "skipped")}}
    return m
