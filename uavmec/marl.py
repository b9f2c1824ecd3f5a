"""The model as a PettingZoo Parallel environment, for users who train their own multi-agent algorithms.

One `step` is one path step (MODEL.md §1.9): every UAV picks one of the 9 moves, the fleet flies there,
and the step's system slots run with the scenario's allocator (Lyapunov by default) and edge queues,
exactly as in `uavmec sim` (the same `fly_step`). Each agent observes its 84 x 84 service-urgency map
(Alg. 3) and is rewarded with the bits it collected over the step / reward_scale_bits (MODEL.md §1.8).
Needs the `rl` extra (pettingzoo, gymnasium).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo import ParallelEnv

from agents.pilot import observation_of
from core.allocate import allocator_for
from core.config import Scenario
from core.reward import path_step_reward
from twin import world as w
from uavmec.engine import fly_step

ACTIONS = 9


class UavMecParallelEnv(ParallelEnv):
    """K UAV agents `uav_0 .. uav_{K-1}` over one scenario; truncated after `max_slots` system slots."""

    metadata: ClassVar[dict[str, Any]] = {"name": "uavmec_v0", "render_modes": []}

    def __init__(self, scenario: Scenario | None = None, *, max_slots: int = 10_000, alloc: str = "lyapunov") -> None:
        if max_slots < 1:
            raise ValueError(f"max_slots must be >= 1, got {max_slots}")
        self.scn = scenario if scenario is not None else Scenario()
        self.max_slots = max_slots
        self.alloc_name = alloc
        self.possible_agents = [f"uav_{k}" for k in range(self.scn.fleet.count)]
        self.agents: list[str] = []
        self.render_mode = None
        r = self.scn.learning.grid  # one space object per agent, as PettingZoo expects
        self._obs_spaces = {a: spaces.Box(low=-np.inf, high=np.inf, shape=(r, r), dtype=np.float32)
                            for a in self.possible_agents}
        self._act_spaces = {a: spaces.Discrete(ACTIONS) for a in self.possible_agents}

    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._act_spaces[agent]

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, NDArray[np.float32]], dict[str, dict[str, Any]]]:
        scn = self.scn if seed is None else self.scn.with_(seed=int(seed))
        self._run_scn = scn
        self._static, self._state, self._streams = w.make_world(scn)
        self._alloc = allocator_for(scn, self.alloc_name)
        self._queue = np.zeros(scn.fleet.count, dtype=np.int64)
        self._slot = 0
        self.agents = list(self.possible_agents)
        return self._observations(), {a: {} for a in self.agents}

    def _observations(self) -> dict[str, NDArray[np.float32]]:
        xy = self._state.uav_xy
        square = w.square_sums(self._static, self._state, xy)
        obs = observation_of(square, xy, np.arange(len(self.possible_agents)), self._run_scn)
        return {a: obs[i] for i, a in enumerate(self.possible_agents)}

    def step(self, actions: dict[str, int]) -> tuple[dict[str, NDArray[np.float32]], dict[str, float],
                                                     dict[str, bool], dict[str, bool], dict[str, dict[str, Any]]]:
        if not self.agents:
            raise RuntimeError("step() after the episode ended: call reset()")
        missing = [a for a in self.possible_agents if a not in actions]
        if missing:
            raise ValueError(f"actions missing for {missing}")
        act = np.array([int(actions[a]) for a in self.possible_agents], dtype=np.int64)
        if ((act < 0) | (act >= ACTIONS)).any():
            raise ValueError(f"actions must be in 0..{ACTIONS - 1}, got {act.tolist()}")
        scn = self._run_scn
        n = min(scn.fleet.slots_per_step, self.max_slots - self._slot)
        urgency: list[float] = []
        flown = fly_step(scn, self._static, self._state, self._streams, self._queue, act, self._slot, n, self._alloc,
                         lambda t, out, served, a, xy: urgency.append(out.urgency))
        self._state, self._queue = flown.state, flown.queue_bits
        self._slot += n
        done = self._slot >= self.max_slots
        rewards = path_step_reward(flown.collected_bits, scn.learning)
        infos = {a: {"queue_bits": int(self._queue[i]), "collected_bits": int(flown.collected_bits[i]),
                     "urgency": urgency, "slot": self._slot} for i, a in enumerate(self.possible_agents)}
        obs = self._observations()
        out = (obs, {a: float(rewards[i]) for i, a in enumerate(self.possible_agents)},
               dict.fromkeys(self.possible_agents, False), dict.fromkeys(self.possible_agents, done), infos)
        if done:
            self.agents = []
        return out


def parallel_env(**kwargs: Any) -> UavMecParallelEnv:
    """PettingZoo's conventional constructor name."""
    return UavMecParallelEnv(**kwargs)
