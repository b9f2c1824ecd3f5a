"""Scenario profiles: named sets of values that pin a scenario (MODEL.md §2.4).

* `paper` (the default): the paper's scenario, i.e. `core.config`'s defaults.
* `authors`: the authors' public simulator (`authors.toml`, shipped with the package: each value with
  the line of their code it comes from).

A profile pins the keys its TOML names (the paper profile: the same keys at their defaults). A scenario
file given with a profile may set any other value, but one that contradicts a pinned value is refused
with a single message naming every conflict. Command-line flags (`--uavs`, `--V`, ...) apply after
the profile and win over it.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from core.config import ConfigError, Scenario, load_scenario, scenario_from_dict, scenario_to_dict

PROFILES = ("paper", "authors")
"""the profile names, the default first."""


def _authors_table() -> dict[str, Any]:
    text = resources.files(__package__).joinpath("authors.toml").read_text()
    return tomllib.loads(text)


def _flat(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = tuple(value) if isinstance(value, list) else value
    return out


def _nest(flat: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for path, value in flat.items():
        *heads, last = path.split(".")
        node = out
        for h in heads:
            node = node.setdefault(h, {})
        node[last] = list(value) if isinstance(value, tuple) else value
    return out


def profile_values(name: str) -> dict[str, Any]:
    """The values a profile pins, by dotted path ("fleet.count" -> 6). Raises ConfigError on an unknown name."""
    if name not in PROFILES:
        raise ConfigError("--profile", f"unknown profile {name!r} (known: {', '.join(PROFILES)})")
    pinned = _flat(_authors_table())
    if name == "authors":
        return pinned
    defaults = _flat(scenario_to_dict(Scenario()))
    return {path: defaults[path] for path in pinned}


def profile_scenario(name: str | None, config: str | Path | None = None) -> Scenario:
    """The scenario of a profile, with a scenario file's other values; no profile: the file (or defaults).

    A file value that contradicts the profile raises one ConfigError listing every conflict."""
    if name is None:
        return load_scenario(config) if config is not None else Scenario()
    pinned = profile_values(name)
    own: dict[str, Any] = {}
    if config is not None:
        load_scenario(config)  # the file on its own must be valid (and its errors name its fields)
        own = _flat(tomllib.loads(Path(config).read_text()))
        conflicts = [f"{p} = {own[p]!r} (profile {pinned[p]!r})" for p in pinned
                     if p in own and not _same(own[p], pinned[p])]
        if conflicts:
            raise ConfigError(f"--profile {name}", f"{config} contradicts it: {', '.join(conflicts)}")
    return scenario_from_dict(_nest({**own, **pinned}))


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, int | float) and isinstance(b, int | float):
        return float(a) == float(b)
    return bool(a == b)


def profile_of(scn: Scenario) -> str | None:
    """The profile whose pinned values the scenario has (None: neither)."""
    flat = _flat(scenario_to_dict(scn))
    for name in PROFILES:
        if all(_same(flat[p], v) for p, v in profile_values(name).items()):
            return name
    return None
