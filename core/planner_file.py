"""Reading a learned coverage planner's model file (core.coverage.ScoringNet) with one-line errors.

Every service that flies `--policy learned` reads the file the run names (RunMeta.model) through here,
so a bad file says the same thing wherever it is found.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

from core.coverage import ModelError, ScoringNet


def read_model(path: Path) -> tuple[ScoringNet, dict[str, Any], str]:
    """The scoring net of a model file, its metadata and the file's SHA-256 (hex).

    ValueError with one line naming the file and what is wrong (missing, unreadable, another planner's
    file, wrong version or shape, truncated)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as err:
        raise ValueError(f"planner model {p}: cannot read it ({err.strerror or err})") from None
    try:
        net, meta = ScoringNet.from_bytes(data)
    except ModelError as err:
        raise ValueError(f"planner model {p}: {err}") from None
    return net, meta, hashlib.sha256(data).hexdigest()


def read_run_model(path: str, sha256: str) -> tuple[ScoringNet, dict[str, Any]]:
    """The scoring net and metadata of the model file a learned run names (RunMeta.model, .model_sha256);
    ValueError (one line) when the file is bad or is not the one the twin read."""
    net, meta, digest = read_model(Path(path))
    if sha256 and digest != sha256:
        raise ValueError(f"planner model {path}: not the file the twin read (SHA-256 {digest[:12]}..., the run's "
                         f"{sha256[:12]}...): give every host the same model file")
    return net, meta


def write_model(net: ScoringNet, path: Path, meta: dict[str, Any] | None = None) -> None:
    """Write a model file atomically (temporary file in the same folder, then rename)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp-{os.getpid()}")
    tmp.write_bytes(net.to_bytes(meta))
    os.replace(tmp, p)
