"""The learned coverage planner's model files: the shipped default, reading with one-line errors, writing."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from core.coverage import ScoringNet
from core.planner_file import read_model, write_model

DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / "coverage-q.planner"
"""The model `--policy learned` flies unless --load-model names another (trained by `uavmec train`, README)."""


def load_planner(path: Path | None = None) -> tuple[ScoringNet, dict[str, Any]]:
    """The scoring net of a model file (the shipped one when path is None) and its metadata.

    ValueError with one line naming the file and what is wrong (missing, unreadable, another planner's
    file, wrong version or shape, truncated)."""
    net, meta, _ = read_model(DEFAULT_MODEL if path is None else Path(path))
    return net, meta


def save_planner(net: ScoringNet, path: Path, meta: dict[str, Any] | None = None) -> None:
    """Write a model file atomically (temporary file in the same folder, then rename)."""
    write_model(net, path, meta)
