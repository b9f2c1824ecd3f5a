"""The golden JSON Schemas in protocol/schemas/ pin the wire format; MCAP channels and Foxglove use them.

A failure here means a message's fields, types, ranges or docstrings changed. If that was deliberate
(and `VERSION` was bumped where meaning or required fields changed), regenerate the golden files and
review their diff with the change.
"""

from __future__ import annotations

import difflib
import io
import json
from pathlib import Path
from typing import Any

import msgspec
import pytest
from factories import FACTORIES
from jsonschema import Draft202012Validator

from protocol.codec import decode, encode
from protocol.messages import JSON_MESSAGES, Message
from protocol.schema import GOLDEN_DIR, export_schemas, schema_json, schema_of

REGENERATE = ("regenerate the golden schemas with `uavmec schema export protocol/schemas` or\n"
              "  python -c \"from protocol.schema import export_schemas, GOLDEN_DIR; export_schemas(GOLDEN_DIR)\"\n"
              "and commit protocol/schemas/ with the message change (bump the message's VERSION when its "
              "meaning or required fields change)")


def golden_path(cls: type[Message]) -> Path:
    return GOLDEN_DIR / f"{cls.__name__}.json"


def golden(cls: type[Message]) -> dict[str, Any]:
    out: dict[str, Any] = json.loads(golden_path(cls).read_text())
    return out


@pytest.mark.parametrize("cls", JSON_MESSAGES, ids=lambda c: c.__name__)
def test_schema_equals_golden_file(cls: type[Message]) -> None:
    path = golden_path(cls)
    assert path.is_file(), f"no golden schema {path} for {cls.__name__}: {REGENERATE}"
    current, pinned = schema_json(cls), path.read_text()
    if current != pinned:
        diff = sorted(k for k in set(schema_of(cls)["properties"]) ^ set(golden(cls).get("properties", {})))
        udiff = "".join(list(difflib.unified_diff(pinned.splitlines(keepends=True), current.splitlines(keepends=True),
                                                  f"golden {path.name}", "current"))[:60])
        pytest.fail(f"{cls.__name__}'s JSON Schema differs from {path} (fields added/removed: {diff or 'none'}); "
                    f"if the change is deliberate, {REGENERATE}\n{udiff}", pytrace=False)


def test_no_golden_file_without_a_message_type() -> None:
    files = {p.name for p in GOLDEN_DIR.glob("*.json")}
    names = {f"{c.__name__}.json" for c in JSON_MESSAGES}
    orphans = sorted(files - names)
    assert not orphans, f"golden schemas of no message type in JSON_MESSAGES: {orphans}; delete them or {REGENERATE}"
    assert not sorted(names - files), f"message types without a golden schema; {REGENERATE}"


def test_message_names_are_unique() -> None:
    names = [c.__name__ for c in JSON_MESSAGES]
    assert len(names) == len(set(names)), "two message types would write the same schema file"


def test_export_schemas_writes_one_file_per_message(tmp_path: Path) -> None:
    out = tmp_path / "nested" / "schemas"
    paths = export_schemas(out)
    assert sorted(p.name for p in out.iterdir()) == sorted(f"{c.__name__}.json" for c in JSON_MESSAGES)
    assert [p.name for p in paths] == [f"{c.__name__}.json" for c in JSON_MESSAGES]
    for cls, path in zip(JSON_MESSAGES, paths, strict=True):
        assert path.read_text() == schema_json(cls)
    # Exporting again over the same folder is idempotent.
    export_schemas(out)
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in paths)


def test_schema_json_is_deterministic() -> None:
    for cls in JSON_MESSAGES:
        text = schema_json(cls)
        assert text == schema_json(cls)
        assert text.endswith("}\n")
        assert json.dumps(json.loads(text), indent=2, sort_keys=True) + "\n" == text


# ---------------------------------------------------------------------------------------------
# Usable by MCAP / Foxglove: valid, self-contained draft 2020-12 schemas describing JSON objects


def _refs(node: Any) -> list[str]:
    if isinstance(node, dict):
        own = [node["$ref"]] if isinstance(node.get("$ref"), str) else []
        return own + [r for v in node.values() for r in _refs(v)]
    if isinstance(node, list):
        return [r for v in node for r in _refs(v)]
    return []


@pytest.mark.parametrize("cls", JSON_MESSAGES, ids=lambda c: c.__name__)
def test_golden_schema_is_a_valid_self_contained_json_schema(cls: type[Message]) -> None:
    doc = golden(cls)
    Draft202012Validator.check_schema(doc)
    assert doc["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert doc["$id"] == f"uavmec/{cls.__name__}/v{cls.VERSION}"
    assert doc["title"] == cls.__name__
    assert doc["type"] == "object"
    assert doc.get("description"), f"{cls.__name__} has no description (its docstring)"
    # Viewers load one schema per channel: every reference must resolve inside the document.
    for ref in _refs(doc):
        assert ref.startswith("#/$defs/") and ref.removeprefix("#/$defs/") in doc.get("$defs", {}), ref
    # What msgspec requires is what the schema requires; the version is optional (defaults to 1).
    fields = cls.__struct_fields__
    optional = {name for name, field in zip(fields, msgspec.structs.fields(cls), strict=True) if not field.required}
    assert set(doc["required"]) == set(fields) - optional
    assert set(doc["properties"]) == set(fields)
    assert "schema_version" not in doc["required"]
    assert doc["properties"]["schema_version"]["default"] == cls.VERSION


def test_schemas_work_as_mcap_jsonschema_channels() -> None:
    """Write one message of every type to an in-memory MCAP with its golden schema; read it back."""
    mcap_writer = pytest.importorskip("mcap.writer")
    mcap_reader = pytest.importorskip("mcap.reader")
    buf = io.BytesIO()
    writer = mcap_writer.Writer(buf)
    writer.start(profile="", library="uavmec-tests")
    sent: dict[str, bytes] = {}
    for i, cls in enumerate(JSON_MESSAGES):
        schema_id = writer.register_schema(name=cls.__name__, encoding="jsonschema",
                                           data=golden_path(cls).read_bytes())
        topic = f"uavmec/test/{cls.__name__}"
        channel_id = writer.register_channel(topic=topic, message_encoding="json", schema_id=schema_id)
        sent[topic] = encode(FACTORIES[cls]())
        writer.add_message(channel_id=channel_id, log_time=1_000 + i, publish_time=1_000 + i, data=sent[topic])
    writer.finish()
    buf.seek(0)
    by_name = {c.__name__: c for c in JSON_MESSAGES}
    seen = set()
    for schema, channel, message in mcap_reader.make_reader(buf).iter_messages():
        assert schema is not None and schema.encoding == "jsonschema"
        assert channel.message_encoding == "json"
        assert message.data == sent[channel.topic]
        cls = by_name[schema.name]
        Draft202012Validator(json.loads(schema.data)).validate(json.loads(message.data))
        assert decode(message.data, cls) == FACTORIES[cls]()
        seen.add(cls)
    assert seen == set(JSON_MESSAGES)
