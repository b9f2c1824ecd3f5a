"""Central DQN learner: replay memory, alpha balance and the trainer (SPEC §1.9, Alg. 1; §2.2).

Pure library code: numpy + torch, no transport; the only I/O is checkpoint files (`Learner.save` /
`Learner.load`). One network is shared by all UAVs; every UAV's transitions go into one replay.

Per path step the caller (engine or cloud service) does Alg. 1 steps 6-8:

    next_ids = learner.memory.push_transitions(obs, actions, rewards, next_obs, obs_ids=prev_next_ids)
    stats = learner.train_step(alpha_step=t_p + 1)       # None until the replay holds `warmup` samples

where `prev_next_ids` is what the previous call returned (the o'_k of step t_p - 1 is o_k of step
t_p), so each observation frame is stored once.

The counter inside alpha. SPEC §1.9 writes `n` (gradient steps since the start); SPEC §2.2 settles on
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
from numpy.typing import ArrayLike, NDArray

from agents.policy import N_ACTIONS
from cloud.network import QNetwork, weights_payload
from uavmec.config import Learning

CHECKPOINT_FORMAT = "uavmec.learner/1"
REPLAY_FORMAT = "uavmec.replay/1"

FloatArray = NDArray[np.float32]
IntArray = NDArray[np.int64]


class CheckpointError(RuntimeError):
    """A learner checkpoint is missing, unreadable, corrupt or does not fit this learner."""


# ---------------------------------------------------------------------------------------------
# Replay memory


class Batch(NamedTuple):
    """A uniform minibatch of B transitions (o_i, j_i, rew_i, o'_i)."""

    obs: FloatArray
    """(B, R, R) float32, o_i (already scaled by 1/Phi_u)."""
    actions: IntArray
    """(B,) int64, j_i."""
    rewards: FloatArray
    """(B,) float32, rew_i (bits / reward_scale_bits)."""
    next_obs: FloatArray
    """(B, R, R) float32, o'_i."""
    positions: IntArray
    """(B,) int64 slots in the sample ring (for debugging and tests)."""


class ReplayMemory:
    """FIFO replay of capacity E samples over a frame ring that stores each observation once.

    Storage: a frame ring `frames` (F, R, R) float32 of observation maps, each with a global id
    (0, 1, 2, ... in insertion order), and a sample ring (E,) of (obs id, action, reward, next-obs id).
    A transition whose o' is the next step's o shares that frame, so a chained run of K UAVs stores
    about one frame per sample (28 KB at R = 84) instead of two.

    Frames are reference-counted by live samples. When a new frame needs a slot that is still in use,
    the oldest samples are dropped until it is free, so no sample ever points at an overwritten
    frame. The default F = E + 1024 fits chained use with up to 1024 UAVs without dropping anything
    early; a caller that never shares frames should pass frame_capacity = 2 E.

    Arrays are allocated with np.zeros (calloc), so pages never written cost no resident memory.
    Action shares rho_j (SPEC §1.9) are kept incrementally from per-action counts updated on every
    insert and every eviction.
    """

    def __init__(self, capacity: int, obs_shape: tuple[int, int] = (84, 84), *,
                 frame_capacity: int | None = None, n_actions: int = N_ACTIONS) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        fcap = capacity + 1024 if frame_capacity is None else frame_capacity
        if fcap < 2:
            raise ValueError(f"frame_capacity must be >= 2, got {fcap}")
        self.capacity = capacity
        self.frame_capacity = fcap
        self.obs_shape = (int(obs_shape[0]), int(obs_shape[1]))
        self.n_actions = n_actions
        self.frames = np.zeros((fcap, *self.obs_shape), dtype=np.float32)
        self.frame_ids = np.full(fcap, -1, dtype=np.int64)
        self.frame_refs = np.zeros(fcap, dtype=np.int64)
        self.next_frame_id = 0
        self.obs_ids = np.zeros(capacity, dtype=np.int64)
        self.next_ids = np.zeros(capacity, dtype=np.int64)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.rewards = np.zeros(capacity, dtype=np.float64)
        self.head = 0
        """Ring slot the next sample goes to."""
        self.size = 0
        self.total_pushed = 0
        self.action_counts = np.zeros(n_actions, dtype=np.int64)

    def __len__(self) -> int:
        return self.size

    @property
    def nbytes(self) -> int:
        """Bytes reserved by every array (virtual: untouched pages are not resident)."""
        arrays = (self.frames, self.frame_ids, self.frame_refs, self.obs_ids, self.next_ids,
                  self.actions, self.rewards, self.action_counts)
        return int(sum(a.nbytes for a in arrays))

    @property
    def frames_stored(self) -> int:
        """Frames ever written (each costs frame_nbytes once its page is touched)."""
        return self.next_frame_id

    @property
    def frame_nbytes(self) -> int:
        """Bytes of one stored observation frame (28,224 at 84 x 84 float32)."""
        return int(self.frames[0].nbytes)

    # -- rho -----------------------------------------------------------------------------------
    def action_shares(self) -> NDArray[np.float64]:
        """rho_j, (A,) float64: share of the current samples whose action is j; 1/A when empty."""
        if self.size == 0:
            return np.full(self.n_actions, 1.0 / self.n_actions)
        out: NDArray[np.float64] = self.action_counts / float(self.size)
        return out

    # -- frames --------------------------------------------------------------------------------
    def add_frames(self, frames: ArrayLike) -> IntArray:
        """Store N observation frames (N, R, R) (copied as float32); returns their (N,) int64 ids."""
        arr = np.asarray(frames, dtype=np.float32)
        if arr.ndim != 3 or arr.shape[1:] != self.obs_shape:
            raise ValueError(f"frames must be (N, {self.obs_shape[0]}, {self.obs_shape[1]}), got {arr.shape}")
        n = arr.shape[0]
        if n > self.frame_capacity:
            raise ValueError(f"{n} frames do not fit a frame ring of {self.frame_capacity}")
        ids = np.arange(self.next_frame_id, self.next_frame_id + n, dtype=np.int64)
        slots = ids % self.frame_capacity
        if np.any(self.frame_refs[slots] > 0):
            for slot in slots:
                # The frame in this slot is still used: drop the oldest samples until it is free.
                while self.frame_refs[slot] > 0:
                    self._evict_oldest(1)
        self.frames[slots] = arr
        self.frame_ids[slots] = ids
        self.next_frame_id += n
        return ids

    def _check_live(self, ids: IntArray, what: str) -> None:
        if ids.size == 0:
            return
        if ids.min() < 0 or ids.max() >= self.next_frame_id:
            raise ValueError(f"{what}: unknown frame id")
        if not np.array_equal(self.frame_ids[ids % self.frame_capacity], ids):
            raise ValueError(f"{what}: frame id no longer stored (overwritten in the frame ring)")

    def frame(self, frame_id: int) -> FloatArray:
        """A stored frame (R, R), by id (a view; do not modify)."""
        ids = np.asarray([frame_id], dtype=np.int64)
        self._check_live(ids, "frame")
        out: FloatArray = self.frames[frame_id % self.frame_capacity]
        return out

    # -- samples -------------------------------------------------------------------------------
    def _evict_oldest(self, count: int) -> None:
        count = min(count, self.size)
        if count <= 0:
            return
        pos = (self.head - self.size + np.arange(count)) % self.capacity
        np.subtract.at(self.frame_refs, self.obs_ids[pos] % self.frame_capacity, 1)
        np.subtract.at(self.frame_refs, self.next_ids[pos] % self.frame_capacity, 1)
        self.action_counts -= np.bincount(self.actions[pos], minlength=self.n_actions)
        self.size -= count

    def push(self, obs_ids: ArrayLike, actions: ArrayLike, rewards: ArrayLike,
             next_obs_ids: ArrayLike) -> None:
        """Append N transitions by frame id (SPEC §1.9 step 6), oldest first out when full.

        obs_ids, next_obs_ids: (N,) ids from `add_frames`; actions (N,) in 0..A-1; rewards (N,) finite.
        If N > E only the last E are kept (all N count in `total_pushed`).
        """
        o = np.asarray(obs_ids, dtype=np.int64).reshape(-1)
        nxt = np.asarray(next_obs_ids, dtype=np.int64).reshape(-1)
        a = np.asarray(actions).reshape(-1)
        r = np.asarray(rewards, dtype=np.float64).reshape(-1)
        n = o.shape[0]
        if not (nxt.shape[0] == a.shape[0] == r.shape[0] == n):
            raise ValueError(f"push: lengths differ: obs {n}, actions {a.shape[0]}, rewards {r.shape[0]}, "
                             f"next_obs {nxt.shape[0]}")
        if not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"push: actions must be integers, got {a.dtype}")
        a = a.astype(np.int64)
        if n and (a.min() < 0 or a.max() >= self.n_actions):
            raise ValueError(f"push: actions must be in 0..{self.n_actions - 1}")
        if not np.all(np.isfinite(r)):
            raise ValueError("push: rewards must be finite")
        self._check_live(o, "push obs_ids")
        self._check_live(nxt, "push next_obs_ids")
        self.total_pushed += n
        if n > self.capacity:
            o, a, r, nxt = o[-self.capacity:], a[-self.capacity:], r[-self.capacity:], nxt[-self.capacity:]
            n = self.capacity
        self._evict_oldest(self.size + n - self.capacity)
        pos = (self.head + np.arange(n)) % self.capacity
        self.obs_ids[pos] = o
        self.next_ids[pos] = nxt
        self.actions[pos] = a
        self.rewards[pos] = r
        np.add.at(self.frame_refs, o % self.frame_capacity, 1)
        np.add.at(self.frame_refs, nxt % self.frame_capacity, 1)
        self.action_counts += np.bincount(a, minlength=self.n_actions)
        self.head = int((self.head + n) % self.capacity)
        self.size += n

    def push_transitions(self, obs: ArrayLike | None, actions: ArrayLike, rewards: ArrayLike,
                         next_obs: ArrayLike, *, obs_ids: ArrayLike | None = None) -> IntArray:
        """Append K transitions (o_k, j_k, rew_k, o'_k) given as arrays; returns the ids of next_obs.

        obs: (K, R, R), stored as new frames, or None with `obs_ids` given: the ids returned by the
        previous call, when this step's o_k is the previous step's o'_k (no copy). next_obs: (K, R, R),
        always stored. Pass the returned ids as `obs_ids` next step.
        """
        if obs_ids is None:
            if obs is None:
                raise ValueError("push_transitions: give obs or obs_ids")
            o_ids = self.add_frames(obs)
        else:
            o_ids = np.asarray(obs_ids, dtype=np.int64).reshape(-1)
        n_ids = self.add_frames(next_obs)
        self.push(o_ids, actions, rewards, n_ids)
        return n_ids

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """B samples drawn uniformly with replacement from the current samples: one rng.integers call."""
        if self.size == 0:
            raise ValueError("sample: replay memory is empty")
        k = rng.integers(0, self.size, size=batch_size, dtype=np.int64)
        pos = (self.head - self.size + k) % self.capacity
        return Batch(
            obs=self.frames[self.obs_ids[pos] % self.frame_capacity],
            actions=self.actions[pos].copy(),
            rewards=self.rewards[pos].astype(np.float32),
            next_obs=self.frames[self.next_ids[pos] % self.frame_capacity],
            positions=pos,
        )

    # -- checkpoint ----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to rebuild this memory, as tensors and ints (torch weights_only safe)."""
        touched = min(self.next_frame_id, self.frame_capacity)
        return {
            "format": REPLAY_FORMAT,
            "capacity": self.capacity, "frame_capacity": self.frame_capacity,
            "obs_shape": list(self.obs_shape), "n_actions": self.n_actions,
            "frames": torch.from_numpy(self.frames[:touched].copy()),
            "frame_ids": torch.from_numpy(self.frame_ids.copy()),
            "frame_refs": torch.from_numpy(self.frame_refs.copy()),
            "next_frame_id": self.next_frame_id,
            "obs_ids": torch.from_numpy(self.obs_ids.copy()),
            "next_ids": torch.from_numpy(self.next_ids.copy()),
            "actions": torch.from_numpy(self.actions.copy()),
            "rewards": torch.from_numpy(self.rewards.copy()),
            "head": self.head, "size": self.size, "total_pushed": self.total_pushed,
            "action_counts": torch.from_numpy(self.action_counts.copy()),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from `state_dict`; the geometry (capacities, shape, actions) must match."""
        if state.get("format") != REPLAY_FORMAT:
            raise ValueError("not a replay-memory state")
        geometry = (state["capacity"], state["frame_capacity"], tuple(state["obs_shape"]), state["n_actions"])
        mine = (self.capacity, self.frame_capacity, self.obs_shape, self.n_actions)
        if geometry != mine:
            raise ValueError(f"replay geometry {geometry} does not match this memory's {mine}")
        frames = state["frames"].numpy()
        self.frames[: frames.shape[0]] = frames
        self.frame_ids[:] = state["frame_ids"].numpy()
        self.frame_refs[:] = state["frame_refs"].numpy()
        self.next_frame_id = int(state["next_frame_id"])
        self.obs_ids[:] = state["obs_ids"].numpy()
        self.next_ids[:] = state["next_ids"].numpy()
        self.actions[:] = state["actions"].numpy()
        self.rewards[:] = state["rewards"].numpy()
        self.head, self.size = int(state["head"]), int(state["size"])
        self.total_pushed = int(state["total_pushed"])
        self.action_counts[:] = state["action_counts"].numpy()


# ---------------------------------------------------------------------------------------------
# Alpha balance and TD targets (pure)


def alpha_rates(rho_taken: ArrayLike | torch.Tensor, alpha_step: int, alpha_max: float,
                balance: bool = True) -> torch.Tensor:
    """alpha_i = min(alpha_max, 1 / (rho_{j_i} sqrt(t))), (B,) float32 (SPEC §1.9, §2.2).

    rho_taken: (B,) share of each sample's action in the replay (> 0 for any sampled action).
    alpha_step: the counter t >= 1 (path step t_p by SPEC §2.2, or the gradient step n).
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
    alpha (B,). Every input is detached, so y carries no gradient (SPEC §1.9). No terminal states
    (continuing task, SPEC §1.8, §2.2). Returns (B,) in the dtype of q_taken.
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
        """True once the replay holds max(warmup, batch_size) samples (SPEC §2.2 warm-up)."""
        return len(self.memory) >= max(self.cfg.warmup, self.cfg.batch_size)

    def sync_target(self) -> None:
        """theta^- <- theta (SPEC §1.9 step 8)."""
        self.target.load_state_dict(self.online.state_dict())

    def train_step(self, alpha_step: int | None = None) -> TrainStats | None:
        """One gradient step on a uniform minibatch (SPEC §1.9 steps 7-8); None during warm-up.

        alpha_step: counter t inside alpha; the engine passes the path-step counter t_p >= 1 (SPEC §2.2);
        default: this step's gradient-step counter n (SPEC §1.9). After the step n += 1 and, when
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

    def snapshot(self, *, include_replay: bool = False, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        """The checkpoint's contents as copies, so another thread may write them while this learner
        trains on (`write_checkpoint`)."""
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
            "memory": self.memory.state_dict() if include_replay else None,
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
        try:
            state = torch.load(p, map_location="cpu", weights_only=True)
        except Exception as err:
            raise CheckpointError(f"learner checkpoint {p} is unreadable or corrupt: {err}") from err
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
