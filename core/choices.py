"""The names a user chooses from: path policies and allocation schemes (one list each, everywhere)."""

from __future__ import annotations

from typing import Literal, get_args

PolicyName = Literal["dqn", "random", "greedy", "hover", "coordinated", "learned"]
"""Path policies: the paper's DQN, the random, greedy-coverage and hover baselines, the coordinated rule
(sequential greedy with look-ahead) and the learned coverage planner (core.coverage, docs/planner.md)."""
POLICIES: tuple[PolicyName, ...] = get_args(PolicyName)
LEARNED_POLICIES: frozenset[PolicyName] = frozenset({"dqn", "learned"})
"""Policies with a network a central learner trains (weights, replay, experiences); summary.json's
"learn" is true only for these."""

AllocatorName = Literal["lyapunov", "even", "edge", "offload", "maxload"]
"""Per-slot allocation schemes: the Lyapunov rule (P2-B) and the paper's baselines (core.lyapunov.ALLOCATORS)."""
ALLOCATOR_NAMES: tuple[AllocatorName, ...] = get_args(AllocatorName)

DEFAULT_POLICY: PolicyName = "learned"
"""What `uavmec sim` and `uavmec up` fly unless --policy says otherwise: the shipped learned planner
(learning online unless --eval). The paper's runs name --policy dqn."""


def needs_square(policy: PolicyName) -> bool:
    """Whether the policy reads the sensor data of the UAV's square."""
    return policy in ("dqn", "greedy", "coordinated", "learned")
