"""The names a user chooses from: path policies and allocation schemes (one list each, everywhere)."""

from __future__ import annotations

from typing import Literal, get_args

PolicyName = Literal["dqn", "random", "greedy", "hover"]
"""Path policies: the paper's DQN, and the random, greedy-coverage and hover baselines."""
POLICIES: tuple[PolicyName, ...] = get_args(PolicyName)
LEARNED_POLICIES: frozenset[PolicyName] = frozenset({"dqn"})
"""Policies with a network the cloud trains (weights, replay, experiences)."""

AllocatorName = Literal["lyapunov", "even", "edge", "offload", "maxload"]
"""Per-slot allocation schemes: the Lyapunov rule (P2-B) and the paper's baselines (core.lyapunov.ALLOCATORS)."""
ALLOCATOR_NAMES: tuple[AllocatorName, ...] = get_args(AllocatorName)


def needs_square(policy: PolicyName) -> bool:
    """Whether the policy reads the sensor data of the UAV's square."""
    return policy in ("dqn", "greedy")
