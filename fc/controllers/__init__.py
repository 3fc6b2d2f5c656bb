"""Position controllers the fc can fly, chosen by `fc.controller` (fc/controllers/interface.py says what one is).

Built-ins: `smc` (the paper's, the default), `px4-pid` (PX4's multicopter cascade), `se3` (Lee, Leok and
McClamroch's geometric controller); or `package.module:Class` / `path/to/file.py:Class`, a user's class. A class
that cannot be imported, built or called, or that answers in the wrong shape, is refused at start-up with its
name and the reason (`make_controller` builds it and flies one probe tick at hover first), never mid-flight.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
import os
import sys
from pathlib import Path
from typing import Any

from quadsitl.common.config import ConfigError
from quadsitl.common.imports import bare_import_hint, guard_bare_imports
from quadsitl.fc.controllers.interface import ControllerModel, FlatReference, finite, read_command

BUILT_INS = {
    "smc": "quadsitl.fc.controllers.smc:SmcController",
    "px4-pid": "quadsitl.fc.controllers.px4_pid:Px4PidController",
    "se3": "quadsitl.fc.controllers.se3:Se3Controller",
}
KEY = "fc.controller"


def controller_class(spec: str) -> type:
    """The class `spec` names (a built-in's name, `package.module:Class` or `file.py:Class`), or ConfigError."""
    if not isinstance(spec, str) or not spec.strip():
        raise ConfigError(f"{KEY}: must be one of {', '.join(BUILT_INS)} or package.module:Class, got {spec!r}")
    target = BUILT_INS.get(spec.strip(), spec.strip())
    module_name, sep, class_name = target.rpartition(":")
    if not sep or not module_name or not class_name:
        raise ConfigError(f"{KEY}: {spec!r} is neither a built-in ({', '.join(BUILT_INS)}) nor package.module:Class")
    module = _import(module_name, spec)
    cls = getattr(module, class_name, None)
    if cls is None:
        raise ConfigError(f"{KEY}: {spec}: module {module_name} has no {class_name}")
    if not isinstance(cls, type):
        raise ConfigError(f"{KEY}: {spec}: {class_name} is not a class")
    if not callable(getattr(cls, "update", None)):
        raise ConfigError(f"{KEY}: {spec}: {class_name} has no update(estimate, reference, dt_s) method")
    params = getattr(cls, "PARAMS", ())
    from quadsitl.fc.params import Param

    if not isinstance(params, tuple) or not all(isinstance(p, Param) for p in params):
        raise ConfigError(f"{KEY}: {spec}: {class_name}.PARAMS must be a tuple of quadsitl.fc.params.Param")
    for p in params:
        problem = _param_problem(p)
        if problem:
            raise ConfigError(f"{KEY}: {spec}: {class_name}.PARAMS: {p.name!r}: {problem}")
    return cls


def _param_problem(p) -> str:
    """Why a user's parameter cannot join the table ('' if it can): MAVLink carries 16 ASCII characters."""
    if not isinstance(p.name, str) or not p.name or len(p.name) > 16 or not p.name.isascii() \
            or not all(c.isalnum() or c == "_" for c in p.name):
        return "a name is 1 to 16 ASCII letters, digits or _"
    if p.kind not in ("float", "int"):
        return f"kind must be float or int, not {p.kind!r}"
    try:
        lo, hi, default = float(p.lo), float(p.hi), float(p.default)
    except (TypeError, ValueError):
        return "default, lo and hi must be numbers"
    if not all(math.isfinite(v) for v in (lo, hi, default)) or not lo <= default <= hi:
        return f"default {p.default!r} must be finite and within [lo, hi] = [{p.lo!r}, {p.hi!r}]"
    if p.kind == "int" and default != int(default):
        return "an int parameter needs a whole default"
    return ""


def _import(module_name: str, spec: str) -> Any:
    guard_bare_imports()  # a user's `from fc.params import Param` is refused with the name to use
    if module_name.endswith(".py"):  # a file anywhere
        path = Path(module_name).expanduser()
        if not path.is_file():
            raise ConfigError(f"{KEY}: {spec}: no file {path}")
        name = f"quadsitl_user_controller_{abs(hash(str(path.resolve())))}"
        if name in sys.modules:  # read once per process, as an import would be
            return sys.modules[name]
        loader_spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(loader_spec)
        sys.modules[name] = module  # before it runs: dataclasses and pickling look their module up there
        try:
            loader_spec.loader.exec_module(module)
        except Exception as exc:
            del sys.modules[name]
            raise ConfigError(f"{KEY}: {spec}: importing {path} raised {type(exc).__name__}: {exc}"
                              f"{bare_import_hint(exc)}") from None
        return module
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        cwd = os.getcwd()
        if exc.name is None or not (module_name == exc.name or module_name.startswith(exc.name + ".")):
            # the module was found, and something it imports was not
            raise ConfigError(f"{KEY}: {spec}: importing {module_name} raised ModuleNotFoundError: {exc}"
                              f"{bare_import_hint(exc)}") from None
        if cwd not in sys.path:
            sys.path.append(cwd)  # `examples.my_controller` from the folder the user runs in, as `python -m` would
            try:
                return importlib.import_module(module_name)
            except ModuleNotFoundError as exc2:
                if exc2.name is not None and not (module_name == exc2.name or module_name.startswith(exc2.name + ".")):
                    raise ConfigError(f"{KEY}: {spec}: importing {module_name} raised ModuleNotFoundError: {exc2}"
                                      f"{bare_import_hint(exc2)}") from None
            except Exception as exc2:
                raise ConfigError(f"{KEY}: {spec}: importing {module_name} raised {type(exc2).__name__}: {exc2}") from None
        raise ConfigError(f"{KEY}: {spec}: no module {module_name} (from {cwd} or the installed packages)") from None
    except Exception as exc:
        raise ConfigError(f"{KEY}: {spec}: importing {module_name} raised {type(exc).__name__}: {exc}") from None


def make_controller(spec: str, model: ControllerModel, params, cls: type | None = None) -> Any:
    """A controller `spec` names (`cls`: the class already resolved from it), built for `model` and checked
    with its optional members and one probe tick at hover; ConfigError naming it and the reason if not."""
    from quadsitl.fc.estimator import Estimate

    cls = cls or controller_class(spec)
    name = f"{KEY}: {spec}"
    hover = (0.0, 0.0, -5.0)
    est = Estimate(0, hover, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True)
    ref = FlatReference(hover, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    try:
        probe = cls(model, params)
        if hasattr(probe, "set_params"):
            probe.set_params(params)
        if hasattr(probe, "gain_check"):
            verdict = probe.gain_check()
            if not (isinstance(getattr(verdict, "ok", None), bool) and callable(getattr(verdict, "describe", None))):
                raise ValueError(f"{cls.__name__}.gain_check must return a GainVerdict (ok, describe()), got {verdict!r}")
        if hasattr(probe, "reset"):
            probe.reset()
        cmd = read_command(probe.update(est, ref, 0.004), cls.__name__)
    except ValueError as exc:
        raise ConfigError(f"{name}: {exc}") from None
    except Exception as exc:
        raise ConfigError(f"{name}: {cls.__name__} raised {type(exc).__name__} at start-up: {exc}") from None
    if not finite(cmd):
        raise ConfigError(f"{name}: {cls.__name__}.update answered a non-finite command at hover: {cmd[:2]}")
    try:
        return cls(model, params)  # a fresh one: the probe may have moved its integrators
    except Exception as exc:
        raise ConfigError(f"{name}: {cls.__name__} raised {type(exc).__name__} at start-up: {exc}") from None
