"""The learned planner's crash checkpoint: the coverage learner's whole state in one file.

What a restarted cloud needs to go on learning where the crashed one stood: the online and target
scorers, Adam, the sampling rng, the counters and the used part of the replay. A sample is 9 actions'
features twice, about 0.7 KB (the DQN's frames are 28 KB each, hence its append-only log,
cloud.ckpt_log); a K = 32 run at speed 1 stores about 12k samples in 30 minutes, so the main thread
copies 8 MB (a few ms) and a background thread writes the file. The unfinished n-step window is not
kept: the steps between the checkpoint and the crash are lost, so the resumed learner starts a new
window, as between two episodes.

The file is replaced atomically (temporary file, fsync, rename): a crash while writing leaves the
previous checkpoint whole. It holds only tensors, numbers and strings (`torch.load(weights_only=True)`).
"""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cloud.coverage_learner import CoverageLearner

FORMAT = "uavmec.coverage-ckpt/1"


class CoverageCheckpointError(ValueError):
    """The checkpoint is missing, damaged or made for another learner (the message names the file)."""


def snapshot(learner: CoverageLearner, extra: dict[str, Any]) -> dict[str, Any]:
    """A copy of the learner's state, safe to write from another thread while it learns on."""
    n = learner.size
    return {"format": FORMAT, "online": copy.deepcopy(learner.online.state_dict()),
            "target": copy.deepcopy(learner.target.state_dict()),
            "optimizer": copy.deepcopy(learner.optimizer.state_dict()),
            "rng_state": json.dumps(learner.rng.bit_generator.state),
            "f": torch.from_numpy(learner.f[:n].copy()), "f_next": torch.from_numpy(learner.f_next[:n].copy()),
            "a": torch.from_numpy(learner.a[:n].copy()), "g": torch.from_numpy(learner.g[:n].copy()),
            "size": n, "head": learner.head, "grad_steps": learner.grad_steps, "extra": json.dumps(extra)}


def write(state: dict[str, Any], path: Path) -> int:
    """Replace `path` with `state` atomically; returns the file's size."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as fh:
        torch.save(state, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path.stat().st_size


def restore(learner: CoverageLearner, path: Path) -> dict[str, Any]:
    """Load `path` into `learner`; returns the extra the checkpoint was written with."""
    try:
        state = torch.load(path, weights_only=True)
    except (OSError, RuntimeError, EOFError, ValueError) as err:
        raise CoverageCheckpointError(f"planner checkpoint {path}: unreadable ({err})") from err
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CoverageCheckpointError(f"planner checkpoint {path}: not a {FORMAT} file")
    try:
        n, cap = int(state["size"]), learner.cfg.replay_size
        if n > cap or state["f"].shape[1:] != learner.f.shape[1:]:
            raise ValueError(f"its replay ({n} of {tuple(state['f'].shape[1:])}) does not fit this learner's "
                             f"({cap} of {learner.f.shape[1:]})")
        learner.online.load_state_dict(state["online"], strict=True)
        learner.target.load_state_dict(state["target"], strict=True)
        learner.optimizer.load_state_dict(state["optimizer"])
        learner.rng.bit_generator.state = json.loads(state["rng_state"])
        for name in ("f", "f_next", "a", "g"):
            getattr(learner, name)[:n] = np.asarray(state[name].numpy())
        learner.size, learner.head, learner.grad_steps = n, int(state["head"]), int(state["grad_steps"])
        learner.end_episode()
        extra: dict[str, Any] = json.loads(state["extra"])
    except (KeyError, ValueError, RuntimeError, TypeError) as err:
        raise CoverageCheckpointError(f"planner checkpoint {path} does not fit this learner: {err}") from err
    return extra
