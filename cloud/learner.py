"""Central DQN learner: alpha balance and the trainer over the replay (`cloud.replay`) (MODEL.md §1.9, §2.2).

Pure library code: numpy + torch, no transport; the only I/O is checkpoint files (`Learner.save` /
`Learner.load`). One network is shared by all UAVs; every UAV's transitions go into one replay.

Per path step the caller (engine or cloud service) does Alg. 1 steps 6-8:

    next_ids = learner.memory.push_transitions(obs, actions, rewards, next_obs, obs_ids=prev_next_ids)
    stats = learner.train_step(alpha_step=t_p + 1)       # None until the replay holds `warmup` samples

where `prev_next_ids` is what the previous call returned (the o'_k of step t_p - 1 is o_k of step
t_p), so each observation frame is stored once.

The counter inside alpha: the paper's (15) writes t_p, and MODEL.md §1.9 and §2.2 use
the path-step counter t_p >= 1 since the run began, never reset (the paper writes t_p and the
authors' simulator uses path steps). `train_step(alpha_step=...)` takes that counter explicitly; if
omitted it falls back to the gradient-step counter n. With one gradient step per path step and a
warm-up of 32 samples the two differ only by the warm-up offset (about 32/K path steps).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import threading
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from numpy.typing import ArrayLike

from cloud.ckpt_log import CheckpointLog, LogError, is_log, restore_frames
from cloud.network import QNetwork, weights_payload
from cloud.replay import ReplayMemory
from core.config import Learning

CHECKPOINT_FORMAT = "uavmec.learner/1"



class CheckpointError(RuntimeError):
    """A learner checkpoint is missing, unreadable, corrupt or does not fit this learner."""


# ---------------------------------------------------------------------------------------------
# Alpha balance and TD targets (pure)


def alpha_rates(rho_taken: ArrayLike | torch.Tensor, alpha_step: int, alpha_max: float,
                balance: bool = True) -> torch.Tensor:
    """alpha_i = min(alpha_max, 1 / (rho_{j_i} sqrt(t))), (B,) float32 (MODEL.md §1.9, §2.2).

    rho_taken: (B,) share of each sample's action in the replay (> 0 for any sampled action).
    alpha_step: the counter t >= 1 (path step t_p by MODEL.md §2.2, or the gradient step n).
    balance=False is the ablation alpha = min(alpha_max, 1 / sqrt(t)) (Fig. 4b).
    Computed in float64 and rounded once to float32.
    """
    if alpha_step < 1:
        raise ValueError(f"alpha_step must be >= 1, got {alpha_step}")
    rho = (rho_taken.detach().cpu().double().numpy() if isinstance(rho_taken, torch.Tensor)
           else np.asarray(rho_taken, dtype=np.float64))
    root = np.sqrt(float(alpha_step))
    if balance:
        if np.any(rho <= 0):
            raise ValueError("rho of a sampled action must be > 0")
        raw = 1.0 / (rho * root)
    else:
        raw = np.full(rho.shape, 1.0 / root)
    return torch.from_numpy(np.minimum(alpha_max, raw).astype(np.float32))


def td_targets(rewards: torch.Tensor, q_taken: torch.Tensor, q_next_target: torch.Tensor,
               alpha: torch.Tensor, discount: float) -> torch.Tensor:
    """y_i = alpha_i (rew_i + g max_a' Q(o'_i, a'; theta^-)) + (1 - alpha_i) Q(o_i, j_i; theta).

    rewards (B,), q_taken (B,) = Q(o_i, j_i; theta), q_next_target (B, A) = Q(o'_i, .; theta^-),
    alpha (B,). Every input is detached, so y carries no gradient (MODEL.md §1.9). No terminal states
    (continuing task, MODEL.md §1.8, §2.2). Returns (B,) in the dtype of q_taken.
    """
    r = rewards.detach().to(q_taken.dtype)
    q = q_taken.detach()
    boot = q_next_target.detach().max(dim=1).values
    a = alpha.detach().to(q_taken.dtype)
    return a * (r + discount * boot) + (1.0 - a) * q


def td_loss(q_taken: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """mean_i (y_i - Q(o_i, j_i; theta))^2 over the taken actions only (other outputs get no loss)."""
    return torch.mean((targets.detach() - q_taken) ** 2)


# ---------------------------------------------------------------------------------------------
# Learner


class TrainStats(NamedTuple):
    """What one gradient step did."""

    loss: float
    """mean (y - Q)^2 before the step."""
    grad_step: int
    """n of this step (1 for the first)."""
    alpha_step: int
    """the counter used inside alpha."""
    alpha_mean: float
    q_mean: float
    """mean Q(o_i, j_i; theta) over the batch, before the step."""
    target_synced: bool
    """theta^- <- theta happened after this step (n % G == 0)."""


class Learner:
    """Online net theta, target net theta^-, Adam, the replay, and one gradient step per call (Alg. 1).

    Deterministic given `init_seed` (network init; the target starts as an exact copy) and `rng`
    (minibatch sampling, one `integers` draw per step) at a fixed torch thread count.
    """

    def __init__(self, cfg: Learning, *, init_seed: int | torch.Generator = 0,
                 rng: np.random.Generator | None = None, memory: ReplayMemory | None = None,
                 frame_capacity: int | None = None) -> None:
        self.cfg = cfg
        self.online = QNetwork(init_seed, grid=cfg.grid)
        self.target = QNetwork(0, grid=cfg.grid)
        self.target.load_state_dict(self.online.state_dict())
        self.target.requires_grad_(False)
        self.target.eval()
        # fused=True: one elementwise kernel over all parameters instead of a Python loop of small
        # ops; ~10x faster step on one CPU thread (35 -> 3.5 ms), still deterministic.
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=cfg.learning_rate, fused=True)
        self.memory = memory if memory is not None else ReplayMemory(
            cfg.replay_size, (cfg.grid, cfg.grid), frame_capacity=frame_capacity)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.grad_steps = 0
        """Gradient steps taken so far; the next one is n = grad_steps + 1."""

    def ready(self) -> bool:
        """True once the replay holds max(warmup, batch_size) samples (MODEL.md §2.2 warm-up)."""
        return len(self.memory) >= max(self.cfg.warmup, self.cfg.batch_size)

    def sync_target(self) -> None:
        """theta^- <- theta (MODEL.md §1.9 step 8)."""
        self.target.load_state_dict(self.online.state_dict())

    def train_step(self, alpha_step: int | None = None) -> TrainStats | None:
        """One gradient step on a uniform minibatch (MODEL.md §1.9 steps 7-8); None during warm-up.

        alpha_step: counter t inside alpha; the engine passes the path-step counter t_p >= 1 (MODEL.md §2.2);
        default: this step's gradient-step counter n (MODEL.md §1.9). After the step n += 1 and, when
        n % G == 0, the target net is synced.
        """
        if not self.ready():
            return None
        cfg = self.cfg
        n = self.grad_steps + 1
        t = n if alpha_step is None else int(alpha_step)
        batch = self.memory.sample(cfg.batch_size, self.rng)
        rho = self.memory.action_shares()
        alpha = alpha_rates(rho[batch.actions], t, cfg.alpha_max, cfg.alpha_balance)
        obs = torch.from_numpy(batch.obs).unsqueeze(1)
        next_obs = torch.from_numpy(batch.next_obs).unsqueeze(1)
        acts = torch.from_numpy(batch.actions)
        rewards = torch.from_numpy(batch.rewards)

        self.online.train()
        q_all = self.online(obs)
        q_taken = q_all.gather(1, acts[:, None]).squeeze(1)
        with torch.no_grad():
            q_next = self.target(next_obs)
        y = td_targets(rewards, q_taken, q_next, alpha, cfg.discount)
        loss = td_loss(q_taken, y)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()

        self.grad_steps = n
        synced = n % cfg.target_sync == 0
        if synced:
            self.sync_target()
        return TrainStats(loss=float(loss.item()), grad_step=n, alpha_step=t,
                          alpha_mean=float(alpha.mean().item()), q_mean=float(q_taken.mean().item()),
                          target_synced=synced)

    def weights_payload(self) -> bytes:
        """The online weights as a RAW_FORMAT payload (its version is `grad_steps`)."""
        return weights_payload(self.online)

    # -- checkpoints ---------------------------------------------------------------------------
    def save(self, path: str | Path, *, include_replay: bool = False, extra: dict[str, Any] | None = None) -> None:
        """Write online, target, optimizer, counters, sampling-rng state, action counts and (optionally)
        the replay memory to `path`, atomically; `extra`: the caller's own JSON-able state (`load` returns it).
        """
        write_checkpoint(self.snapshot(include_replay=include_replay, extra=extra), path)

    def snapshot(self, *, include_replay: bool = False, extra: dict[str, Any] | None = None,
                 frames: bool = True) -> dict[str, Any]:
        """The checkpoint's contents as copies, so another thread may write them while this learner
        trains on (`write_checkpoint`). frames=False: the replay without its frames (5 MB at E = 100,000, not the
        whole memory: the incremental crash checkpoint, cloud.ckpt_log, appends the new frames itself)."""
        return {
            "format": CHECKPOINT_FORMAT,
            "config": json.dumps(dataclasses.asdict(self.cfg), sort_keys=True),
            "online": {k: v.clone() for k, v in self.online.state_dict().items()},
            "target": {k: v.clone() for k, v in self.target.state_dict().items()},
            "optimizer": copy.deepcopy(self.optimizer.state_dict()),
            "grad_steps": self.grad_steps,
            "rng_state": json.dumps(self.rng.bit_generator.state),
            "action_counts": torch.from_numpy(self.memory.action_counts.copy()),
            "replay_size": len(self.memory),
            "memory": self.memory.state_dict(frames=frames) if include_replay else None,
            "extra": json.dumps(extra or {}),
        }

    def load(self, path: str | Path) -> dict[str, Any]:
        """Restore a checkpoint written by `save` into this learner (same network geometry); returns
        the caller's `extra` state saved with it.

        Without a saved replay the current memory is kept as it is (usually empty; it refills).
        Raises CheckpointError if the file is missing, corrupt, or does not fit.
        """
        p = Path(path)
        if not p.is_file():
            raise CheckpointError(f"learner checkpoint {p} does not exist")
        if is_log(p):
            return self.load_log(CheckpointLog(p))
        try:
            state = torch.load(p, map_location="cpu", weights_only=True)
        except Exception as err:
            raise CheckpointError(f"learner checkpoint {p} is unreadable or corrupt: {err}") from err
        return self._restore(state, p)

    def load_log(self, ckpt: CheckpointLog) -> dict[str, Any]:
        """Restore the last checkpoint of an incremental checkpoint log (cloud.ckpt_log), frames included;
        `ckpt` is then ready to append the next one. CheckpointError if a record it needs is damaged."""
        try:
            state, runs = ckpt.read()
        except (LogError, OSError) as err:
            raise CheckpointError(f"learner checkpoint {ckpt.path}: {err}") from err
        extra = self._restore(state, ckpt.path)
        if state["memory"] is not None:
            restore_frames(self.memory, runs, int(state["keep_from"]))
        return extra

    def _restore(self, state: Any, p: Path) -> dict[str, Any]:
        if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(f"{p} is not a {CHECKPOINT_FORMAT} checkpoint")
        try:
            self.online.load_state_dict(state["online"], strict=True)
            self.target.load_state_dict(state["target"], strict=True)
            self.optimizer.load_state_dict(state["optimizer"])
            self.grad_steps = int(state["grad_steps"])
            rng_state = json.loads(state["rng_state"])
            if rng_state.get("bit_generator") != type(self.rng.bit_generator).__name__:
                raise ValueError(f"sampling rng is {rng_state.get('bit_generator')}, this learner's is "
                                 f"{type(self.rng.bit_generator).__name__}")
            self.rng.bit_generator.state = rng_state
            if state["memory"] is not None:
                self.memory.load_state_dict(state["memory"])
            extra: dict[str, Any] = json.loads(state.get("extra") or "{}")
        except (KeyError, ValueError, RuntimeError, TypeError) as err:
            raise CheckpointError(f"learner checkpoint {p} does not fit this learner: {err}") from err
        return extra


def write_checkpoint(state: dict[str, Any], path: str | Path) -> None:
    """`torch.save` a `Learner.snapshot` atomically: a temporary file in the same folder, fsync, os.replace
    (a crash mid-write leaves the previous checkpoint whole)."""
    p = Path(path)
    tmp = p.with_name(f".{p.name}.tmp-{os.getpid()}-{threading.get_ident()}")
    try:
        with open(tmp, "wb") as fh:
            torch.save(state, fh)  # straight to the file: a replay of 100k frames is ~3 GB, no second copy
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    finally:
        if tmp.exists():
            tmp.unlink()
