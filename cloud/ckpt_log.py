"""The cloud's crash checkpoint as an append-only log: each checkpoint adds only the replay frames
stored since the previous one, then a small state record (networks, Adam, counters, the sample ring).

Why: the replay's frames are nearly all of the learner's memory (28 KB a frame at R = 84; 600 MB
after a 30-minute K = 32 run). The whole-replay checkpoint copied all of them on the slot loop's
thread (`snapshot`: about 1 s for 283 MB here, bench/bench_checkpoint.py) and then pickled them
again, so the slots after each checkpoint missed their deadlines. Frames never change once stored (a
frame ring slot is only ever overwritten by a newer id), so a checkpoint writes only the new ones,
straight from the ring (no copy; the write and the CRC release the GIL), and a state record (~32 MB
at R = 84: networks, Adam, the sample ring) that says which records hold the frames of the ring. The file:

    record := header (24 bytes: MAGIC, kind, payload length, CRC-32 of the payload) + payload
    kind F  := first frame id (u64), count (u64), count x R x R float32 frames
    kind S  := torch.save of the learner's state without frames, and `frame_records`: the offsets of
               the F records that hold the ring's frames (ids next_frame_id - F .. next_frame_id - 1)

Crash safety: records are only appended, and a state record is written after the frames it refers to
(then fsync); a write cut short leaves an incomplete record at the end, and the last complete state
record (the previous checkpoint) still refers only to whole records. Restoring reads the last
complete state record, checks the CRC of every frame record it refers to, and refuses a damaged or
truncated one (CheckpointError, naming the record). When what no checkpoint needs any more (old
state records, frames that left the ring) outgrows what the last one needs, the file is compacted:
the needed records are copied (file to file, from the writer thread) into a new file that replaces
it atomically. So a checkpoint's cost grows with the experience gathered since the last one (plus
the fixed-size networks and Adam), and the file stays within about twice the ring's frames, never
growing with the number of checkpoints.
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import torch

from cloud.replay import ReplayMemory

MAGIC = b"UMCK"
HEADER = struct.Struct("<4sc3xQI4x")
"""magic, kind (F or S), payload bytes, CRC-32 of the payload."""
FRAMES_HEAD = struct.Struct("<QQ")
"""first frame id, frame count."""
FRAMES, STATE = b"F", b"S"
LOG_FORMAT = "uavmec.ckpt-log/1"


class LogError(ValueError):
    """The checkpoint log is unreadable, damaged or truncated (the message names the record)."""


def is_log(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            return fh.read(4) == MAGIC
    except OSError:
        return False


@dataclass(frozen=True)
class FrameRecord:
    offset: int
    """of its header in the file."""
    first_id: int
    count: int


@dataclass
class Snapshot:
    """What the main thread hands to the writer: small copies, and the frame ids to append (read from the
    ring by the writer: frames never change once stored)."""

    state: dict[str, Any]
    """the learner's state without frames (`Learner.snapshot(include_frames=False)`)."""
    memory: ReplayMemory
    new_first: int
    """frame ids new_first .. next_frame_id - 1 are not in the file yet."""
    next_frame_id: int


class CheckpointLog:
    """Writes (`write`, from one thread at a time) and reads (`read`) one checkpoint log file."""

    def __init__(self, path: Path, slack_bytes: int = 64 << 20) -> None:
        """slack_bytes: the file is compacted once what no checkpoint needs any more (old states, frames
        that left the ring) exceeds both this and what the last one needs."""
        self.path = Path(path)
        self.slack_bytes = slack_bytes
        self.records: list[FrameRecord] = []
        """frame records in the file that the next state may refer to."""
        self.saved_frames = 0
        """frame ids below this are in the file."""
        self.end = 0
        """where the last complete state record ends (what follows is an interrupted write)."""
        self.last_write: dict[str, float] = {}

    # -- writing ----------------------------------------------------------------------------------
    def snapshot(self, state: dict[str, Any], memory: ReplayMemory) -> Snapshot:
        """On the learner's thread: the state (already copied) and the range of frames to append."""
        return Snapshot(state, memory, self.saved_frames, memory.next_frame_id)

    def write(self, snap: Snapshot) -> int:
        """Append the new frames and the state (fsync); returns the bytes appended. Safe to call while
        the learner goes on storing frames, unless it stores more than the ring holds meanwhile
        (LogError: that checkpoint is dropped, the previous one stays whole)."""
        mem = snap.memory
        if mem.frame_capacity < snap.next_frame_id - snap.new_first:  # more new frames than the ring holds
            snap.new_first = snap.next_frame_id - mem.frame_capacity
            self.records = []
        fresh = not self.path.exists() or self.end == 0
        with open(self.path, "r+b" if not fresh else "wb") as fh:
            fh.truncate(self.end)  # an interrupted write's tail, if any
            fh.seek(self.end)
            start = self.end
            records = list(self.records)
            if snap.next_frame_id > snap.new_first:
                records.append(self._append_frames(fh, mem, snap.new_first, snap.next_frame_id))
            keep_from = max(0, snap.next_frame_id - mem.frame_capacity)
            records = [r for r in records if r.first_id + r.count > keep_from]
            state_at = fh.tell()
            self._append_state(fh, snap.state, records, keep_from)
            fh.flush()
            os.fsync(fh.fileno())
            self.end = fh.tell()
        self.records, self.saved_frames = records, snap.next_frame_id
        written = self.end - start
        needed = sum(HEADER.size + FRAMES_HEAD.size + r.count * mem.frame_nbytes for r in records)
        needed += self.end - state_at
        if self.end - needed > max(needed, self.slack_bytes):  # amortized: each byte is copied about once
            self.compact(mem.frame_nbytes)
        return written

    def _append_frames(self, fh: IO[bytes], mem: ReplayMemory, first: int, stop: int) -> FrameRecord:
        ids = np.arange(first, stop, dtype=np.int64)
        slots = ids % mem.frame_capacity
        offset = fh.tell()
        parts = _contiguous(mem.frames, int(slots[0]), len(ids))
        crc = zlib.crc32(FRAMES_HEAD.pack(first, len(ids)))
        for part in parts:
            crc = zlib.crc32(part, crc)  # releases the GIL for large buffers
        fh.write(HEADER.pack(MAGIC, FRAMES, FRAMES_HEAD.size + len(ids) * mem.frame_nbytes, crc))
        fh.write(FRAMES_HEAD.pack(first, len(ids)))
        for part in parts:
            fh.write(part)
        if not np.array_equal(mem.frame_ids[slots], ids):  # overwritten while being written: not a checkpoint
            raise LogError("the replay stored more frames than its ring holds while a checkpoint was written")
        return FrameRecord(offset, first, len(ids))

    def _append_state(self, fh: IO[bytes], state: dict[str, Any], records: list[FrameRecord], keep_from: int
                      ) -> None:
        body = io.BytesIO()
        torch.save({**state, "log_format": LOG_FORMAT, "keep_from": keep_from,
                    "frame_records": [[r.offset, r.first_id, r.count] for r in records]}, body)
        payload = body.getvalue()
        fh.write(HEADER.pack(MAGIC, STATE, len(payload), zlib.crc32(payload)))
        fh.write(payload)

    def compact(self, frame_nbytes: int) -> None:
        """Rewrite the file with only the frame records the last state refers to (file to file), and
        that state; atomic (a temporary file, fsync, os.replace)."""
        state, _ = self._last_state()
        tmp = self.path.with_name(f".{self.path.name}.compact-{os.getpid()}")
        try:
            with open(self.path, "rb") as src, open(tmp, "wb") as dst:
                moved = []
                for r in self.records:
                    moved.append(FrameRecord(dst.tell(), r.first_id, r.count))
                    src.seek(r.offset)
                    left = HEADER.size + FRAMES_HEAD.size + r.count * frame_nbytes
                    while left:
                        chunk = src.read(min(left, 8 << 20))
                        if not chunk:
                            raise LogError(f"frame record at byte {r.offset} is truncated")
                        dst.write(chunk)
                        left -= len(chunk)
                self._append_state(dst, {k: v for k, v in state.items()
                                         if k not in ("frame_records", "keep_from", "log_format")},
                                   moved, int(state["keep_from"]))
                dst.flush()
                os.fsync(dst.fileno())
                end = dst.tell()
            os.replace(tmp, self.path)
        finally:
            if tmp.exists():
                tmp.unlink()
        self.records, self.end = moved, end

    # -- reading ----------------------------------------------------------------------------------
    def _scan(self, fh: IO[bytes]) -> tuple[int | None, int]:
        """(offset of the last complete state record, where it ends: what follows it is an interrupted
        checkpoint, frames that no state refers to, overwritten by the next one)."""
        last_state, state_end, pos = None, 0, 0
        size = fh.seek(0, 2)
        while pos + HEADER.size <= size:
            fh.seek(pos)
            magic, kind, length, _ = HEADER.unpack(fh.read(HEADER.size))
            if magic != MAGIC or kind not in (FRAMES, STATE):
                if pos == 0:
                    raise LogError("not a checkpoint log")
                raise LogError(f"record at byte {pos} is damaged or truncated (no record header there)")
            if pos + HEADER.size + length > size:
                break  # an interrupted write
            pos += HEADER.size + length
            if kind == STATE:
                last_state, state_end = pos - HEADER.size - length, pos
        return last_state, state_end

    def _read_record(self, fh: IO[bytes], offset: int, kind: bytes) -> bytes:
        fh.seek(offset)
        head = fh.read(HEADER.size)
        if len(head) < HEADER.size:
            raise LogError(f"record at byte {offset} is truncated (the file ends at {fh.tell()})")
        magic, got, length, crc = HEADER.unpack(head)
        if magic != MAGIC or got != kind:
            raise LogError(f"no {kind.decode()} record at byte {offset} (damaged)")
        payload = fh.read(length)
        if len(payload) < length:
            raise LogError(f"{kind.decode()} record at byte {offset} is truncated "
                           f"({len(payload)} of {length} bytes)")
        if zlib.crc32(payload) != crc:
            raise LogError(f"{kind.decode()} record at byte {offset} is damaged (CRC mismatch)")
        return payload

    def _last_state(self) -> tuple[dict[str, Any], int]:
        with open(self.path, "rb") as fh:
            at, end = self._scan(fh)
            if at is None:
                raise LogError("no complete checkpoint in it (an interrupted first write?)")
            payload = self._read_record(fh, at, STATE)
        try:
            state: dict[str, Any] = torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
        except Exception as err:
            raise LogError(f"state record at byte {at} is unreadable: {err}") from err
        if not isinstance(state, dict) or state.get("log_format") != LOG_FORMAT:
            raise LogError(f"state record at byte {at} is not a {LOG_FORMAT} state")
        return state, end

    def read(self) -> tuple[dict[str, Any], list[tuple[int, np.ndarray]]]:
        """The last complete checkpoint: the state and its frames as (first id, (N, R, R) float32) runs;
        the log is then ready to be appended to (`write`). LogError if a record it needs is damaged."""
        state, end = self._last_state()
        runs = []
        records = []
        with open(self.path, "rb") as fh:
            for offset, first, count in state["frame_records"]:
                payload = self._read_record(fh, int(offset), FRAMES)
                got_first, got_count = FRAMES_HEAD.unpack_from(payload)
                if (got_first, got_count) != (first, count):
                    raise LogError(f"frame record at byte {offset} holds ids {got_first}+{got_count}, "
                                   f"not {first}+{count} (damaged)")
                runs.append((int(first), np.frombuffer(payload, dtype=np.float32, offset=FRAMES_HEAD.size)))
                records.append(FrameRecord(int(offset), int(first), int(count)))
        self.records, self.end = records, end
        self.saved_frames = int(state["memory"]["next_frame_id"]) if state.get("memory") else 0
        return state, runs


def _contiguous(frames: np.ndarray, slot: int, n: int) -> list[memoryview]:
    """Frames n from ring slot `slot` on as at most two contiguous buffers (the ring wraps once)."""
    cap = frames.shape[0]
    first = min(n, cap - slot)
    parts = [frames[slot:slot + first].data.cast("B")]
    if n > first:
        parts.append(frames[: n - first].data.cast("B"))
    return parts


def restore_frames(memory: ReplayMemory, runs: list[tuple[int, np.ndarray]], keep_from: int) -> None:
    """Put the frames of ids keep_from .. next_frame_id - 1 back in the ring (after load_state_dict)."""
    shape = memory.obs_shape
    for first, flat in runs:
        block = flat.reshape(-1, *shape)
        ids = np.arange(first, first + block.shape[0], dtype=np.int64)
        use = ids >= keep_from
        memory.frames[ids[use] % memory.frame_capacity] = block[use]
