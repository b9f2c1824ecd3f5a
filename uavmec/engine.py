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
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from agents.pilot import agent_streams, decide, observation_of
from cloud.learning import FrameChain, Transition, make_learner
from cloud.network import acting_params
from core.allocate import Allocate, allocate_and_serve, allocator_for
from core.books import Books
from core.choices import POLICIES, AllocatorName, PolicyName, needs_square
from core.config import Scenario
from core.edge import QueueStep
from core.kinematics import waypoints
from core.lyapunov import ALLOCATORS, SlotAllocation
from core.qnet import ActingNet, Policy
from core.reward import path_step_reward
from twin import world as w
from uavmec.runlog import RunLog

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RunOptions:
    """How to run a scenario (what `uavmec sim` and `uavmec up` take besides the scenario)."""

    slots: int = 10_000
    """system slots to run (the paper's runs: 10000, or 3000 for Fig. 5)."""
    policy: PolicyName = "dqn"
    alloc: AllocatorName = "lyapunov"
    """a key of core.lyapunov.ALLOCATORS."""
    learn: bool = True
    """dqn only: train online (False evaluates the loaded network greedily, without exploration)."""
    load_model: Path | None = None
    save_model: Path | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        if self.slots < 1:
            raise ValueError(f"slots must be >= 1, got {self.slots}")
        if self.policy not in POLICIES:
            raise ValueError(f"policy must be one of {POLICIES}, got {self.policy!r}")
        if self.alloc not in ALLOCATORS:
            raise ValueError(f"alloc must be one of {tuple(ALLOCATORS)}, got {self.alloc!r}")
        if self.load_model is not None and self.policy != "dqn":
            raise ValueError("--load-model needs --policy dqn")
        if not self.learn and self.load_model is None and self.policy == "dqn":
            raise ValueError("evaluating a DQN without learning needs --load-model")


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


def fly_step(scn: Scenario, static: w.WorldStatic, state: w.WorldState, streams: w.WorldStreams,
             queue: NDArray[np.int64], actions: NDArray[np.int64], first_slot: int, n: int,
             alloc: Allocate, on_slot: SlotHook | None = None) -> Flown:
    """MODEL.md §1.9 steps 3-5: move the UAVs to their actions' waypoints, then run the step's n system
    slots (arrivals, collection, per-slot allocation, queues). `on_slot(t, outcome, served, alloc,
    uav_xy)` sees each slot."""
    state = w.move_uavs(static, state, waypoints(state.uav_xy, actions, scn.fleet.step_m, scn.area), streams)
    collected = np.zeros(len(queue), dtype=np.int64)
    processed = offloaded = 0
    for t in range(first_slot, first_slot + n):
        out = w.run_slot(static, state, streams)
        state = out.state
        a, served = allocate_and_serve(alloc, queue, out.collected_bits, out.gain, scn)
        queue = served.queue_bits
        processed += int(served.processed_bits.sum())
        offloaded += int(served.offloaded_bits.sum())
        collected += out.collected_bits
        if on_slot is not None:
            on_slot(t, out, served, a, state.uav_xy)
    return Flown(state, queue, collected, processed, offloaded)


def run(scn: Scenario, opts: RunOptions) -> RunResult:
    """Run `opts.slots` system slots of the scenario in this process."""
    t0 = time.perf_counter()
    k, sps = scn.fleet.count, scn.fleet.slots_per_step
    static, state, streams = w.make_world(scn)
    agents = [agent_streams(scn.seed, i) for i in range(k)]
    ids = np.arange(k)
    dqn = opts.policy == "dqn"
    learner = make_learner(scn, opts.load_model) if dqn else None
    net = (Policy(scn.learning, sps, ActingNet(acting_params(learner.online), scn.learning.grid))
           if learner is not None else None)
    learning = dqn and opts.learn
    alloc = allocator_for(scn, opts.alloc)
    weights = np.full(k, 1.0 / k)
    log = RunLog.empty(opts.slots, k)
    queue = np.zeros(k, dtype=np.int64)
    processed = offloaded = 0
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
        choice = decide(opts.policy, step, square, obs, state.uav_xy, ids, scn, agents, net,
                        explore_on=opts.learn)
        n = min(sps, opts.slots - slot)

        def on_slot(t: int, out: w.SlotOutcome, served: QueueStep, a: SlotAllocation, xy: FloatArray,
                    actions: NDArray[np.int64] = choice.actions) -> None:
            log.record(t, out.urgency, xy, actions, served.queue_bits, served.power_w, weights,
                       out.collected_bits, out.gain, a)

        flown = fly_step(scn, static, state, streams, queue, choice.actions, slot, n, alloc, on_slot)
        state, queue, collected = flown.state, flown.queue_bits, flown.collected_bits
        processed += flown.processed_bits
        offloaded += flown.offloaded_bits
        slot += n
        bar.update(n)
        if learning and choice.observation is not None:
            pending = Transition(choice.observation, None, choice.actions,
                                 path_step_reward(collected, scn.learning))
        step += 1
        if opts.progress and step % 20 == 0:
            bar.set_postfix(urgency=f"{log.urgency[slot - 1]:.1f}", queue=f"{log.queue_bits[slot - 1].mean():.3g}")
    if pending is not None and learner is not None:  # the last step's transition, as Alg. 1 would
        last = observation_of(w.square_sums(static, state, state.uav_xy), state.uav_xy, ids, scn)
        loss = frames.learn(learner, pending, last, step)
        losses += [] if loss is None else [loss]
    bar.close()
    state = w.flush(static, state, streams)
    books = Books(state.generated_bits, w.sensor_buffer_bits(state), int(queue.sum()), processed, offloaded)
    if opts.save_model is not None and learner is not None:
        learner.save(opts.save_model)
    return RunResult(log, static, state, books, learner.grad_steps if learner is not None else 0,
                     float(np.mean(losses)) if losses else float("nan"), time.perf_counter() - t0)
