"""Scenario files: one YAML document with a section per part (plant, fc, flight).

Each part validates its own section; this module only reads the file, resolves the names of the
shipped scenarios (`common/scenarios/*.yaml`), refuses unknown top-level keys, and applies
`--set KEY=VALUE` overrides by dotted path.
"""

from __future__ import annotations

import copy
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from quadsitl.common.config import ConfigError, load_yaml

SECTIONS = ("name", "description", "vehicle", "plant", "fc", "flight")


def shipped_scenarios() -> list[str]:
    """Names of the scenarios that ship with quadsitl."""
    folder = resources.files("quadsitl.common") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".yaml"))


def read_scenario(name_or_path: str | Path | None, overrides: list[str] = ()) -> dict[str, Any]:
    """The scenario mapping of a shipped name or a YAML path, with overrides applied."""
    if name_or_path is None:
        data: Any = {}
        where = "(no scenario)"
    elif str(name_or_path) in shipped_scenarios():
        source = resources.files("quadsitl.common") / "scenarios" / f"{name_or_path}.yaml"
        with resources.as_file(source) as p:
            data = load_yaml(p)
        where = str(name_or_path)
    else:
        p = Path(name_or_path)
        if not p.exists():
            raise ConfigError(
                f"scenario {name_or_path!r}: no such file and not a shipped scenario "
                f"(shipped: {', '.join(shipped_scenarios())})"
            )
        data = load_yaml(p)
        where = str(p)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"scenario {where}: must be a mapping of sections")
    for key in data:
        if key not in SECTIONS:
            raise ConfigError(f"scenario {where}: {key}: unknown section (known: {', '.join(SECTIONS)})")
    data = copy.deepcopy(data)
    for item in overrides:
        apply_override(data, item)
    data.setdefault("name", Path(str(name_or_path)).stem if name_or_path else "default")
    return data


def apply_override(data: dict[str, Any], item: str) -> None:
    """Set data[a][b][c] = value from 'a.b.c=value' (value parsed as YAML); list indices allowed."""
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected KEY=VALUE")
    key, raw = item.split("=", 1)
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError as exc:
        raise ConfigError(f"--set {key}: value is not valid YAML: {exc}") from None
    parts = key.strip().split(".")
    node: Any = data
    for i, part in enumerate(parts[:-1]):
        if isinstance(node, list):
            node = node[_index(part, node, key)]
        else:
            node = node.setdefault(part, {})
        if not isinstance(node, (dict, list)):
            raise ConfigError(f"--set {key}: {'.'.join(parts[: i + 1])} is not a section")
    last = parts[-1]
    if isinstance(node, list):
        node[_index(last, node, key)] = value
    else:
        node[last] = value


def _index(part: str, node: list, key: str) -> int:
    try:
        i = int(part)
        node[i]
        return i
    except (ValueError, IndexError):
        raise ConfigError(f"--set {key}: {part!r} is not an index of a list of {len(node)}") from None
