"""A guard against importing the project's folders by their bare names (`import fc` instead of `quadsitl.fc`).

From the repository folder (an editable install, tests, a user's controller run there) `fc/` is also
reachable as `fc`: a second copy of every module beside quadsitl.fc, whose classes then fail the
isinstance checks against the real ones (a controller's PARAMS of `fc.params.Param` is not a tuple of
`quadsitl.fc.params.Param`). The guard refuses such an import with the name to use instead; it leaves
alone any other distribution that happens to be called `common` or `tools`.
"""

from __future__ import annotations

import importlib.machinery
import sys
from pathlib import Path

PROJECT_FOLDERS = ("common", "plant", "fc", "gcs_bridge", "tools")
ROOT = Path(__file__).resolve().parents[1]  # the folder holding common/, fc/, ...: the repo, or site-packages/quadsitl


class BareImportGuard:
    """A meta-path finder that raises ImportError for a bare project folder found under ROOT."""

    def find_spec(self, name, path=None, target=None):
        if path is None and name in PROJECT_FOLDERS:
            spec = importlib.machinery.PathFinder.find_spec(name)
            if spec is not None and spec.origin and Path(spec.origin).resolve().is_relative_to(ROOT):
                raise ImportError(f"import quadsitl.{name}, not {name}: the project's folders install under quadsitl")
        return None


def guard_bare_imports() -> None:
    """Install the guard once in this process (first on sys.meta_path)."""
    if not any(isinstance(f, BareImportGuard) for f in sys.meta_path):
        sys.meta_path.insert(0, BareImportGuard())


def bare_import_hint(exc: BaseException) -> str:
    """' (import quadsitl.fc, ...)' when `exc` is a failed bare import of a project folder, else ''."""
    name = getattr(exc, "name", None) or ""
    top = name.split(".")[0]
    if isinstance(exc, ModuleNotFoundError) and top in PROJECT_FOLDERS:
        return f" (the project's folders install under quadsitl: import quadsitl.{name})"
    return ""
