"""The learned coverage planner's model files: the shipped default, reading with one-line errors, writing."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from core.coverage import ModelError, ScoringNet

DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / "coverage-q.planner"
"""The model `--policy learned` flies unless --load-model names another (trained by `uavmec train`, README)."""


def load_planner(path: Path | None = None) -> tuple[ScoringNet, dict[str, Any]]:
    """The scoring net of a model file (the shipped one when path is None) and its metadata.

    ValueError with one line naming the file and what is wrong (missing, unreadable, another planner's
    file, wrong version or shape, truncated)."""
    p = DEFAULT_MODEL if path is None else Path(path)
    try:
        data = p.read_bytes()
    except OSError as err:
        raise ValueError(f"planner model {p}: cannot read it ({err.strerror or err})") from None
    try:
        return ScoringNet.from_bytes(data)
    except ModelError as err:
        raise ValueError(f"planner model {p}: {err}") from None


def save_planner(net: ScoringNet, path: Path, meta: dict[str, Any] | None = None) -> None:
    """Write a model file atomically (temporary file in the same folder, then rename)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp-{os.getpid()}")
    tmp.write_bytes(net.to_bytes(meta))
    os.replace(tmp, p)
