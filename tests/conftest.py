"""Shared fixtures: the repo root on sys.path (for `tests.` and `examples.`; tests run from a clean clone too),
a guard against importing the project's folders bare, and `up`."""

import importlib.machinery
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

PROJECT_FOLDERS = ("common", "plant", "fc", "gcs_bridge", "tools")


class _BareImportGuard:
    """`import fc` would find ./fc through the root on sys.path: a second copy of every module beside
    quadsitl.fc, whose classes fail isinstance checks against the real ones. Refused here, with the fix."""

    def find_spec(self, name, path=None, target=None):
        if path is None and name in PROJECT_FOLDERS:
            spec = importlib.machinery.PathFinder.find_spec(name)
            if spec is not None and spec.origin and Path(spec.origin).resolve().is_relative_to(ROOT):
                raise ImportError(f"import quadsitl.{name}, not {name}: the project's folders install under quadsitl")
        return None


sys.meta_path.insert(0, _BareImportGuard())


import pytest  # noqa: E402


@pytest.fixture(scope="module")
def up(tmp_path_factory):
    """`quadsitl up` on free ports (tests/procs.py Up), one per test module, stopped after it."""
    from tests.procs import Up

    u = Up(tmp_path_factory.mktemp("up"))
    yield u
    if u.proc.poll() is None:
        u.stop()
