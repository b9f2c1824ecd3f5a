"""Cross-check against the authors' own simulator (docs/MODEL.md §2.4; issue 18).

Runs the environment loop of the authors' `main.py` with their own sensor, map and UAV code (`sensor.py`,
`gmap.py`, `uav.py`, imported from a checkout of their repository given by path, never copied here), with
random actions and without Keras or plotting, and writes its urgency curve (their `cover[t]`, the mean
staleness after each slot) for each seed:

    python bench/authors_crosscheck.py PATH_TO_THEIR_CHECKOUT [--seeds 0-4] [--slots 300] [--jobs 2]
        [--out tests/data/authors_reference.json]

Their repository: GitHub wan-s17/Simulation-of-UAV-based-edge-data-processing-Dqn-based-path-planning-.
Their loop costs about 1 s per slot at K = 6 (20000 sensor objects, a Python loop over the UAVs for each),
so 5 seeds x 300 slots take minutes per core. `--ours` also writes this project's curves
(`uavmec sim --profile authors --policy random`) and `compare` the window test that tests/ apply.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import random
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

WINDOW = 30
"""slots per window of the comparison."""
FILES = ("gmap.py", "sensor.py", "uav.py", "main.py")


class _ScalarNumpy:
    """What their sensor.py sees as `np` unless --exact: numpy itself (the same global random stream), except
    that its per-sensor, per-UAV distance (sensor.py:28-31: two 2-element arrays, their difference, its norm)
    runs on complex scalars: the same distances up to rounding, about 5x faster (their loop is otherwise
    about 1 s per slot)."""

    class linalg:  # mirrors numpy.linalg
        @staticmethod
        def norm(z: complex) -> float:
            return abs(z)

    @staticmethod
    def array(xy: list[float]) -> complex:
        return complex(xy[0], xy[1])

    def __getattr__(self, name: str) -> Any:
        return getattr(np, name)


def authors_curve(checkout: str, seed: int, slots: int, uavs: int = 6, exact: bool = False) -> list[float]:
    """Their main loop (main.py:15-121) with random actions: the mean staleness after each slot."""
    sys.path.insert(0, str(Path(checkout).resolve()))
    import gmap as gp  # their code
    import sensor
    from sensor import sensor_agent
    from uav import UAV_agent

    if not exact:
        sensor.np = _ScalarNumpy()

    random.seed(seed)
    np.random.seed(seed)
    # main.py:17-52, the values of their run
    pl_step, com_r, num1, num2 = 5, 60, 5, 4
    region = gp.genmap(600, 400, num1, num2)
    P_cen = np.array([300, 200])
    t_bandwidth, f_max, k, cal_L, slot = 2e6, 2e9, 1e-26, 3000, 0.5
    num_UAV, num_sensor, p_max, C, v = uavs, 20000, 5, 2e3, 8
    omeg = 1 / num_UAV
    num_region = num1 * num2
    v1 = v * np.sin(np.pi / 4)
    region_obstacle = gp.gen_obs(num_region)
    region_rate = np.zeros([num_region])
    averate = np.random.uniform(280, 300, [num_region])
    p_sensor = gp.position_sensor(region, num_sensor)
    vlist = [[0, 0], [v, 0], [v1, v1], [0, v], [-v1, v1], [-v, 0], [-v1, -v1], [0, -v], [v1, -v1]]
    g0, d0, the = 1e-4, 1, 4
    UAVlist = [UAV_agent(i, com_r, region_obstacle, region, omeg, slot, t_bandwidth, cal_L, k, f_max, p_max)
               for i in range(num_UAV)]
    sensorlist = [sensor_agent([p_sensor["W"][i], p_sensor["H"][i]], C, region, averate, slot)
                  for i in range(num_sensor)]
    cover = np.zeros([slots])
    act_note: list[int] = []
    for t in range(slots):  # main.py:90-121, with Center.act's random branch (center_dqn.py:59)
        gp.gen_datarate(averate, region_rate)
        if t % pl_step == 0:
            act_note = [random.randrange(9) for _ in range(num_UAV)]
        for i in range(num_UAV):
            UAVlist[i].fresh_position(vlist[act_note[i]], region_obstacle)
            UAVlist[i].cal_hight()
            UAVlist[i].fresh_buf()
        gp.list_gama(g0, d0, the, UAVlist, P_cen)
        for i in range(num_sensor):
            sensorlist[i].data_rate = region_rate[sensorlist[i].rNo]
            sensorlist[i].fresh_buf(UAVlist)
            cover[t] = cover[t] + sensorlist[i].wait
        cover[t] = cover[t] / num_sensor
    return [float(c) for c in cover]


def our_curve(seed: int, slots: int, uavs: int = 6) -> list[float]:
    """`uavmec sim --profile authors --policy random --uavs UAVS --seed SEED` (urgency is the same under every
    allocator, MODEL.md §1.12, so the cheapest one runs)."""
    from core.profiles import profile_scenario
    from uavmec.engine import RunOptions, run

    scn = profile_scenario("authors").with_(fleet={"count": uavs}, seed=seed)
    result = run(scn, RunOptions(slots=slots, policy="random", alloc="maxload", progress=False))
    return [float(u) for u in result.log.urgency]


def window_stats(curves: list[list[float]], window: int = WINDOW) -> dict[str, list[float]]:
    """Per window of `window` slots: the mean over seeds of each seed's window mean, and the half-width of
    its 95 % confidence band (Student t over the seeds)."""
    from scipy.stats import t as student

    a = np.asarray(curves, dtype=np.float64)
    n, slots = a.shape
    w = a[:, : slots - slots % window].reshape(n, -1, window).mean(axis=2)
    mean = w.mean(axis=0)
    half = student.ppf(0.975, n - 1) * w.std(axis=0, ddof=1) / math.sqrt(n) if n > 1 else np.full(mean.size, np.inf)
    return {"mean": [float(x) for x in mean], "half_width": [float(x) for x in half]}


def compare(ours: dict[str, list[float]], theirs: dict[str, list[float]]) -> list[dict[str, Any]]:
    """One row per window: both means and bands, and whether the two 95 % bands overlap."""
    rows = []
    for i, (ma, ha, mb, hb) in enumerate(zip(ours["mean"], ours["half_width"], theirs["mean"], theirs["half_width"],
                                             strict=True)):
        rows.append({"window": [i * WINDOW, (i + 1) * WINDOW], "ours": ma, "ours_half": ha, "authors": mb,
                     "authors_half": hb, "agree": abs(ma - mb) <= ha + hb})
    return rows


def _seeds(text: str) -> list[int]:
    if "-" in text:
        lo, hi = text.split("-")
        return list(range(int(lo), int(hi) + 1))
    return [int(s) for s in text.split(",")]


def _digest(checkout: Path) -> dict[str, str]:
    return {f: hashlib.sha256((checkout / f).read_bytes()).hexdigest()[:16] for f in FILES if (checkout / f).exists()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkout", type=Path, help="a checkout of the authors' repository")
    ap.add_argument("--seeds", default="0-4", help="seeds (default 0-4)")
    ap.add_argument("--slots", type=int, default=300)
    ap.add_argument("--uavs", type=int, default=6)
    ap.add_argument("--jobs", type=int, default=1, help="seeds run in parallel processes")
    ap.add_argument("--exact", action="store_true", help="their sensor.py on numpy itself (about 5x slower)")
    ap.add_argument("--ours", action="store_true", help="also run this project's side and print the comparison")
    ap.add_argument("--out", type=Path, default=Path("authors_curves.json"), help="JSON to write")
    args = ap.parse_args(argv)
    for f in ("gmap.py", "sensor.py", "uav.py"):
        if not (args.checkout / f).is_file():
            print(f"authors_crosscheck: {args.checkout} has no {f}: not a checkout of the authors' repository",
                  file=sys.stderr)
            return 2
    seeds = _seeds(args.seeds)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.jobs) as pool:
        curves = list(pool.map(authors_curve, [str(args.checkout)] * len(seeds), seeds, [args.slots] * len(seeds),
                               [args.uavs] * len(seeds), [args.exact] * len(seeds)))
    wall = time.perf_counter() - t0
    out: dict[str, Any] = {
        "what": "the authors' simulator (their gmap.py, sensor.py, uav.py; main.py's loop), random actions: "
                "urgency (mean staleness, their cover[t]) after each slot, one curve per seed",
        "files_sha256_16": _digest(args.checkout), "exact_numpy": args.exact, "uavs": args.uavs,
        "slots": args.slots, "seeds": seeds,
        "window": WINDOW, "curves": curves, "windows": window_stats(curves), "wall_s": round(wall, 1)}
    if args.ours:
        mine = [our_curve(s, args.slots, args.uavs) for s in seeds]
        out["ours"] = {"curves": mine, "windows": window_stats(mine)}
        rows = compare(out["ours"]["windows"], out["windows"])
        for r in rows:
            print(f"slots {r['window'][0]:3d}-{r['window'][1]:3d}: ours {r['ours']:7.2f} +- {r['ours_half']:6.2f}  "
                  f"authors {r['authors']:7.2f} +- {r['authors_half']:6.2f}  {'ok' if r['agree'] else 'DIFFER'}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(f"{len(seeds)} seeds x {args.slots} slots of the authors' loop in {wall:.0f} s -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
