"""The coverage planners in an agent process: `--policy learned` and `--policy coordinated` (core.coverage).

Both decide exactly as the engine does for all K UAVs at once, so a lock-step `uavmec up` equals `uavmec sim`:

* learned: agent k scores its own 9 actions from its square, every UAV's position and previous position and
  the coarse staleness map (the twin's PlannerView), with the shared scoring net (numpy): the model file
  the run names (RunMeta.model), then whichever newer weights the cloud broadcasts while it learns. With
  learning on, each path step sends the previous step's (features, action, difference reward, features)
  to the cloud (PlannerExperience).
* coordinated: every agent runs the same sequential conflict resolution over every UAV's square (it hears
  them all) with every UAV's policy stream (derived from the seed and the UAV's index alone), and takes
  its own UAV's choice.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from agents.pilot import agent_streams
from core.arrays import FloatArray
from core.config import Scenario
from core.coverage import MODEL_FORMAT, ModelError, ScoringNet, coordinated_actions, learned_actions
from core.kinematics import N_ACTIONS
from core.planner_file import read_run_model
from protocol.messages import PlannerExperience, PlannerView, RunMeta, pack_array


class Pending(NamedTuple):
    """The learned planner's path step whose experience waits for its reward and next features."""

    step: int
    features: FloatArray
    action: int


class Decision(NamedTuple):
    action: int
    experience: PlannerExperience | None
    """the previous path step's transition (learning on, from the second path step)."""


class CoverageActor:
    """Agent `uav_id`'s coordinated or learned planner."""

    def __init__(self, uav_id: int, scn: Scenario, meta: RunMeta) -> None:
        self.uav_id, self.scn, self.meta = uav_id, scn, meta
        self.learned = meta.policy == "learned"
        self.net = read_run_model(meta.model, meta.model_sha256)[0] if self.learned else None
        self.weights_version = -1
        k = scn.fleet.count
        streams = [agent_streams(scn.seed, j) for j in range(k)]
        self.rngs = [s.policy for s in streams] if not self.learned else [streams[uav_id].exploration]
        self.epsilon = 0.0
        self.pending: Pending | None = None

    def skip(self, steps: int) -> None:
        """A restarted agent takes up the streams where the run is: the draws `coordinated_actions` (one
        uniform per UAV) or `learned_actions` (a uniform and an action) made at each of `steps` path steps."""
        for _ in range(steps):
            for r in self.rngs:
                r.random()
                if self.learned:
                    r.integers(0, N_ACTIONS)

    def adopt(self, payload: bytes | memoryview, fmt: str, version: int) -> str | None:
        """The cloud's newer weights; the reason when they are refused."""
        if fmt != MODEL_FORMAT:
            return f"weights format {fmt!r}, the learned planner reads {MODEL_FORMAT!r}"
        try:
            self.net, _ = ScoringNet.from_bytes(bytes(payload))
        except ModelError as err:
            return f"weights: {err}"
        self.weights_version = version
        return None

    def coordinated(self, squares: FloatArray, uav_xy: FloatArray) -> int:
        """Every UAV's choice by sequential conflict resolution (squares: (K, R, R)); this UAV's."""
        return int(coordinated_actions(squares, uav_xy, self.scn, self.rngs)[self.uav_id])

    def learned_choice(self, step: int, square: FloatArray, uav_xy: FloatArray, view: PlannerView) -> Decision:
        """This UAV's action at `step` (square: (1, R, R)) and the previous step's experience."""
        assert self.net is not None
        prev = np.column_stack([view.prev_x_m, view.prev_y_m]) if view.prev_x_m else None
        me = np.array([self.uav_id])
        eps = self.epsilon if self.meta.learn else 0.0
        scored = learned_actions(self.net, square, uav_xy, prev, me, view.grid(), self.scn, eps, self.rngs)
        action = int(scored.actions[0])
        exp = None
        p = self.pending
        if p is not None and p.step == step - 1 and view.reward:
            exp = PlannerExperience(step=p.step, uav_id=self.uav_id, action=p.action,
                                    reward=view.reward[self.uav_id], n_features=p.features.shape[-1],
                                    features=pack_array(p.features, "<f4"),
                                    next_features=pack_array(scored.features[0], "<f4"))
        self.pending = Pending(step, scored.features[0], action) if self.meta.learn else None
        return Decision(action, exp)
