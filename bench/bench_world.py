"""World-model benchmark (issue 2): slots/s at paper scale, observation cost, and scaling in L and K.

Run: python bench/bench_world.py [--quick]. Prints medians over repeats; no assertions.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from agents.observation import observe
from core.config import Scenario
from core.kinematics import waypoints
from twin import world as w


def run_world(scn: Scenario, slots: int, observe_every: int = 5) -> tuple[float, float]:
    """Random actions, sight-3 observations every path step: returns (slots/s, ms per observation batch)."""
    static, state, streams = w.make_world(scn)
    rng = np.random.default_rng(0)
    k = scn.fleet.count
    obs_s = 0.0
    t0 = time.perf_counter()
    for t in range(slots):
        if t % observe_every == 0:
            t1 = time.perf_counter()
            raw = w.square_sums(static, state, state.uav_xy)
            observe(raw, state.uav_xy, state.uav_xy, np.arange(k), scn.learning, scn.area,
                    scn.fleet.coverage_radius_m)
            obs_s += time.perf_counter() - t1
            state = w.move_uavs(static, state, waypoints(state.uav_xy, rng.integers(0, 9, k), scn.fleet.step_m,
                                                         scn.area), streams)
        state = w.run_slot(static, state, streams).state
    wall = time.perf_counter() - t0
    return slots / wall, 1e3 * obs_s / max(1, slots // observe_every)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer slots and repeats")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    slots = 500 if args.quick else 2000
    reps = 2 if args.quick else args.repeats
    base = Scenario()
    results = [run_world(base, slots) for _ in range(reps)]
    sps = statistics.median(r[0] for r in results)
    obs = statistics.median(r[1] for r in results)
    print(f"paper scale L=20000 K=9 sight 3: median {sps:.0f} slots/s over {reps} runs of {slots} slots "
          f"(target >= 1000); observations for 9 UAVs: median {obs:.2f} ms (target <= 5)")
    print("scale (slots/s, median of 3):")
    for k in (9, 90):
        for n in (20_000, 200_000, 1_000_000):
            scn = base.with_(sensors={"count": n}, fleet={"count": k})
            n_slots = max(20, int(slots * 20_000 / n / (k / 9) ** 0.5 / 4))
            rs = [run_world(scn, n_slots)[0] for _ in range(3)]
            med = statistics.median(rs)
            print(f"  L={n:>8} K={k:>3}: {med:9.1f} slots/s  ({med * n / 1e6:6.1f} M sensor-slots/s)")


if __name__ == "__main__":
    main()
