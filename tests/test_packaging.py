"""The wheel a user installs (`pip install .`): every package and data file under one `quadsitl` package,
nothing generic (`common`, `tools`) at the top of site-packages, and a fresh venv that flies from an empty
folder into ./runs there. An editable install reads the source tree and would notice none of this."""

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from tests.procs import ROOT
from tests.test_fly import SHORT

FOLDERS = ("common", "plant", "fc", "gcs_bridge", "tools")
C_PIECES = ("plant._rk4", "plant._sensing", "plant._wire", "fc._control", "fc._estimation", "common._framing")  # setup.py's extensions, as modules under quadsitl


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"  # a copy without build/ leftovers, which setuptools would pack as they are
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns("build", "*.egg-info", "runs", "__pycache__", ".git",
                                                            "*.so", ".pytest_cache"))
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",  # built as `pip install .` builds it
                           "-w", str(tmp), str(src)], capture_output=True, text=True, timeout=600, cwd=tmp)
    assert done.returncode == 0, done.stderr[-2000:]
    found, = tmp.glob("quadsitl-*.whl")
    return found


def test_the_wheel_holds_every_module_and_data_file_under_quadsitl(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    packages = {init.parent for init in ROOT.glob("*/**/__init__.py")
                if init.relative_to(ROOT).parts[0] in FOLDERS}
    assert {p.relative_to(ROOT).parts[0] for p in packages} == set(FOLDERS)
    for package in packages:
        for module in package.glob("*.py"):
            rel = module.relative_to(ROOT).as_posix()
            assert f"quadsitl/{rel}" in names, f"{rel} is not in the wheel"
    for data in ("tools/foxglove-layout.json", "common/scenarios/paper-case1.yaml", "common/vehicles/paper-plus.yaml"):
        assert f"quadsitl/{data}" in names, data
    if shutil.which("cc") or shutil.which("gcc"):  # the optional C pieces are built where a compiler is
        for ext in C_PIECES:
            assert any(n.startswith(f"quadsitl/{ext.replace('.', '/')}") and n.endswith((".so", ".pyd"))
                       for n in names), (ext, names)
    tops = {n.split("/")[0] for n in names}
    assert tops == {"quadsitl", wheel.name.split("-")[0] + "-" + wheel.name.split("-")[1] + ".dist-info"}, tops


def test_a_fresh_venv_flies_from_an_empty_folder_into_runs_there(wheel, tmp_path):
    """The wheel installed alone into a new venv, then `quadsitl fly` from an empty folder. Its dependencies
    come from this interpreter's site-packages through a path file, so the test needs no download; a path
    file only adds the folder, it runs none of that folder's own .pth files (the editable install's hook)."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    (Path(site) / "zz-host-dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    done = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps",
                           "--disable-pip-version-check", str(wheel)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    here = tmp_path / "empty"
    here.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "QUADSITL_RUNS")}

    def run(*args, timeout=300):
        return subprocess.run(list(args), cwd=here, env=env, capture_output=True, text=True, timeout=timeout)

    compiler = shutil.which("cc") or shutil.which("gcc")
    loads = "; ".join(f"import quadsitl.{ext}" for ext in C_PIECES) if compiler else "pass"  # built only with one
    where = run(str(py), "-c", "import quadsitl.fc.core as m, quadsitl.plant.dynamics as d; print(m.__file__); "
                             f"print(d._rk4 is not None); {loads}")
    assert where.returncode == 0 and where.stdout.startswith(str(venv)), where.stdout + where.stderr
    if compiler:
        assert where.stdout.split()[-1] == "True", where.stdout  # the wheel's C pieces load
    for name in FOLDERS:
        bare = run(str(py), "-c", f"import {name}")
        assert bare.returncode != 0 and "ModuleNotFoundError" in bare.stderr, (name, bare.stdout, bare.stderr)
    quadsitl = str(venv / "bin" / "quadsitl")  # the console script the wheel installs
    flown = run(quadsitl, "fly", "paper-case1", "--in-process", "--no-figures", *sum((["--set", s] for s in SHORT), []))
    assert flown.returncode == 0, flown.stdout[-2000:] + flown.stderr[-2000:]
    run_dir, = (here / "runs").iterdir()
    assert run_dir.name.startswith("paper-case1-")
    assert {"metrics.json", "flight.mcap", "flight.tlog", "scenario.yaml"} <= {p.name for p in run_dir.iterdir()}
    assert not list(venv.rglob("runs"))  # nothing written inside the installation
    listed = run(quadsitl, "runs")
    line, = [ln for ln in listed.stdout.splitlines() if run_dir.name in ln]
    assert listed.returncode == 0 and line.endswith("  ok"), listed.stdout
    # the two processes over UDP, into a relative --out: the parts start in the caller's folder too
    flown = run(quadsitl, "fly", "paper-case1", "--no-figures", "--no-mcap", "--out", "mine/case1",
                *sum((["--set", s] for s in SHORT), []))
    assert flown.returncode == 0, flown.stdout[-2000:] + flown.stderr[-2000:]
    assert (here / "mine" / "case1" / "metrics.json").exists() and (here / "mine" / "case1" / "plant.cap").exists()


def test_the_guard_refuses_a_bare_import_of_a_project_folder():
    """tests/conftest.py: `import fc` from the repository root would load a second copy of every module."""
    for name in FOLDERS:
        assert name not in sys.modules
        with pytest.raises(ImportError, match=f"import quadsitl.{name}, not {name}"):
            __import__(name)
