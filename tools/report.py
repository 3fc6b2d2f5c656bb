"""`quadsitl report RUN`: re-print a run's summary and regenerate its figures from what the run folder keeps.

A flight's summary comes from its metrics.json (or, for a run killed before writing one, is computed
again from its captures and its scenario.yaml) and its figures from plant.cap and fc.cap; a sweep's
heatmaps and summary.md from results.csv and sweep.json; a comparison's from each controller's sweep.
RUN is a folder, a run's name under the runs folder, or `latest`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from quadsitl.common.config import ConfigError
from quadsitl.tools.runs import RunInfo, describe, list_runs, read_json, runs_root


class ReportError(Exception):
    """The run cannot be reported; the message says why."""


def resolve(run: str) -> Path:
    """A path as given, else a name under the runs folder; `latest` is the newest run there."""
    if run == "latest":
        runs = [r for r in list_runs() if r.kind != "?"]
        if not runs:
            raise ReportError(f"no runs under {runs_root()}")
        return runs[-1].path
    for path in (Path(run), runs_root() / run):
        if path.is_dir():
            return path
    raise ReportError(f"{run}: no such run folder (here or under {runs_root()}; `quadsitl runs` lists them)")


def _message_count(mcap: Path) -> int:
    if not mcap.exists():
        return 0
    from mcap.reader import make_reader

    try:
        with mcap.open("rb") as f:
            return make_reader(f).get_summary().statistics.message_count
    except Exception:  # noqa: BLE001 (no summary: a killed run; `quadsitl mcap RUN` rebuilds it)
        return 0


def report_flight(path: Path, figures: bool = True, echo=print) -> list[Path]:
    """The flight's summary as `fly` printed it, and its figures written again; returns the figures."""
    from quadsitl.common.scenario import read_scenario
    from quadsitl.tools.fly import summary, validate
    from quadsitl.tools.metrics import compute_metrics, load_floats, read_metrics

    caps = path / "plant.cap", path / "fc.cap"
    have_caps = all(c.exists() for c in caps)
    m = read_json(path / "metrics.json")
    if m is not None:
        m = read_metrics(path / "metrics.json")
        missing = [k for k in ("disturbance", "tracking", "tracking_rms_m", "scenario", "gain_check") if k not in m]
        if missing:
            raise ReportError(f"{path / 'metrics.json'}: not a flight's metrics (no {', '.join(missing)})")
        if not all(isinstance(m[k], dict) for k in ("disturbance", "tracking", "tracking_rms_m")):
            raise ReportError(f"{path / 'metrics.json'}: not a flight's metrics (disturbance, tracking and "
                              "tracking_rms_m must be objects)")
        bound_L = float(m["disturbance"].get("bound_L") or 0.0)
    elif have_caps and (path / "scenario.yaml").exists():  # killed before the end: the captures still hold it
        scenario = read_scenario(str(path / "scenario.yaml"), [])
        bound_L, rho, gain_line = validate(scenario)
        m = compute_metrics(load_floats(caps[0], "plant/truth"), load_floats(caps[1], "fc/internals"),
                            load_floats(caps[1], "fc/loop"), bound_L, rho)
        m.update(scenario=scenario.get("name", "scenario"), seed="?", clock="?", gain_check=gain_line,
                 controller=(scenario.get("fc") or {}).get("controller", "smc"))
        why = "an unreadable" if (path / "metrics.json").exists() else "no"
        echo(f"note: {path} has {why} metrics.json (the run stopped early); the summary is computed from its captures")
    else:
        raise ReportError(f"{path}: neither metrics.json nor both captures (plant.cap, fc.cap) to report from")
    files: list[Path] = []
    if figures and have_caps:
        from quadsitl.tools.figures import make_figures

        truth, internals = load_floats(caps[0], "plant/truth"), load_floats(caps[1], "fc/internals")
        if truth.t_us.size and internals.t_us.size:
            files = make_figures(truth, internals, path, str(m.get("scenario", "flight")), bound_L)
    lines = summary(m, path, len(files), _message_count(path / "flight.mcap")).splitlines()
    echo("\n".join(lines[:-1]))  # the last line says what `fly` wrote; this says what was regenerated
    if figures and not have_caps:
        echo("  no figures: the run kept no captures (plant.cap, fc.cap)")
    elif figures:
        echo(f"  regenerated {len(files)} figures in {path}")
    return files


def report_sweep(path: Path, figures: bool = True, echo=print) -> list[Path]:
    """A sweep's heatmaps and summary.md from its results.csv and sweep.json, then summary.md printed."""
    from quadsitl.tools.sweep import SweepResult, read_rows
    from quadsitl.tools.sweep_report import heatmaps, write_summary

    spec = read_json(path / "sweep.json")
    axes = _axes(path, spec)
    result = SweepResult(path, read_rows(path / "results.csv"))
    if figures and result.rows:
        result.figures = heatmaps(result, axes)
    else:  # the maps already there are the ones summary.md names
        result.figures = sorted(p for p in path.glob("*.png") if p.name.startswith(("heatmap_", "rms_")))
    write_summary(result, axes, str(spec.get("scenario", "?")))
    echo((path / "summary.md").read_text())
    return result.figures


def _axes(folder: Path, spec: dict | None) -> list:
    """The grid's axes from a sweep.json, or ReportError naming the file."""
    from quadsitl.tools.sweep import Axis

    if not spec or not isinstance(spec.get("axes"), list):
        raise ReportError(f"{folder}: no readable sweep.json (the grid's keys and values)")
    try:
        return [Axis(str(key), tuple(float(v) for v in values)) for key, values in spec["axes"]]
    except (TypeError, ValueError) as exc:
        raise ReportError(f"{folder / 'sweep.json'}: axes unreadable ({exc})") from None


def report_compare(path: Path, figures: bool = True, echo=print) -> list[Path]:
    """A controller comparison: each controller's sweep in its folder, then the side-by-side report."""
    from quadsitl.tools.compare import side_by_side, write_comparison
    from quadsitl.tools.sweep import SweepResult, read_rows
    from quadsitl.tools.sweep_report import slug

    if not (path / "results.csv").exists():
        raise ReportError(f"{path}: the comparison has not finished (no results.csv): rerun its sweep with --out {path}")
    names = list(dict.fromkeys(r.get("fc.controller") or "?" for r in read_rows(path / "results.csv")))
    results, spec = {}, None
    for c in names:
        sub = path / slug(c)
        spec = read_json(sub / "sweep.json")
        if not spec:
            raise ReportError(f"{sub}: controller {c}'s sweep folder has no sweep.json")
        results[c] = SweepResult(sub, read_rows(sub / "results.csv"))
    axes = _axes(path / slug(names[-1]), spec) if names else []
    if figures:
        files = side_by_side(results, axes, path)
    else:  # the maps already there are the ones summary.md names
        files = sorted(path.glob("controllers_*.png"))
    write_comparison(results, axes, str(spec.get("scenario", "?")) if spec else "?", path, files)
    echo((path / "summary.md").read_text())
    return files


def report_up(info: RunInfo, echo=print) -> list[Path]:
    """A ground session keeps logs, not a flight's figures: say what it holds and how to open it."""
    echo(f"{info.path}: ground session (quadsitl up) of {info.scenario}; {info.outcome}"
         + (f"; {info.headline}" if info.headline else ""))
    for p in sorted(info.path.iterdir()):
        if p.is_file():
            echo(f"  {p.name:<16} {p.stat().st_size / 1e6:8.2f} MB")
    echo("  run.mcap opens in Foxglove (tools/foxglove-layout.json); ground.tlog in MAVExplorer or QGroundControl")
    return []


def report(run: str, figures: bool = True, echo=print) -> list[Path]:
    path = resolve(run)
    info = describe(path)
    if info.kind == "fly":
        return report_flight(path, figures, echo)
    if info.kind == "sweep":
        return report_sweep(path, figures, echo)
    if info.kind == "compare":
        return report_compare(path, figures, echo)
    if info.kind == "up":
        return report_up(info, echo)
    raise ReportError(f"{path}: {info.outcome} (no metrics.json, results.csv, ground.tlog or captures)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", metavar="RUN", help="run folder, a run's name under the runs folder, or `latest`")
    p.add_argument("--no-figures", action="store_true",
                   help="re-print the summary without drawing the figures again (a sweep's summary.md is rewritten)")


def main(args: argparse.Namespace) -> int:
    try:
        report(args.run_dir, not args.no_figures)
    except (ReportError, ConfigError) as exc:
        print(f"quadsitl report: {exc}", file=sys.stderr)
        return 2
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:  # damaged in a way no check foresaw
        print(f"quadsitl report: {args.run_dir}: cannot be read: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    return 0
