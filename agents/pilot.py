"""What an agent decides at a path step, for B agents at once (B = K in the engine, 1 in an agent process).

Inputs are what a UAV's companion computer has: its square's Phi sums (from the twin), every UAV's
position, its own random streams and (for the DQN) the shared network.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from agents.observation import observe
from agents.planners import greedy_actions, hover_actions, random_actions
from core.arrays import FloatArray, IntArray
from core.choices import PolicyName
from core.config import Scenario
from core.qnet import Policy, epsilon, select_actions
from core.streams import Stream, rng


class AgentStreams(NamedTuple):
    """Agent k's own random streams (ARCHITECTURE.md §2), derived from the seed and k alone."""

    exploration: np.random.Generator
    policy: np.random.Generator


def agent_streams(seed: int, k: int) -> AgentStreams:
    return AgentStreams(rng(seed, Stream.EXPLORATION, k), rng(seed, Stream.POLICY, k))


class Choice(NamedTuple):
    """B agents' decision at a path step."""

    actions: IntArray
    """(B,) indices into Psi."""
    observation: NDArray[np.float32] | None
    """(B, R, R) network input (DQN only; what the replay memory stores)."""
    epsilon: float
    """exploration rate used (0 for policies without exploration)."""


def explore(q: NDArray[np.float32], eps: float, streams: list[AgentStreams]) -> IntArray:
    """Epsilon-greedy with each agent's own exploration stream (each draws as `select_actions` with K=1)."""
    return np.array([select_actions(q[b:b + 1], eps, s.exploration)[0] for b, s in enumerate(streams)],
                    dtype=np.int64)


def decide(policy: PolicyName, step: int, square: FloatArray | None, obs: NDArray[np.float32] | None,
           uav_xy: FloatArray, self_id: IntArray, scn: Scenario, streams: list[AgentStreams],
           net: Policy | None = None, *, explore_on: bool = True) -> Choice:
    """Actions of agents `self_id` (positions uav_xy[self_id]) at path step `step` (Alg. 1 steps 1-2).

    square: (B, R, R) Phi sums (greedy); obs: (B, R, R) network input (dqn, from `observation_of`).
    `explore_on=False` evaluates a trained DQN without exploration.
    """
    b = len(streams)
    if policy == "hover":
        return Choice(hover_actions(b), None, 0.0)
    if policy == "random":
        return Choice(random_actions([s.policy for s in streams]), None, 0.0)
    centre = np.asarray(uav_xy, dtype=np.float64)[self_id]
    if policy == "greedy":
        if square is None:
            raise ValueError("the greedy policy needs the square's sensor data")
        return Choice(greedy_actions(square, centre, uav_xy, self_id, scn, [s.policy for s in streams]), None, 0.0)
    if net is None or obs is None:
        raise ValueError("the dqn policy needs a network and an observation")
    eps = epsilon(step, scn.learning, scn.fleet.slots_per_step) if explore_on else 0.0
    return Choice(explore(net.q_values(obs), eps, streams), obs, eps)


def observation_of(square: FloatArray, uav_xy: FloatArray, self_id: IntArray, scn: Scenario) -> NDArray[np.float32]:
    """Alg. 3 network input (B, R, R) for agents `self_id` from their squares' Phi sums."""
    centre = np.asarray(uav_xy, dtype=np.float64)[self_id]
    return observe(square, centre, uav_xy, self_id, scn.learning, scn.area, scn.fleet.coverage_radius_m)
