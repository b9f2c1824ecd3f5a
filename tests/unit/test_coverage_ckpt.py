"""The learned planner's crash checkpoint (cloud.coverage_ckpt): a learner restored from it learns on
exactly as the one that wrote it; a damaged or foreign file is one clear error naming it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from cloud import coverage_ckpt
from cloud.coverage_learner import CoverageLearner, CoverageTraining
from core.coverage import N_FEATURES
from core.kinematics import N_ACTIONS

CFG = CoverageTraining(warmup=32, batch_size=16, replay_size=400, sync=5, n_step=3)


def _learner() -> CoverageLearner:
    return CoverageLearner(CFG, init_seed=3, rng=np.random.default_rng(11))


def _feed(learner: CoverageLearner, steps: int, seed: int) -> list[float | None]:
    """`steps` path steps of 4 UAVs with random features, one gradient step after each."""
    gen = np.random.default_rng(seed)
    losses = []
    for _ in range(steps):
        f = gen.standard_normal((4, N_ACTIONS, N_FEATURES)).astype(np.float32)
        learner.observe(f, gen.integers(0, N_ACTIONS, 4), gen.standard_normal(4),
                        gen.standard_normal((4, N_ACTIONS, N_FEATURES)))
        losses.append(learner.train_step())
    return losses


def test_a_restored_learner_goes_on_as_the_original(tmp_path: Path) -> None:
    a = _learner()
    _feed(a, 60, seed=1)  # past warm-up, a target sync, and (400 / 4 = 100 steps) not yet wrapped
    path = tmp_path / "cloud.ckpt"
    state = coverage_ckpt.snapshot(a, {"run_id": "r", "step": 60})
    _feed(a, 5, seed=99)  # the learner goes on while the writer writes: the snapshot is a copy
    size = coverage_ckpt.write(state, path)
    assert size == path.stat().st_size > state["size"] * 2 * N_ACTIONS * N_FEATURES * 4  # the replay's features
    b = _learner()
    assert coverage_ckpt.restore(b, path) == {"run_id": "r", "step": 60}
    assert (b.size, b.head, b.grad_steps) == (state["size"], state["head"], state["grad_steps"]) == (232, 232, 51)
    # the original, rebuilt up to the checkpoint and then fed with a new window as the resumed one is
    c = _learner()
    _feed(c, 60, seed=1)
    c.end_episode()
    la, lb = _feed(c, 70, seed=5), _feed(b, 70, seed=5)  # 70 more steps: the ring wraps
    assert la == lb and all(x is not None for x in lb)
    assert all(np.array_equal(c.scoring_net().params[k], b.scoring_net().params[k]) for k in c.scoring_net().params)


def test_bad_checkpoints_are_one_clear_error(tmp_path: Path) -> None:
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"UMCK not a coverage checkpoint")
    with pytest.raises(coverage_ckpt.CoverageCheckpointError, match=r"planner checkpoint .*junk\.ckpt: unreadable"):
        coverage_ckpt.restore(_learner(), junk)
    other = tmp_path / "other.ckpt"
    torch.save({"format": "uavmec.something-else/1"}, other)
    with pytest.raises(coverage_ckpt.CoverageCheckpointError, match=r"not a uavmec\.coverage-ckpt/1 file"):
        coverage_ckpt.restore(_learner(), other)
    small = CoverageLearner(CoverageTraining(replay_size=100), init_seed=3)
    _feed(small, 60, seed=1)  # n-step 20: 41 steps of 4 samples fill its 100
    state = coverage_ckpt.snapshot(small, {})
    coverage_ckpt.write(state, other)
    wide = CoverageLearner(CoverageTraining(hidden=(8,), replay_size=100), init_seed=3)
    with pytest.raises(coverage_ckpt.CoverageCheckpointError, match="does not fit this learner"):
        coverage_ckpt.restore(wide, other)
    tiny = CoverageLearner(CoverageTraining(replay_size=50), init_seed=3)
    with pytest.raises(coverage_ckpt.CoverageCheckpointError, match="its replay"):
        coverage_ckpt.restore(tiny, other)
