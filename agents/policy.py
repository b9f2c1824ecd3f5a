"""The DQN path planner's policy: Q-network, exploration schedule and epsilon-greedy choice (SPEC §1.9).

Pure library code (torch + numpy, no transport, no files). One network is shared by all K UAVs and
trained centrally by `cloud.learner.Learner`; the in-process engine and the distributed agents both
act through `Policy`, which can receive versioned weights as bytes (`weights_bytes` /
`load_weights_bytes`).

Reproducibility notes (DESIGN.md §2):

* `select_actions` always consumes the same amount of its random stream (K uniforms, then K random
  actions), whatever the outcome, so an agent's stream stays in step with the engine's.
* The standard forward pass is **not** bitwise equal between batch sizes on CPU (oneDNN's
  convolution and MKL's GEMM vs GEMV pick different reduction orders by batch size; differences
  ~1e-8 on Q-values of O(0.1)), which could flip a near-tied argmax between the batched engine and
  a distributed agent that infers alone. Acting therefore uses `QNetwork.act_forward`: native
  convolutions (oneDNN off) and the fully connected layers as one matrix-vector product per sample
  (`bmm`), so each sample's Q-values are computed the same way whatever the batch: batched over K
  in the engine, bitwise equal to each agent's batch-1 call. Training uses the fast standard pass.
"""

from __future__ import annotations

import io
import math
from typing import NamedTuple

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from torch import nn

from uavmec.config import Learning

N_ACTIONS = 9
"""|Psi|: headings m*pi/4, m = 0..7, plus hover (index 8) (SPEC §1.3)."""

WEIGHTS_FORMAT = "uavmec.qnet/1"
"""Tag inside every weight blob; bumped when the payload layout changes."""

FloatArray = NDArray[np.float32]
IntArray = NDArray[np.int64]


def configure_torch(threads: int = 1, *, deterministic: bool = True) -> None:
    """Process-level torch setup for agents and workers: `threads` intra-op threads (DESIGN.md §5).

    With `deterministic`, asks torch for deterministic kernels (`warn_only`, so an op without one
    warns instead of failing; on CPU this costs nothing measurable). This is the process's choice,
    so the library never calls it on its own.
    """
    torch.set_num_threads(threads)
    try:
        torch.set_num_interop_threads(threads)
    except RuntimeError:
        # Only settable once, before any inter-op parallel work has started; keep what is there.
        pass
    if deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)


def _generator(seed: int | torch.Generator) -> torch.Generator:
    if isinstance(seed, torch.Generator):
        return seed
    return torch.Generator().manual_seed(int(seed))


def _conv_out(size: int, kernel: int, stride: int) -> int:
    return (size - kernel) // stride + 1


class QNetwork(nn.Module):
    """The Mnih 2015 CNN of SPEC §1.9: Q(o, .; theta) for one observation map.

    Conv(1->32, 8x8, s4) -> ReLU -> Conv(32->64, 4x4, s2) -> ReLU -> Conv(64->64, 3x3, s1) -> ReLU
    -> FC(3136->512) -> ReLU -> FC(512->9). Spatial sizes 84 -> 20 -> 9 -> 7; 1,682,601 parameters
    at `grid = 84`.

    Input: (B, 1, grid, grid) float32, the observation O / Phi_u (SPEC §1.7). Output: (B, n_actions)
    float32 Q-values (discounted return in reward units, bits / 1e6).

    Initialisation is PyTorch's default (Kaiming-uniform weights with a = sqrt(5), biases
    U(-1/sqrt(fan_in), 1/sqrt(fan_in))), drawn from `seed` (an int or a torch.Generator) and never
    from torch's global generator, so construction is deterministic and has no side effects.
    """

    def __init__(self, seed: int | torch.Generator = 0, *, grid: int = 84,
                 n_actions: int = N_ACTIONS) -> None:
        super().__init__()
        s1 = _conv_out(grid, 8, 4)
        s2 = _conv_out(s1, 4, 2)
        s3 = _conv_out(s2, 3, 1)
        if s3 < 1:
            raise ValueError(f"grid {grid} is too small for the Mnih CNN (needs >= 36)")
        self.grid = grid
        self.n_actions = n_actions
        self.flat_features = 64 * s3 * s3
        # Built on the meta device (no memory, no global-RNG draws), then materialised and initialised
        # from our own generator.
        meta = torch.device("meta")
        self.conv1 = nn.Conv2d(1, 32, 8, stride=4, device=meta)
        self.conv2 = nn.Conv2d(32, 64, 4, stride=2, device=meta)
        self.conv3 = nn.Conv2d(64, 64, 3, stride=1, device=meta)
        self.fc1 = nn.Linear(self.flat_features, 512, device=meta)
        self.fc2 = nn.Linear(512, n_actions, device=meta)
        self.to_empty(device=torch.device("cpu"))
        self.reset_parameters(seed)

    def reset_parameters(self, seed: int | torch.Generator = 0) -> None:
        """Re-draw every parameter with PyTorch's default layer init from `seed`, layer by layer."""
        gen = _generator(seed)
        layers: tuple[nn.Conv2d | nn.Linear, ...] = (self.conv1, self.conv2, self.conv3, self.fc1, self.fc2)
        with torch.no_grad():
            for layer in layers:
                nn.init.kaiming_uniform_(layer.weight, a=math.sqrt(5), generator=gen)
                fan_in = layer.weight[0].numel()
                bound = 1.0 / math.sqrt(fan_in)
                bias = layer.bias
                assert bias is not None
                bias.uniform_(-bound, bound, generator=gen)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 1, grid, grid) float32 -> (B, n_actions) float32."""
        h = torch.relu(self.conv1(x))
        h = torch.relu(self.conv2(h))
        h = torch.relu(self.conv3(h))
        h = torch.relu(self.fc1(h.flatten(1)))
        out: torch.Tensor = self.fc2(h)
        return out


    def act_forward(self, x: torch.Tensor) -> torch.Tensor:
        """Inference whose per-sample result does not depend on the batch size (module docstring).

        Every layer is one matrix product per sample (`unfold` + `bmm` for the convolutions, `bmm`
        for the fully connected layers), so sample i's arithmetic is the same in a batch of 1 or of
        K. Same function as `forward` (equal to ~1e-7), about 2-3x its CPU time at batch 9.
        """
        h = torch.relu(_conv_per_sample(x, self.conv1))
        h = torch.relu(_conv_per_sample(h, self.conv2))
        h = torch.relu(_conv_per_sample(h, self.conv3)).flatten(1)
        h = torch.relu(_linear_per_sample(h, self.fc1))
        return _linear_per_sample(h, self.fc2)


def _conv_per_sample(x: torch.Tensor, layer: nn.Conv2d) -> torch.Tensor:
    """Square conv without padding as im2col + one GEMM per sample."""
    b, _, size, _ = x.shape
    k, stride = layer.kernel_size[0], layer.stride[0]
    out = _conv_out(size, k, stride)
    cols = torch.nn.functional.unfold(x, k, stride=stride)  # (B, C*k*k, out*out)
    weight = layer.weight.reshape(layer.out_channels, -1).expand(b, -1, -1)
    bias = layer.bias
    assert bias is not None
    return (torch.bmm(weight, cols) + bias[None, :, None]).reshape(b, layer.out_channels, out, out)


def _linear_per_sample(x: torch.Tensor, layer: nn.Linear) -> torch.Tensor:
    """x W^T + b as one matrix-vector product per sample."""
    b = x.shape[0]
    return torch.bmm(x[:, None, :], layer.weight.t().expand(b, -1, -1))[:, 0] + layer.bias


def parameter_count(net: nn.Module) -> int:
    """Number of scalar parameters (1,682,601 for the default QNetwork)."""
    return sum(p.numel() for p in net.parameters())


# ---------------------------------------------------------------------------------------------
# Exploration (SPEC §1.9, §2.2 "eps_x reset unit", §4 "Exploration and alpha")


def epsilon(step: int, cfg: Learning, slots_per_step: int) -> float:
    """eps_x(t_p): exploration rate at path step `step` (t_p >= 0, counted since the run began).

    eps_x(0) = eps_start, eps_x(t_p + 1) = eps_decay * eps_x(t_p), reset to eps_start at the first
    path step that starts at or after each multiple of `eps_reset_slots` system slots. With the
    defaults (300 slots, 5 slots per step) the reset comes every 60 path steps:
    eps_x(t_p) = 0.97 * 0.92 ** (t_p mod 60), so 0.035 after 40 steps and 0.0065 after 59.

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


def select_actions(q_values: ArrayLike | torch.Tensor, eps: float, rng: np.random.Generator) -> IntArray:
    """Epsilon-greedy choice for K UAVs (SPEC §1.9, Alg. 1; §3 item 5).

    q_values: (K, A) Q-values. For each UAV k a fresh u_k ~ U[0, 1) is drawn; if u_k < eps the action
    is uniform on {0..A-1}, else argmax_a Q[k, a] (lowest index on ties).

    The stream is consumed in a fixed pattern, independent of eps and of the outcome: first
    `rng.random(K)`, then `rng.integers(0, A, K)`. A distributed agent with K = 1 and its own stream
    therefore stays in step with itself across processes. Returns (K,) int64.
    """
    q = q_values.detach().cpu().numpy() if isinstance(q_values, torch.Tensor) else np.asarray(q_values)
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
# Weight blobs


class WeightsBlob(NamedTuple):
    """A decoded weight broadcast."""

    state_dict: dict[str, torch.Tensor]
    version: int
    """Monotone counter of the sender (the learner uses its gradient-step count)."""


def encode_weights(state_dict: dict[str, torch.Tensor], version: int) -> bytes:
    """Serialise a QNetwork state dict and its version (torch.save; about 6.7 MB for the default net)."""
    buf = io.BytesIO()
    payload = {"format": WEIGHTS_FORMAT, "version": int(version),
               "state_dict": {k: v.detach().cpu().clone() for k, v in state_dict.items()}}
    torch.save(payload, buf)
    return buf.getvalue()


def decode_weights(data: bytes) -> WeightsBlob:
    """Inverse of `encode_weights`; raises ValueError on anything that is not such a blob."""
    try:
        payload = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several unpickling error types
        raise ValueError(f"not a weight blob: {err}") from err
    if not isinstance(payload, dict) or payload.get("format") != WEIGHTS_FORMAT:
        raise ValueError(f"not a {WEIGHTS_FORMAT} weight blob")
    return WeightsBlob(state_dict=payload["state_dict"], version=int(payload["version"]))


RAW_FORMAT = "uavmec.qnet.f32le/1"
"""Weight payload for broadcasts: every state_dict tensor, in state_dict order, as float32 little-endian,
concatenated (no pickling: fast to build and to load, and safe to receive)."""


def weights_payload(net: nn.Module) -> bytes:
    """The network's parameters as a RAW_FORMAT payload (6.7 MB for the default QNetwork)."""
    parts = [t.detach().cpu().numpy().astype("<f4", copy=False).ravel() for t in net.state_dict().values()]
    return np.concatenate(parts).tobytes()


def load_weights_payload(net: nn.Module, payload: bytes) -> None:
    """Copy a RAW_FORMAT payload into `net`; ValueError if its size does not fit the architecture."""
    flat = np.frombuffer(payload, dtype="<f4")
    sd = net.state_dict()
    total = sum(t.numel() for t in sd.values())
    if flat.size != total:
        raise ValueError(f"weight payload holds {flat.size} values, the network has {total}")
    if not np.all(np.isfinite(flat)):
        raise ValueError("weight payload has a non-finite value")
    out, i = {}, 0
    for name, t in sd.items():
        out[name] = torch.from_numpy(flat[i:i + t.numel()].copy()).reshape(t.shape)
        i += t.numel()
    net.load_state_dict(out, strict=True)


# ---------------------------------------------------------------------------------------------
# Policy


class Decision(NamedTuple):
    """One path step's choice for K UAVs."""

    actions: IntArray
    """(K,) int64 action indices into Psi."""
    q_values: FloatArray
    """(K, A) float32 Q-values the greedy choice used."""
    epsilon: float
    """eps_x(t_p) used for this step."""


class Policy:
    """Acting side of the shared DQN: a QNetwork, the exploration schedule and versioned weights.

    The in-process engine holds one Policy (usually around the learner's online net, `net=`); each
    distributed agent holds its own and refreshes it from broadcast weight blobs.
    """

    def __init__(self, cfg: Learning, slots_per_step: int, *, net: QNetwork | None = None,
                 seed: int | torch.Generator = 0, version: int = 0) -> None:
        self.cfg = cfg
        self.slots_per_step = slots_per_step
        self.net = net if net is not None else QNetwork(seed, grid=cfg.grid)
        self.version = version

    # -- inference ------------------------------------------------------------------------------
    def _as_batch(self, obs: ArrayLike) -> torch.Tensor:
        arr = np.ascontiguousarray(obs, dtype=np.float32)
        g = self.net.grid
        if arr.ndim == 3 and arr.shape[1:] == (g, g):
            arr = arr[:, None]
        if arr.ndim != 4 or arr.shape[1:] != (1, g, g):
            raise ValueError(f"observations must be (K, {g}, {g}) or (K, 1, {g}, {g}), got {arr.shape}")
        return torch.from_numpy(arr)

    def q_values(self, obs: ArrayLike) -> FloatArray:
        """Q(o_k, .; theta) for (K, grid, grid) float32 observations -> (K, A) float32.

        Batched, and bitwise equal to K batch-1 calls (`QNetwork.act_forward`).
        """
        x = self._as_batch(obs)
        was_training = self.net.training
        self.net.eval()
        try:
            with torch.no_grad():
                q = self.net.act_forward(x)
        finally:
            self.net.train(was_training)
        out: FloatArray = q.numpy().astype(np.float32, copy=False)
        return out

    def decide(self, obs: ArrayLike, step: int, rng: np.random.Generator) -> Decision:
        """Epsilon-greedy actions at path step `step` (SPEC §1.9 steps 1-2), with what they used."""
        eps = epsilon(step, self.cfg, self.slots_per_step)
        q = self.q_values(obs)
        return Decision(actions=select_actions(q, eps, rng), q_values=q, epsilon=eps)

    def act(self, obs: ArrayLike, step: int, rng: np.random.Generator) -> IntArray:
        """(K, grid, grid) float32 observations at path step `step` -> (K,) int64 actions."""
        return self.decide(obs, step, rng).actions

    # -- weights --------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, torch.Tensor]:
        """The network's parameters (tensors shared with the live net)."""
        return self.net.state_dict()

    def load_state_dict(self, state_dict: dict[str, torch.Tensor], version: int | None = None) -> None:
        """Replace the network's parameters (strict: every key, every shape); optionally set the version."""
        self.net.load_state_dict(state_dict, strict=True)
        if version is not None:
            self.version = int(version)

    def weights_bytes(self) -> bytes:
        """The current weights and version as one blob (what the cloud broadcasts)."""
        return encode_weights(self.net.state_dict(), self.version)

    def load_weights_bytes(self, data: bytes) -> int:
        """Load a blob from `weights_bytes` / `Learner.weights_bytes`; returns (and adopts) its version.

        No ordering check: an agent that may see blobs out of order compares versions itself.
        """
        blob = decode_weights(data)
        self.load_state_dict(blob.state_dict, version=blob.version)
        return blob.version

    @classmethod
    def from_weights_bytes(cls, data: bytes, cfg: Learning, slots_per_step: int) -> Policy:
        """A new Policy holding the weights and version of a blob."""
        policy = cls(cfg, slots_per_step)
        policy.load_weights_bytes(data)
        return policy
