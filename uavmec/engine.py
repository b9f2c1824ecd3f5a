"""The in-process engine: world, K agents, the allocator and the learner in one fast loop.

One path step follows MODEL.md §1.9's loop: observe, choose, move, run the step's system slots (arrivals,
collection, per-slot allocation, queues), rewards and next observations, replay, one gradient step,
target sync, exploration decay. Every random draw comes from a per-component stream of the seed
(`core.streams`), so the same scenario and seed give the same run here and in the distributed
runtime, which calls the same functions.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from agents.pilot import AgentStreams, Choice, agent_streams, decide, observation_of
from cloud.coverage_learner import CoverageLearner
from cloud.learning import FrameChain, Transition, make_coverage_learner, make_learner
from cloud.network import acting_params
from core.allocate import Allocate
from core.arrays import FloatArray
from core.books import Books
from core.choices import needs_square
from core.config import Scenario
from core.coverage import ScoringNet, coordinated_actions, learned_actions
from core.edge import QueueStep
from core.kinematics import waypoints
from core.lyapunov import SlotAllocation
from core.qnet import ActingNet, Policy
from core.reward import path_step_reward
from twin import world as w
from twin.planner_feed import coarse_map, step_rewards
from uavmec.edge_lane import EdgeFold, EdgeLane, open_edge
from uavmec.options import RunOptions
from uavmec.planner_model import load_planner, save_planner
from uavmec.runlog import RunLog


class RunResult(NamedTuple):
    """What a run leaves: the per-slot log, the final world, the books and learner figures."""

    log: RunLog
    static: w.WorldStatic
    final: w.WorldState
    books: Books
    train_steps: int
    mean_loss: float
    wall_s: float


class Flown(NamedTuple):
    """What a path step's slots leave."""

    state: w.WorldState
    queue_bits: NDArray[np.int64]
    collected_bits: NDArray[np.int64]
    """(K,) bits collected over the step (the DQN reward before scaling)."""
    processed_bits: int
    offloaded_bits: int


SlotHook = Callable[[int, w.SlotOutcome, QueueStep, SlotAllocation, FloatArray], None]


class PathFlown(NamedTuple):
    """What a path step's slots leave in the path layer."""

    state: w.WorldState
    collected_bits: NDArray[np.int64]
    """(n, K) A_u,k(t) of each slot."""
    gain: FloatArray
    """(n, K) Gamma_k(t) of each slot."""


PathHook = Callable[[int, w.SlotOutcome, FloatArray], None]


def fly_path(scn: Scenario, static: w.WorldStatic, state: w.WorldState, streams: w.WorldStreams,
             actions: NDArray[np.int64], first_slot: int, n: int, on_slot: PathHook | None = None) -> PathFlown:
    """MODEL.md §1.9 steps 3-5 without the edge: move the UAVs to their actions' waypoints, then run the
    step's n slots of arrivals and collection. `on_slot(t, outcome, uav_xy)` sees each slot."""
    state = w.move_uavs(static, state, waypoints(state.uav_xy, actions, scn.fleet.step_m, scn.area), streams)
    k = len(actions)
    collected = np.zeros((n, k), dtype=np.int64)
    gain = np.zeros((n, k))
    for i, t in enumerate(range(first_slot, first_slot + n)):
        out = w.run_slot(static, state, streams)
        state = out.state
        collected[i], gain[i] = out.collected_bits, out.gain
        if on_slot is not None:
            on_slot(t, out, state.uav_xy)
    return PathFlown(state, collected, gain)


def fly_step(scn: Scenario, static: w.WorldStatic, state: w.WorldState, streams: w.WorldStreams,
             queue: NDArray[np.int64], actions: NDArray[np.int64], first_slot: int, n: int,
             alloc: Allocate, on_slot: SlotHook | None = None) -> Flown:
    """MODEL.md §1.9 steps 3-5: `fly_path`, then each slot's allocation and queues (`EdgeFold`).
    `on_slot(t, outcome, served, alloc, uav_xy)` sees each slot."""
    seen: list[tuple[int, w.SlotOutcome, FloatArray]] = []
    path = fly_path(scn, static, state, streams, actions, first_slot, n,
                    None if on_slot is None else lambda t, out, xy: seen.append((t, out, xy)))
    fold = EdgeFold(scn, alloc, n, queue)
    for i in range(n):
        a, served = fold.step(path.collected_bits[i], path.gain[i])
        if on_slot is not None:
            t, out, xy = seen[i]
            on_slot(t, out, served, a, xy)
    return Flown(path.state, fold.queue, path.collected_bits.sum(axis=0), fold.processed_bits, fold.offloaded_bits)


def run(scn: Scenario, opts: RunOptions) -> RunResult:
    """Run `opts.slots` system slots of the scenario in this process (`opts.pipeline`: its edge layer in a
    forked child, `uavmec.edge_lane`)."""
    t0 = time.perf_counter()
    # The edge layer first: a forked child must start before torch (the learners) runs threads.
    edge = open_edge(scn, opts.alloc, opts.slots, opts.pipeline)
    try:
        return _run(scn, opts, edge, t0)
    finally:
        edge.close()


def _run(scn: Scenario, opts: RunOptions, edge: EdgeLane, t0: float) -> RunResult:
    k, sps = scn.fleet.count, scn.fleet.slots_per_step
    static, state, streams = w.make_world(scn)
    agents = [agent_streams(scn.seed, i) for i in range(k)]
    ids = np.arange(k)
    dqn = opts.policy == "dqn"
    learner = make_learner(scn, opts.load_model) if dqn else None
    net = (Policy(scn.learning, sps, ActingNet(acting_params(learner.online), scn.learning.grid))
           if learner is not None else None)
    learning = dqn and opts.learn
    planner = CoveragePlanner(scn, opts) if opts.policy in ("coordinated", "learned") else None
    log = RunLog.empty(opts.slots, k)
    losses: list[float] = []
    pending: Transition | None = None
    frames = FrameChain()
    bar = tqdm(total=opts.slots, disable=not opts.progress, unit="slot", desc=f"sim {opts.policy}")
    slot = step = 0
    while slot < opts.slots:
        square = w.square_sums(static, state, state.uav_xy) if needs_square(opts.policy) else None
        obs = observation_of(square, state.uav_xy, ids, scn) if dqn and square is not None else None
        if pending is not None and learner is not None and obs is not None:
            loss = frames.learn(learner, pending, obs, step)  # steps 6-8 for the previous path step
            losses += [] if loss is None else [loss]
        if planner is not None and square is not None:
            choice = planner.decide(static, state, square, agents)
        else:
            choice = decide(opts.policy, step, square, obs, state.uav_xy, ids, scn, agents, net,
                            explore_on=opts.learn)
        n = min(sps, opts.slots - slot)
        phi_start = state.sensors.staleness

        def on_slot(t: int, out: w.SlotOutcome, xy: FloatArray, actions: NDArray[np.int64] = choice.actions) -> None:
            log.record_path(t, out.urgency, xy, actions, out.collected_bits, out.gain)

        flown = fly_path(scn, static, state, streams, choice.actions, slot, n, on_slot)
        edge.push(flown.collected_bits, flown.gain)
        state = flown.state
        slot += n
        bar.update(n)
        if learning and choice.observation is not None:
            pending = Transition(choice.observation, None, choice.actions,
                                 path_step_reward(flown.collected_bits.sum(axis=0), scn.learning))
        if planner is not None:
            planner.flown(static, phi_start, state, n)
        step += 1
        if opts.progress and step % 20 == 0:
            bar.set_postfix(urgency=f"{log.urgency[slot - 1]:.1f}", queue=f"{edge.queue_mean():.3g}")
    if pending is not None and learner is not None:  # the last step's transition, as Alg. 1 would
        last = observation_of(w.square_sums(static, state, state.uav_xy), state.uav_xy, ids, scn)
        loss = frames.learn(learner, pending, last, step)
        losses += [] if loss is None else [loss]
    edged = edge.finish()
    bar.close()
    log.take_edge(edged.arrays)
    state = w.flush(static, state, streams)
    books = Books(state.generated_bits, w.sensor_buffer_bits(state), int(edged.queue_bits.sum()),
                  edged.processed_bits, edged.offloaded_bits)
    if opts.save_model is not None and learner is not None:
        learner.save(opts.save_model)
    if planner is not None:
        planner.finish(opts.save_model)
        losses += planner.losses
    steps = learner.grad_steps if learner is not None else planner.train_steps if planner is not None else 0
    return RunResult(log, static, state, books, steps, float(np.mean(losses)) if losses else float("nan"),
                     time.perf_counter() - t0)


class CoveragePlanner:
    """The coordinated rule and the learned planner in the engine (all K UAVs at once), with the learned
    planner's online learning (one gradient step per path step, acting on the newest weights)."""

    def __init__(self, scn: Scenario, opts: RunOptions) -> None:
        self.scn, self.policy = scn, opts.policy
        self.net: ScoringNet | None = None
        self.learner: CoverageLearner | None = None
        self.meta: dict[str, object] = {}
        if opts.policy == "learned":
            self.net, self.meta = load_planner(opts.load_model)
            if opts.learn:
                self.learner = make_coverage_learner(scn, self.net)
        self.prev_xy: FloatArray | None = None
        self.pending: tuple[NDArray[np.float64], NDArray[np.int64]] | None = None
        self.rewards: FloatArray | None = None
        self.losses: list[float] = []

    @property
    def train_steps(self) -> int:
        return self.learner.grad_steps if self.learner is not None else 0

    def decide(self, static: w.WorldStatic, state: w.WorldState, square: FloatArray,
               agents: list[AgentStreams]) -> Choice:
        xy = state.uav_xy
        if self.policy == "coordinated":
            return Choice(coordinated_actions(square, xy, self.scn, [a.policy for a in agents]), None, 0.0)
        assert self.net is not None
        eps = self.learner.cfg.eps_end if self.learner is not None else 0.0
        coarse = coarse_map(static, state)
        ids = np.arange(len(xy))
        scored = learned_actions(self.net, square, xy, self.prev_xy, ids, coarse, self.scn, eps,
                                 [a.exploration for a in agents])
        if self.learner is not None:
            if self.pending is not None and self.rewards is not None:
                self.learner.observe(self.pending[0], self.pending[1], self.rewards, scored.features)
                loss = self.learner.train_step()
                if loss is not None:
                    self.losses.append(loss)
                    self.net = self.learner.scoring_net()  # acts from the next step on
            self.pending = (scored.features, scored.actions)
        self.prev_xy = xy.copy()
        return Choice(scored.actions, None, eps)

    def flown(self, static: w.WorldStatic, phi_start: FloatArray, state: w.WorldState, slots: int) -> None:
        """After a path step's slots: the learned planner's rewards of that step."""
        if self.learner is None:
            return
        self.rewards = step_rewards(static, phi_start, state, slots)

    def finish(self, save_model: Path | None) -> None:
        if save_model is not None and self.net is not None:
            save_planner(self.net, save_model, {**self.meta, "online_steps": self.train_steps})
