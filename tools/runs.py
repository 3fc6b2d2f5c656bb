"""Run folders: where `fly`, `up` and `sweep` write (`./runs`, or `$QUADSITL_RUNS`), and `quadsitl runs`,
which lists them with scenario, date, outcome and headline figures.

A folder is read for what it holds, not for how it is named: metrics.json is a flight (`fly`),
sweep.json or results.csv a sweep, ground.tlog or bridge.cap a ground session (`up`). Nothing here
writes but `new_run_dir`, which makes a new run's empty folder; `quadsitl report RUN` (tools/report.py)
re-prints one run and regenerates its figures.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

RUNS_ENV = "QUADSITL_RUNS"
STAMP = "%Y%m%d-%H%M%S"


def runs_root() -> Path:
    """`$QUADSITL_RUNS` if set, else ./runs under the current folder: never inside the installation."""
    return Path(os.environ.get(RUNS_ENV) or "runs").resolve()


def new_run_dir(prefix: str) -> Path:
    """A fresh folder for a run, claimed at once: ROOT/PREFIX-YYYYMMDD-HHMMSS, with -2, -3, ... when runs start
    within one second, also runs started together (each mkdir either makes the folder or finds it taken).
    Where no folder can be made at all, the first free name comes back uncreated: the caller's own mkdir
    then says why."""
    base = runs_root() / f"{prefix}-{time.strftime(STAMP)}"
    path, n = base, 1
    while True:
        try:
            path.mkdir(parents=True)
            return path
        except FileExistsError:
            if not path.exists():  # a parent that is a file, not a folder: nothing can be made there
                return path
            n += 1  # another run's folder (or any file of that name)
            path = base.with_name(f"{base.name}-{n}")
        except OSError:
            return path


@dataclass(frozen=True)
class RunInfo:
    path: Path
    kind: str  # "fly", "sweep", "compare", "up", or "?" for a folder that holds none of their files
    scenario: str
    started: float  # Unix seconds: from the folder's name when it carries a stamp, else its files' times
    outcome: str
    headline: str

    def row(self) -> dict:
        return {"run": self.path.name, "kind": self.kind, "scenario": self.scenario,
                "date": time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.started)), "outcome": self.outcome,
                "headline": self.headline, "path": str(self.path)}


def _started(path: Path) -> float:
    for stamp in (path.name[-15:], path.name.rsplit("-", 1)[0][-15:]):  # PREFIX-STAMP, or PREFIX-STAMP-N
        try:
            return time.mktime(time.strptime(stamp, STAMP))
        except ValueError:
            pass
    try:
        return min(p.stat().st_mtime for p in [path, *path.iterdir()])
    except (OSError, ValueError):
        return 0.0


def read_json(path: Path) -> dict | None:
    """The object in a JSON file, or None if it is missing, unreadable or not an object."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):  # ValueError: bad JSON, or bytes that are not UTF-8
        return None
    return data if isinstance(data, dict) else None


def _get(d, *keys):
    """d[k1][k2]..., or None where a level is missing or not a mapping (metrics.json may be any JSON)."""
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return d


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _float(text) -> float | None:
    try:
        x = float(text)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _scenario_name(path: Path) -> str:
    import yaml

    try:
        data = yaml.safe_load((path / "scenario.yaml").read_text())
    except (OSError, ValueError, yaml.YAMLError):  # ValueError: not UTF-8
        return "?"
    return str(data.get("name", "?")) if isinstance(data, dict) else "?"


def _cm(x) -> str:
    return f"{100 * x:.2f} cm" if _finite(x) else "-"


def flight_outcome(m: dict) -> str:
    """metrics.json's outcome; runs from before it was written get one from their figures."""
    if m.get("outcome"):
        return str(m["outcome"])
    return "diverged" if m.get("diverged") else "flown"


def _fly(path: Path) -> RunInfo:
    m = read_json(path / "metrics.json")
    if m is None:
        caps = [p.name for p in (path / "plant.cap", path / "fc.cap") if p.exists()]
        what = "unreadable metrics.json" if (path / "metrics.json").exists() else "no metrics.json"
        outcome = f"incomplete: {what}" + (f" ({', '.join(caps)} kept: `quadsitl report` reads them)"
                                           if caps else "")
        return RunInfo(path, "fly", _scenario_name(path), _started(path), outcome, "")
    rtf = _get(m, "wall", "real_time_factor")
    parts = [f"steady RMS {_cm(_get(m, 'tracking', 'steady', 'rms_m', 'horizontal'))}",
             f"transient peak {_cm(_get(m, 'tracking', 'transient', 'peak_m', 'horizontal'))}"]
    if _finite(rtf):
        parts.append(f"{rtf:.1f}x real time ({m.get('clock', '?')})")
    parts.append(f"{m.get('controller', 'smc')}, seed {m.get('seed', '?')}")
    return RunInfo(path, "fly", str(m.get("scenario", _scenario_name(path))), _started(path), flight_outcome(m),
                   "; ".join(parts))


def _sweep(path: Path) -> RunInfo:
    from quadsitl.tools.sweep import read_rows

    spec = read_json(path / "sweep.json") or {}
    try:
        rows = read_rows(path / "results.csv")
    except (OSError, ValueError) as exc:
        return RunInfo(path, "sweep", str(spec.get("scenario", "?")), _started(path), f"unreadable results.csv: {exc}", "")
    kind = "compare" if (rows and "fc.controller" in rows[0]) or _is_compare(path) else "sweep"
    ok = [r for r in rows if r.get("status") == "ok"]
    diverged = sum(str(r.get("diverged")) == "True" for r in ok)
    rms = [x for x in (_float(r.get("tracking_rms_m")) for r in ok) if x is not None]
    total = _grid_size(spec)
    outcome = f"{len(rows)}" + (f" of {total}" if total else "") + f" points, {len(rows) - len(ok)} failed"
    if total and len(rows) < total:
        outcome += " (unfinished: rerun with --out to resume)"
    headline = f"{diverged} diverged; best steady RMS {_cm(min(rms))}" if rms else "no point flown"
    if kind == "compare":
        headline = f"controllers {', '.join(dict.fromkeys(r['fc.controller'] for r in rows))}; " + headline
        if not spec:
            spec = {"scenario": _scenario_of_compare(path)}
    return RunInfo(path, kind, str(spec.get("scenario", "?")), _started(path), outcome, headline)


def _grid_size(spec: dict) -> int | None:
    """Points in the grid sweep.json describes (axes x seeds), or None if it does not say."""
    try:
        n = math.prod(len(values) for _, values in spec["axes"] if isinstance(values, list)) * int(spec.get("seeds", 1))
    except (KeyError, TypeError, ValueError):
        return None
    return n or None


def _is_compare(path: Path) -> bool:
    """A controller comparison: subfolders that are sweeps (OUT/<controller>/sweep.json), before or after its
    own results.csv (written when every controller has flown)."""
    try:
        return any((sub / "sweep.json").exists() for sub in path.iterdir() if sub.is_dir())
    except OSError:
        return False


def _compare(path: Path) -> RunInfo:
    if (path / "results.csv").exists():
        return _sweep(path)
    done = [sub.name for sub in sorted(path.iterdir()) if (sub / "sweep.json").exists()]
    return RunInfo(path, "compare", _scenario_of_compare(path), _started(path),
                   "incomplete: no results.csv yet (rerun with --out to resume)", f"controllers so far: {', '.join(done)}")


def _scenario_of_compare(path: Path) -> str:
    for sub in sorted(path.iterdir()):
        spec = read_json(sub / "sweep.json") if sub.is_dir() else None
        if spec:
            return str(spec.get("scenario", "?"))
    return "?"


def _up(path: Path) -> RunInfo:
    mcap = path / "run.mcap"
    headline, outcome = "", "ended"
    if mcap.exists():
        try:
            from mcap.reader import make_reader

            with mcap.open("rb") as f:
                stats = make_reader(f).get_summary().statistics
            headline = (f"{stats.message_count} messages over {(stats.message_end_time - stats.message_start_time) / 1e9:.1f} s"
                        " in run.mcap")
        except Exception:  # noqa: BLE001 (a killed session's MCAP has no summary; it is still a run)
            outcome = "incomplete: run.mcap has no summary (`quadsitl mcap RUN` rebuilds it)"
    else:
        outcome = "incomplete: no run.mcap (`quadsitl mcap RUN` rebuilds it from the captures)"
    if (path / "ground.tlog").exists():
        headline += ("; " if headline else "") + f"ground.tlog {(path / 'ground.tlog').stat().st_size / 1e6:.1f} MB"
    return RunInfo(path, "up", _scenario_name(path), _started(path), outcome, headline)


def describe(path: Path) -> RunInfo:
    """What one run folder is and how it went (kind "?" when it holds no run's files)."""
    path = Path(path)
    ground = (path / "ground.tlog").exists() or (path / "bridge.cap").exists()
    if (path / "metrics.json").exists() or ((path / "fc.cap").exists() and not ground):
        return _fly(path)
    if (path / "sweep.json").exists() or (path / "results.csv").exists():
        return _sweep(path)
    if _is_compare(path):
        return _compare(path)
    if (path / "ground.tlog").exists() or (path / "bridge.cap").exists() or (path / "run.mcap").exists():
        return _up(path)
    return RunInfo(path, "?", _scenario_name(path), _started(path), "holds no run's files", "")


def list_runs(root: Path | None = None) -> list[RunInfo]:
    """Every folder directly under the runs folder, oldest first."""
    root = Path(root) if root else runs_root()
    if not root.is_dir():
        return []
    return sorted((_describe_or_say_why(p) for p in root.iterdir() if p.is_dir()),
                  key=lambda r: (r.started, r.path.name))


def _describe_or_say_why(path: Path) -> RunInfo:
    """One folder that cannot be read is a row saying why, not the end of the listing."""
    try:
        return describe(path)
    except Exception as exc:  # noqa: BLE001 (any file in any state: the listing goes on)
        return RunInfo(path, "?", "?", _started(path), f"unreadable: {type(exc).__name__}: {exc}", "")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--root", default=None, help=f"runs folder (default ${RUNS_ENV}, else ./runs)")
    p.add_argument("--json", action="store_true", help="one JSON object per run instead of the table")


def main(args: argparse.Namespace) -> int:
    root = Path(args.root) if args.root else runs_root()
    if not root.is_dir():
        print(f"quadsitl runs: no runs folder at {root} (fly, up and sweep write there; ${RUNS_ENV} moves it)",
              file=sys.stderr)
        return 1
    runs = list_runs(root)
    if args.json:
        for r in runs:
            print(json.dumps(r.row()))
        return 0
    print(f"{len(runs)} run(s) in {root}")
    for r in runs:
        row = r.row()
        print(f"{row['date']}  {r.kind:<7} {r.path.name}  [{r.scenario}]  {r.outcome}")
        if r.headline:
            print(f"    {r.headline}")
    return 0
