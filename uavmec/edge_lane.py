"""The edge layer of an engine run: each slot's allocation and the queues it leaves, here or in a child.

The path layer (sensors, coverage, planners, their learning) never reads queues or allocations, so the
edge layer is a fold over the slots' (collected bits, gain) alone. `ForkedEdge` runs that fold in a
forked child, behind the parent by the path steps still in the pipe: on two cores a run then takes the
slower layer's time instead of the sum of both, with every number the same to the bit (the child runs
the same functions on the same inputs, with the numpy the parent loaded).
"""

from __future__ import annotations

import multiprocessing
import signal
from multiprocessing.connection import Connection
from typing import Any, NamedTuple, NoReturn, Protocol

import numpy as np
from numpy.typing import NDArray

from core.allocate import Allocate, allocate_and_serve, allocator_for
from core.choices import AllocatorName
from core.config import Scenario
from core.edge import QueueStep
from core.lyapunov import SlotAllocation
from uavmec.runlog import RunLog


class EdgeResult(NamedTuple):
    """What the edge layer of a run leaves."""

    arrays: dict[str, NDArray[Any]]
    """`RunLog.edge_arrays` over the run's slots."""
    queue_bits: NDArray[np.int64]
    """(K,) the queues after the last slot."""
    processed_bits: int
    offloaded_bits: int


class EdgeLane(Protocol):
    def push(self, collected_bits: NDArray[np.int64], gain: NDArray[np.float64]) -> None:
        """The next n slots' (n, K) collections and gains, in slot order."""

    def queue_mean(self) -> float:
        """Mean queue (bits) after the newest slot served (the progress bar's figure)."""

    def finish(self) -> EdgeResult: ...

    def close(self) -> None: ...


class EdgeFold:
    """The fold in this process: Q(t + 1) from Q(t), A(t) and Gamma(t), every slot recorded."""

    def __init__(self, scn: Scenario, alloc: Allocate, slots: int, queue_bits: NDArray[np.int64]) -> None:
        k = len(queue_bits)
        self.scn, self.alloc = scn, alloc
        self.queue = queue_bits
        self.weights = np.full(k, 1.0 / k)
        self.log = RunLog.empty(slots, k)
        self.slot = 0
        self.processed_bits = self.offloaded_bits = 0

    def step(self, collected_bits: NDArray[np.int64], gain: NDArray[np.float64]) -> tuple[SlotAllocation, QueueStep]:
        a, served = allocate_and_serve(self.alloc, self.queue, collected_bits, gain, self.scn)
        self.queue = served.queue_bits
        self.processed_bits += int(served.processed_bits.sum())
        self.offloaded_bits += int(served.offloaded_bits.sum())
        self.log.record_edge(self.slot, served.queue_bits, served.power_w, self.weights, a)
        self.slot += 1
        return a, served

    def push(self, collected_bits: NDArray[np.int64], gain: NDArray[np.float64]) -> None:
        for c, g in zip(collected_bits, gain, strict=True):
            self.step(c, g)

    def queue_mean(self) -> float:
        return float(self.queue.mean())

    def finish(self) -> EdgeResult:
        return EdgeResult(self.log.edge_arrays(), self.queue, self.processed_bits, self.offloaded_bits)

    def close(self) -> None:
        pass


def _child(conn: Connection, parent_end: Connection, scn: Scenario, alloc: AllocatorName, slots: int,
           latest: Any, failed: Any) -> None:
    # Ctrl-C reaches the whole process group: the parent handles it; this child ends when its pipe closes.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent_end.close()  # else the parent's death would never close the pipe here
    k = scn.fleet.count
    fold = EdgeFold(scn, allocator_for(scn, alloc), slots, np.zeros(k, dtype=np.int64))
    error = ""
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if msg is None:
            break
        if error:
            continue
        try:
            fold.push(*msg)
            latest.value = fold.queue_mean()
        except Exception as exc:  # reported to the parent, which raises it
            error = f"slot {fold.slot}: {type(exc).__name__}: {exc}"
            failed.value = 1
    conn.send(("error", error) if error else ("done", fold.finish()))
    conn.close()


class ForkedEdge:
    """The fold in a forked child (Linux fork: no re-import, the parent's state as it is at the fork;
    fork before anything starts threads, e.g. before torch computes)."""

    def __init__(self, scn: Scenario, alloc: AllocatorName, slots: int) -> None:
        ctx = multiprocessing.get_context("fork")
        self._conn, child_end = ctx.Pipe()
        self._latest = ctx.RawValue("d", 0.0)
        self._failed = ctx.RawValue("b", 0)
        self._proc = ctx.Process(target=_child, name="uavmec-edge", daemon=True,
                                 args=(child_end, self._conn, scn, alloc, slots, self._latest, self._failed))
        self._proc.start()
        child_end.close()

    def push(self, collected_bits: NDArray[np.int64], gain: NDArray[np.float64]) -> None:
        if self._failed.value:
            self.finish()  # raises the child's error
        try:
            self._conn.send((collected_bits, gain))
        except OSError:
            self._died()

    def queue_mean(self) -> float:
        return float(self._latest.value)

    def finish(self) -> EdgeResult:
        try:
            self._conn.send(None)
            kind, payload = self._conn.recv()
        except (EOFError, OSError):
            self._died()
        self._proc.join(5.0)
        self.close()
        if kind == "error":
            raise RuntimeError(f"the allocation process failed at {payload}")
        result: EdgeResult = payload
        return result

    def _died(self) -> NoReturn:
        self._proc.join(1.0)
        code = self._proc.exitcode
        self.close()
        raise RuntimeError(f"the allocation process ended unexpectedly (exit code {code}); the run is lost, "
                           "rerun it (or run with --serial)")

    def close(self) -> None:
        """End the child if it still runs (the parent stopped early, e.g. on Ctrl-C)."""
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(5.0)
        self._conn.close()


def open_edge(scn: Scenario, alloc: AllocatorName, slots: int, forked: bool) -> EdgeLane:
    """The edge layer of a run of `slots` slots from empty queues: in a forked child or in this process."""
    if forked:
        return ForkedEdge(scn, alloc, slots)
    return EdgeFold(scn, allocator_for(scn, alloc), slots, np.zeros(scn.fleet.count, dtype=np.int64))
