"""How much could exact short-horizon look-ahead gain over the learned planner's prior? (issue 12)

An oracle with the twin's whole state: at each path step, UAV by UAV (the others on the prior's choice),
it tries all 9 actions on a copy of the world (same random streams, so the future is exactly the one
that action leads to), flies `--horizon` path steps (the first with the trial action, then the prior),
and keeps the action with the lowest summed urgency. It then flies those actions for real. Path layer,
no exploration. Costs about 1.6 CPU-s per path step at K = 9 and horizon 2 (81 trial flights), so runs
are short. No assertions: it prints the prior's and the oracle's mean urgency over the same run.

Run: OMP_NUM_THREADS=1 python bench/bench_planner_oracle.py [--uavs 9] [--seed 0] [--slots 3000] [--horizon 2]
"""

from __future__ import annotations

import argparse
import copy
import time

import numpy as np
from numpy.typing import NDArray

from core.config import Scenario
from core.coverage import ScoringNet
from uavmec.train import PathWorld

PRIOR = ScoringNet.zeros()


def prior_actions(world: PathWorld) -> NDArray[np.int64]:
    return world.scored(PRIOR).actions


def clone(world: PathWorld) -> PathWorld:
    """A copy that can be flown without touching `world` (the static field is shared: never written)."""
    twin = copy.copy(world)
    twin.state, twin.streams, twin.agents = copy.deepcopy((world.state, world.streams, world.agents))
    twin.urgency = list(world.urgency)
    return twin


def summed_urgency(world: PathWorld, first: NDArray[np.int64], horizon: int) -> float:
    trial = clone(world)
    n0 = len(trial.urgency)
    trial.fly(first)
    for _ in range(horizon - 1):
        trial.fly(prior_actions(trial))
    return float(np.sum(trial.urgency[n0:]))


def oracle_actions(world: PathWorld, horizon: int) -> NDArray[np.int64]:
    """One round of coordinate descent from the prior's joint choice."""
    acts = prior_actions(world)
    for u in range(acts.size):
        values = []
        for a in range(9):
            trial = acts.copy()
            trial[u] = a
            values.append(summed_urgency(world, trial, horizon))
        acts[u] = int(np.argmin(values))  # ties: the lowest action index, as argmax elsewhere
    return acts


def flight(k: int, seed: int, slots: int, horizon: int, oracle: bool) -> tuple[float, float]:
    world = PathWorld(Scenario().with_(fleet={"count": k}, seed=seed))
    t0 = time.process_time()
    while len(world.urgency) < slots:
        world.fly(oracle_actions(world, horizon) if oracle else prior_actions(world))
    return float(np.mean(world.urgency[:slots])), time.process_time() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--uavs", type=int, default=9)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--slots", type=int, default=3000)
    ap.add_argument("--horizon", type=int, default=2, help="path steps each trial flies (the first with its action)")
    args = ap.parse_args()
    prior, prior_s = flight(args.uavs, args.seed, args.slots, args.horizon, oracle=False)
    best, best_s = flight(args.uavs, args.seed, args.slots, args.horizon, oracle=True)
    print(f"K={args.uavs} seed {args.seed}, {args.slots} slots, path layer: prior {prior:.2f} ({prior_s:.0f} CPU-s), "
          f"exact {args.horizon}-step look-ahead oracle {best:.2f} ({best_s:.0f} CPU-s): "
          f"{100 * (best / prior - 1):+.1f} %", flush=True)


if __name__ == "__main__":
    main()
