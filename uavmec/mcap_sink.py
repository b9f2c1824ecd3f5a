"""MCAP files of a recording: lazily registered schemas and channels, chunks bounded by size and age, rolling."""

from __future__ import annotations

import time
from pathlib import Path
from typing import IO, NamedTuple

from mcap.writer import CompressionType, Writer

from core import __version__


def split_path(out: Path, index: int) -> Path:
    """The index-th file of a split recording: run.mcap -> run-000.mcap, run-001.mcap, ..."""
    return out.with_name(f"{out.stem}-{index:03d}{out.suffix or '.mcap'}")


class _Channel(NamedTuple):
    topic: str
    encoding: str
    schema_name: str
    schema_data: bytes
    metadata: dict[str, str]


class McapSink:
    """MCAP files with lazily registered schemas and channels, time-bounded chunks and rolling.

    Every file is complete in itself: a channel first written after a roll is registered again in the
    new file, and the run's metadata is repeated.
    """

    def __init__(self, out: Path, *, chunk_size: int, flush_interval_s: float, split_size: int | None) -> None:
        self.out = out
        self.chunk_size = chunk_size
        self.flush_interval_s = flush_interval_s
        self.split_size = split_size
        self.paths: list[Path] = []
        self.channels: dict[str, _Channel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        """metadata written into every file (the run's)."""
        self.messages = 0
        self.bytes_closed = 0
        self._stream: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._ids: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}
        self._pending = 0
        self._oldest = 0.0
        self._open()

    # -- files -----------------------------------------------------------------------------------
    def _open(self) -> None:
        path = self.out if self.split_size is None else split_path(self.out, len(self.paths))
        path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = open(path, "wb")  # closed in _close_file
        # This class decides when a chunk closes (by size or age, `Writer.flush`, public since mcap 1.6),
        # so the writer's own size bound is set out of reach.
        w = Writer(self._stream, chunk_size=1 << 62, compression=CompressionType.ZSTD)
        w.start(profile="", library=f"uavmec {__version__} recorder")
        self._writer = w
        self._ids, self._schema_ids = {}, {}
        self.paths.append(path)
        for name, data in self.metadata.items():
            w.add_metadata(name, data)
        self._sync()

    def _close_file(self, stats: dict[str, str] | None = None) -> None:
        assert self._writer is not None and self._stream is not None
        if stats is not None:
            self._writer.add_metadata("uavmec.recording", stats)
        self._writer.finish()
        self._stream.flush()
        self.bytes_closed += self._stream.tell()
        self._stream.close()
        self._writer = None
        self._stream = None

    def _sync(self) -> None:
        """Hand what the writer has written to the OS (a SIGKILL after this loses nothing of it)."""
        assert self._stream is not None
        self._stream.flush()

    def flush_chunk(self) -> None:
        """Close the open chunk (if it has messages), write it out, and roll if the file is full."""
        assert self._writer is not None and self._stream is not None
        if self._pending:
            self._writer.flush()  # the open chunk, written out and handed to the OS
        self._pending = 0
        if self.split_size is not None and self._stream.tell() >= self.split_size:
            self._close_file()
            self._open()

    def tick(self) -> None:
        """Time-bounded chunks: flush one that has been open for flush_interval_s."""
        if self._pending and time.monotonic() - self._oldest >= self.flush_interval_s:
            self.flush_chunk()

    def bytes_written(self) -> int:
        return self.bytes_closed + (self._stream.tell() if self._stream is not None else 0)

    # -- content ---------------------------------------------------------------------------------
    def add_metadata(self, name: str, data: dict[str, str], *, every_file: bool = True) -> None:
        if every_file:
            self.metadata[name] = data
        assert self._writer is not None
        self._writer.add_metadata(name, data)
        self._sync()

    def declare(self, topic: str, encoding: str, schema_name: str = "", schema_data: bytes = b"",
                metadata: dict[str, str] | None = None) -> None:
        if topic not in self.channels:
            self.channels[topic] = _Channel(topic, encoding, schema_name, schema_data, metadata or {})

    def write(self, topic: str, data: bytes, log_ns: int, pub_ns: int) -> None:
        """Write one message on a declared channel."""
        assert self._writer is not None
        cid = self._ids.get(topic)
        if cid is None:
            ch = self.channels[topic]
            sid = 0
            if ch.schema_name:
                sid = self._schema_ids.get(ch.schema_name, 0)
                if not sid:
                    sid = self._schema_ids[ch.schema_name] = self._writer.register_schema(
                        ch.schema_name, "jsonschema", ch.schema_data)
            cid = self._ids[topic] = self._writer.register_channel(topic, ch.encoding, sid, ch.metadata)
        self._writer.add_message(cid, log_time=log_ns, publish_time=pub_ns, data=data, sequence=self.messages)
        self.messages += 1
        if not self._pending:
            self._oldest = time.monotonic()
        self._pending += len(data) + 32
        if self._pending >= self.chunk_size:
            self.flush_chunk()

    def close(self, stats: dict[str, str]) -> None:
        if self._writer is not None:
            self._close_file(stats)
