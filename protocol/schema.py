"""JSON Schema of every message: what MCAP channels carry and what the contract tests pin."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import msgspec

from protocol.messages import JSON_MESSAGES, Message

GOLDEN_DIR = Path(__file__).with_name("schemas")
"""The reviewed schemas shipped with the package; a schema change must update them deliberately."""


def schema_of(cls: type[Message]) -> dict[str, Any]:
    """A self-contained JSON Schema (draft 2020-12) for one message type, titled with its name and version."""
    raw = msgspec.json.schema(cls)
    body = dict(raw["$defs"][cls.__name__])
    others = {k: v for k, v in raw["$defs"].items() if k != cls.__name__}
    doc: dict[str, Any] = {"$schema": "https://json-schema.org/draft/2020-12/schema",
                           "$id": f"uavmec/{cls.__name__}/v{cls.VERSION}", **body}
    if others:
        doc["$defs"] = others
    return doc


def schema_json(cls: type[Message]) -> str:
    return json.dumps(schema_of(cls), indent=2, sort_keys=True) + "\n"


def export_schemas(out_dir: Path) -> list[Path]:
    """Write `<Message>.json` for every message into out_dir; returns the paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for cls in JSON_MESSAGES:
        path = out_dir / f"{cls.__name__}.json"
        path.write_text(schema_json(cls))
        paths.append(path)
    return paths
