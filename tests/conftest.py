"""Shared fixtures: the repo root on sys.path (for `tests.` and `examples.`; tests run from a clean clone too),
a guard against importing the project's folders bare, and `up`."""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from quadsitl.common.imports import guard_bare_imports  # noqa: E402

guard_bare_imports()  # as `quadsitl` does: `import fc` would load a second copy of every module


import pytest  # noqa: E402


@pytest.fixture(scope="module")
def up(tmp_path_factory):
    """`quadsitl up` on free ports (tests/procs.py Up), one per test module, stopped after it."""
    from tests.procs import Up

    u = Up(tmp_path_factory.mktemp("up"))
    yield u
    if u.proc.poll() is None:
        u.stop()
