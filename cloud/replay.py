"""The DQN's replay memory: a FIFO of (o, j, rew, o') samples over a ring that stores each frame once.

numpy arrays, with torch only to checkpoint them (`state_dict`, torch weights_only safe).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from core.arrays import Float32Array, IntArray
from core.qnet import N_ACTIONS

REPLAY_FORMAT = "uavmec.replay/1"




class Batch(NamedTuple):
    """A uniform minibatch of B transitions (o_i, j_i, rew_i, o'_i)."""

    obs: Float32Array
    """(B, R, R) float32, o_i (already scaled by 1/Phi_u)."""
    actions: IntArray
    """(B,) int64, j_i."""
    rewards: Float32Array
    """(B,) float32, rew_i (bits / reward_scale_bits)."""
    next_obs: Float32Array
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
    Action shares rho_j (MODEL.md §1.9) are kept incrementally from per-action counts updated on every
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

    def frame(self, frame_id: int) -> Float32Array:
        """A stored frame (R, R), by id (a view; do not modify)."""
        ids = np.asarray([frame_id], dtype=np.int64)
        self._check_live(ids, "frame")
        out: Float32Array = self.frames[frame_id % self.frame_capacity]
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
        """Append N transitions by frame id (MODEL.md §1.9 step 6), oldest first out when full.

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
    def state_dict(self, *, frames: bool = True) -> dict[str, Any]:
        """Everything needed to rebuild this memory, as tensors and ints (torch weights_only safe).

        frames=False: all but the frames (5 MB at E = 100,000; the incremental checkpoint, cloud.ckpt_log, appends
        the frames stored since the last one and `load_state_dict` leaves the frame ring as it is)."""
        touched = min(self.next_frame_id, self.frame_capacity)
        return {
            "format": REPLAY_FORMAT,
            "capacity": self.capacity, "frame_capacity": self.frame_capacity,
            "obs_shape": list(self.obs_shape), "n_actions": self.n_actions,
            "frames": torch.from_numpy(self.frames[:touched].copy()) if frames else None,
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
        if state["frames"] is not None:  # else the caller puts them back (cloud.ckpt_log.restore_frames)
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
