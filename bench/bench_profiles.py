"""Speed of `uavmec sim` under the two scenario profiles (issue 18): slots/s, random policy.

Run: OMP_NUM_THREADS=1 python bench/bench_profiles.py [--slots 600] [--repeats 5] [--uavs 6,9]
Runs the paper profile, the authors' and the authors' with jumping UAVs (which isolates the gliding
model: coverage recomputed every slot instead of once per path step) interleaved, so that a loaded
machine slows them alike, and counts CPU time (process_time: a shared machine's wall time swings by
2x); prints the median slots per CPU second of each and the ratios, with the load average.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from cloud.network import configure_torch
from core.profiles import profile_scenario
from uavmec.engine import RunOptions, run

VARIANTS = {
    "paper": ("paper", {}),
    "authors": ("authors", {}),
    "authors, jumping": ("authors", {"motion": "jump"}),  # the same but for the gliding model
}


def slots_per_s(variant: str, uavs: int, slots: int, seed: int) -> float:
    """Slots per second of this process's CPU time (on a shared machine far steadier than wall time)."""
    profile, fleet = VARIANTS[variant]
    scn = profile_scenario(profile).with_(fleet={**fleet, "count": uavs}, seed=seed)
    t0 = time.process_time()
    run(scn, RunOptions(slots=slots, policy="random", progress=False))
    return slots / (time.process_time() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--slots", type=int, default=600)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--uavs", default="6,9")
    args = ap.parse_args()
    configure_torch(1)
    for k in (int(x) for x in args.uavs.split(",")):
        got: dict[str, list[float]] = {v: [] for v in VARIANTS}
        slots_per_s("authors", k, 20, 0)  # warm caches and imports
        for r in range(args.repeats):
            for v in VARIANTS if r % 2 == 0 else reversed(VARIANTS):
                got[v].append(slots_per_s(v, k, args.slots, r))
        med = {v: statistics.median(x) for v, x in got.items()}
        print(f"K={k}: " + ", ".join(f"{v} {m:.0f}" for v, m in med.items()) + " slots per CPU second; "
              f"authors/paper {med['authors'] / med['paper']:.3f}, gliding/jumping "
              f"{med['authors'] / med['authors, jumping']:.3f} (medians of {args.repeats}; load average "
              f"{os.getloadavg()[0]:.1f}, {time.strftime('%H:%M:%S')})", flush=True)


if __name__ == "__main__":
    main()
