"""A venv with MAVSDK-Python 3.x (the gRPC API most PX4 scripts use), made once by the tests that need it.

MAVSDK-Python 3.x and the MAVSDK 4 binding of the test extra are both the PyPI package `mavsdk`, so one
environment cannot hold both: the 3.x one lives in its own venv, `QUADSITL_MAVSDK3_VENV` or
~/.cache/quadsitl/mavsdk3-venv, created with `python -m venv` and `pip install 'mavsdk>=3,<4'` on first use
(about a minute; it brings its own mavsdk_server) and reused after. tests/mavsdk3_flows.py runs in it.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REQUIREMENT = "mavsdk>=3,<4"


def venv_dir() -> Path:
    return Path(os.environ.get("QUADSITL_MAVSDK3_VENV") or Path.home() / ".cache" / "quadsitl" / "mavsdk3-venv")


def python() -> Path:
    """The venv's python, with mavsdk 3.x importable (made now if missing); AssertionError saying why if not."""
    root = venv_dir()
    exe = root / "bin" / "python"
    if exe.exists() and _has_mavsdk3(exe):
        return exe
    root.parent.mkdir(parents=True, exist_ok=True)
    steps = ([sys.executable, "-m", "venv", str(root)],
             [str(exe), "-m", "pip", "install", "-q", "--disable-pip-version-check", REQUIREMENT])
    for cmd in steps:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, f"making the MAVSDK-Python 3 venv: {' '.join(cmd)} failed:\n{done.stderr[-2000:]}"
    assert _has_mavsdk3(exe), f"{root}: mavsdk 3.x does not import after installing {REQUIREMENT}"
    return exe


def _has_mavsdk3(exe: Path) -> bool:
    probe = "import mavsdk, importlib.metadata as m; v = m.version('mavsdk'); assert v.startswith('3.'), v"
    return subprocess.run([str(exe), "-c", probe], capture_output=True, timeout=60).returncode == 0
