"""The Q-network in torch, for training (the central learner) (MODEL.md §1.9).

Acting happens in numpy (`core.qnet.ActingNet`), so agent processes need no torch; the two
compute the same function, and `acting_params` hands the learner's live parameters to the acting
side without copying.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from core.qnet import N_ACTIONS, RAW_FORMAT, conv_out, param_shapes

__all__ = ["RAW_FORMAT", "QNetwork", "acting_params", "configure_torch", "parameter_count", "weights_payload"]


def configure_torch(threads: int = 1, *, deterministic: bool = True) -> None:
    """Process-level torch setup for agents and workers: `threads` intra-op threads (ARCHITECTURE.md §5).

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



class QNetwork(nn.Module):
    """The Mnih 2015 CNN of MODEL.md §1.9: Q(o, .; theta) for one observation map.

    Conv(1->32, 8x8, s4) -> ReLU -> Conv(32->64, 4x4, s2) -> ReLU -> Conv(64->64, 3x3, s1) -> ReLU
    -> FC(3136->512) -> ReLU -> FC(512->9). Spatial sizes 84 -> 20 -> 9 -> 7; 1,682,601 parameters
    at `grid = 84`.

    Input: (B, 1, grid, grid) float32, the observation O / Phi_u (MODEL.md §1.7). Output: (B, n_actions)
    float32 Q-values (discounted return in reward units, bits / 1e6).

    Initialisation is PyTorch's default (Kaiming-uniform weights with a = sqrt(5), biases
    U(-1/sqrt(fan_in), 1/sqrt(fan_in))), drawn from `seed` (an int or a torch.Generator) and never
    from torch's global generator, so construction is deterministic and has no side effects.
    """

    def __init__(self, seed: int | torch.Generator = 0, *, grid: int = 84,
                 n_actions: int = N_ACTIONS) -> None:
        super().__init__()
        s1 = conv_out(grid, 8, 4)
        s2 = conv_out(s1, 4, 2)
        s3 = conv_out(s2, 3, 1)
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


def parameter_count(net: nn.Module) -> int:
    """Number of scalar parameters (1,682,601 for the default QNetwork)."""
    return sum(p.numel() for p in net.parameters())




def weights_payload(net: nn.Module) -> bytes:
    """The network's parameters as a RAW_FORMAT payload (6.7 MB for the default QNetwork)."""
    parts = [t.detach().cpu().numpy().astype("<f4", copy=False).ravel() for t in net.state_dict().values()]
    return np.concatenate(parts).tobytes()


def acting_params(net: QNetwork) -> dict[str, NDArray[np.float32]]:
    """numpy views of the live parameters (no copy: they follow every optimiser step)."""
    sd = net.state_dict()
    if list(sd) != list(param_shapes(net.grid, net.n_actions)):
        raise ValueError("network layout does not match the acting network's")
    return {k: v.detach().numpy() for k, v in sd.items()}
