"""The cloud's incremental crash checkpoint (cloud.ckpt_log): each checkpoint appends only the new
frames; a learner resumed after several of them equals the snapshot bit for bit; a damaged or
truncated record it needs is refused by name; a write cut short leaves the previous checkpoint."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from cloud.ckpt_log import HEADER, CheckpointLog
from cloud.learner import CheckpointError, Learner
from core.config import Learning

GRID = 36
K = 3


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def cfg() -> Learning:
    return dataclasses.replace(Learning(), grid=GRID, replay_size=60, batch_size=8, warmup=8, target_sync=5)


class Run:
    """A learner fed path steps of K chained frames, checkpointed into one log as the cloud does."""

    def __init__(self, path: Path) -> None:
        self.learner = Learner(cfg(), init_seed=3, rng=np.random.default_rng(4), frame_capacity=70)
        self.log = CheckpointLog(path)
        self.rng = np.random.default_rng(5)
        self.ids = self.learner.memory.add_frames(self.frames())

    def frames(self) -> np.ndarray:
        return self.rng.random((K, GRID, GRID), dtype=np.float32)

    def steps(self, n: int) -> None:
        for _ in range(n):
            self.ids = self.learner.memory.push_transitions(None, self.rng.integers(0, 9, K), self.rng.random(K),
                                                            self.frames(), obs_ids=self.ids)
            self.learner.train_step()

    def checkpoint(self, step: int) -> int:
        state = self.learner.snapshot(include_replay=True, extra={"step": step}, frames=False)
        return self.log.write(self.log.snapshot(state, self.learner.memory))


def same(a: Learner, b: Learner) -> None:
    """Every part of the learner's state, bit for bit: networks, Adam, counters, rng, the whole replay."""
    for x, y in zip([*a.online.state_dict().values(), *a.target.state_dict().values()],
                    [*b.online.state_dict().values(), *b.target.state_dict().values()], strict=True):
        assert torch.equal(x, y)
    sa, sb = a.optimizer.state_dict()["state"], b.optimizer.state_dict()["state"]
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k][n], sb[k][n]) for k in sa for n in sa[k])
    assert a.grad_steps == b.grad_steps and a.rng.bit_generator.state == b.rng.bit_generator.state
    ma, mb = a.memory.state_dict(), b.memory.state_dict()
    for key in ma:
        va, vb = ma[key], mb[key]
        assert torch.equal(va, vb) if isinstance(va, torch.Tensor) else va == vb, key


def snapshot_copy(learner: Learner) -> Learner:
    twin = Learner(cfg(), init_seed=0, frame_capacity=70)
    state: dict[str, Any] = learner.snapshot(include_replay=True)
    twin._restore(state, Path("copy"))
    return twin


def test_incremental_checkpoints_resume_bit_for_bit(tmp_path: Path) -> None:
    path = tmp_path / "cloud.ckpt"
    run = Run(path)
    frame = run.learner.memory.frame_nbytes
    sizes = []
    for step in range(1, 9):  # 8 checkpoints of 4 path steps: the 70-frame ring wraps twice
        run.steps(4)
        sizes.append(run.checkpoint(step))
    # Each appends its 12 new frames (the first: 15) and the state without frames (networks, Adam, the
    # sample ring), never the whole replay: the same size while the replay fills and wraps.
    state = sizes[1] - 12 * frame
    assert sizes[0] == pytest.approx(state + 15 * frame, abs=1000), sizes
    assert all(abs(n - (state + 12 * frame)) < 1000 for n in sizes[1:]), sizes
    expected = snapshot_copy(run.learner)
    run.steps(3)  # learning after the last checkpoint does not leak into it

    resumed = Learner(cfg(), init_seed=99, rng=np.random.default_rng(0), frame_capacity=70)
    log = CheckpointLog(path)
    assert resumed.load_log(log)["step"] == 8
    same(resumed, expected)
    # ... and it goes on exactly as the original would have.
    cont = Learner(cfg(), init_seed=0, frame_capacity=70)
    cont.load(path)
    a, b = [cont.train_step() for _ in range(3)], [expected.train_step() for _ in range(3)]
    assert [s.loss for s in a if s] == [s.loss for s in b if s]
    # A resumed cloud appends to the same log: the next checkpoint restores too.
    run2 = Run.__new__(Run)
    run2.learner, run2.log, run2.rng, run2.ids = resumed, log, np.random.default_rng(8), None
    run2.ids = resumed.memory.push_transitions(run2.frames(), [1, 2, 3], [0.5, 0.5, 0.5], run2.frames())
    run2.checkpoint(9)
    again = Learner(cfg(), init_seed=0, frame_capacity=70)
    assert again.load(path)["step"] == 9
    same(again, snapshot_copy(resumed))


def test_damaged_or_truncated_records_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "cloud.ckpt"
    run = Run(path)
    for step in range(1, 4):
        run.steps(4)
        run.checkpoint(step)
    good = path.read_bytes()
    first_frames = HEADER.size + 16 + 100  # a byte inside the first frame record, which the last state needs
    bad = bytearray(good)
    bad[first_frames] ^= 0xFF
    path.write_bytes(bytes(bad))
    with pytest.raises(CheckpointError, match=r"F record at byte 0 is damaged \(CRC mismatch\)"):
        Learner(cfg(), frame_capacity=70).load(path)
    # A state record whose frames were cut off (the file was truncated, then a state appended by hand).
    path.write_bytes(good)
    log = CheckpointLog(path)
    state, _ = log.read()
    path.write_bytes(good[: log.records[-1].offset + HEADER.size + 10])
    log.end = 0  # what follows writes a fresh file: keep the truncated frames, add a state after them
    with open(path, "ab") as fh:
        log._append_state(fh, {k: v for k, v in state.items() if k not in ("frame_records", "keep_from")},
                          log.records, int(state["keep_from"]))
    with pytest.raises(CheckpointError, match=r"record at byte \d+ is (truncated|damaged)"):
        Learner(cfg(), frame_capacity=70).load(path)
    path.write_bytes(b"UMCK" + b"\0" * 40)
    with pytest.raises(CheckpointError, match=r"not a checkpoint log|record at byte 0 is"):
        Learner(cfg(), frame_capacity=70).load(path)


def test_a_write_cut_short_leaves_the_previous_checkpoint(tmp_path: Path) -> None:
    path = tmp_path / "cloud.ckpt"
    run = Run(path)
    run.steps(4)
    run.checkpoint(1)
    expected = snapshot_copy(run.learner)
    whole = path.stat().st_size
    run.steps(4)
    run.checkpoint(2)
    with open(path, "r+b") as fh:  # the second checkpoint's state record, cut in the middle (a crash)
        fh.truncate(path.stat().st_size - 50)
    resumed = Learner(cfg(), init_seed=0, frame_capacity=70)
    log = CheckpointLog(path)
    assert resumed.load_log(log)["step"] == 1
    same(resumed, expected)
    assert log.end == whole  # the next checkpoint overwrites the cut-off tail
    run.log = log
    run.learner = resumed
    run.checkpoint(3)
    assert Learner(cfg(), frame_capacity=70).load(path)["step"] == 3


def test_compaction_keeps_the_file_to_the_ring(tmp_path: Path) -> None:
    path = tmp_path / "cloud.ckpt"
    run = Run(path)
    run.log.slack_bytes = 0
    frame = run.learner.memory.frame_nbytes
    sizes = []
    for step in range(1, 40):
        run.steps(4)
        run.checkpoint(step)
        sizes.append(path.stat().st_size)
    state = sizes[1] - sizes[0] - 12 * frame  # the state record (networks, Adam, the sample ring)
    assert max(sizes) < 2 * (70 * frame + 2 * state), sizes  # not 39 states and 39 x 12 frames
    expected = snapshot_copy(run.learner)
    resumed = Learner(cfg(), frame_capacity=70)
    assert resumed.load(path)["step"] == 39
    same(resumed, expected)
