"""What acting costs an agent process under the coverage planners (issue 12: <= 2 ms per path step per agent).

Runs the world for a few hundred path steps (the engine's learned planner flies it) and, at every step,
times what agent k's process computes for its decision, exactly as `uavmec agent` does
(agents.coverage.CoverageActor, B = 1, numpy): `learned` scores its own 9 actions from its square and
the twin's PlannerView; `coordinated` runs the whole fleet's sequential resolution to take its own move.
Decoding the messages is not included. Prints CPU ms (time.process_time) per path step per agent, mean
and p95, with the load average (the CPU figure barely moves with load; wall time would).

Run: python bench/bench_planner_acting.py [--uavs 9] [--steps 300] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from agents.coverage import CoverageActor
from agents.pilot import agent_streams
from core.allocate import allocator_for
from core.config import Scenario
from core.planner_file import read_model
from protocol.messages import RunMeta
from twin import world as w
from twin.planner_feed import PlannerFeed
from uavmec.engine import CoveragePlanner, RunOptions, fly_step
from uavmec.planner_model import DEFAULT_MODEL


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uavs", type=int, default=9)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    scn = Scenario().with_(fleet={"count": args.uavs}, seed=args.seed)
    k, sps = scn.fleet.count, scn.fleet.slots_per_step
    digest = read_model(DEFAULT_MODEL)[2]
    actors = {}
    for policy in ("learned", "coordinated"):
        meta = RunMeta(run_id="bench", uavmec_version="0", seed=scn.seed, uavs=k, slots=args.steps * sps,
                       policy=policy, alloc="lyapunov", mode="lockstep", learn=False, model=str(DEFAULT_MODEL),
                       model_sha256=digest, scenario_toml="", started_unix_ns=0)
        actors[policy] = [CoverageActor(i, scn, meta) for i in range(k)]
    static, state, streams = w.make_world(scn)
    planner = CoveragePlanner(scn, RunOptions(policy="learned", learn=False, progress=False))
    flyer = [agent_streams(scn.seed, i) for i in range(k)]
    feed, alloc = PlannerFeed(), allocator_for(scn, "lyapunov")
    queue = np.zeros(k, dtype=np.int64)
    cost: dict[str, list[float]] = {"learned": [], "coordinated": []}
    for step in range(args.steps):
        square = w.square_sums(static, state, state.uav_xy)
        view = feed.view(static, state, step)
        xy = state.uav_xy
        for i in range(k):
            t0 = time.process_time()
            actors["learned"][i].learned_choice(step, square[i:i + 1], xy, view)
            t1 = time.process_time()
            actors["coordinated"][i].coordinated(square, xy)
            t2 = time.process_time()
            cost["learned"].append(t1 - t0)
            cost["coordinated"].append(t2 - t1)
        actions = planner.decide(static, state, square, flyer).actions
        flown = fly_step(scn, static, state, streams, queue, actions, step * sps, sps, alloc)
        state, queue = flown.state, flown.queue_bits
    load = os.getloadavg()[0]
    for policy, c in cost.items():
        ms = 1e3 * np.array(c)
        print(f"{policy}: K={k}, {args.steps} path steps: {ms.mean():.2f} ms CPU per path step per agent "
              f"(p95 {np.percentile(ms, 95):.2f} ms); load average {load:.1f}")


if __name__ == "__main__":
    main()
