"""`quadsitl sweep`: a grid of lockstep flights on Dask distributed, as a CSV, heatmaps and a summary.

Each point flies inside a Dask worker (tools/fly.py flight_metrics: the plant and fc objects in the
worker's process over the in-memory link, nothing written unless `--captures`); with `--isolation process`
each is a full `quadsitl fly` subprocess instead (its own plant and fc processes over UDP, on ports of their
own; captures kept, MCAP left for `quadsitl mcap RUN_DIR`). Either way a point that raises, hangs or
crashes costs only its own row (a worker that dies is retried once). By default a `LocalCluster` of
`--workers` processes; with `--scheduler ADDRESS`, any running Dask scheduler (its workers need quadsitl
installed). Rows go to `results.csv` as points finish, so an
interrupted sweep resumes from the rows it has: a point with a row (done or failed) is not run again.

Keys are scenario keys as `fly --set` takes them (`fc.controller=smc,px4-pid,se3` flies the grid once per
controller and reports them side by side: tools/compare.py), or these short names:
`smc.rho` (SMC_RHO), `smc.phi` (SMC_PHI), `smc.switch` (SMC_SWITCH), `smc.k1..k3`,
`disturbance.L` (the paper disturbance's bound, with its flat at 0.6 L as in the paper's Fig. 3),
`model.mass`, `model.inertia`, `model.kf`, `model.km` (the fc's model against the vehicle: fc.model.*_scale),
`plant.motor_lag` (the plant's motor lag against its file).

Python API, for tests: `sweep(scenario, [Axis.parse("smc.rho=0.4,1.2")], ...) -> SweepResult`.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import logging
import math
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from quadsitl.tools.metrics import read_metrics
from quadsitl.tools.sweep_report import heatmaps, import_plotting_in_background, write_summary
from quadsitl.tools.runs import new_run_dir

log = logging.getLogger("quadsitl.sweep")

ALIASES = {
    "smc.rho": ["fc.params.SMC_RHO={v}"], "smc.phi": ["fc.params.SMC_PHI={v}"],
    "smc.switch": ["fc.params.SMC_SWITCH={v}"], "smc.k1": ["fc.params.SMC_K1={v}"],
    "smc.k2": ["fc.params.SMC_K2={v}"], "smc.k3": ["fc.params.SMC_K3={v}"],
    "disturbance.L": ["plant.disturbances.0.bound_L={v}", "plant.disturbances.0.offset={offset}"],
    "model.mass": ["fc.model.mass_scale={v}"], "model.inertia": ["fc.model.inertia_scale={v}"],
    "model.kf": ["fc.model.thrust_coefficient_scale={v}"], "model.km": ["fc.model.torque_coefficient_scale={v}"],
    "plant.motor_lag": ["plant.vehicle_scale.motor_time_constant_scale={v}"],
}
METRIC_COLUMNS = ("tracking_rms_m", "tracking_max_m", "transient_peak_m", "whole_rms_m", "final_error_m", "diverged",
                  "s_rms", "switching_rate_hz", "actuator_activity_per_s", "max_tilt_deg", "sim_seconds", "wall_seconds")


@dataclass(frozen=True)
class Axis:
    key: str
    values: tuple[float, ...]

    @classmethod
    def parse(cls, text: str) -> "Axis":
        """KEY=V1,V2,... or KEY=START:STOP:N (N values, ends included)."""
        key, sep, spec = text.partition("=")
        if not sep or not key or not spec:
            raise ValueError(f"--vary {text!r}: expected KEY=V1,V2,... or KEY=START:STOP:N")
        try:
            if ":" in spec:
                start, stop, n = spec.split(":")
                if int(n) < 1:
                    raise ValueError
                values = tuple(float(v) for v in np.linspace(float(start), float(stop), int(n)))
            else:
                values = tuple(float(v) for v in spec.split(","))
        except ValueError:
            raise ValueError(f"--vary {text!r}: values must be numbers (V1,V2 or START:STOP:N with N >= 1)") from None
        return cls(key.strip(), tuple(round(v, 12) for v in values))


def overrides_for(key: str, value: float) -> list[str]:
    """The `fly --set` overrides one axis value stands for."""
    text = f"{value:g}" if float(value) != int(value) or abs(value) >= 1e15 else str(int(value))
    if key in ALIASES:
        return [o.format(v=text, offset=f"{0.6 * value:g}") for o in ALIASES[key]]
    return [f"{key}={text}"]


@dataclass(frozen=True)
class Point:
    values: tuple[float, ...]
    seed: int

    def name(self, axes: list[Axis]) -> str:
        return "_".join(f"{a.key}={v:g}" for a, v in zip(axes, self.values)) + f"_seed={self.seed}"


def _sets(keys: list[str], values: list[float], extra: list[str]) -> list[str]:
    return [o for k, v in zip(keys, values) for o in overrides_for(k, v)] + list(extra)


def _row_with(row: dict, m: dict, start: float) -> dict:
    """A results row's figures from a flight's metrics (metrics.json's content)."""
    tr, ch = m["tracking"], m["chattering"]
    row.update(
        tracking_rms_m=m["tracking_rms_m"]["horizontal"], tracking_max_m=m["tracking_max_m"]["horizontal"],
        transient_peak_m=tr["transient"]["peak_m"]["horizontal"], whole_rms_m=tr["whole"]["rms_m"]["horizontal"],
        final_error_m=m["final_error_m"], diverged=bool(m["diverged"]),
        s_rms=math.hypot(m["s_rms"]["x"], m["s_rms"]["y"]) / math.sqrt(2.0),  # how hard the switching works
        switching_rate_hz=0.5 * (ch["switching_rate_hz"]["x"] + ch["switching_rate_hz"]["y"]),
        actuator_activity_per_s=ch["actuator_activity_per_s"],
        max_tilt_deg=math.degrees(m["max_tilt_rad"]), sim_seconds=m["wall"].get("flight_sim_seconds", m["sim_seconds"]),
        wall_seconds=time.monotonic() - start,
    )
    return row


def run_point(scenario: str, keys: list[str], values: list[float], seed: int, out_dir: str,
              timeout_s: float, extra: list[str]) -> dict:
    """One flight as `quadsitl fly` (a subprocess, on whichever worker runs it); its results row.

    `--isolation process`: a point that crashes or hangs the interpreter costs only its subprocess.
    """
    cmd = [sys.executable, "-m", "quadsitl.tools.cli", "fly", scenario, "--out", out_dir, "--seed", str(seed), "--no-figures", "--no-mcap",
           "--timeout", str(timeout_s), *sum((["--set", s] for s in _sets(keys, values, extra)), [])]
    row: dict = {k: v for k, v in zip(keys, values)}
    row.update(seed=seed, status="ok", reason="")
    start = time.monotonic()
    try:
        env = {**os.environ, "QUADSITL_SPIN_S": "0"}  # no busy polling: parallel flights share the cores
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s + 60.0, env=env)
    except subprocess.TimeoutExpired:
        row.update(status="timeout", reason=f"no result after {timeout_s + 60:g} s of wall time")
        return row
    metrics_file = Path(out_dir) / "metrics.json"
    if run.returncode != 0 or not metrics_file.exists():
        lines = [x for x in (run.stderr + run.stdout).strip().splitlines() if x.strip()]
        reason = lines[-1].removeprefix("quadsitl fly: ") if lines else f"fly exited {run.returncode}"
        row.update(status="failed", reason=reason[:300])
        if not metrics_file.exists():
            return row
    if "timeout after" in run.stdout:
        row.update(status="timeout", reason=f"no landing after {timeout_s:g} s of wall time")
    return _row_with(row, read_metrics(metrics_file), start)  # null (no finite figure) comes back as NaN


def run_point_in_process(scenario: str, keys: list[str], values: list[float], seed: int, out_dir: str | None,
                         timeout_s: float, extra: list[str]) -> dict:
    """One flight in the worker's own process (tools/fly.py flight_metrics); its results row.

    Nothing is written unless `out_dir` is given (then the run folder `fly --in-process` writes). A point
    that raises is a failed row with the reason; one that runs past `timeout_s` is stopped (tools/watchdog.py)
    and is a timeout row; one stuck where Python cannot stop it ends its worker, which Dask retries once.
    """
    from quadsitl.common.config import ConfigError
    from quadsitl.tools.fly import fly, flight_metrics
    from quadsitl.tools.watchdog import PointTimeout, deadline

    row: dict = {k: v for k, v in zip(keys, values)}
    row.update(seed=seed, status="ok", reason="")
    start = time.monotonic()
    try:
        with deadline(timeout_s + 30.0):
            if out_dir is None:
                m, flown = flight_metrics(scenario, _sets(keys, values, extra), seed, timeout_s)
            else:
                run = fly(scenario, Path(out_dir), seed, overrides=_sets(keys, values, extra), timeout_s=timeout_s,
                          figures=False, echo=lambda *_: None, mcap=False, in_process=True)
                m, flown = run.metrics, run.flown
    except ConfigError as exc:
        row.update(status="failed", reason=str(exc)[:300])
        return row
    except PointTimeout:
        row.update(status="timeout", reason=f"stopped after {timeout_s + 30:g} s of wall time")
        return row
    except Exception as exc:  # a bug in the flight's set-up: the row says which
        row.update(status="failed", reason=f"{type(exc).__name__}: {exc}"[:300])
        return row
    if flown.error:
        row.update(status="failed", reason=flown.error[:300])
    elif flown.timed_out:
        row.update(status="timeout", reason=f"no landing after {timeout_s:g} s of wall time")
    return _row_with(row, m, start)


@dataclass
class SweepResult:
    out: Path
    rows: list[dict]
    figures: list[Path] = field(default_factory=list)
    ran: int = 0  # points run by this call (the rest were already in results.csv)

    def row(self, **values) -> list[dict]:
        return [r for r in self.rows if all(abs(float(r[k]) - v) < 1e-9 for k, v in values.items())]


def _columns(axes: list[Axis]) -> list[str]:
    return [a.key for a in axes] + ["seed", "status", "reason", *METRIC_COLUMNS]


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _key(row: dict, axes: list[Axis]) -> tuple:
    return tuple(round(float(row[a.key]), 9) for a in axes) + (int(row["seed"]),)


ISOLATIONS = ("in-process", "process")


def sweep(scenario: str, axes: list[Axis], seeds: int = 1, workers: int = 2, scheduler: str | None = None,
          out: str | Path = "sweep", timeout_s: float = 600.0, extra: list[str] = (), progress=None,
          isolation: str = "in-process", captures: bool = False) -> SweepResult:
    """Run every point of the grid that results.csv in `out` lacks; write CSV, heatmaps and summary.

    isolation "in-process": each point flies inside its Dask worker (tools/fly.py flight_metrics), writing
    nothing unless `captures` (then each point's run folder, as `fly --in-process` writes it); "process":
    each point is a `quadsitl fly` subprocess (two more processes over UDP, run folder always kept).
    """
    import dask
    from distributed import Client, LocalCluster

    if isolation not in ISOLATIONS:
        raise ValueError(f"isolation {isolation!r}: one of {', '.join(ISOLATIONS)}")

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep.json").write_text(json.dumps({"scenario": scenario, "axes": [[a.key, a.values] for a in axes],
                                                "seeds": seeds, "extra": list(extra)}, indent=1))
    csv_path = out / "results.csv"
    rows = read_rows(csv_path)
    done = {_key(r, axes) for r in rows}
    points = [Point(tuple(v), s) for v in itertools.product(*(a.values for a in axes)) for s in range(seeds)]
    todo = [p for p in points if tuple(round(v, 9) for v in p.values) + (p.seed,) not in done]
    columns = _columns(axes)
    new_file = not csv_path.exists()
    if not new_file:  # resuming: rows go on under the file's own header (one written by an older version too)
        with csv_path.open(newline="") as f:
            columns = next(csv.reader(f), None) or columns
    ran, closing = 0, None
    if todo:
        cluster = None
        if scheduler:
            client = Client(scheduler)
            if client.dashboard_link:  # the scheduler's own dashboard (a LocalCluster here runs without one)
                print(f"quadsitl sweep: Dask dashboard at {client.dashboard_link}", flush=True)
        else:
            with dask.config.set({"distributed.scheduler.allowed-failures": 1}):  # a point that kills its worker: 1 retry
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                                       silence_logs=40)
            client = Client(cluster)
        try:
            ran = _run_points(client, todo, axes, scenario, out, timeout_s, list(extra), isolation, captures,
                              csv_path, columns, new_file, progress, on_tail=import_plotting_in_background)
        except BaseException:
            _close(client, cluster)
            raise
        closing = _Closing(client, cluster)  # the cluster stops while the report is drawn (~0.3 s here)
    try:
        rows = read_rows(csv_path)  # the report reads the rows back: the loop keeps none
        result = SweepResult(out, rows, ran=ran)
        result.figures = heatmaps(result, axes)  # (one key: a line plot instead)
        write_summary(result, axes, scenario)
    except BaseException:
        if closing is not None:
            closing.wait(raising=False)  # the report's error goes on; a close error beside it is logged
        raise
    if closing is not None:
        closing.wait()
    return result


def _close(client, cluster) -> None:
    client.close()
    if cluster is not None:
        cluster.close()


class _Closing:
    """`_close` in a thread of its own; `wait` joins it and raises what it raised (or logs it)."""

    def __init__(self, client, cluster) -> None:
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(client, cluster), name="quadsitl-sweep-close")
        self._thread.start()

    def _run(self, client, cluster) -> None:
        try:
            _close(client, cluster)
        except BaseException as exc:  # handed to wait(), in the caller's thread
            self.error = exc

    def wait(self, raising: bool = True) -> None:
        self._thread.join()
        if self.error is not None:
            if raising:
                raise self.error
            log.warning("closing the Dask client and cluster failed too: %s: %s", type(self.error).__name__, self.error)


def _run_points(client, todo: list[Point], axes: list[Axis], scenario: str, out: Path, timeout_s: float,
                extra: list[str], isolation: str, captures: bool, csv_path: Path, columns: list[str], new_file: bool,
                progress, runner=None, on_tail=None) -> int:
    """Fly `todo` on the cluster, each row appended to the CSV as its point finishes; how many ran.

    At most a window of points is submitted at a time (4 per worker thread, at least 8), and each result
    is released once written, so a sweep of any size holds a bounded number of points in the client.
    `on_tail` is called once, when every point is submitted and a worker thread has none left to fly:
    work for a core that would otherwise idle until the last points land.
    """
    from distributed import as_completed

    keys = [a.key for a in axes]
    runner = runner or (run_point if isolation == "process" else run_point_in_process)
    keep = isolation == "process" or captures
    threads = sum(client.nthreads().values())
    window = max(8, 4 * threads)
    waiting = iter(todo)
    running: dict = {}
    done = as_completed()

    def submit_next() -> None:
        p = next(waiting, None)
        if p is not None:
            future = client.submit(runner, scenario, keys, list(p.values), p.seed,
                                   str((out / "runs" / p.name(axes)).resolve()) if keep else None, timeout_s, extra,
                                   pure=False)
            running[future.key] = p
            done.add(future)

    def tail() -> None:  # fewer points left than threads: nothing is queued (the window is >= 4 per thread)
        nonlocal on_tail
        if on_tail is not None and len(running) < threads:
            on_tail()
            on_tail = None

    for _ in range(window):
        submit_next()
    tail()
    start = time.monotonic()
    ran = failed = 0
    with csv_path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        if new_file:
            writer.writeheader()
        for future in done:
            p = running.pop(future.key)
            try:
                row = future.result()
            except Exception as exc:  # the worker itself failed (died twice): still a row, with the reason
                row = {**{a.key: v for a, v in zip(axes, p.values)}, "seed": p.seed, "status": "failed",
                       "reason": f"{type(exc).__name__}: {exc}"[:300]}
            future.release()  # nothing of a finished point stays in the client or on the cluster
            writer.writerow(row)
            f.flush()
            ran += 1
            failed += row["status"] != "ok"
            submit_next()
            tail()
            if progress is not None:
                progress(ran, len(todo), failed, time.monotonic() - start, len(running))
    return ran


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario to fly at every point (name or YAML)")
    p.add_argument("--vary", action="append", required=True, metavar="KEY=V1,V2|KEY=START:STOP:N",
                   help="an axis of the grid (repeat for more)")
    p.add_argument("--seeds", type=int, default=1, help="seeds per point (default 1: seed 0)")
    p.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (default 2)")
    p.add_argument("--scheduler", default=None, help="address of a running Dask scheduler instead of a LocalCluster")
    p.add_argument("--out", default=None, help="folder (default runs/sweep-<scenario>-<time>); rerun to resume")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override for every point")
    p.add_argument("--timeout", type=float, default=600.0, help="wall seconds a point may take (default 600)")
    p.add_argument("--isolation", choices=ISOLATIONS, default="in-process",
                   help="in-process (default): each point flies inside its Dask worker, nothing written but the rows; "
                        "process: each point is a `quadsitl fly` subprocess (crash isolation, run folders kept)")
    p.add_argument("--captures", action="store_true", help="in-process: keep each point's captures in runs/<point>/")


def main(args: argparse.Namespace) -> int:
    from quadsitl.common.config import ConfigError
    from quadsitl.common.scenario import read_scenario

    from quadsitl.fc.controllers import controller_class
    from quadsitl.tools.compare import compare, controller_axis

    try:
        controllers, vary = controller_axis(args.vary)
        axes = [Axis.parse(v) for v in vary]
        if len({a.key for a in axes}) != len(axes):
            raise ValueError("--vary: a key appears twice")
        probe = list(args.set) + [o for a in axes for o in overrides_for(a.key, a.values[0])]
        read_scenario(args.scenario, probe)  # a bad key or value is refused before anything starts
        for c in controllers or ():
            controller_class(c)
        if args.seeds < 1 or args.workers < 1:
            raise ValueError("--seeds and --workers must be at least 1")
    except (ValueError, ConfigError) as exc:
        print(f"quadsitl sweep: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out).resolve() if args.out else new_run_dir(f"sweep-{Path(args.scenario).stem}")

    def bar(done: int, total: int, failed: int, elapsed: float, running: int) -> None:
        eta = elapsed / done * (total - done) if done else float("nan")
        filled = int(30 * done / total)
        sys.stderr.write(f"\r[{'#' * filled}{'.' * (30 - filled)}] {done}/{total} done, {running} running, "
                         f"{failed} failed, ETA {eta:.0f} s ")
        sys.stderr.flush()

    options = dict(seeds=args.seeds, workers=args.workers, scheduler=args.scheduler, timeout_s=args.timeout,
                   progress=bar, isolation=args.isolation, captures=args.captures)
    try:
        if controllers:
            compare(args.scenario, controllers, axes, out, list(args.set), **options)
            sys.stderr.write("\n")
            print(f"quadsitl sweep: {len(controllers)} controllers in {out / 'results.csv'}; summary {out / 'summary.md'}")
            print((out / "summary.md").read_text())
            return 0
        result = sweep(args.scenario, axes, out=out, extra=args.set, **options)
    except KeyboardInterrupt:
        print(f"\nquadsitl sweep: interrupted; rerun with --out {out} to resume", file=sys.stderr)
        return 130
    sys.stderr.write("\n")
    print(f"quadsitl sweep: {len(result.rows)} rows ({result.ran} run now) in {out / 'results.csv'}; "
          f"summary {out / 'summary.md'}; {len(result.figures)} heatmap(s)")
    print((out / "summary.md").read_text())
    return 0
