"""Central learner of the learned coverage planner (`--policy learned`): shared weights, replay, target net.

One small per-action network (core.coverage.ScoringNet: score = prior . f + MLP(f)) is shared by every
UAV and trained here in torch; agents act with the numpy copy. Training is DQN-shaped: every UAV's
transitions go into one replay, a minibatch per path step, Adam, Huber loss, a target network synced
every `sync` steps, and n-step returns:

    y = sum_{i<n} g^i r_{t+i} + [bootstrap] g^n Q(s_{t+n}, argmax_a Q(s_{t+n}, a); theta^-)

The reward r is the difference reward `core.coverage.sole_removal`: the staleness a UAV removed from
sensors no other UAV covers (bits-collected rewards barely depend on the action, and a UAV's own
removal rewards taking sensors from its neighbours). The network is a dueling one while it trains:
Q(s, a) = V(mean and std over actions of f) + (score(s, a) - mean_a score(s, a)); agents need only the
scores (argmax), so V stays here.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from itertools import pairwise
from typing import cast

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from core.coverage import CORRECTION_BOUND, N_FEATURES, PRIOR_WEIGHTS, ScoringNet
from core.kinematics import N_ACTIONS


@dataclass(frozen=True)
class CoverageTraining:
    """Hyper-parameters of the learned planner's training (lab-chosen, docs/planner.md)."""

    hidden: tuple[int, ...] = (64, 64)
    learning_rate: float = 3e-4
    batch_size: int = 128
    replay_size: int = 200_000
    warmup: int = 1000
    sync: int = 250
    discount: float = 0.9
    n_step: int = 20
    bootstrap: bool = False
    eps_start: float = 0.2
    eps_end: float = 0.02
    eps_steps: int = 6000
    """path steps over which exploration decays linearly from eps_start to eps_end."""

    def epsilon(self, step: int) -> float:
        frac = min(1.0, max(0, step) / max(1, self.eps_steps))
        return self.eps_start + (self.eps_end - self.eps_start) * frac


class DuelingScorer(nn.Module):
    """score(f) = prior . f + bound tanh(MLP(f)) per action, plus V(mean, std of f over actions) for training."""

    def __init__(self, hidden: tuple[int, ...], seed: int) -> None:
        super().__init__()
        gen = torch.Generator().manual_seed(int(seed))
        sizes = (N_FEATURES, *hidden, 1)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in pairwise(sizes))
        self.v1 = nn.Linear(2 * N_FEATURES, hidden[0])
        self.v2 = nn.Linear(hidden[0], 1)
        with torch.no_grad():
            for layer in [*self.linears(), self.v1, self.v2]:
                bound = 1.0 / math.sqrt(layer.in_features)
                layer.weight.uniform_(-bound, bound, generator=gen)
                layer.bias.uniform_(-bound, bound, generator=gen)
            last = self.linears()[-1]
            last.weight.zero_()  # the correction starts at 0: the untrained net flies the prior
            last.bias.zero_()
        self.prior: torch.Tensor
        self.register_buffer("prior", torch.tensor(PRIOR_WEIGHTS, dtype=torch.float32))

    def linears(self) -> list[nn.Linear]:
        return [cast(nn.Linear, layer) for layer in self.layers]

    def score(self, f: torch.Tensor) -> torch.Tensor:
        h = f
        layers = self.linears()
        for i, layer in enumerate(layers):
            h = layer(h)
            if i < len(layers) - 1:
                h = torch.relu(h)
        return CORRECTION_BOUND * torch.tanh(h.squeeze(-1)) + f @ self.prior

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        """(B, 9, F) -> (B, 9) Q-values."""
        adv = self.score(f)
        adv = adv - adv.mean(-1, keepdim=True)
        v = self.v2(torch.relu(self.v1(torch.cat([f.mean(-2), f.std(-2)], -1))))
        out: torch.Tensor = adv + v
        return out


class CoverageLearner:
    """Replay of (features of the 9 actions, action, n-step return, features n steps later), online and
    target nets, one gradient step per `train_step`. Deterministic given its seeds at a fixed thread count."""

    def __init__(self, cfg: CoverageTraining | None = None, *, init_seed: int = 0,
                 rng: np.random.Generator | None = None) -> None:
        self.cfg = cfg = cfg or CoverageTraining()
        self.online = DuelingScorer(cfg.hidden, init_seed)
        self.target = DuelingScorer(cfg.hidden, init_seed)
        self.target.load_state_dict(self.online.state_dict())
        self.target.requires_grad_(False)
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=cfg.learning_rate)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        cap = cfg.replay_size
        self.f = np.zeros((cap, N_ACTIONS, N_FEATURES), np.float32)
        self.f_next = np.zeros((cap, N_ACTIONS, N_FEATURES), np.float32)
        self.a = np.zeros(cap, np.int64)
        self.g = np.zeros(cap, np.float32)
        self.size = self.head = 0
        self.grad_steps = 0
        self.window: deque[tuple[NDArray[np.float32], NDArray[np.int64], NDArray[np.float64]]] = deque()

    # -- experience ---------------------------------------------------------------------------
    def observe(self, feats: NDArray[np.floating], actions: NDArray[np.int64], rewards: NDArray[np.floating],
                next_feats: NDArray[np.floating]) -> None:
        """One path step of all K UAVs: features (K, 9, F) it acted on, actions, rewards, next features.
        Once n steps are in, the oldest becomes K replay samples with its n-step return."""
        self.window.append((np.asarray(feats, np.float32), np.asarray(actions, np.int64),
                            np.asarray(rewards, np.float64)))
        n, gamma = self.cfg.n_step, self.cfg.discount
        if len(self.window) < n:
            return
        f0, a0, _ = self.window[0]
        ret = sum(gamma ** i * self.window[i][2] for i in range(n))
        self._push(f0, a0, np.asarray(ret, np.float32), np.asarray(next_feats, np.float32))
        self.window.popleft()

    def end_episode(self) -> None:
        """Drop the unfinished n-step window (a new world starts)."""
        self.window.clear()

    def _push(self, f: NDArray[np.float32], a: NDArray[np.int64], g: NDArray[np.float32],
              f_next: NDArray[np.float32]) -> None:
        cap = self.cfg.replay_size
        idx = (self.head + np.arange(len(a))) % cap
        self.f[idx], self.a[idx], self.g[idx], self.f_next[idx] = f, a, g, f_next
        self.head = int((self.head + len(a)) % cap)
        self.size = min(cap, self.size + len(a))

    # -- training -----------------------------------------------------------------------------
    def train_step(self) -> float | None:
        """One gradient step on a uniform minibatch; the loss, or None during warm-up."""
        cfg = self.cfg
        if self.size < max(cfg.warmup, cfg.batch_size):
            return None
        bi = self.rng.integers(0, self.size, cfg.batch_size)
        f = torch.from_numpy(self.f[bi])
        y = torch.from_numpy(self.g[bi])
        if cfg.bootstrap:
            f2 = torch.from_numpy(self.f_next[bi])
            with torch.no_grad():
                a2 = self.online(f2).argmax(1, keepdim=True)
                y = y + cfg.discount ** cfg.n_step * self.target(f2).gather(1, a2).squeeze(1)
        q = self.online(f).gather(1, torch.from_numpy(self.a[bi])[:, None]).squeeze(1)
        loss = nn.functional.smooth_l1_loss(q, y)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.grad_steps += 1
        if self.grad_steps % cfg.sync == 0:
            self.target.load_state_dict(self.online.state_dict())
        return float(loss.item())

    def scoring_net(self) -> ScoringNet:
        """The acting copy (numpy) of the online scorer's weights."""
        params = {f"l{i}.{kind}": getattr(layer, kind).detach().numpy().astype(np.float32).copy()
                  for i, layer in enumerate(self.online.linears()) for kind in ("weight", "bias")}
        return ScoringNet(params, self.cfg.hidden)

    def load_scoring(self, net: ScoringNet) -> None:
        """Start from a trained scorer's weights (online and target); V starts fresh."""
        if tuple(net.hidden) != tuple(self.cfg.hidden):
            raise ValueError(f"model hidden sizes {net.hidden} differ from the learner's {self.cfg.hidden}")
        with torch.no_grad():
            for i, layer in enumerate(self.online.linears()):
                layer.weight.copy_(torch.from_numpy(net.params[f"l{i}.weight"]))
                layer.bias.copy_(torch.from_numpy(net.params[f"l{i}.bias"]))
        self.target.load_state_dict(self.online.state_dict())
