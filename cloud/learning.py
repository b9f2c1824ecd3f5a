"""The learning half of a path step, shared by the engine and the cloud service (MODEL.md §1.9 steps 6-8).

`make_learner` seeds the central learner from the run's streams; `learn_step` pushes a step's K
transitions and takes a gradient step every `learning.train_every` path steps, in the same order in both
run modes.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from cloud.coverage_learner import CoverageLearner, CoverageTraining
from cloud.learner import Learner
from core.arrays import FloatArray
from core.config import Scenario
from core.coverage import ScoringNet
from core.streams import Stream, rng, torch_seed


def make_learner(scn: Scenario, load_model: Path | None) -> Learner:
    """The central learner, seeded from the run's streams; resumed from a checkpoint if given."""
    learner = Learner(scn.learning, init_seed=torch_seed(scn.seed, Stream.LEARNER_INIT),
                      rng=rng(scn.seed, Stream.LEARNER_SAMPLING))
    if load_model is not None:
        learner.load(load_model)
    return learner


def make_coverage_learner(scn: Scenario, net: ScoringNet) -> CoverageLearner:
    """The learned planner's central learner for online learning from a trained model `net`, seeded from
    the run's streams (the engine's and the cloud's are the same): it learns from the first full minibatch on."""
    learner = CoverageLearner(CoverageTraining(warmup=128), init_seed=torch_seed(scn.seed, Stream.LEARNER_INIT),
                              rng=rng(scn.seed, Stream.LEARNER_SAMPLING))
    learner.load_scoring(net)
    return learner


class Transition(NamedTuple):
    """A path step's experience waiting for its next observation o(t_p + 1)."""

    obs: NDArray[np.float32]
    obs_ids: NDArray[np.int64] | None
    """replay frame ids of `obs` when it is already stored (as the previous transition's o')."""
    actions: NDArray[np.int64]
    rewards: FloatArray
    """bits collected over the step / reward_scale_bits (MODEL.md §1.8)."""


def learn_step(learner: Learner, tr: Transition, next_obs: NDArray[np.float32],
               path_steps: int) -> tuple[NDArray[np.int64], float | None]:
    """MODEL.md §1.9 steps 6-8: push K transitions (o, j, rew, o'), then one gradient step when path_steps
    is a multiple of `learning.train_every` (1: every path step, as Alg. 1; alpha counts path steps
    t_p >= 1). Returns the frame ids of o' (the next transition's o: frames are stored once) and the loss
    (None during warm-up and on path steps without a gradient step)."""
    ids = learner.memory.push_transitions(None if tr.obs_ids is not None else tr.obs, tr.actions, tr.rewards,
                                          next_obs, obs_ids=tr.obs_ids)
    if path_steps % learner.cfg.train_every != 0:
        return ids, None
    stats = learner.train_step(alpha_step=path_steps)
    return ids, None if stats is None else stats.loss


class FrameChain:
    """Steps 6-8 for consecutive path steps, storing each observation frame once: a step's o is
    normally the previous step's o', whose frames the replay already holds. The engine and the cloud
    both learn through it, so both store (and later sample) the same frames."""

    def __init__(self) -> None:
        self.next_obs: NDArray[np.float32] | None = None
        self.next_ids: NDArray[np.int64] | None = None

    def learn(self, learner: Learner, tr: Transition, next_obs: NDArray[np.float32], path_steps: int) -> float | None:
        """`learn_step` on `tr` (its obs_ids filled in when its o is the previous o'); returns the loss."""
        prev = self.next_obs
        same = (prev is not None and self.next_ids is not None and prev.shape == tr.obs.shape
                and (prev is tr.obs or np.array_equal(prev, tr.obs)))
        self.next_ids, loss = learn_step(learner, tr._replace(obs_ids=self.next_ids if same else None), next_obs,
                                         path_steps)
        self.next_obs = next_obs
        return loss
