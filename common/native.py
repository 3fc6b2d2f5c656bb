"""The optional C pieces (setup.py builds them; the Python beside each is the reference, with the same numbers).

Each hot piece of pure math has a C twin that keeps the Python's order of operations (FMA contraction and
builtin math off), so a run gives bit-identical results with or without it. Without a compiler at install
time the install still succeeds and the Python runs; QUADSITL_PURE_PYTHON=1 asks for the Python anyway
(tests compare the two, `quadsitl bench` measures what the C pays).
"""

from __future__ import annotations

import contextlib
import importlib
import os
from types import ModuleType
from typing import Iterator

_python_only = False  # python_only() in force: objects made now run their Python reference


def pure_python() -> bool:
    """QUADSITL_PURE_PYTHON is set (to anything but empty or 0): run the reference Python everywhere."""
    return os.environ.get("QUADSITL_PURE_PYTHON", "") not in ("", "0")


def optional_extension(name: str) -> ModuleType | None:
    """The C extension `name` (e.g. "quadsitl.plant._rk4"), or None if it was not built or is not wanted."""
    if pure_python():
        return None
    try:
        return importlib.import_module(name)
    except ImportError:  # pragma: no cover - no compiler at install time
        return None


def wanted(extension: ModuleType | None) -> bool:
    """An object being made now should use `extension`: it was built, and python_only() is not in force."""
    return extension is not None and not _python_only


@contextlib.contextmanager
def python_only() -> Iterator[None]:
    """Objects made inside run the Python reference (for `quadsitl bench`'s same-run baseline and tests)."""
    global _python_only
    before, _python_only = _python_only, True
    try:
        yield
    finally:
        _python_only = before
