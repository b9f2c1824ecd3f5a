"""Speed of `uavmec sim` under the two scenario profiles (issue 18): slots/s, random policy.

Run: OMP_NUM_THREADS=1 python bench/bench_profiles.py [--slots 600] [--repeats 5] [--uavs 6,9]
Runs the profiles interleaved (paper, authors, paper, ...) so that a loaded machine slows both alike,
and counts CPU time (process_time: a shared machine's wall time swings by 2x); prints the median slots
per CPU second of each, the ratio, the load average, and the per-slot world cost (the
coverage of gliding UAVs is recomputed every slot, of jumping ones once per path step).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from cloud.network import configure_torch
from core.profiles import profile_scenario
from uavmec.engine import RunOptions, run


def slots_per_s(profile: str, uavs: int, slots: int, seed: int) -> float:
    """Slots per second of this process's CPU time (on a shared machine far steadier than wall time)."""
    scn = profile_scenario(profile).with_(fleet={"count": uavs}, seed=seed)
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
        got: dict[str, list[float]] = {"paper": [], "authors": []}
        slots_per_s("authors", k, 20, 0)  # warm caches and imports
        for r in range(args.repeats):
            for profile in ("paper", "authors") if r % 2 == 0 else ("authors", "paper"):
                got[profile].append(slots_per_s(profile, k, args.slots, r))
        p, a = statistics.median(got["paper"]), statistics.median(got["authors"])
        print(f"K={k}: paper {p:.1f} slots/s, authors {a:.1f} slots/s, authors/paper {a / p:.3f} "
              f"(medians of {args.repeats}; load average {os.getloadavg()[0]:.1f}, {time.strftime('%H:%M:%S')})",
              flush=True)


if __name__ == "__main__":
    main()
