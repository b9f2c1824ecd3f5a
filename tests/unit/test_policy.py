"""The Mnih Q-network (torch for training, numpy for acting), exploration, epsilon-greedy, weights (MODEL.md §1.9)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from torch import nn

from cloud.network import QNetwork, acting_params, parameter_count, weights_payload
from core.config import Learning
from core.qnet import N_ACTIONS, RAW_FORMAT, ActingNet, Policy, epsilon, param_shapes, select_actions


def _policy(seed: int, cfg: Learning | None = None) -> Policy:
    cfg = cfg or Learning()
    return Policy(cfg, 5, ActingNet(acting_params(QNetwork(seed, grid=cfg.grid)), cfg.grid))


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def test_parameter_count_and_shapes() -> None:
    net = QNetwork(0)
    assert parameter_count(net) == 1_682_601
    assert net.flat_features == 3136
    out = net(torch.zeros(5, 1, 84, 84))
    assert out.shape == (5, N_ACTIONS) and out.dtype == torch.float32
    # Spatial sizes 84 -> 20 -> 9 -> 7 (MODEL.md §1.9).
    x = torch.zeros(1, 1, 84, 84)
    h1 = net.conv1(x)
    h2 = net.conv2(h1)
    h3 = net.conv3(h2)
    assert (h1.shape[-1], h2.shape[-1], h3.shape[-1]) == (20, 9, 7)


def test_init_is_seeded_and_matches_pytorch_default() -> None:
    a, b, c = QNetwork(7), QNetwork(7), QNetwork(8)
    for pa, pb in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(pa, pb)
    assert not torch.equal(a.fc1.weight, c.fc1.weight)
    # Same draws as PyTorch's own default init from a generator in the same state.
    torch.manual_seed(5)
    ref = nn.Sequential(nn.Conv2d(1, 32, 8, 4), nn.Conv2d(32, 64, 4, 2), nn.Conv2d(64, 64, 3, 1),
                        nn.Linear(3136, 512), nn.Linear(512, 9))
    mine = QNetwork(torch.Generator().manual_seed(5))
    for pr, pm in zip(ref.parameters(), mine.parameters(), strict=True):
        assert torch.equal(pr, pm)
    # Construction leaves torch's global generator alone.
    torch.manual_seed(11)
    before = torch.rand(1)
    torch.manual_seed(11)
    QNetwork(3)
    assert torch.equal(torch.rand(1), before)


def test_epsilon_schedule() -> None:
    cfg = Learning()
    assert epsilon(0, cfg, 5) == pytest.approx(0.97, abs=1e-15)
    assert epsilon(1, cfg, 5) == pytest.approx(0.97 * 0.92, rel=1e-14)
    assert epsilon(2, cfg, 5) == pytest.approx(0.97 * 0.92**2, rel=1e-14)
    # MODEL.md §4: 0.035 after 40 path steps.
    assert epsilon(40, cfg, 5) == pytest.approx(0.035, abs=5e-4)
    assert epsilon(59, cfg, 5) == pytest.approx(0.97 * 0.92**59, rel=1e-12)
    # Reset every 300 slots = 60 path steps.
    assert epsilon(60, cfg, 5) == pytest.approx(0.97, abs=1e-15)
    assert epsilon(61, cfg, 5) == pytest.approx(0.97 * 0.92, rel=1e-14)
    assert epsilon(120, cfg, 5) == pytest.approx(0.97, abs=1e-15)
    for t in range(0, 400):
        assert epsilon(t, cfg, 5) == pytest.approx(0.97 * 0.92 ** (t % 60), rel=1e-12)
    # Monotone within a period.
    vals = [epsilon(t, cfg, 5) for t in range(60)]
    assert all(x > y for x, y in itertools.pairwise(vals))
    # Other periods: 300 slots at 1 slot per step resets every 300 steps.
    assert epsilon(299, cfg, 1) == pytest.approx(0.97 * 0.92**299, rel=1e-10)
    assert epsilon(300, cfg, 1) == pytest.approx(0.97)
    # Non-dividing case (7 slots per step): reset at the first step starting at or after slot 300.
    # Step 42 starts at slot 294, step 43 at slot 301.
    assert epsilon(42, cfg, 7) == pytest.approx(0.97 * 0.92**42)
    assert epsilon(43, cfg, 7) == pytest.approx(0.97)
    with pytest.raises(ValueError):
        epsilon(-1, cfg, 5)


def test_select_actions_greedy_and_random() -> None:
    q = np.zeros((4, 9), dtype=np.float32)
    q[np.arange(4), [3, 0, 8, 5]] = 1.0
    rng = np.random.default_rng(0)
    assert select_actions(q, 0.0, rng).tolist() == [3, 0, 8, 5]
    acts = select_actions(torch.from_numpy(q), 0.0, rng)
    assert acts.dtype == np.int64 and acts.tolist() == [3, 0, 8, 5]
    # eps = 1: uniform over the 9 actions.
    qq = np.tile(q[:1], (20000, 1))
    a = select_actions(qq, 1.0, np.random.default_rng(1))
    counts = np.bincount(a, minlength=9)
    # Chi-square against uniform, 8 dof; 99.9 % quantile is 26.1.
    expected = len(a) / 9
    assert ((counts - expected) ** 2 / expected).sum() < 26.1
    # eps = 0.3: greedy share = 0.7 + 0.3/9.
    a = select_actions(qq, 0.3, np.random.default_rng(2))
    share = np.mean(a == 3)
    assert share == pytest.approx(0.7 + 0.3 / 9, abs=0.012)


def test_select_actions_fixed_stream_consumption() -> None:
    q = np.random.default_rng(0).standard_normal((9, 9))
    ends = []
    for eps in (0.0, 0.5, 1.0):
        rng = np.random.default_rng(123)
        select_actions(q, eps, rng)
        ends.append(rng.random())
    assert ends[0] == ends[1] == ends[2]
    # The pattern is: 9 uniforms, then 9 integers.
    rng = np.random.default_rng(123)
    u = rng.random(9)
    r = rng.integers(0, 9, size=9, dtype=np.int64)
    expect = np.where(u < 0.5, r, np.argmax(q, axis=1))
    assert np.array_equal(select_actions(q, 0.5, np.random.default_rng(123)), expect)
    # Deterministic.
    a1 = select_actions(q, 0.5, np.random.default_rng(9))
    a2 = select_actions(q, 0.5, np.random.default_rng(9))
    assert np.array_equal(a1, a2)
    with pytest.raises(ValueError):
        select_actions(np.full((2, 9), np.nan), 0.1, np.random.default_rng(0))


@pytest.mark.parametrize("k", [1, 2, 3, 9, 17, 32])
def test_batched_inference_is_bitwise_equal_to_single_calls(k: int) -> None:
    net = QNetwork(1)
    policy = Policy(Learning(), 5, ActingNet(acting_params(net)))
    obs = np.random.default_rng(k).standard_normal((k, 84, 84)).astype(np.float32)
    q_single = np.concatenate([policy.q_values(obs[i:i + 1]) for i in range(k)])
    assert np.array_equal(policy.q_values(obs), q_single)
    # The numpy acting pass is the torch training pass's function, to float32 rounding.
    with torch.no_grad():
        q_train = net(torch.from_numpy(obs[:, None])).numpy()
    assert np.allclose(q_single, q_train, rtol=0, atol=1e-5)


def test_acting_net_follows_the_live_parameters() -> None:
    net = QNetwork(1)
    acting = ActingNet(acting_params(net))
    obs = np.ones((1, 1, 84, 84), dtype=np.float32)
    before = acting(obs)
    with torch.no_grad():
        net.fc2.bias += 1.0  # an optimiser step changes the parameters in place
    assert np.allclose(acting(obs), before + 1.0, atol=1e-6)


def test_policy_act() -> None:
    cfg = Learning()
    policy = _policy(1, cfg)
    obs = np.random.default_rng(3).standard_normal((9, 84, 84)).astype(np.float32)
    q = policy.q_values(obs)
    # act at a late step (eps ~ 0.0065 at t_p = 59) with a stream whose draws all exceed eps: greedy.
    d = policy.decide(obs, 59, np.random.default_rng(0))
    assert d.epsilon == pytest.approx(0.97 * 0.92**59)
    u = np.random.default_rng(0).random(9)
    greedy_rows = u >= d.epsilon
    assert np.array_equal(d.actions[greedy_rows], np.argmax(q, 1)[greedy_rows])
    a = policy.act(obs, 59, np.random.default_rng(0))
    assert np.array_equal(a, d.actions)
    with pytest.raises(ValueError):
        policy.q_values(np.zeros((2, 80, 80), dtype=np.float32))


def test_weight_payload_round_trip() -> None:
    cfg = Learning()
    src = QNetwork(1)
    payload = weights_payload(src)
    assert len(payload) == 4 * 1_682_601 and RAW_FORMAT.startswith("uavmec.qnet")
    dst = _policy(2)
    dst.load_payload(payload, 17)
    assert dst.version == 17
    obs = np.random.default_rng(0).standard_normal((3, 84, 84)).astype(np.float32)
    assert np.array_equal(dst.q_values(obs), Policy(cfg, 5, ActingNet(acting_params(src))).q_values(obs))
    assert ActingNet.from_payload(payload).payload() == payload
    # Wrong size, non-finite values, or another architecture: refused, the policy unchanged.
    q = dst.q_values(obs)
    bad = np.frombuffer(payload, dtype="<f4").copy()
    bad[10] = np.nan
    for broken in (payload[:-4], bad.tobytes()):
        with pytest.raises(ValueError):
            dst.load_payload(broken, 18)
    assert dst.version == 17 and np.array_equal(dst.q_values(obs), q)
    with pytest.raises(ValueError):
        ActingNet.from_payload(payload, grid=64)
    assert sum(int(np.prod(v)) for v in param_shapes(84).values()) == 1_682_601
