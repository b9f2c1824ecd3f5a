"""Where the paper's jobs run: a local pool of spawned processes, or Ray tasks (`--executor ray`).

Both run the same worker functions (`uavmec.paper.jobs.do_path`, `do_replay`) with one torch and one
BLAS thread per process, so a job gives the same bits on either. Each result carries the code hash of
the process that computed it; the driver refuses a result from other code (a cluster node on another
commit) instead of mixing it in.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import socket
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, Protocol

from uavmec.paper import jobs as jb
from uavmec.paper.replay import Trace


class ExecutorError(RuntimeError):
    """An executor that cannot start or go on; its message is one line for the console."""


class OtherCode(ExecutorError):
    """A worker computed a job with other code than the driver's."""


class Executor(Protocol):
    code: str
    workers: int

    def path(self, job: jb.PathJob) -> Any: ...

    def replays(self, jobs: Sequence[jb.ReplayJob], trace: Trace) -> list[Any]: ...

    def wait_any(self, handles: list[Any]) -> list[tuple[Any, jb.Out]]: ...

    def close(self) -> None: ...


class LocalPool:
    """`workers` spawned processes on this machine."""

    def __init__(self, workers: int) -> None:
        jb.single_thread_env()
        self.code = jb.code_hash()
        self.workers = workers
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                        initializer=jb.init_worker)

    def path(self, job: jb.PathJob) -> Future[jb.PathOut]:
        return self.pool.submit(jb.do_path, job)

    def replays(self, jobs: Sequence[jb.ReplayJob], trace: Trace) -> list[Any]:
        return [self.pool.submit(jb.do_replay, r, trace) for r in jobs]

    def wait_any(self, handles: list[Any]) -> list[tuple[Any, jb.Out]]:
        done, _ = wait(handles, return_when=FIRST_COMPLETED)
        return [(f, f.result()) for f in done]

    def close(self) -> None:
        self.pool.shutdown(cancel_futures=True)


CONNECT_TIMEOUT_S = 5.0
THREAD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _reachable(address: str) -> None:
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ExecutorError(f"--address {address!r}: expected HOST:PORT of a Ray head (ray start --head --port PORT)")
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as e:
        raise ExecutorError(f"--address {address}: no Ray head answers there ({e.strerror or e}); start one "
                            f"with `ray start --head --port {port}` or fix the address") from None


class RayExecutor:
    """Ray tasks of one CPU each, on the cluster at `address` (HOST:PORT of its head) or, without one,
    on a Ray instance started here with `workers` CPUs."""

    def __init__(self, address: str | None, workers: int) -> None:
        try:
            import ray
        except ImportError:
            raise ExecutorError("--executor ray needs Ray, which is not installed: pip install -e '.[ray]'") from None
        if address:
            _reachable(address)
        self.ray = ray
        self.code = jb.code_hash()
        env = {"env_vars": THREAD_ENV}
        try:
            if address:
                ray.init(address=address, runtime_env=env, log_to_driver=False, logging_level=logging.WARNING)
            else:
                ray.init(num_cpus=workers, runtime_env=env, log_to_driver=False, logging_level=logging.WARNING,
                         include_dashboard=False)
        except Exception as e:  # ConnectionError, RuntimeError, ...: one line, not Ray's traceback
            raise ExecutorError(f"--executor ray: cannot connect to {address or 'a local Ray'}: "
                                f"{str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
        self.workers = int(ray.cluster_resources().get("CPU", workers))
        self._path = ray.remote(num_cpus=1)(jb.do_path)
        self._replay = ray.remote(num_cpus=1)(jb.do_replay)

    def path(self, job: jb.PathJob) -> Any:
        return self._path.remote(job)

    def replays(self, jobs: Sequence[jb.ReplayJob], trace: Trace) -> list[Any]:
        ref = self.ray.put(trace)
        return [self._replay.remote(r, ref) for r in jobs]

    def wait_any(self, handles: list[Any]) -> list[tuple[Any, jb.Out]]:
        ready, _ = self.ray.wait(handles, num_returns=1)
        more, _ = self.ray.wait(handles, num_returns=len(handles), timeout=0)
        done = list(dict.fromkeys([*ready, *more]))
        return list(zip(done, self.ray.get(done), strict=True))

    def close(self) -> None:
        self.ray.shutdown()


def make(kind: str, workers: int, address: str | None = None) -> Executor:
    if kind == "local":
        if address:
            raise ExecutorError("--address is for --executor ray")
        return LocalPool(workers)
    if kind == "ray":
        return RayExecutor(address, workers)
    raise ExecutorError(f"unknown executor {kind!r}: local or ray")
