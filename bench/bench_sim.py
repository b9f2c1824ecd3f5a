"""`uavmec sim` throughput (issue 16): random paths and the Lyapunov allocator at K = 9, the edge layer in a
forked child (the default) against one process (`--serial`), each pair run back to back on the same seed.

Prints each pair's slots/s and their ratio, the medians and the load average; no assertions (target:
>= 1000 slots/s). Both runs of a pair must give the same mean urgency, queue and power (they are the same
run); the script says so and exits 1 if they do not.

Run: python bench/bench_sim.py [--seeds 0-4] [--slots 4000] [--uavs 9]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys

from cloud.network import configure_torch
from core.config import Scenario
from uavmec.engine import RunOptions, run
from uavmec.train import parse_ints


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="0-4", help="seeds, e.g. 0-4 or 1,3 (default 0-4)")
    ap.add_argument("--slots", type=int, default=4000)
    ap.add_argument("--uavs", type=int, default=9)
    args = ap.parse_args()
    seeds = parse_ints(args.seeds, "--seeds")
    configure_torch(1)
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    rates: dict[bool, list[float]] = {True: [], False: []}
    same = True
    for seed in seeds:
        scn = Scenario().with_(fleet={"count": args.uavs}, seed=seed)
        figures = {}
        for forked in (True, False):
            r = run(scn, RunOptions(slots=args.slots, policy="random", alloc="lyapunov", progress=False,
                                    pipeline=forked))
            rates[forked].append(args.slots / r.wall_s)
            figures[forked] = (float(r.log.urgency.mean()), float(r.log.queue_bits.mean()),
                               float(r.log.weighted_power_w.mean()))
        same &= figures[True] == figures[False]
        print(f"seed {seed}: forked {rates[True][-1]:.0f} slots/s, serial {rates[False][-1]:.0f} slots/s, "
              f"ratio {rates[True][-1] / rates[False][-1]:.2f}" + ("" if figures[True] == figures[False]
                                                                     else "  DIFFERENT RESULTS"))
    print(f"K={args.uavs}, {args.slots} slots, {len(seeds)} seeds: forked median {statistics.median(rates[True]):.0f} "
          f"slots/s ({min(rates[True]):.0f}-{max(rates[True]):.0f}), serial median "
          f"{statistics.median(rates[False]):.0f} ({min(rates[False]):.0f}-{max(rates[False]):.0f}); target >= 1000; "
          f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("the same results forked and serial" if same else "forked and serial results DIFFER")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
