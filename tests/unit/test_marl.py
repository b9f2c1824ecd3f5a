"""The PettingZoo Parallel environment: API conformance, and the same model as the engine."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pettingzoo")

from pettingzoo.test import parallel_api_test

from agents.pilot import agent_streams
from agents.planners import random_actions
from core.config import Scenario
from uavmec.engine import RunOptions, run
from uavmec.marl import UavMecParallelEnv

SMALL = Scenario().with_(fleet={"count": 3}, sensors={"count": 3000}, seed=5)


def test_parallel_api_conformance() -> None:
    parallel_api_test(UavMecParallelEnv(SMALL, max_slots=60), num_cycles=20)


def test_random_moves_reproduce_the_engine_run() -> None:
    """Driving the env with the random policy's own draws gives the engine's run, slot by slot."""
    slots = 120
    ref = run(SMALL, RunOptions(slots=slots, policy="random", progress=False))
    env = UavMecParallelEnv(SMALL, max_slots=slots)
    obs, _ = env.reset(seed=SMALL.seed)
    assert set(obs) == {"uav_0", "uav_1", "uav_2"} and obs["uav_0"].shape == (84, 84)
    streams = [agent_streams(SMALL.seed, k).policy for k in range(3)]
    urgency: list[float] = []
    collected = np.zeros(3)
    queues: list[list[int]] = []
    while env.agents:
        act = random_actions(streams)
        obs, rew, term, trunc, info = env.step({f"uav_{k}": int(act[k]) for k in range(3)})
        urgency += info["uav_0"]["urgency"]
        collected += [rew[f"uav_{k}"] for k in range(3)]
        queues.append([info[f"uav_{k}"]["queue_bits"] for k in range(3)])
    assert len(urgency) == slots and all(trunc.values()) and not any(term.values())
    np.testing.assert_array_equal(np.array(urgency), ref.log.urgency)
    np.testing.assert_array_equal(np.array(queues[-1]), ref.log.queue_bits[-1])
    np.testing.assert_allclose(collected * SMALL.learning.reward_scale_bits, ref.log.collected_bits.sum(axis=0))


def test_bad_actions_are_refused() -> None:
    env = UavMecParallelEnv(SMALL, max_slots=10)
    env.reset(seed=1)
    with pytest.raises(ValueError, match="missing"):
        env.step({"uav_0": 0})
    with pytest.raises(ValueError, match=r"0\.\.8"):
        env.step({"uav_0": 0, "uav_1": 9, "uav_2": 0})


@pytest.mark.parametrize("policy", ["learned", "coordinated"])
def test_coverage_planners_drive_the_env_as_the_engine_flies_them(policy: str) -> None:
    """`env.step(env.planner_actions(p))` gives `uavmec sim --policy p --eval`'s run, slot for slot."""
    slots = 60
    ref = run(SMALL, RunOptions(slots=slots, policy=policy, learn=False, progress=False))  # type: ignore[arg-type]
    env = UavMecParallelEnv(SMALL, max_slots=slots, observation="coverage")
    obs, _ = env.reset(seed=SMALL.seed)
    assert obs["uav_0"].shape == (9, 9) and obs["uav_0"].dtype == np.float32
    urgency: list[float] = []
    diff: list[float] = []
    while env.agents:
        obs, _, _, _, info = env.step(env.planner_actions(policy))  # type: ignore[arg-type]
        urgency += info["uav_0"]["urgency"]
        diff.append(sum(info[f"uav_{k}"]["difference_reward"] for k in range(3)))
    np.testing.assert_array_equal(np.array(urgency), ref.log.urgency)
    assert min(diff) >= 0 and max(diff) > 0  # staleness removed from sensors one UAV alone covers


def test_coverage_observation_conforms_to_the_api() -> None:
    parallel_api_test(UavMecParallelEnv(SMALL, max_slots=30, observation="coverage"), num_cycles=5)
    with pytest.raises(ValueError, match="observation"):
        UavMecParallelEnv(SMALL, observation="pixels")  # type: ignore[arg-type]
