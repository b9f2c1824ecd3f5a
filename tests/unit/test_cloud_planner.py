"""The cloud's side of the learned planner: its transitions as the engine learns them, agents coming and going."""

from __future__ import annotations

import numpy as np

from cloud.learning import make_coverage_learner
from cloud.service import Cloud
from core.config import Scenario
from protocol.messages import PlannerExperience, pack_array
from uavmec.planner_model import load_planner


def _msgs(step: int, uavs: list[int], rng: np.random.Generator) -> list[PlannerExperience]:
    f = rng.random((len(uavs), 2, 9, 9), dtype=np.float32)
    return [PlannerExperience(step=step, uav_id=k, action=int(rng.integers(0, 9)), reward=float(rng.random()),
                              n_features=9, features=pack_array(f[i, 0], "<f4"),
                              next_features=pack_array(f[i, 1], "<f4")) for i, k in enumerate(uavs)]


def test_an_agent_gone_and_back_restarts_the_n_step_window() -> None:
    cloud = Cloud.__new__(Cloud)  # the learning state alone: no bus
    cloud.coverage, cloud.coverage_ids, cloud.losses = make_coverage_learner(Scenario(), load_planner()[0]), [], []
    n = cloud.coverage.cfg.n_step
    rng = np.random.default_rng(0)
    fleet = [[0, 1, 2]] * (n + 5) + [[0, 2]] * (n + 3) + [[0, 1, 2]] * 4
    for step, uavs in enumerate(fleet):
        cloud._train_coverage(_msgs(step, uavs, rng))  # mixing 2 and 3 UAVs' returns raised here
    # samples: 3 per step once n steps are in; the window restarts (empty) at each change of the fleet
    assert cloud.coverage.size == 3 * 6 + 2 * 4 + 0
    assert cloud.coverage_ids == [0, 1, 2]
