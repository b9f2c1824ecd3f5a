"""One job of the paper's experiments and the worker functions that compute it (Figs. 4-7).

Two kinds of job:

* `PathJob`: one engine run (`uavmec.engine.run`) of a path policy; it yields the urgency curve and,
  for the runs Figs. 6/7 need, the collection trace. Path runs use the max-load allocator because
  nothing on the path layer reads the queues or the resource decisions (MODEL.md §1.12): the urgency
  and the trace are bitwise the same under any allocator (tests/test_paper_replay.py), and max-load
  is the cheapest to compute.
* `ReplayJob`: one resource scheme replayed over a recorded trace (`uavmec.paper.replay`).

Every job is deterministic in its spec: the same spec on the same code gives the same bits on any
machine, in a local pool or on a Ray worker (one torch and one BLAS thread per process). The job
store (`uavmec.paper.store`) keys a result by the spec and by `code_hash()`, the hash of every
repository source file this module imports, directly or not.
"""

from __future__ import annotations

import ast
import dataclasses
import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from core.config import Scenario
from core.profiles import profile_scenario
from uavmec.paper.floatenv import float_environment
from uavmec.paper.replay import ReplayResult, Trace, replay, trace_of

REPO_PACKAGES = ("core", "protocol", "runtime", "twin", "agents", "cloud", "uavmec")
DEFAULT_PROFILE = "paper"


def profile_base(profile: str) -> Scenario:
    """The scenario a job of `profile` starts from (core.profiles; the paper profile: the defaults). The job's
    own values (K, sight, discount, rates scale, V, distances) are set over it and win, as command-line flags
    win over a profile: the figures keep their experiments and the profile brings its world (MODEL.md §2.4)."""
    return Scenario() if profile == DEFAULT_PROFILE else profile_scenario(profile)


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
    profile: str = DEFAULT_PROFILE

    def scenario(self) -> Scenario:
        base = profile_base(self.profile)
        s = base.sensors
        return base.with_(seed=self.seed, fleet={"count": self.uavs},
                          sensors={"rate_min_bits": s.rate_min_bits * self.rate_scale,
                                   "rate_max_bits": s.rate_max_bits * self.rate_scale},
                          learning={"sight_m": self.sight, "discount": self.discount,
                                    "alpha_balance": self.alpha_balance})

    def cost(self) -> float:
        """Estimated CPU seconds on one core of the development machine, for scheduling the longest jobs
        first and for the progress bar. Fitted to measured runs: a K=9 DQN run takes ~95 s at 3000 slots
        and ~640 s at 10000 (its per-slot cost grows with the run), ~0.48 x that at K=6."""
        t = float(self.slots)
        if self.policy == "dqn":
            return 0.3 + (0.0178 * t + 4.6e-6 * t * t) * (self.uavs / 9) ** 1.8
        return 0.3 + t * {"greedy": 0.0092, "random": 0.0046}.get(self.policy, 0.01)


@dataclass(frozen=True)
class ReplayJob:
    """Scheme `alloc` at penalty V over the trace of path job `trace_key`; `distance_m` None keeps the
    gateway distances."""

    key: str
    trace_key: str
    alloc: str
    V: float
    distance_m: float | None = None
    profile: str = DEFAULT_PROFILE

    def scenario(self, uavs: int) -> Scenario:
        radio = {} if self.distance_m is None else {"distance_mode": "fixed", "fixed_distance_m": self.distance_m}
        return profile_base(self.profile).with_(fleet={"count": uavs}, lyapunov={"V": self.V}, radio=radio)

    def cost(self, slots: int) -> float:
        """Estimated CPU seconds (measured per-slot costs of each scheme at K=9)."""
        per_slot = {"lyapunov": 0.0037, "offload": 0.0035, "even": 0.0012, "edge": 0.001}.get(self.alloc, 0.0004)
        return 0.05 + slots * per_slot


Job = PathJob | ReplayJob


class PathOut(NamedTuple):
    key: str
    urgency: NDArray[np.float64]
    """(T,) urgency(t) = (1/L) sum phi after slot t."""
    trace: Trace | None
    train_steps: int
    wall_s: float
    cpu_s: float
    code: str
    """code_hash() of the process that computed it."""
    float_env: dict[str, Any] | None = None
    """float_environment() of the process that computed it (None: a result stored before it was recorded)."""


class ReplayOut(NamedTuple):
    key: str
    result: ReplayResult
    wall_s: float
    cpu_s: float
    code: str
    float_env: dict[str, Any] | None = None


Out = PathOut | ReplayOut


# ---------------------------------------------------------------------------------------------
# The code a result depends on


def _module_file(root: Path, name: str) -> Path | None:
    base = root.joinpath(*name.split("."))
    for cand in (base.with_suffix(".py"), base / "__init__.py"):
        if cand.is_file():
            return cand
    return None


def _imports(path: Path, module: str) -> set[str]:
    """Repository modules `path` (module `module`) imports anywhere in its body, lazily or not."""
    tree = ast.parse(path.read_text(), str(path))
    pkg = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            out.add(base)
            out |= {f"{base}.{a.name}" for a in node.names}
    return {m for m in out if m.split(".")[0] in REPO_PACKAGES}


def code_files(entry: str = __name__) -> list[Path]:
    """Every repository source file `entry` reaches through imports (parents' __init__ included)."""
    root = Path(__file__).resolve().parents[2]
    seen: dict[str, Path] = {}
    todo = [entry]
    while todo:
        name = todo.pop()
        parts = name.split(".")
        for i in range(1, len(parts) + 1):
            mod = ".".join(parts[:i])
            if mod in seen:
                continue
            f = _module_file(root, mod)
            if f is None:
                continue
            seen[mod] = f
            todo.extend(_imports(f, mod))
    return sorted(set(seen.values()))


_CODE: str | None = None


def code_hash(refresh: bool = False) -> str:
    """sha256 over the bytes of `code_files()`, with their repository-relative paths. Cached per process: a
    worker takes it as it starts; a driver takes it afresh (`refresh`) at the start of each run."""
    global _CODE
    if _CODE is None or refresh:
        root = Path(__file__).resolve().parents[2]
        h = hashlib.sha256()
        for f in code_files():
            h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes() + b"\0")
        _CODE = h.hexdigest()
    return _CODE


def scenario_of(job: Job, uavs: int = 0) -> dict[str, Any]:
    scn = job.scenario() if isinstance(job, PathJob) else job.scenario(uavs)
    out: dict[str, Any] = dataclasses.asdict(scn)
    return out


def spec_of(job: Job) -> dict[str, Any]:
    """The job's fields; the default profile is left out, so that its keys are those of the store before
    profiles (a store of the paper profile stays valid)."""
    spec = {"kind": type(job).__name__, **dataclasses.asdict(job)}
    if spec["profile"] == DEFAULT_PROFILE:
        del spec["profile"]
    return spec


def digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=repr).encode()).hexdigest()


# ---------------------------------------------------------------------------------------------
# Workers (top level: they are pickled into spawned processes and into Ray tasks)


def single_thread_env() -> None:
    """One BLAS/OpenMP thread per worker: with two workers on two cores, numpy's default of one BLAS
    thread per core oversubscribes the CPU (measured: the numpy acting pass 4x slower). Spawned
    workers inherit the environment and read it when they import numpy."""
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"


_TORCH_READY = False


def init_worker() -> None:
    """One torch thread; the code hash taken as the process starts, next to when it imports the code."""
    global _TORCH_READY
    code_hash()
    if not _TORCH_READY:
        from cloud.network import configure_torch

        configure_torch(1)
        _TORCH_READY = True


def do_path(job: PathJob) -> PathOut:
    from uavmec.engine import RunOptions, run

    init_worker()
    t0, c0 = time.perf_counter(), time.process_time()
    scn = job.scenario()
    res = run(scn, RunOptions(slots=job.slots, policy=job.policy, alloc="maxload", progress=False))  # type: ignore[arg-type]
    log = res.log
    trace = trace_of(scn, log.collected_bits, log.gain, log.uav_x_m, log.uav_y_m) if job.trace else None
    return PathOut(job.key, log.urgency.copy(), trace, res.train_steps, time.perf_counter() - t0,
                   time.process_time() - c0, code_hash(), float_environment())


def do_replay(job: ReplayJob, trace: Trace) -> ReplayOut:
    init_worker()
    t0, c0 = time.perf_counter(), time.process_time()
    res = replay(trace, job.scenario(trace.collected_bits.shape[1]), job.alloc)
    return ReplayOut(job.key, res, time.perf_counter() - t0, time.process_time() - c0, code_hash(),
                     float_environment())
