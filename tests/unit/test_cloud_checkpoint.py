"""The cloud's crash checkpoints (cloud.service): written off-thread with the whole learner, restored
by a cloud that rejoins the same run, refused for another run or a damaged file."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from cloud.service import Cloud, CloudOptions
from core.config import Scenario
from protocol.keys import Keys
from runtime.bus import Bus, Endpoints
from runtime.service import ServiceError, ServiceOptions
from twin.service import RunSpec, run_meta


@pytest.fixture
def bus() -> Iterator[Bus]:
    with Bus(Keys("ckpt-test"), Endpoints(), "cloud") as b:
        yield b


def cloud(bus: Bus, path: Path, run_id: str = "r1") -> Cloud:
    scn = dataclasses.replace(Scenario(), fleet=dataclasses.replace(Scenario().fleet, count=2))
    opts = ServiceOptions(run_id=run_id)
    return Cloud(scn, run_meta(scn, RunSpec(slots=100), opts), opts, bus, CloudOptions(checkpoint=path,
                                                                                           checkpoint_every=4))


def trained(c: Cloud, steps: int) -> None:
    """Fill the replay and take `steps` gradient steps, as the path steps would."""
    assert c.learner is not None
    rng = np.random.default_rng(0)
    grid = c.scn.learning.grid
    obs = rng.random((40, grid, grid), dtype=np.float32)
    c.learner.memory.push_transitions(obs, rng.integers(0, 9, 40), rng.random(40), obs[::-1])
    for _ in range(steps):
        c.learner.train_step()


def test_checkpoint_is_restored_by_the_same_run(bus: Bus, tmp_path: Path) -> None:
    path = tmp_path / "cloud.ckpt"
    a = cloud(bus, path)
    trained(a, 3)
    a.checkpoint(5)  # not a checkpoint step
    assert a.writer is None and not path.exists()
    a.checkpoint(8)
    assert a.writer is not None
    a.writer.join()
    assert path.exists() and a.counters["checkpoints"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["cloud.ckpt"]  # no temporary left behind
    assert a.learner is not None
    at_snapshot = [p.detach().clone() for p in a.learner.online.parameters()]
    trained(a, 2)  # learning after the snapshot does not leak into the file

    b = cloud(bus, path)
    b.restore()
    assert b.learner is not None
    assert b.learner.grad_steps == 3 and b.counters["resumed_grad_steps"] == 3
    assert len(b.learner.memory) == 40
    for x, y in zip(b.learner.online.parameters(), at_snapshot, strict=True):
        assert torch.equal(x, y)


def test_checkpoint_of_another_run_or_damaged_is_refused(bus: Bus, tmp_path: Path) -> None:
    path = tmp_path / "cloud.ckpt"
    a = cloud(bus, path)
    a.checkpoint(0)
    assert a.writer is not None
    a.writer.join()
    with pytest.raises(ServiceError, match="belongs to run 'r1', not 'r2'"):
        cloud(bus, path, run_id="r2").restore()
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(ServiceError, match="cannot resume"):
        cloud(bus, path).restore()
    fresh = cloud(bus, tmp_path / "missing.ckpt")
    fresh.restore()  # no file: learning starts over
    assert fresh.learner is not None and fresh.learner.grad_steps == 0
