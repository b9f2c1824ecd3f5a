"""Reading uavmec MCAP recordings, complete or cut short (a recorder killed mid-run).

A complete file is read through its index (mcap's SeekingReader, messages in log-time order). A
file without a valid footer is read linearly (mcap's StreamReader) up to its last whole record: every
finished chunk counts, the torn tail is dropped and the file is reported as truncated.
"""

from __future__ import annotations

import logging
import re
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, NamedTuple

from mcap.exceptions import InvalidMagic, McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.summary import Summary
from zstandard import ZstdError

log = logging.getLogger("uavmec.recording")
_RUN_TOPIC = re.compile(r"uavmec/([A-Za-z0-9_-]{1,64})/")


class RecordingError(ValueError):
    """A recording that is missing, not MCAP, or lacks what was asked of it."""


class Record(NamedTuple):
    """One message of a recording with its channel's description."""

    topic: str
    encoding: str
    schema_name: str
    log_ns: int
    publish_ns: int
    data: bytes


@dataclass
class Recording:
    """The files of one recording, read in order (split files one after another)."""

    paths: list[Path]
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    """every metadata record by name (the first of each name)."""
    truncated: list[Path] = field(default_factory=list)
    """files that ended without a valid footer (read up to their last whole chunk)."""

    def records(self, *, ordered: bool = True) -> Iterator[Record]:
        """Every message of every file; `ordered`: in log-time order within each indexed file."""
        for path in self.paths:
            yield from self._file_records(path, ordered)

    def run_id(self) -> str | None:
        """The run's id (metadata, else the first run topic)."""
        for name in ("uavmec.run", "uavmec.recorder"):
            rid = self.metadata.get(name, {}).get("run_id")
            if rid:
                return rid
        for rec in self.records(ordered=False):
            m = _RUN_TOPIC.match(rec.topic)
            if m:
                return m.group(1)
        return None

    def scan_metadata(self) -> None:
        """Read every file's metadata (from the index; a truncated file is read through)."""
        for path in self.paths:
            with open(path, "rb") as f:
                summary = _summary(f)
                if summary is not None:
                    for meta in SeekingReader(f).iter_metadata():
                        self.metadata.setdefault(meta.name, dict(meta.metadata))
                    continue
            for _ in self._file_records(path, ordered=False):
                pass

    # -- reading ---------------------------------------------------------------------------------
    def _file_records(self, path: Path, ordered: bool) -> Iterator[Record]:
        with open(path, "rb") as f:
            summary = _summary(f)
            if summary is not None:
                reader = SeekingReader(f)
                for meta in reader.iter_metadata():
                    self.metadata.setdefault(meta.name, dict(meta.metadata))
                for schema, channel, msg in reader.iter_messages(log_time_order=ordered):
                    yield _record(schema, channel, msg)
                return
            f.seek(0)
            yield from self._linear(path, f)

    def _linear(self, path: Path, f: BinaryIO) -> Iterator[Record]:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        n = 0
        try:
            for rec in StreamReader(f).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Metadata):
                    self.metadata.setdefault(rec.name, dict(rec.metadata))
                elif isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        continue
                    n += 1
                    yield _record(schemas.get(ch.schema_id), ch, rec)
        except InvalidMagic:
            raise RecordingError(f"{path} is not an MCAP file") from None
        except (McapError, struct.error, ValueError, EOFError, ZstdError) as err:
            self._torn(path, n, err)  # a torn last record: what came before it stands
        else:
            if path not in self.truncated and n == 0:
                log.info("%s holds no messages", path)

    def _torn(self, path: Path, n: int, err: Exception) -> None:
        if path not in self.truncated:
            self.truncated.append(path)
            log.warning("%s is truncated (%s): read %d messages up to its last whole chunk", path,
                        type(err).__name__, n)


def _summary(f: BinaryIO) -> Summary | None:
    """The file's summary (with its chunk index), or None for a file without a valid footer."""
    try:
        summary = SeekingReader(f).get_summary()
    except InvalidMagic:
        raise RecordingError(f"{getattr(f, 'name', 'file')} is not an MCAP file") from None
    except (McapError, struct.error, ValueError, EOFError):
        return None  # no footer, or a torn one: read linearly
    finally:
        f.seek(0)
    return summary if summary is not None and summary.chunk_indexes else None


def _record(schema: Schema | None, channel: Channel, msg: Message) -> Record:
    return Record(channel.topic, channel.message_encoding, schema.name if schema is not None else "",
                  msg.log_time, msg.publish_time, bytes(msg.data))


def recording_paths(path: Path) -> list[Path]:
    """The files of a recording: the file itself, or a split recording's run-000.mcap, run-001.mcap, ..."""
    if path.is_file():
        return [path]
    parts = sorted(path.parent.glob(f"{path.stem}-[0-9][0-9][0-9]{path.suffix or '.mcap'}"))
    if parts:
        return parts
    raise RecordingError(f"no recording at {path} (nor split files {path.stem}-000{path.suffix or '.mcap'}, ...)")


def open_recording(paths: Sequence[Path]) -> Recording:
    """The recording made of `paths` (each a file, or the name a split recording was made with)."""
    files: list[Path] = []
    for p in paths:
        files.extend(recording_paths(Path(p)))
    rec = Recording(files)
    for p in files:  # fail early and clearly on a file that is not MCAP at all
        with open(p, "rb") as f:
            head = f.read(8)
        if head != b"\x89MCAP0\r\n":
            raise RecordingError(f"{p} is not an MCAP file")
    rec.scan_metadata()
    return rec
