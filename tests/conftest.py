"""Shared fixtures: the repo root on sys.path (tests run from a clean clone too), and `up`."""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


import pytest  # noqa: E402


@pytest.fixture(scope="module")
def up(tmp_path_factory):
    """`quadsitl up` on free ports (tests/procs.py Up), one per test module, stopped after it."""
    from tests.procs import Up

    u = Up(tmp_path_factory.mktemp("up"))
    yield u
    if u.proc.poll() is None:
        u.stop()
