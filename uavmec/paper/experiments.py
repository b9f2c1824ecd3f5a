"""The paper's experiments as jobs (Figs. 4-7; MODEL.md §2.1 horizons, §2.2 grids), run from the job
store (`uavmec.paper.store`) on a local process pool or on Ray (`uavmec.paper.executors`).

Runs are shared between figures: the DQN K=9 M=252 runs of Fig. 4a are Fig. 4b's balanced runs and the
traces of Figs. 6/7 (MODEL.md §2.2: Figs. 6/7 use that DQN run), one per seed; their first 3000 slots
are Fig. 5's runs at g_disc = 0.8 of the same seeds. Every job is deterministic in its spec.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from uavmec.paper import jobs as jb
from uavmec.paper.executors import Executor, OtherCode
from uavmec.paper.jobs import PathJob, PathOut, ReplayJob, ReplayOut
from uavmec.paper.store import Store

FIGURES = ("coverage", "alpha", "gamma", "buffer", "power")
GAMMAS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99)
"""MODEL.md §2.2 g_disc grid (Fig. 5)."""
V_GRID = (1e8, 1e9, 3e9, 6e9, 1e10, 3e10, 1e11)
"""MODEL.md §2.2 V grid (Fig. 7), bits^2/W."""
DISTANCES_M = (200.0, 250.0, 300.0, 350.0, 400.0)
"""MODEL.md §2.2 fixed UAV-cloud distances of the sensitivity panel."""
BUFFER_SCHEMES = ("lyapunov", "even", "edge", "offload")
FIG6_V = 6e9
SEEDS = 5
"""Seeds of every Fig. 4, 6 and 7 curve (mean and 95% band; the claims' confidence intervals)."""
GAMMA_RUNS = 12
"""The paper's Monte Carlo runs per Fig. 5 point."""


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
    seeds: int = SEEDS
    """Seeds 0..seeds-1 of every Fig. 4, 6, 7 curve."""
    profile: str = jb.DEFAULT_PROFILE
    """the scenario profile every job runs under (core.profiles; `jobs.profile_base`)."""

    @classmethod
    def make(cls, quick: bool, gamma_runs: int | None = None, seeds: int | None = None,
             profile: str = jb.DEFAULT_PROFILE) -> Plan:
        if quick:
            return cls(True, 120, 40, gamma_runs or 2, seeds or 2, profile)
        return cls(False, 10_000, 3000, gamma_runs or GAMMA_RUNS, seeds or SEEDS, profile)

    def as_dict(self) -> dict[str, Any]:
        """The plan as the manifest and results.json keep it (the default profile left out, as in job keys)."""
        out: dict[str, Any] = {"quick": self.quick, "slots": self.slots, "gamma_slots": self.gamma_slots,
                               "gamma_runs": self.gamma_runs, "seeds": self.seeds}
        return out if self.profile == jb.DEFAULT_PROFILE else out | {"profile": self.profile}


# ---------------------------------------------------------------------------------------------
# Which jobs each figure needs

# Fig. 4a's curves: (name, label, policy, K, sight); each is run for seeds 0..plan.seeds-1.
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


def run_key(name: str, seed: int) -> str:
    return f"{name}_s{seed}"


def gamma_key(sight: int, g: float, seed: int) -> str:
    return f"gamma_m{84 * sight}_g{g:g}_s{seed}"


def replay_key(trace: str, seed: int, alloc: str, V: float, distance_m: float | None) -> str:
    where = "gateway" if distance_m is None else f"d{distance_m:g}"
    return f"{run_key(trace, seed)}/{alloc}/V{V:g}/{where}"


def shared_gamma_run(sight: int) -> str:
    """The Fig. 4 curve whose scenario (K=9, g_disc=0.8) is Fig. 5's at g_disc = 0.8, seed by seed."""
    return "dqn_k9_m168" if sight == 2 else TRACE_HIGH


def gamma_urgency(paths: dict[str, PathOut], sight: int, g: float, seed: int, slots: int) -> NDArray[np.float64]:
    """Urgency of a Fig. 5 run; a run is deterministic in its seed, so a longer run's first slots are it."""
    key = gamma_key(sight, g, seed)
    if key in paths:
        return paths[key].urgency
    return paths[run_key(shared_gamma_run(sight), seed)].urgency[:slots]


def path_jobs(figures: Iterable[str], plan: Plan) -> list[PathJob]:
    figs = set(figures)
    jobs: dict[str, PathJob] = {}

    def add(job: PathJob) -> None:
        jobs[job.key] = replace(job, profile=plan.profile)  # the plan's profile for every job

    needs_trace = bool(figs & {"buffer", "power"})
    for s in range(plan.seeds):
        if "coverage" in figs:
            for name, _, policy, k, sight in COVERAGE_RUNS:
                add(PathJob(run_key(name, s), policy, k, sight, plan.slots, seed=s,
                            trace=name == TRACE_HIGH and needs_trace))
        if "alpha" in figs or needs_trace:
            add(PathJob(run_key(TRACE_HIGH, s), "dqn", 9, 3, plan.slots, seed=s, trace=needs_trace))
        if "alpha" in figs:
            add(PathJob(run_key(NO_BALANCE, s), "dqn", 9, 3, plan.slots, alpha_balance=False, seed=s))
        if "power" in figs:
            add(PathJob(run_key(TRACE_LOW, s), "dqn", 9, 3, plan.slots, rate_scale=0.5, seed=s, trace=True))
    if "gamma" in figs:
        for job in _gamma_jobs(plan, jobs):
            add(job)
    return list(jobs.values())


def _gamma_jobs(plan: Plan, others: dict[str, PathJob]) -> list[PathJob]:
    out = []
    for sight in (2, 3):
        for g in GAMMAS:
            for seed in range(plan.gamma_runs):
                if g == 0.8 and run_key(shared_gamma_run(sight), seed) in others:
                    continue  # its first gamma_slots slots are that run's (same scenario and seed)
                out.append(PathJob(gamma_key(sight, g, seed), "dqn", 9, sight, plan.gamma_slots, discount=g, seed=seed))
    return out


def replay_jobs(figures: Iterable[str], plan: Plan) -> list[ReplayJob]:
    figs = set(figures)
    jobs: dict[str, ReplayJob] = {}

    def add(trace: str, s: int, alloc: str, v: float, d: float | None) -> None:
        key = replay_key(trace, s, alloc, v, d)
        jobs[key] = ReplayJob(key, run_key(trace, s), alloc, v, d, plan.profile)

    for s in range(plan.seeds):
        if "buffer" in figs:
            for d in (None, *DISTANCES_M):
                for alloc in BUFFER_SCHEMES:
                    add(TRACE_HIGH, s, alloc, FIG6_V, d)
        if "power" in figs:
            for trace in (TRACE_HIGH, TRACE_LOW):
                for alloc in ("lyapunov", "maxload"):
                    for v in V_GRID:
                        add(trace, s, alloc, v, None)
    return list(jobs.values())


# ---------------------------------------------------------------------------------------------
# Running them


class Results(NamedTuple):
    paths: dict[str, PathOut]
    replays: dict[str, ReplayOut]
    wall_s: float
    computed: int
    """jobs computed by this invocation (the rest came from the store)."""


def estimate(paths: list[PathJob], replays: list[ReplayJob], slots_of: dict[str, int] | None = None) -> float:
    """Estimated CPU seconds of the jobs (one core each); `slots_of` gives the horizon of each trace."""
    slots_of = slots_of or {j.key: j.slots for j in paths}
    return sum(j.cost() for j in paths) + sum(r.cost(slots_of[r.trace_key]) for r in replays)


class _Bar:
    """Jobs and estimated CPU seconds done, of those this invocation computes; measured CPU in the postfix."""

    def __init__(self, total_cpu: float, jobs: int, cached: int, progress: bool) -> None:
        self.total, self.jobs, self.cached, self.done, self.cpu = total_cpu, jobs, cached, 0, 0.0
        self.bar = tqdm(total=total_cpu, disable=not progress, unit="cpu-s", desc="paper",
                        bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} est. cpu-s [{elapsed}<{remaining}] {postfix}")
        self._post()

    def _post(self, refresh: bool = True) -> None:
        self.bar.set_postfix_str(f"{self.done}/{self.jobs} jobs ({self.cached} from the store), "
                                 f"{self.cpu:.0f} cpu-s measured", refresh=refresh)

    def step(self, est: float, cpu_s: float) -> None:
        self.done += 1
        self.cpu += cpu_s
        self._post(refresh=False)
        self.bar.update(min(est, self.total - self.bar.n))

    def close(self) -> None:
        self.bar.n = self.total  # every job is in: the bar ends at 100 %
        self._post()
        self.bar.close()


def run_all(paths: list[PathJob], replays: list[ReplayJob], make_executor: Callable[[], Executor],
            store: Store | None = None, progress: bool = True, say: Callable[[str], None] = print) -> Results:
    """Every job's result: from `store` where it holds it, else computed (and stored) on the executor
    `make_executor()` makes, which is called only if some job is left to compute.

    A replay starts as soon as its trace is in. Longest jobs go first (the trace runs, then the rest by
    estimated cost), so the workers stay busy.
    """
    t0 = time.perf_counter()
    slots_of = {j.key: j.slots for j in paths}
    uavs_of = {j.key: j.uavs for j in paths}
    out_paths, out_replays, keys, todo_paths, todo_replays = _from_store(paths, replays, store, uavs_of)
    if store is not None:
        store.report_stale()
    cached = len(out_paths) + len(out_replays)
    todo = len(todo_paths) + len(todo_replays)
    if cached and todo:
        say(f"store: {cached} of {cached + todo} jobs already done, computing the other {todo}")
    elif cached:
        say(f"store: all {cached} jobs already done")
    if todo:
        executor = make_executor()
        bar = _Bar(estimate(todo_paths, todo_replays, slots_of), todo, cached, progress)
        try:
            _compute(todo_paths, todo_replays, executor, store, keys, out_paths, out_replays, slots_of, uavs_of, bar)
        except BaseException:
            bar.bar.close()
            raise
        finally:
            if store is not None:
                store.flush()  # what finished is on disk, also when the run stops
        bar.close()
    if store is not None:
        store.report_float_envs([*out_paths.values(), *out_replays.values()])
    return Results(out_paths, out_replays, time.perf_counter() - t0, todo)


def _from_store(paths: list[PathJob], replays: list[ReplayJob], store: Store | None, uavs_of: dict[str, int]
                ) -> tuple[dict[str, PathOut], dict[str, ReplayOut], dict[str, str], list[PathJob], list[ReplayJob]]:
    """The results `store` holds, the store key of every job, and the jobs left to compute."""
    out_paths: dict[str, PathOut] = {}
    out_replays: dict[str, ReplayOut] = {}
    keys: dict[str, str] = {}
    todo_paths: list[PathJob] = []
    for j in paths:
        if store is not None:
            keys[j.key] = store.key_of(j)
            got = store.load(j, keys[j.key])
            if isinstance(got, PathOut) and (got.trace is not None or not j.trace):
                out_paths[j.key] = got
                continue
        todo_paths.append(j)
    todo_replays: list[ReplayJob] = []
    for r in replays:
        if store is not None:
            keys[r.key] = store.key_of(r, uavs_of[r.trace_key])
            got = store.load(r, keys[r.key])
            if isinstance(got, ReplayOut):
                out_replays[r.key] = got
                continue
        todo_replays.append(r)
    return out_paths, out_replays, keys, todo_paths, todo_replays


def _compute(todo_paths: list[PathJob], todo_replays: list[ReplayJob], executor: Executor, store: Store | None,
             keys: dict[str, str], out_paths: dict[str, PathOut], out_replays: dict[str, ReplayOut],
             slots_of: dict[str, int], uavs_of: dict[str, int], bar: _Bar) -> None:
    waiting: dict[str, list[ReplayJob]] = {}
    for r in todo_replays:
        waiting.setdefault(r.trace_key, []).append(r)
    jobs_of: dict[Any, tuple[jb.Job, float]] = {}

    def submit_replays(trace_key: str) -> None:
        res = out_paths[trace_key]
        assert res.trace is not None, f"{trace_key} ran without its trace"
        rs = waiting.pop(trace_key, [])
        for r, h in zip(rs, executor.replays(rs, res.trace) if rs else [], strict=True):
            jobs_of[h] = (r, r.cost(slots_of[r.trace_key]))

    for key in [k for k in waiting if k in out_paths]:
        submit_replays(key)
    for pj in sorted(todo_paths, key=lambda j: (not j.trace, -j.cost())):
        jobs_of[executor.path(pj)] = (pj, pj.cost())
    while jobs_of:
        for h, res in executor.wait_any(list(jobs_of)):
            job, est = jobs_of.pop(h)
            _keep(job, res, executor.code, store, keys, uavs_of)
            bar.step(est, res.cpu_s)
            if isinstance(res, PathOut):
                out_paths[res.key] = res
                if res.key in waiting:
                    submit_replays(res.key)
            else:
                out_replays[res.key] = res


def _keep(job: jb.Job, res: jb.Out, code: str, store: Store | None, keys: dict[str, str],
          uavs_of: dict[str, int]) -> None:
    if res.code != code:
        raise OtherCode(f"a worker computed {job.key} with other code ({res.code[:12]}; this run started on "
                        f"{code[:12]}): source files changed during the run, or a node runs another commit. The "
                        "finished jobs are stored: rerun on one version of the code")
    if store is not None:
        store.save_soon(job, keys[job.key], res, uavs_of.get(job.trace_key, 0) if isinstance(job, ReplayJob) else 0)
