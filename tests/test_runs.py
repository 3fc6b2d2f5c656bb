"""`quadsitl runs` and `quadsitl report`: real runs written where QUADSITL_RUNS points, listed, and re-reported
from what their folders keep (a run killed before metrics.json included)."""

import contextlib
import io
import os
import shutil
import subprocess
import sys

from tests.procs import ROOT
from tests.test_fly import SHORT


def quadsitl(*args, env, cwd=ROOT, timeout=300):
    return subprocess.run([sys.executable, "-m", "quadsitl.tools.cli", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)


def test_runs_lists_a_flight_and_report_reprints_it_and_its_figures(tmp_path):
    env = {**os.environ, "QUADSITL_RUNS": str(tmp_path / "elsewhere")}
    flown = quadsitl("fly", "paper-case1", "--in-process", *sum((["--set", s] for s in SHORT), []), env=env)
    assert flown.returncode == 0, flown.stderr
    run_dir, = (tmp_path / "elsewhere").iterdir()  # QUADSITL_RUNS, not ./runs
    figures = sorted(p.name for p in run_dir.glob("*.png"))
    assert len(figures) == 6
    summary = flown.stdout.strip().splitlines()[-7:]  # fly's summary: seven lines, the last saying what it wrote
    assert summary[0].startswith("paper-case1: ") and summary[-1].startswith("  wrote ")

    listed = quadsitl("runs", env=env)
    assert listed.returncode == 0, listed.stderr
    line, headline = listed.stdout.splitlines()[1:3]
    assert run_dir.name in line and "fly" in line and "[paper-case1]" in line and line.endswith("  ok"), line
    assert "steady RMS " in headline and " cm" in headline and "smc, seed 0" in headline, headline
    as_json = quadsitl("runs", "--json", env=env)
    assert '"outcome": "ok"' in as_json.stdout and '"kind": "fly"' in as_json.stdout

    for png in run_dir.glob("*.png"):
        png.unlink()
    again = quadsitl("report", "latest", env=env)
    assert again.returncode == 0, again.stderr
    lines = again.stdout.strip().splitlines()
    assert lines[:-1] == summary[:-1], (lines, summary)  # the same figures, read back from metrics.json
    assert lines[-1] == f"  regenerated 6 figures in {run_dir}"
    assert sorted(p.name for p in run_dir.glob("*.png")) == figures

    # killed before metrics.json: listed as incomplete, and the summary computed again from the captures
    killed = tmp_path / "elsewhere" / "paper-case1-killed"
    shutil.copytree(run_dir, killed)
    (killed / "metrics.json").unlink()
    listed = quadsitl("runs", env=env)
    assert "paper-case1-killed  [paper-case1]  incomplete: no metrics.json (plant.cap, fc.cap kept" in listed.stdout
    again = quadsitl("report", "paper-case1-killed", "--no-figures", env=env)
    assert again.returncode == 0, again.stderr
    out = again.stdout.splitlines()
    assert "no metrics.json" in out[0]
    assert out[3:6] == summary[2:5]  # the tracking, per-axis and final-error lines, from the captures alone


def test_report_names_what_it_cannot_read(tmp_path):
    env = {**os.environ, "QUADSITL_RUNS": str(tmp_path)}
    (tmp_path / "nothing").mkdir()
    for run, reason in (("absent", "no such run folder"), ("nothing", "holds no run's files"),
                        ("latest", None)):
        done = quadsitl("report", run, env=env)
        assert done.returncode == 2 and done.stderr.startswith("quadsitl report: "), done.stderr
        if reason:
            assert reason in done.stderr, done.stderr
    empty = quadsitl("runs", env={**os.environ, "QUADSITL_RUNS": str(tmp_path / "none")})
    assert empty.returncode == 1 and "no runs folder at" in empty.stderr


def test_damaged_run_folders_are_rows_that_say_why_and_report_names_the_file(tmp_path):
    """Every file a run keeps can be truncated, not UTF-8, or JSON of the wrong shape: `runs` lists the rest
    and says what it could not read; `report` answers with the file, never a traceback."""
    from quadsitl.tools.report import main as report_main
    from quadsitl.tools.runs import list_runs

    def folder(name, **files):
        d = tmp_path / name
        d.mkdir()
        for fname, content in files.items():
            (d / fname.replace("_", ".", 1)).write_bytes(content if isinstance(content, bytes) else content.encode())
        return d

    folder("fly-truncated-20261215-101010", metrics_json='{"tracking": {"stea', scenario_yaml="name: paper-case1\n")
    folder("fly-shape-20261215-101011", metrics_json='{"tracking": [1], "wall": "x", "diverged": false}',
           scenario_yaml=b"\xff\xfe not utf-8")
    folder("sweep-bad-20261215-101012", sweep_json='{"scenario": "s", "axes": [["k", 1.0]], "seeds": "x"}',
           results_csv="k,seed,status,reason,tracking_rms_m,diverged\n1,0,ok,,nan,False\n1,1,ok,,0.02,False\n"
                       "1,2,ok,,oops,False\n")
    folder("nothing-20261215-101013")
    folder("fly-objects-20261215-101014", metrics_json='{"disturbance": 5, "tracking": {}, "tracking_rms_m": [],'
                                                      ' "scenario": "s", "gain_check": "g"}')
    rows = {r.path.name: r for r in list_runs(tmp_path)}
    assert len(rows) == 5
    truncated = rows["fly-truncated-20261215-101010"]
    assert truncated.kind == "fly" and truncated.outcome == "incomplete: unreadable metrics.json", truncated
    shape = rows["fly-shape-20261215-101011"]
    assert shape.kind == "fly" and shape.outcome == "flown" and shape.headline.startswith("steady RMS -"), shape
    sweep = rows["sweep-bad-20261215-101012"]
    assert sweep.kind == "sweep" and sweep.outcome == "3 points, 0 failed", sweep
    assert "best steady RMS 2.00 cm" in sweep.headline, sweep  # the nan and the junk are not the best
    assert rows["nothing-20261215-101013"].kind == "?"

    class Args:
        no_figures = True

    for name, says in (("fly-truncated-20261215-101010", "neither metrics.json nor both captures"),
                       ("fly-shape-20261215-101011", "not a flight's metrics (no disturbance"),
                       ("sweep-bad-20261215-101012", "axes unreadable"),
                       ("fly-objects-20261215-101014", "tracking_rms_m must be objects")):
        args = Args()
        args.run_dir = str(tmp_path / name)
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            assert report_main(args) == 2
        assert err.getvalue().startswith("quadsitl report: ") and says in err.getvalue(), err.getvalue()


def test_a_run_folder_that_cannot_be_written_is_refused_with_its_path(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    done = quadsitl("fly", "paper-case1", "--in-process", "--out", str(blocker / "run"), env=dict(os.environ))
    last = done.stderr.strip().splitlines()[-1]
    assert done.returncode == 2 and last.startswith(f"quadsitl fly: run folder {blocker / 'run'}: cannot be written"), \
        done.stderr


def test_runs_started_together_get_folders_of_their_own(tmp_path, monkeypatch):
    """Sixteen threads asking for a run folder at once, in the same second: sixteen folders, each made by
    the one it was given to (the name is claimed by mkdir, not checked and then made)."""
    import threading

    from quadsitl.tools import runs

    monkeypatch.setenv("QUADSITL_RUNS", str(tmp_path / "together"))
    monkeypatch.setattr(runs.time, "strftime", lambda fmt, *a: "20261225-053000")  # one second for all of them
    start = threading.Barrier(16)
    got: list = []

    def claim() -> None:
        start.wait()
        got.append(runs.new_run_dir("case"))

    threads = [threading.Thread(target=claim) for _ in range(16)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(got)) == 16 and all(p.is_dir() for p in got)
    assert sorted(p.name for p in (tmp_path / "together").iterdir()) == sorted(
        ["case-20261225-053000"] + [f"case-20261225-053000-{n}" for n in range(2, 17)])
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    monkeypatch.setenv("QUADSITL_RUNS", str(blocked))  # no folder can be made under a file: a name, uncreated
    assert not runs.new_run_dir("case").exists()
