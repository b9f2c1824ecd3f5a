"""How to run a scenario: `RunOptions`, what `uavmec sim` and `uavmec up` take besides the scenario.

Kept apart from the engine so that `up`, which only passes them on to its services, starts without
importing torch and scipy (the engine's imports cost seconds before the first slot).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from core.choices import ALLOCATOR_NAMES, DEFAULT_POLICY, POLICIES, AllocatorName, PolicyName


@dataclass(frozen=True)
class RunOptions:
    """How to run a scenario (what `uavmec sim` and `uavmec up` take besides the scenario)."""

    slots: int = 10_000
    """system slots to run (the paper's runs: 10000, or 3000 for Fig. 5)."""
    policy: PolicyName = DEFAULT_POLICY
    """the path planner (the shipped learned planner unless told; the paper's runs name dqn)."""
    alloc: AllocatorName = "lyapunov"
    """a key of core.lyapunov.ALLOCATORS."""
    learn: bool = True
    """dqn and learned: train online (False evaluates the loaded network greedily, without exploration)."""
    load_model: Path | None = None
    """dqn: a learner checkpoint; learned: a planner model file (default: the shipped one)."""
    save_model: Path | None = None
    progress: bool = True
    pipeline: bool = False
    """run the edge layer (allocation, queues) in a forked child beside the path layer: the same numbers,
    in about the slower layer's time on two cores (`uavmec.edge_lane`); `uavmec sim` sets it unless --serial."""

    def __post_init__(self) -> None:
        if self.slots < 1:
            raise ValueError(f"slots must be >= 1, got {self.slots}")
        if self.policy not in POLICIES:
            raise ValueError(f"policy must be one of {POLICIES}, got {self.policy!r}")
        if self.alloc not in ALLOCATOR_NAMES:
            raise ValueError(f"alloc must be one of {ALLOCATOR_NAMES}, got {self.alloc!r}")
        if self.load_model is not None and self.policy not in ("dqn", "learned"):
            raise ValueError("--load-model needs --policy dqn or learned")
        if not self.learn and self.load_model is None and self.policy == "dqn":
            raise ValueError("evaluating a DQN without learning needs --load-model")


def options_from_args(args: argparse.Namespace) -> RunOptions:
    return RunOptions(slots=args.slots, policy=args.policy, alloc=args.alloc, learn=not args.eval,
                      load_model=args.load_model, save_model=args.save_model, progress=not args.quiet)
