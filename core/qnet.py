"""The DQN path planner's acting side: the network in numpy, exploration and epsilon-greedy (MODEL.md §1.9).

Pure numpy (agent processes need no torch; the learner trains the same network in torch,
`cloud.network.QNetwork`). One network is shared by all K UAVs and trained centrally; the engine
and the distributed agents act through `Policy`, whose weights come as RAW_FORMAT payloads.

Reproducibility (ARCHITECTURE.md §2):

* `select_actions` always consumes the same amount of its random stream (K uniforms, then K random
  actions), whatever the outcome, so an agent's stream stays in step with the engine's.
* `ActingNet` computes each sample with its own matrix products, so its Q-values do not depend on
  the batch size: the engine's batched call and an agent's single call agree bit for bit (torch's
  standard CPU kernels do not: they choose reduction orders by batch size).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import ArrayLike, NDArray

from core.arrays import Float32Array, IntArray
from core.config import Learning
from core.kinematics import N_ACTIONS

RAW_FORMAT = "uavmec.qnet.f32le/1"
"""Weight payload of broadcasts: every parameter in state_dict order (conv1.weight, conv1.bias, ...,
fc2.bias) as float32 little-endian, concatenated: no pickling, so it is fast and safe to receive."""


def conv_out(size: int, kernel: int, stride: int) -> int:
    return (size - kernel) // stride + 1


# (name, kernel, stride) of the Mnih CNN's convolutions, and its layer widths.
_CONVS = (("conv1", 8, 4), ("conv2", 4, 2), ("conv3", 3, 1))
_CHANNELS = (1, 32, 64, 64)
_HIDDEN = 512


def param_shapes(grid: int = 84, n_actions: int = N_ACTIONS) -> dict[str, tuple[int, ...]]:
    """Parameter names and shapes in state_dict order (the RAW_FORMAT payload's layout)."""
    size = grid
    shapes: dict[str, tuple[int, ...]] = {}
    for (name, k, s), c_in, c_out in zip(_CONVS, _CHANNELS[:-1], _CHANNELS[1:], strict=True):
        shapes[f"{name}.weight"] = (c_out, c_in, k, k)
        shapes[f"{name}.bias"] = (c_out,)
        size = conv_out(size, k, s)
    if size < 1:
        raise ValueError(f"grid {grid} is too small for the Mnih CNN (needs >= 36)")
    flat = _CHANNELS[-1] * size * size
    shapes.update({"fc1.weight": (_HIDDEN, flat), "fc1.bias": (_HIDDEN,),
                   "fc2.weight": (n_actions, _HIDDEN), "fc2.bias": (n_actions,)})
    return shapes


class ActingNet:
    """The Q-network's forward pass in numpy, for acting (MODEL.md §1.9 architecture).

    Every layer is one float32 matrix product per sample (im2col + matmul for the convolutions),
    so a sample's Q-values do not depend on the batch it is in: the engine's batched call over K
    UAVs and an agent's call for its own UAV agree bit for bit. `params` may be views of a weight
    payload or of the learner's live torch parameters (no copies).
    """

    def __init__(self, params: dict[str, NDArray[np.float32]], grid: int = 84) -> None:
        shapes = param_shapes(grid, int(params["fc2.bias"].shape[0]) if "fc2.bias" in params else N_ACTIONS)
        if list(params) != list(shapes) or any(params[k].shape != v for k, v in shapes.items()):
            raise ValueError("parameters do not match the Mnih CNN layout")
        self.params = params
        self.grid = grid

    @classmethod
    def from_payload(cls, payload: bytes | memoryview, grid: int = 84, n_actions: int = N_ACTIONS) -> ActingNet:
        """Views into a RAW_FORMAT payload; ValueError if its size or values do not fit."""
        flat = np.frombuffer(payload, dtype="<f4")
        shapes = param_shapes(grid, n_actions)
        total = sum(int(np.prod(s)) for s in shapes.values())
        if flat.size != total:
            raise ValueError(f"weight payload holds {flat.size} values, the network has {total}")
        # A float64 sum of float32 values is finite exactly when every value is (no overflow possible).
        if not math.isfinite(float(flat.sum(dtype=np.float64))):
            raise ValueError("weight payload has a non-finite value")
        params, i = {}, 0
        for name, shape in shapes.items():
            n = int(np.prod(shape))
            params[name] = flat[i:i + n].reshape(shape)
            i += n
        return cls(params, grid)

    def payload(self) -> bytes:
        """The RAW_FORMAT payload of these parameters."""
        return np.concatenate([p.astype("<f4", copy=False).ravel() for p in self.params.values()]).tobytes()

    def __call__(self, x: NDArray[np.float32]) -> NDArray[np.float32]:
        """(B, 1, grid, grid) float32 -> (B, n_actions) float32 Q-values."""
        p = self.params
        h = np.ascontiguousarray(x, dtype=np.float32)
        for name, k, s in _CONVS:
            h = np.maximum(_conv(h, p[f"{name}.weight"], p[f"{name}.bias"], k, s), np.float32(0))
        h = h.reshape(h.shape[0], -1, 1)  # (B, 3136, 1): W @ h per sample, W used in place (no transpose copy)
        h = np.maximum(np.matmul(p["fc1.weight"], h) + p["fc1.bias"][:, None], np.float32(0))
        out: NDArray[np.float32] = (np.matmul(p["fc2.weight"], h) + p["fc2.bias"][:, None])[:, :, 0]
        return out


def _conv(x: NDArray[np.float32], w: NDArray[np.float32], b: NDArray[np.float32], k: int,
          stride: int) -> NDArray[np.float32]:
    """Valid square convolution as im2col + one matmul per sample: (B, C, H, H) -> (B, O, h, h)."""
    batch, channels = x.shape[:2]
    win = sliding_window_view(x, (k, k), axis=(2, 3))[:, :, ::stride, ::stride]  # (B, C, h, h, k, k)
    out = win.shape[2]
    cols = np.ascontiguousarray(win.transpose(0, 1, 4, 5, 2, 3)).reshape(batch, channels * k * k, out * out)
    y = np.matmul(w.reshape(w.shape[0], -1), cols) + b[None, :, None]
    return y.reshape(batch, w.shape[0], out, out)


# ---------------------------------------------------------------------------------------------
# Exploration (MODEL.md §1.9, §2.2 "eps_x reset unit", §4 "Exploration and alpha")


def epsilon(step: int, cfg: Learning, slots_per_step: int) -> float:
    """eps_x(t_p): exploration rate at path step `step` (t_p >= 0, counted since the run began).

    eps_x(0) = eps_start, eps_x(t_p + 1) = eps_decay * eps_x(t_p), reset to eps_start at the first
    path step that starts at or after each multiple of `eps_reset_slots` system slots. With the
    defaults (300 slots, 5 slots per step) the reset comes every 60 path steps:
    eps_x(t_p) = 0.97 * 0.92 ** (t_p mod 60), so 0.035 after 40 steps and 0.0071 after 59.

    Pure function of the counter: a restarted process recomputes the same value.
    """
    if step < 0:
        raise ValueError(f"path step must be >= 0, got {step}")
    if slots_per_step < 1:
        raise ValueError(f"slots_per_step must be >= 1, got {slots_per_step}")
    start_slot = step * slots_per_step
    # Latest reset slot m*R at or before this step's first slot; the reset takes effect at the first
    # step starting at or after it, ceil(m*R / S). Equals step mod (R/S) when S divides R.
    last_reset_slot = (start_slot // cfg.eps_reset_slots) * cfg.eps_reset_slots
    reset_step = -(-last_reset_slot // slots_per_step)
    return float(cfg.eps_start * cfg.eps_decay ** (step - reset_step))


def select_actions(q_values: ArrayLike, eps: float, rng: np.random.Generator) -> IntArray:
    """Epsilon-greedy choice for K UAVs (MODEL.md §1.9, Alg. 1; §3 item 5).

    q_values: (K, A) Q-values. For each UAV k a fresh u_k ~ U[0, 1) is drawn; if u_k < eps the action
    is uniform on {0..A-1}, else argmax_a Q[k, a] (lowest index on ties).

    The stream is consumed in a fixed pattern, independent of eps and of the outcome: first
    `rng.random(K)`, then `rng.integers(0, A, K)`. A distributed agent with K = 1 and its own stream
    therefore stays in step with itself across processes. Returns (K,) int64.
    """
    q = np.asarray(q_values)
    if q.ndim != 2 or q.shape[1] < 1:
        raise ValueError(f"q_values must be (K, A), got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("q_values contain NaN or inf")
    k, n_actions = q.shape
    u = rng.random(k)
    random_actions = rng.integers(0, n_actions, size=k, dtype=np.int64)
    greedy = np.argmax(q, axis=1).astype(np.int64)
    return np.where(u < eps, random_actions, greedy).astype(np.int64)


# ---------------------------------------------------------------------------------------------
# Policy


class Decision(NamedTuple):
    """One path step's choice for K UAVs."""

    actions: IntArray
    """(K,) int64 action indices into Psi."""
    q_values: Float32Array
    """(K, A) float32 Q-values the greedy choice used."""
    epsilon: float
    """eps_x(t_p) used for this step."""


class Policy:
    """Acting side of the shared DQN: an ActingNet, the exploration schedule and the weights' version.

    The in-process engine holds one over the learner's live parameters; each distributed agent holds
    its own and replaces its net from broadcast payloads (`load_payload`).
    """

    def __init__(self, cfg: Learning, slots_per_step: int, net: ActingNet, version: int = 0) -> None:
        self.cfg = cfg
        self.slots_per_step = slots_per_step
        self.net = net
        self.version = version

    def _as_batch(self, obs: ArrayLike) -> NDArray[np.float32]:
        arr = np.ascontiguousarray(obs, dtype=np.float32)
        g = self.net.grid
        if arr.ndim == 3 and arr.shape[1:] == (g, g):
            arr = arr[:, None]
        if arr.ndim != 4 or arr.shape[1:] != (1, g, g):
            raise ValueError(f"observations must be (K, {g}, {g}) or (K, 1, {g}, {g}), got {arr.shape}")
        return arr

    def q_values(self, obs: ArrayLike) -> Float32Array:
        """Q(o_k, .; theta) for (K, grid, grid) float32 observations -> (K, A) float32 (batch-independent)."""
        return self.net(self._as_batch(obs))

    def decide(self, obs: ArrayLike, step: int, rng: np.random.Generator) -> Decision:
        """Epsilon-greedy actions at path step `step` (MODEL.md §1.9 steps 1-2), with what they used."""
        eps = epsilon(step, self.cfg, self.slots_per_step)
        q = self.q_values(obs)
        return Decision(actions=select_actions(q, eps, rng), q_values=q, epsilon=eps)

    def act(self, obs: ArrayLike, step: int, rng: np.random.Generator) -> IntArray:
        """(K, grid, grid) float32 observations at path step `step` -> (K,) int64 actions."""
        return self.decide(obs, step, rng).actions

    def load_payload(self, payload: bytes | memoryview, version: int) -> None:
        """Adopt broadcast weights (RAW_FORMAT) of a version; ValueError (and no change) if they do not fit."""
        self.net = ActingNet.from_payload(payload, self.net.grid, N_ACTIONS)
        self.version = int(version)
