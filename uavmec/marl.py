"""The model as a PettingZoo Parallel environment, for users who train their own multi-agent algorithms.

One `step` is one path step (MODEL.md §1.9): every UAV picks one of the 9 moves, the fleet flies there,
and the step's system slots run with the scenario's allocator (Lyapunov by default) and edge queues,
exactly as in `uavmec sim` (the same `fly_step`). Each agent observes its 84 x 84 service-urgency map
(Alg. 3) and is rewarded with the bits it collected over the step / reward_scale_bits (MODEL.md §1.8).
Needs the `rl` extra (pettingzoo, gymnasium).

The coverage planners (docs/planner.md) drive it too:

* `observation="coverage"`: each agent observes the learned planner's features of its 9 actions,
  (9, len(core.coverage.FEATURES)) float32 (its square, the coarse staleness map, every UAV's momentum
  claim), and `info["difference_reward"]` is the learned planner's reward (core.coverage.sole_removal);
* `env.planner_actions("learned" | "coordinated")`: the actions the shipped model (greedily) or the
  coordinated rule would take now, decided exactly as `uavmec sim` decides them, e.g.
  `env.step(env.planner_actions("learned"))` flies the default planner.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo import ParallelEnv

from agents.pilot import agent_streams, observation_of
from core.allocate import allocator_for
from core.choices import PolicyName
from core.config import Scenario
from core.coverage import FEATURES, features, momentum_claims
from core.reward import path_step_reward
from twin import world as w
from twin.planner_feed import coarse_map, step_rewards
from uavmec.engine import CoveragePlanner, RunOptions, fly_step

ACTIONS = 9


class UavMecParallelEnv(ParallelEnv):
    """K UAV agents `uav_0 .. uav_{K-1}` over one scenario; truncated after `max_slots` system slots."""

    metadata: ClassVar[dict[str, Any]] = {"name": "uavmec_v0", "render_modes": []}

    def __init__(self, scenario: Scenario | None = None, *, max_slots: int = 10_000, alloc: str = "lyapunov",
                 observation: Literal["map", "coverage"] = "map") -> None:
        if max_slots < 1:
            raise ValueError(f"max_slots must be >= 1, got {max_slots}")
        if observation not in ("map", "coverage"):
            raise ValueError(f"observation must be 'map' or 'coverage', got {observation!r}")
        self.observation = observation
        self.scn = scenario if scenario is not None else Scenario()
        self.max_slots = max_slots
        self.alloc_name = alloc
        self.possible_agents = [f"uav_{k}" for k in range(self.scn.fleet.count)]
        self.agents: list[str] = []
        self.render_mode = None
        r = self.scn.learning.grid  # one space object per agent, as PettingZoo expects
        shape = (r, r) if observation == "map" else (ACTIONS, len(FEATURES))
        self._obs_spaces = {a: spaces.Box(low=-np.inf, high=np.inf, shape=shape, dtype=np.float32)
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
        self._prev_xy: NDArray[np.float64] | None = None
        self._planners: dict[str, tuple[CoveragePlanner, list[Any]]] = {}
        self.agents = list(self.possible_agents)
        return self._observations(), {a: {} for a in self.agents}

    def _observations(self) -> dict[str, NDArray[np.float32]]:
        xy = self._state.uav_xy
        square = w.square_sums(self._static, self._state, xy)
        ids = np.arange(len(self.possible_agents))
        if self.observation == "map":
            obs = observation_of(square, xy, ids, self._run_scn)
        else:
            claims = momentum_claims(xy, self._prev_xy, self._run_scn.area)
            obs = features(square, xy, claims, ids, coarse_map(self._static, self._state),
                           self._run_scn).astype(np.float32)
        return {a: obs[i] for i, a in enumerate(self.possible_agents)}

    def planner_actions(self, policy: Literal["learned", "coordinated"] = "learned") -> dict[str, int]:
        """What the shipped learned planner (greedily) or the coordinated rule would do now, as `uavmec sim`
        decides it (each planner keeps its own random streams and momentum over the episode: use one of them
        per episode to reproduce a `sim` run)."""
        if not self.agents:
            raise RuntimeError("planner_actions() after the episode ended: call reset()")
        name: PolicyName = policy
        if name not in self._planners:
            if self._slot:
                raise RuntimeError("planner_actions() must be asked from the episode's first step on")
            planner = CoveragePlanner(self._run_scn, RunOptions(policy=name, learn=False, progress=False))
            self._planners[name] = (planner, [agent_streams(self._run_scn.seed, k)
                                              for k in range(len(self.possible_agents))])
        planner, streams = self._planners[name]
        square = w.square_sums(self._static, self._state, self._state.uav_xy)
        act = planner.decide(self._static, self._state, square, streams).actions
        return {a: int(act[i]) for i, a in enumerate(self.possible_agents)}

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
        phi_start, self._prev_xy = self._state.sensors.staleness, self._state.uav_xy.copy()
        urgency: list[float] = []
        flown = fly_step(scn, self._static, self._state, self._streams, self._queue, act, self._slot, n, self._alloc,
                         lambda t, out, served, a, xy: urgency.append(out.urgency))
        self._state, self._queue = flown.state, flown.queue_bits
        self._slot += n
        done = self._slot >= self.max_slots
        rewards = path_step_reward(flown.collected_bits, scn.learning)
        difference = step_rewards(self._static, phi_start, self._state, n)
        infos = {a: {"queue_bits": int(self._queue[i]), "collected_bits": int(flown.collected_bits[i]),
                     "urgency": urgency, "slot": self._slot, "difference_reward": float(difference[i])}
                 for i, a in enumerate(self.possible_agents)}
        obs = self._observations()
        out = (obs, {a: float(rewards[i]) for i, a in enumerate(self.possible_agents)},
               dict.fromkeys(self.possible_agents, False), dict.fromkeys(self.possible_agents, done), infos)
        if done:
            self.agents = []
        return out


def parallel_env(**kwargs: Any) -> UavMecParallelEnv:
    """PettingZoo's conventional constructor name."""
    return UavMecParallelEnv(**kwargs)
