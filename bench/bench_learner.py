"""Benchmark of the DQN learner and policy on CPU, one torch thread (ARCHITECTURE.md §5).

Prints the median wall time of one `Learner.train_step` (batch 32, default Mnih CNN) and of the
Q-value inference for 9 observations, batched vs 9 separate batch-1 calls, plus whether the two
inference modes agree bitwise.

    python bench/bench_learner.py [--steps 60] [--reps 200] [--threads 1]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from cloud.learner import Learner
from cloud.network import acting_params, configure_torch
from core.config import Learning
from core.qnet import ActingNet, Policy


def _median_ms(fn: object, reps: int) -> float:
    assert callable(fn)
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=60, help="timed training steps")
    ap.add_argument("--reps", type=int, default=200, help="timed inference repetitions")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    configure_torch(args.threads)

    cfg = Learning(replay_size=5000)
    k = 9
    learner = Learner(cfg, init_seed=0, rng=np.random.default_rng(0))
    rng = np.random.default_rng(1)
    ids = learner.memory.add_frames(rng.random((k, 84, 84), dtype=np.float32))
    for _ in range(40):  # 360 samples
        ids = learner.memory.push_transitions(None, rng.integers(0, 9, k), rng.random(k),
                                              rng.random((k, 84, 84), dtype=np.float32), obs_ids=ids)
    for _ in range(5):  # warm-up (allocator, oneDNN primitive caches)
        learner.train_step()
    step = iter(range(1, 10**9))
    train_ms = _median_ms(lambda: learner.train_step(alpha_step=next(step)), args.steps)

    policy = Policy(cfg, 5, ActingNet(acting_params(learner.online)))
    obs = rng.standard_normal((k, 84, 84)).astype(np.float32)
    x = torch.from_numpy(obs[:, None])

    def standard() -> None:
        with torch.no_grad():
            learner.online(x)

    def singles() -> np.ndarray:
        return np.concatenate([policy.q_values(obs[i:i + 1]) for i in range(k)])

    for _ in range(5):
        policy.q_values(obs)
        standard()
    acting_ms = _median_ms(lambda: policy.q_values(obs), args.reps)
    standard_ms = _median_ms(standard, args.reps)
    single_ms = _median_ms(singles, args.reps)
    print(f"torch threads: {args.threads}")
    print(f"train_step (batch {cfg.batch_size}): median {train_ms:.2f} ms over {args.steps} steps")
    print(f"inference, {k} observations, numpy acting pass (batch-independent): median {acting_ms:.2f} ms")
    print(f"inference, {k} observations, standard forward (batched):      median {standard_ms:.2f} ms")
    print(f"inference, {k} separate batch-1 acting calls:                 median {single_ms:.2f} ms")
    print(f"acting pass batched == separate bitwise: {np.array_equal(policy.q_values(obs), singles())}")


if __name__ == "__main__":
    main()
