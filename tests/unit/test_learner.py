"""cloud.learner: replay memory, alpha balance, TD targets, the trainer and checkpoints (MODEL.md §1.9)."""

from __future__ import annotations

import copy
import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from cloud.learner import (
    CheckpointError,
    Learner,
    alpha_rates,
    td_loss,
    td_targets,
)
from cloud.network import QNetwork, acting_params
from cloud.replay import ReplayMemory
from core.config import Learning
from core.qnet import ActingNet, Policy


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def small_cfg(**kw: object) -> Learning:
    base: dict[str, object] = {"replay_size": 2000, "batch_size": 8, "warmup": 8, "target_sync": 100}
    base.update(kw)
    return dataclasses.replace(Learning(), **base)  # type: ignore[arg-type]


def chained_fill(mem: ReplayMemory, steps: int, k: int, rng: np.random.Generator) -> None:
    """Push `steps` path steps of K UAVs, frame value = 1000 t + k, o' of step t = o of step t + 1."""
    r = mem.obs_shape[0]
    frame = lambda t: np.stack([np.full((r, r), 1000.0 * t + i, dtype=np.float32) for i in range(k)])  # noqa: E731
    ids = mem.add_frames(frame(0))
    for t in range(steps):
        actions = rng.integers(0, 9, size=k)
        ids = mem.push_transitions(None, actions, rng.random(k), frame(t + 1), obs_ids=ids)


# ---------------------------------------------------------------------------------------------
# Pure functions


def test_td_targets_by_hand() -> None:
    rewards = torch.tensor([1.0, 2.0])
    q_taken = torch.tensor([0.5, -1.0], requires_grad=True)
    q_next = torch.tensor([[0.0, 3.0, 1.0], [2.0, 2.0, -1.0]])
    alpha = torch.tensor([0.5, 0.9])
    y = td_targets(rewards, q_taken, q_next, alpha, 0.8)
    # y0 = 0.5 (1 + 0.8*3) + 0.5*0.5 = 1.95 ; y1 = 0.9 (2 + 0.8*2) + 0.1*(-1) = 3.14
    assert torch.allclose(y, torch.tensor([1.95, 3.14]), rtol=0, atol=1e-6)
    assert not y.requires_grad
    # alpha = 1 is plain DQN; g = 0 is the reward.
    y = td_targets(rewards, q_taken, q_next, torch.ones(2), 0.0)
    assert torch.equal(y, rewards)


def test_loss_only_on_taken_action() -> None:
    q_all = torch.tensor([[0.1, 0.2, 0.3], [1.0, -1.0, 0.0]], requires_grad=True)
    acts = torch.tensor([2, 0])
    q_taken = q_all.gather(1, acts[:, None]).squeeze(1)
    alpha = torch.tensor([0.5, 0.25])
    y = td_targets(torch.tensor([1.0, 0.0]), q_taken, torch.zeros(2, 3), alpha, 0.9)
    loss = td_loss(q_taken, y)
    # y - Q = alpha (r + g max Q' - Q): 0.5 (1 - 0.3) = 0.35 ; 0.25 (0 - 1) = -0.25
    assert loss.item() == pytest.approx((0.35**2 + 0.25**2) / 2, rel=1e-6)
    loss.backward()
    assert q_all.grad is not None
    grad = q_all.grad
    expect = torch.zeros(2, 3)
    expect[0, 2] = -2 * 0.35 / 2
    expect[1, 0] = -2 * -0.25 / 2
    assert torch.allclose(grad, expect, atol=1e-7)


def test_alpha_rates_by_hand() -> None:
    rho = np.array([0.75, 0.25, 0.5])
    # t = 4: 1/(0.75*2) = 0.6667 ; 1/(0.25*2) = 2 -> cap 0.9 ; 1/(0.5*2) = 1 -> cap 0.9
    a = alpha_rates(rho, 4, 0.9, balance=True)
    assert a.dtype == torch.float32
    assert torch.allclose(a, torch.tensor([2.0 / 3.0, 0.9, 0.9]), rtol=0, atol=1e-7)
    # Ablation: 1/sqrt(4) = 0.5 whatever rho.
    assert torch.allclose(alpha_rates(rho, 4, 0.9, balance=False), torch.full((3,), 0.5))
    # MODEL.md §4: rho = 1/9, alpha_max = 1 -> 1 up to t = 81, 0.28 at 1e3, 0.09 at 1e4.
    r9 = np.full(1, 1 / 9)
    assert alpha_rates(r9, 81, 1.0).item() == pytest.approx(1.0)
    assert alpha_rates(r9, 1000, 1.0).item() == pytest.approx(9 / math.sqrt(1000), rel=1e-6)
    assert alpha_rates(r9, 10_000, 1.0).item() == pytest.approx(0.09, rel=1e-6)
    with pytest.raises(ValueError):
        alpha_rates(rho, 0, 0.9)


# ---------------------------------------------------------------------------------------------
# Replay memory


def test_rho_with_ring_overwrite() -> None:
    mem = ReplayMemory(5, (4, 4))
    assert np.allclose(mem.action_shares(), np.full(9, 1 / 9))
    f = mem.add_frames(np.zeros((1, 4, 4)))
    one = lambda n: np.repeat(f, n)  # noqa: E731
    mem.push(one(3), [0, 0, 1], [0.0, 0.0, 0.0], one(3))
    assert np.allclose(mem.action_shares()[:2], [2 / 3, 1 / 3]) and mem.action_shares()[2:].sum() == 0
    mem.push(one(3), [2, 2, 2], np.zeros(3), one(3))  # evicts the oldest action-0 sample
    assert len(mem) == 5
    assert mem.action_shares()[[0, 1, 2]] == pytest.approx([0.2, 0.2, 0.6])
    mem.push(one(5), [8] * 5, np.zeros(5), one(5))
    assert mem.action_shares()[8] == 1.0 and mem.action_counts.sum() == 5
    mem.push(one(7), [3, 3, 3, 4, 4, 4, 4], np.zeros(7), one(7))  # more than E at once: last 5 kept
    assert mem.action_counts.tolist() == [0, 0, 0, 1, 4, 0, 0, 0, 0]
    assert mem.total_pushed == 18


def test_rho_counts_match_brute_force() -> None:
    rng = np.random.default_rng(4)
    mem = ReplayMemory(37, (2, 2), frame_capacity=100)
    live: list[int] = []
    ids = mem.add_frames(np.zeros((3, 2, 2)))
    for _ in range(60):
        k = 3
        acts = rng.integers(0, 9, size=k)
        ids = mem.push_transitions(None, acts, rng.random(k), rng.random((k, 2, 2)), obs_ids=ids)
        live = (live + acts.tolist())[-37:]
        assert np.array_equal(mem.action_counts, np.bincount(live, minlength=9))
        assert np.allclose(mem.action_shares(), np.bincount(live, minlength=9) / len(live))
        # Every frame slot's reference count equals its uses by live samples.
        pos = (mem.head - mem.size + np.arange(mem.size)) % mem.capacity
        refs = np.bincount(np.concatenate([mem.obs_ids[pos], mem.next_ids[pos]]) % mem.frame_capacity,
                           minlength=mem.frame_capacity)
        assert np.array_equal(refs, mem.frame_refs)


def test_frames_shared_not_duplicated() -> None:
    e, k, steps = 5000, 9, 40
    mem = ReplayMemory(e)
    assert mem.frame_nbytes == 84 * 84 * 4 == 28_224
    # The frame ring holds about one frame per sample, not two.
    assert mem.frames.nbytes == (e + 1024) * 28_224 < 2 * e * 28_224
    chained_fill(mem, steps, k, np.random.default_rng(0))
    assert len(mem) == steps * k
    assert mem.frames_stored == (steps + 1) * k  # one frame per sample plus the last o'
    b = mem.sample(256, np.random.default_rng(1))
    # o' of UAV k at step t is its o at step t + 1 (values encode 1000 t + k).
    assert np.array_equal(b.next_obs, b.obs + 1000.0)
    assert b.obs.shape == (256, 84, 84) and b.obs.dtype == np.float32


def _mem_total_bytes() -> int:
    for line in Path("/proc/meminfo").read_text().splitlines():
        if line.startswith("MemTotal:"):
            return int(line.split()[1]) * 1024
    return 0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/statm")
def test_default_capacity_costs_no_resident_memory() -> None:
    if _mem_total_bytes() < 6e9:
        pytest.skip("a 2.9 GB reservation may be refused by overcommit on a small machine")
    def rss() -> int:
        return int(Path("/proc/self/statm").read_text().split()[1]) * 4096

    before = rss()
    mem = ReplayMemory(100_000)
    assert mem.nbytes > 2.8e9  # reserved ...
    assert rss() - before < 50e6  # ... but not resident until written
    del mem


def test_small_frame_ring_never_serves_stale_frames() -> None:
    # Frame ring too small for the sample ring: old samples are dropped, never corrupted.
    mem = ReplayMemory(50, (3, 3), frame_capacity=12)
    chained_fill(mem, 30, 2, np.random.default_rng(0))
    assert 0 < len(mem) <= 10
    b = mem.sample(64, np.random.default_rng(2))
    assert np.array_equal(b.next_obs, b.obs + 1000.0)
    with pytest.raises(ValueError, match="no longer stored"):
        mem.push([0], [1], [0.0], [1])
    with pytest.raises(ValueError, match="unknown"):
        mem.push([10_000], [1], [0.0], [1])
    with pytest.raises(ValueError):
        mem.push([mem.next_frame_id - 1], [9], [0.0], [mem.next_frame_id - 1])


def test_sampling_uniform_and_deterministic() -> None:
    mem = ReplayMemory(100, (2, 2))
    f = mem.add_frames(np.zeros((1, 2, 2)))
    mem.push(np.repeat(f, 9), np.arange(9), np.arange(9, dtype=float), np.repeat(f, 9))
    b1 = mem.sample(4000, np.random.default_rng(5))
    b2 = mem.sample(4000, np.random.default_rng(5))
    assert np.array_equal(b1.actions, b2.actions)
    counts = np.bincount(b1.actions, minlength=9)
    assert ((counts - 4000 / 9) ** 2 / (4000 / 9)).sum() < 26.1
    assert np.array_equal(b1.rewards, b1.actions.astype(np.float32))


# ---------------------------------------------------------------------------------------------
# Learner


def filled_learner(cfg: Learning, *, init_seed: int = 0, rng_seed: int = 1, steps: int = 6, k: int = 9,
                   fill_seed: int = 3) -> Learner:
    learner = Learner(cfg, init_seed=init_seed, rng=np.random.default_rng(rng_seed))
    fr = np.random.default_rng(fill_seed)
    ids = learner.memory.add_frames(fr.random((k, 84, 84), dtype=np.float32))
    for _ in range(steps):
        ids = learner.memory.push_transitions(None, fr.integers(0, 9, k), fr.random(k),
                                              fr.random((k, 84, 84), dtype=np.float32), obs_ids=ids)
    return learner


def test_warmup() -> None:
    cfg = small_cfg(batch_size=8, warmup=20)
    learner = filled_learner(cfg, steps=2)  # 18 samples
    assert learner.train_step() is None and learner.grad_steps == 0
    learner.memory.push_transitions(np.zeros((2, 84, 84)), [0, 1], [0.0, 0.0], np.zeros((2, 84, 84)))
    stats = learner.train_step()
    assert stats is not None and stats.grad_step == 1 and stats.alpha_step == 1


def test_train_step_matches_hand_computation() -> None:
    cfg = small_cfg(discount=0.8)
    learner = filled_learner(cfg)
    for _ in range(2):  # move online away from target first
        learner.train_step()
    rng = copy.deepcopy(learner.rng)
    online = copy.deepcopy(learner.online)
    batch = learner.memory.sample(cfg.batch_size, rng)
    rho = learner.memory.action_counts / len(learner.memory)
    t = 7
    alpha = np.minimum(cfg.alpha_max, 1.0 / (rho[batch.actions] * math.sqrt(t)))
    with torch.no_grad():
        q = online(torch.from_numpy(batch.obs)[:, None]).double().numpy()
        qn = learner.target(torch.from_numpy(batch.next_obs)[:, None]).double().numpy()
    q_taken = q[np.arange(cfg.batch_size), batch.actions]
    y = alpha * (batch.rewards + 0.8 * qn.max(axis=1)) + (1 - alpha) * q_taken
    expect_loss = np.mean((y - q_taken) ** 2)

    stats = learner.train_step(alpha_step=t)
    assert stats is not None
    assert stats.grad_step == 3 and stats.alpha_step == t
    assert stats.alpha_mean == pytest.approx(alpha.mean(), rel=1e-6)
    assert stats.loss == pytest.approx(expect_loss, rel=1e-5)
    assert stats.q_mean == pytest.approx(q_taken.mean(), rel=1e-5, abs=1e-7)
    # Ablation: alpha independent of rho.
    cfg2 = dataclasses.replace(cfg, alpha_balance=False)
    learner2 = filled_learner(cfg2)
    s2 = learner2.train_step(alpha_step=16)
    assert s2 is not None and s2.alpha_mean == pytest.approx(0.25)


def test_target_sync_every_g_steps() -> None:
    g = 3
    learner = filled_learner(small_cfg(target_sync=g, learning_rate=1e-3))
    init = copy.deepcopy(learner.target.state_dict())

    def same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
        return all(torch.equal(a[key], b[key]) for key in a)

    assert same(learner.target.state_dict(), learner.online.state_dict())
    for n in range(1, 3 * g + 1):
        before = copy.deepcopy(learner.target.state_dict())
        stats = learner.train_step()
        assert stats is not None and stats.grad_step == n
        assert stats.target_synced == (n % g == 0)
        if n % g == 0:
            assert same(learner.target.state_dict(), learner.online.state_dict())
        else:
            assert not same(learner.target.state_dict(), learner.online.state_dict())
            assert same(learner.target.state_dict(), before)  # untouched between syncs
        if n < g:
            assert same(learner.target.state_dict(), init)


def test_deterministic_given_seeds() -> None:
    cfg = small_cfg()
    losses = []
    for _ in range(2):
        learner = filled_learner(cfg, init_seed=5, rng_seed=6)
        losses.append([learner.train_step(alpha_step=t).loss for t in range(1, 5)])  # type: ignore[union-attr]
    assert losses[0] == losses[1]
    other = filled_learner(cfg, init_seed=5, rng_seed=7)
    assert [other.train_step().loss for _ in range(4)] != losses[0]  # type: ignore[union-attr]


def test_checkpoint_round_trip(tmp_path: Path) -> None:
    cfg = small_cfg(target_sync=4)
    a = filled_learner(cfg)
    for _ in range(3):
        a.train_step()
    path = tmp_path / "learner.pt"
    a.save(path, include_replay=True)
    assert [p.name for p in tmp_path.iterdir()] == ["learner.pt"]  # no temporary left behind
    cont_a = [a.train_step() for _ in range(3)]

    b = Learner(cfg, init_seed=99, rng=np.random.default_rng(12345))
    b.load(path)
    assert b.grad_steps == 3 and len(b.memory) == len(a.memory)
    assert np.array_equal(b.memory.action_counts, a.memory.action_counts)
    cont_b = [b.train_step() for _ in range(3)]
    assert [s.loss for s in cont_a] == [s.loss for s in cont_b]  # type: ignore[union-attr]
    assert [s.target_synced for s in cont_b] == [True, False, False]  # type: ignore[union-attr]
    for pa, pb in zip(a.online.parameters(), b.online.parameters(), strict=True):
        assert torch.equal(pa, pb)

    # Without the replay: weights, optimizer and counters only; the memory is left as it is.
    a.save(path)
    c = Learner(cfg, init_seed=1)
    c.load(path)
    assert c.grad_steps == 6 and len(c.memory) == 0 and not c.ready()


def test_checkpoint_errors(tmp_path: Path) -> None:
    cfg = small_cfg()
    learner = Learner(cfg)
    with pytest.raises(CheckpointError, match="does not exist"):
        learner.load(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage" * 10)
    with pytest.raises(CheckpointError, match="corrupt"):
        learner.load(bad)
    good = tmp_path / "good.pt"
    learner.save(good)
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(CheckpointError):
        learner.load(cut)
    other = Learner(dataclasses.replace(cfg, grid=64))
    with pytest.raises(CheckpointError, match="does not fit"):
        other.load(good)


def test_weights_reach_a_policy() -> None:
    learner = filled_learner(small_cfg())
    learner.train_step()
    policy = Policy(learner.cfg, 5, ActingNet(acting_params(QNetwork(42))))
    policy.load_payload(learner.weights_payload(), learner.grad_steps)
    obs = np.random.default_rng(0).random((2, 84, 84), dtype=np.float32)
    expect = ActingNet(acting_params(learner.online))(obs[:, None])
    assert policy.version == 1 and np.array_equal(policy.q_values(obs), expect)


def test_learns_known_best_action() -> None:
    """Constant observation, reward 1 for action 3 and 0 otherwise, g = 0: argmax Q must become 3."""
    cfg = small_cfg(discount=0.0, batch_size=32, warmup=32, learning_rate=1e-3, replay_size=900)
    learner = Learner(cfg, init_seed=0, rng=np.random.default_rng(0))
    mem = learner.memory
    frame = mem.add_frames(np.full((1, 84, 84), 0.5, dtype=np.float32))
    acts = np.random.default_rng(1).integers(0, 9, size=900)
    mem.push(np.repeat(frame, 900), acts, (acts == 3).astype(float), np.repeat(frame, 900))
    assert mem.frames_stored == 1  # 900 samples over one stored frame
    obs = np.full((1, 84, 84), 0.5, dtype=np.float32)
    policy = Policy(cfg, 5, ActingNet(acting_params(learner.online)))
    before = policy.q_values(obs)[0]
    for n in range(1, 151):
        learner.train_step(alpha_step=n)
    q = policy.q_values(obs)[0]
    assert int(np.argmax(q)) == 3, (before, q)
    assert q[3] > 0.5 and np.max(np.delete(q, 3)) < 0.3


@pytest.mark.parametrize(("every", "grad_steps"), [(1, 6), (2, 3), (4, 1)])
def test_train_every_takes_a_gradient_step_every_n_path_steps(every: int, grad_steps: int) -> None:
    """learning.train_every: transitions enter the replay every path step, gradient steps only on multiples."""
    from cloud.learning import Transition, learn_step

    learner = Learner(small_cfg(batch_size=4, warmup=4, train_every=every), init_seed=0,
                      rng=np.random.default_rng(0))
    frames = np.zeros((4, 84, 84), dtype=np.float32)
    losses = []
    for t in range(1, 7):
        tr = Transition(frames + t, None, np.arange(4) % 9, np.full(4, 0.1))
        losses.append(learn_step(learner, tr, frames + t + 1, t)[1])
    assert len(learner.memory) == 24
    assert learner.grad_steps == grad_steps
    assert [t for t, loss in enumerate(losses, 1) if loss is not None] == list(range(every, 7, every))
