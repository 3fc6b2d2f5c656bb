"""The wheel a user installs (`pip install .`) holds every package and data file the code imports or opens:
an editable install reads the source tree and would not notice one missing (fc.controllers once was)."""

import shutil
import subprocess
import sys
import zipfile

from tests.procs import ROOT


def test_the_wheel_has_every_package_and_data_file(tmp_path):
    src = tmp_path / "src"  # a copy without build/ leftovers, which setuptools would pack as they are
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns("build", "*.egg-info", "runs", "__pycache__", ".git",
                                                            "*.so", ".pytest_cache"))
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",  # built as `pip install .` builds it
                           "-w", str(tmp_path), str(src)], capture_output=True, text=True, timeout=600,
                          cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    wheel, = tmp_path.glob("quadsitl-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    packages = {init.parent for init in ROOT.glob("*/**/__init__.py")
                if init.relative_to(ROOT).parts[0] not in ("tests", "build")}
    for package in packages:
        for module in package.glob("*.py"):
            rel = module.relative_to(ROOT)
            assert rel.as_posix() in names, f"{rel} is not in the wheel"
    for data in ("tools/foxglove-layout.json", "common/scenarios/paper-case1.yaml", "common/vehicles/paper-plus.yaml"):
        assert data in names, data
    assert not any(n.startswith("tests/") for n in names)
