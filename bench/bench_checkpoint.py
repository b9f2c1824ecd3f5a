"""How long the cloud's crash checkpoint holds up the slot loop: the whole-replay checkpoint (before:
`Learner.snapshot(include_replay=True)` + `write_checkpoint`, torch.save of every frame) against the
incremental one (cloud.ckpt_log: the state without frames, then only the frames new since the last).

A learner of the default geometry (R = 84, the Mnih CNN, Adam) holds `--frames` replay frames
(28 KB each; a 30-minute K = 32 run reaches ~21,000). For each kind of checkpoint the bench times
what the main thread waits for (the snapshot) and, while the writer thread writes, how late a
10 ms ticker on the main thread runs (GIL contention: what a slot loop would feel), then the
checkpoint's bytes. The incremental one is measured after `--new` more frames (K = 32 x 50 path
steps = 1,600 by default), as at every checkpoint of a run under way.

    python bench/bench_checkpoint.py [--frames 10000] [--new 1600] [--out /tmp/bench-ckpt]
"""

from __future__ import annotations

import argparse
import os
import shutil
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from cloud.ckpt_log import CheckpointLog
from cloud.learner import Learner, write_checkpoint
from cloud.network import configure_torch
from core.config import Learning


def _fill(learner: Learner, frames: int, rng: np.random.Generator, k: int = 32) -> None:
    mem = learner.memory
    grid = mem.obs_shape[0]
    ids = mem.add_frames(rng.random((k, grid, grid), dtype=np.float32))
    for _ in range(frames // k):
        ids = mem.push_transitions(None, rng.integers(0, 9, k), rng.random(k),
                                   rng.random((k, grid, grid), dtype=np.float32), obs_ids=ids)


def _timed(snapshot: Callable[[], object], write: Callable[[object], object]) -> dict[str, float]:
    """Main-thread stall of the snapshot, then the ticker's worst lateness while `write` runs off-thread."""
    t0 = time.perf_counter()
    snap = snapshot()
    stall = time.perf_counter() - t0
    done = threading.Event()
    wrote: dict[str, float] = {}

    def writer() -> None:
        t = time.perf_counter()
        write(snap)
        wrote["write_s"] = time.perf_counter() - t
        done.set()

    th = threading.Thread(target=writer)
    worst, ticks, period = 0.0, 0, 0.010
    th.start()
    nxt = time.perf_counter() + period
    while not done.is_set():
        time.sleep(max(0.0, nxt - time.perf_counter()))
        late = time.perf_counter() - nxt
        worst, ticks = max(worst, late), ticks + 1
        nxt = max(nxt + period, time.perf_counter())
    th.join()
    return {"stall_ms": 1e3 * stall, "tick_late_max_ms": 1e3 * worst, "write_s": wrote["write_s"], "ticks": ticks}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10_000, help="replay frames held at the checkpoint")
    ap.add_argument("--new", type=int, default=1_600, help="frames new since the previous checkpoint")
    ap.add_argument("--out", type=Path, default=Path("/tmp/bench-ckpt"))
    args = ap.parse_args()
    configure_torch(1)
    args.out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    learner = Learner(Learning(), init_seed=0)
    _fill(learner, args.frames, rng)
    for _ in range(3):
        learner.train_step()
    mb = learner.memory.frame_nbytes * learner.memory.next_frame_id / 1e6
    print(f"load: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} (1/5/15 min); "
          f"{learner.memory.next_frame_id} frames ({mb:.0f} MB), {len(learner.memory)} samples")

    whole = args.out / "whole.ckpt"
    before = _timed(lambda: learner.snapshot(include_replay=True, extra={"step": 1}),
                    lambda s: write_checkpoint(s, whole))  # type: ignore[arg-type]
    before["bytes"] = whole.stat().st_size
    whole.unlink()

    path = args.out / "cloud.ckpt"
    if path.exists():
        path.unlink()
    log = CheckpointLog(path)

    def inc_snapshot() -> object:
        return log.snapshot(learner.snapshot(include_replay=True, extra={"step": 1}, frames=False), learner.memory)

    first = _timed(inc_snapshot, lambda s: log.write(s))  # type: ignore[arg-type]
    first["bytes"] = path.stat().st_size
    _fill(learner, args.new, rng)
    size0 = path.stat().st_size
    after = _timed(inc_snapshot, lambda s: log.write(s))  # type: ignore[arg-type]
    after["bytes"] = path.stat().st_size - size0

    def row(name: str, r: dict[str, float]) -> str:
        return (f"{name:<34} main-thread stall {r['stall_ms']:8.1f} ms | 10 ms ticker late by up to "
                f"{r['tick_late_max_ms']:7.1f} ms while writing ({r['write_s']:.2f} s) | {r['bytes'] / 1e6:8.1f} MB")

    print(row("whole replay (before)", before))
    print(row("incremental, first (all frames)", first))
    print(row(f"incremental, +{args.new} frames", after))
    print(f"ratio stall before/after: {before['stall_ms'] / max(after['stall_ms'], 1e-6):.0f}x; ticker lateness "
          f"before/after: {before['tick_late_max_ms'] / max(after['tick_late_max_ms'], 1e-3):.1f}x; "
          f"bytes per checkpoint before/after: {before['bytes'] / max(after['bytes'], 1):.1f}x")
    torch.set_num_threads(1)
    shutil.rmtree(args.out, ignore_errors=True)


if __name__ == "__main__":
    main()
