"""The paper's experiments as jobs, run over a process pool (Figs. 4-7; MODEL.md §2.1 horizons, §2.2 grids).

Two kinds of job:

* `PathJob`: one engine run (`uavmec.engine.run`) of a path policy; it yields the urgency curve and,
  for the runs Figs. 6/7 need, the collection trace. Path runs use the max-load allocator because
  nothing on the path layer reads the queues or the resource decisions (MODEL.md §1.12): the urgency
  and the trace are bitwise the same under any allocator (tests/test_paper_replay.py), and max-load
  is the cheapest to compute.
* `ReplayJob`: one resource scheme replayed over a recorded trace (`uavmec.paper.replay`).

Runs are shared between figures: the DQN K=9 M=252 run of Fig. 4a is Fig. 4b's balanced run and the
trace of Figs. 6/7 (MODEL.md §2.2: Figs. 6/7 use that DQN run). Every job is deterministic in its seed.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from core.config import Scenario
from uavmec.paper.replay import ReplayResult, Trace, replay, trace_of

FIGURES = ("coverage", "alpha", "gamma", "buffer", "power")
GAMMAS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99)
"""MODEL.md §2.2 g_disc grid (Fig. 5)."""
V_GRID = (1e8, 1e9, 3e9, 6e9, 1e10, 3e10, 1e11)
"""MODEL.md §2.2 V grid (Fig. 7), bits^2/W."""
DISTANCES_M = (200.0, 250.0, 300.0, 350.0, 400.0)
"""MODEL.md §2.2 fixed UAV-cloud distances of the sensitivity panel."""
BUFFER_SCHEMES = ("lyapunov", "even", "edge", "offload")
FIG6_V = 6e9


@dataclass(frozen=True)
class Plan:
    """Sizes of one `uavmec paper` invocation. `quick` shrinks horizons and runs, not the code paths."""

    quick: bool
    slots: int
    """Figs. 4, 6, 7 horizon (paper: 10000 system slots)."""
    gamma_slots: int
    """Fig. 5 horizon (paper: 3000)."""
    gamma_runs: int
    """Monte Carlo runs per (g_disc, M) point (paper: 12)."""

    @classmethod
    def make(cls, quick: bool, gamma_runs: int | None = None) -> Plan:
        if quick:
            return cls(True, 300, 60, gamma_runs or 2)
        return cls(False, 10_000, 3000, gamma_runs or 12)


@dataclass(frozen=True)
class PathJob:
    """One engine run of a path policy. `rate_scale` 0.5 is Fig. 7's halved data rate."""

    key: str
    policy: str
    uavs: int
    sight: int
    slots: int
    discount: float = 0.8
    alpha_balance: bool = True
    rate_scale: float = 1.0
    seed: int = 0
    trace: bool = False

    def scenario(self) -> Scenario:
        base = Scenario()
        s = base.sensors
        return base.with_(seed=self.seed, fleet={"count": self.uavs},
                          sensors={"rate_min_bits": s.rate_min_bits * self.rate_scale,
                                   "rate_max_bits": s.rate_max_bits * self.rate_scale},
                          learning={"sight_m": self.sight, "discount": self.discount,
                                    "alpha_balance": self.alpha_balance})

    def cost(self) -> float:
        """Rough CPU seconds on this machine, for scheduling the longest jobs first."""
        per_slot = {"dqn": 0.012 + 0.001 * self.uavs, "greedy": 0.0025, "random": 0.0013}[self.policy]
        return self.slots * per_slot


@dataclass(frozen=True)
class ReplayJob:
    """Scheme `alloc` at penalty V over trace `trace_key`; `distance_m` None keeps the gateway distances."""

    key: str
    trace_key: str
    alloc: str
    V: float
    distance_m: float | None = None

    def scenario(self, uavs: int) -> Scenario:
        radio = {} if self.distance_m is None else {"distance_mode": "fixed", "fixed_distance_m": self.distance_m}
        return Scenario().with_(fleet={"count": uavs}, lyapunov={"V": self.V}, radio=radio)

    def cost(self, slots: int) -> float:
        return slots * (0.004 if self.alloc in ("lyapunov", "offload") else 0.0006)


class PathOut(NamedTuple):
    key: str
    urgency: NDArray[np.float64]
    """(T,) urgency(t) = (1/L) sum phi after slot t."""
    trace: Trace | None
    train_steps: int
    wall_s: float


class ReplayOut(NamedTuple):
    key: str
    result: ReplayResult
    wall_s: float


# ---------------------------------------------------------------------------------------------
# Which jobs each figure needs

# Fig. 4a's curves: (key, label, policy, K, sight).
COVERAGE_RUNS = (
    ("random_k6", "random, K=6", "random", 6, 2),
    ("dqn_k6_m168", "DQN, K=6, M=168", "dqn", 6, 2),
    ("dqn_k9_m168", "DQN, K=9, M=168", "dqn", 9, 2),
    ("dqn_k9_m252", "DQN, K=9, M=252", "dqn", 9, 3),
    ("greedy_k9_m252", "greedy reference, K=9, M=252", "greedy", 9, 3),
)
TRACE_HIGH = "dqn_k9_m252"
TRACE_LOW = "dqn_k9_m252_low"
NO_BALANCE = "dqn_k9_m252_nobalance"


def gamma_key(sight: int, g: float, seed: int) -> str:
    return f"gamma_m{84 * sight}_g{g:g}_s{seed}"


def replay_key(trace: str, alloc: str, V: float, distance_m: float | None) -> str:
    where = "gateway" if distance_m is None else f"d{distance_m:g}"
    return f"{trace}/{alloc}/V{V:g}/{where}"


def shared_gamma_run(sight: int) -> str:
    """The Fig. 4 run whose scenario (K=9, g_disc=0.8, seed 0) is Fig. 5's first run at g_disc = 0.8."""
    return "dqn_k9_m168" if sight == 2 else TRACE_HIGH


def gamma_urgency(paths: dict[str, PathOut], sight: int, g: float, seed: int, slots: int) -> NDArray[np.float64]:
    """Urgency of a Fig. 5 run; a run is deterministic in its seed, so a longer run's first slots are it."""
    key = gamma_key(sight, g, seed)
    if key in paths:
        return paths[key].urgency
    return paths[shared_gamma_run(sight)].urgency[:slots]


def path_jobs(figures: Iterable[str], plan: Plan) -> list[PathJob]:
    figs = set(figures)
    jobs: dict[str, PathJob] = {}

    def add(job: PathJob) -> None:
        jobs[job.key] = job

    needs_trace = bool(figs & {"buffer", "power"})
    if "coverage" in figs:
        for key, _, policy, k, sight in COVERAGE_RUNS:
            add(PathJob(key, policy, k, sight, plan.slots, trace=key == TRACE_HIGH and needs_trace))
    if "alpha" in figs or needs_trace:
        add(PathJob(TRACE_HIGH, "dqn", 9, 3, plan.slots, trace=needs_trace))
    if "alpha" in figs:
        add(PathJob(NO_BALANCE, "dqn", 9, 3, plan.slots, alpha_balance=False))
    if "power" in figs:
        add(PathJob(TRACE_LOW, "dqn", 9, 3, plan.slots, rate_scale=0.5, trace=True))
    if "gamma" in figs:
        for sight in (2, 3):
            for g in GAMMAS:
                for seed in range(plan.gamma_runs):
                    if g == 0.8 and seed == 0 and shared_gamma_run(sight) in jobs:
                        continue  # its first gamma_slots slots are that run's (same scenario and seed)
                    add(PathJob(gamma_key(sight, g, seed), "dqn", 9, sight, plan.gamma_slots, discount=g, seed=seed))
    return list(jobs.values())


def replay_jobs(figures: Iterable[str]) -> list[ReplayJob]:
    figs = set(figures)
    jobs: dict[str, ReplayJob] = {}
    if "buffer" in figs:
        for d in (None, *DISTANCES_M):
            for alloc in BUFFER_SCHEMES:
                key = replay_key(TRACE_HIGH, alloc, FIG6_V, d)
                jobs[key] = ReplayJob(key, TRACE_HIGH, alloc, FIG6_V, d)
    if "power" in figs:
        for trace in (TRACE_HIGH, TRACE_LOW):
            for alloc in ("lyapunov", "maxload"):
                for v in V_GRID:
                    key = replay_key(trace, alloc, v, None)
                    jobs[key] = ReplayJob(key, trace, alloc, v)
    return list(jobs.values())


# ---------------------------------------------------------------------------------------------
# Workers (top level: they are pickled into spawned processes)


def _init_worker() -> None:
    from cloud.network import configure_torch

    configure_torch(1)


def do_path(job: PathJob) -> PathOut:
    from uavmec.engine import RunOptions, run

    t0 = time.perf_counter()
    scn = job.scenario()
    res = run(scn, RunOptions(slots=job.slots, policy=job.policy, alloc="maxload", progress=False))  # type: ignore[arg-type]
    log = res.log
    trace = trace_of(scn, log.collected_bits, log.gain, log.uav_x_m, log.uav_y_m) if job.trace else None
    return PathOut(job.key, log.urgency.copy(), trace, res.train_steps, time.perf_counter() - t0)


def do_replay(job: ReplayJob, trace: Trace) -> ReplayOut:
    t0 = time.perf_counter()
    res = replay(trace, job.scenario(trace.collected_bits.shape[1]), job.alloc)
    return ReplayOut(job.key, res, time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------------
# The pool


def single_thread_env() -> None:
    """One BLAS/OpenMP thread per worker: with two workers on two cores, numpy's default of one BLAS
    thread per core oversubscribes the CPU (measured: the numpy acting pass 4x slower). Spawned
    workers inherit the environment and read it when they import numpy."""
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"


class Results(NamedTuple):
    paths: dict[str, PathOut]
    replays: dict[str, ReplayOut]
    wall_s: float


def run_all(paths: list[PathJob], replays: list[ReplayJob], workers: int, progress: bool = True) -> Results:
    """Run every job on `workers` spawned processes; a replay starts as soon as its trace is in.

    Longest jobs go first (the trace runs, then the rest by estimated cost), so the pool stays busy.
    """
    t0 = time.perf_counter()
    single_thread_env()
    slots_of = {j.key: j.slots for j in paths}
    waiting: dict[str, list[ReplayJob]] = {}
    for r in replays:
        waiting.setdefault(r.trace_key, []).append(r)
    order = sorted(paths, key=lambda j: (not j.trace, -j.cost()))
    total = sum(j.cost() for j in paths) + sum(r.cost(slots_of[r.trace_key]) for r in replays)
    out_paths: dict[str, PathOut] = {}
    out_replays: dict[str, ReplayOut] = {}
    cost_of: dict[Future[Any], float] = {}
    bar = tqdm(total=round(total), disable=not progress, unit="cpu-s", desc="paper",
               bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} est. cpu-s [{elapsed}<{remaining}] {postfix}")
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                             initializer=_init_worker) as pool:
        pending: set[Future[Any]] = set()
        for job in order:
            fut = pool.submit(do_path, job)
            cost_of[fut] = job.cost()
            pending.add(fut)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                res = fut.result()
                bar.update(round(cost_of.pop(fut)))
                if isinstance(res, PathOut):
                    out_paths[res.key] = res
                    bar.set_postfix_str(f"{len(out_paths)}/{len(paths)} runs")
                    for r in waiting.pop(res.key, []):
                        assert res.trace is not None, f"{res.key} ran without its trace"
                        rf = pool.submit(do_replay, r, res.trace)
                        cost_of[rf] = r.cost(slots_of[r.trace_key])
                        pending.add(rf)
                else:
                    out_replays[res.key] = res
    bar.close()
    return Results(out_paths, out_replays, time.perf_counter() - t0)
