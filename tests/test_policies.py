"""Gaussian MLP and history-based LSTM policies: shapes, densities, recurrence, bad input."""

import math

import pytest
import torch
from torch import nn
from torch.distributions import Normal, kl_divergence

from rombrl_lite.policies import (
    GaussianLSTMPolicy,
    GaussianMLPPolicy,
    gaussian_entropy,
    gaussian_kl,
    gaussian_log_prob,
    make_policy,
    mean_kl,
)


def test_density_helpers_match_torch_distributions():
    g = torch.Generator().manual_seed(0)
    mean, mean2 = torch.randn(4, 5, 3, generator=g), torch.randn(4, 5, 3, generator=g)
    log_std, log_std2 = torch.randn(3, generator=g), torch.randn(3, generator=g)
    a = torch.randn(4, 5, 3, generator=g)
    p, q = Normal(mean, log_std.exp()), Normal(mean2, log_std2.exp())
    assert torch.allclose(gaussian_log_prob(a, mean, log_std), p.log_prob(a).sum(-1), atol=1e-5)
    assert torch.allclose(gaussian_kl(mean, log_std, mean2, log_std2),
                          kl_divergence(p, q).sum(-1), atol=1e-5)
    assert torch.allclose(gaussian_entropy(log_std), p.entropy()[0, 0].sum(), atol=1e-5)
    mask = torch.ones(4, 5, dtype=torch.bool)
    assert float(mean_kl((mean, log_std), (mean, log_std), mask)) == 0.0


@pytest.mark.parametrize("kind", ["mlp", "lstm"])
def test_shapes_initial_std_and_reset(kind):
    pol = make_policy(kind, 3, 2)
    assert pol.recurrent == (kind == "lstm")
    state = pol.initial_state(4)
    assert (state is None) == (kind == "mlp")
    action, state = pol.act(torch.zeros(4, 3), torch.zeros(4, 2), state)
    assert action.shape == (4, 2)
    mean, log_std = pol.distribution(torch.zeros(4, 7, 3), torch.zeros(4, 7, 2))
    assert mean.shape == (4, 7, 2) and torch.allclose(log_std.exp(), torch.ones(2))
    with torch.no_grad():
        pol.log_std.add_(0.7)
    pol.reset_std()
    assert torch.equal(pol.log_std.detach(), torch.zeros(2))


@pytest.mark.parametrize("kind", ["mlp", "lstm"])
def test_sampling_is_seeded_and_deterministic_mode_is_the_mean(kind):
    torch.manual_seed(0)
    pol = make_policy(kind, 3, 2)
    obs, prev = torch.randn(6, 3), torch.randn(6, 2)
    a1, _ = pol.act(obs, prev, pol.initial_state(6), generator=torch.Generator().manual_seed(5))
    a2, _ = pol.act(obs, prev, pol.initial_state(6), generator=torch.Generator().manual_seed(5))
    assert torch.equal(a1, a2)
    m1, _ = pol.act(obs, prev, pol.initial_state(6), deterministic=True)
    mean, _ = pol.distribution(obs[:, None], prev[:, None])
    assert torch.allclose(m1, mean[:, 0], atol=1e-6) and not torch.allclose(a1, m1)


def test_lstm_sequence_log_prob_equals_step_by_step():
    torch.manual_seed(1)
    pol = GaussianLSTMPolicy(3, 2)
    N, T = 5, 9
    obs, actions = torch.randn(N, T, 3), torch.randn(N, T, 2)
    prev = torch.cat([torch.zeros(N, 1, 2), actions[:, :-1]], 1)
    mean_seq, log_std = pol.distribution(obs, prev)
    state, means = pol.initial_state(N), []
    for t in range(T):  # the way a rollout steps it: a_{t-1} fed back, state carried
        m, state = pol.act(obs[:, t], prev[:, t], state, deterministic=True)
        means.append(m)
    mean_step = torch.stack(means, 1)
    assert torch.allclose(mean_seq, mean_step, atol=1e-6)
    assert torch.allclose(gaussian_log_prob(actions, mean_seq, log_std),
                          gaussian_log_prob(actions, mean_step, log_std), atol=1e-5)
    # the history matters: a different a_{t-1} at t = 3 changes the mean from t = 3 on, not before
    prev2 = prev.clone()
    prev2[:, 3] += 1.0
    mean2, _ = pol.distribution(obs, prev2)
    assert torch.allclose(mean2[:, :3], mean_seq[:, :3], atol=1e-7)
    assert not torch.allclose(mean2[:, 3:], mean_seq[:, 3:], atol=1e-4)


def test_lstm_sequences_are_independent_in_a_batch():
    torch.manual_seed(2)
    pol = GaussianLSTMPolicy(3, 1)
    obs, prev = torch.randn(4, 6, 3), torch.randn(4, 6, 1)
    batch_mean, _ = pol.distribution(obs, prev)
    alone, _ = pol.distribution(obs[2:3], prev[2:3])  # fresh zero state per sequence
    assert torch.allclose(batch_mean[2:3], alone, atol=1e-6)


def test_mlp_ignores_history():
    torch.manual_seed(3)
    pol = GaussianMLPPolicy(3, 2)
    obs = torch.randn(2, 4, 3)
    m1, _ = pol.distribution(obs, torch.zeros(2, 4, 2))
    m2, _ = pol.distribution(obs, torch.randn(2, 4, 2))
    assert torch.equal(m1, m2)
    assert sum(p.numel() for p in pol.mean_net.parameters()) == 3 * 32 + 32 + 32 * 32 + 32 + 66


def test_bad_input_raises_clearly():
    with pytest.raises(ValueError, match="obs_dim must be a positive int"):
        GaussianMLPPolicy(0, 2)
    with pytest.raises(ValueError, match="init_std must be > 0"):
        GaussianLSTMPolicy(3, 2, init_std=-1.0)
    with pytest.raises(ValueError, match="unknown policy kind 'gru'"):
        make_policy("gru", 3, 2)
    pol = GaussianLSTMPolicy(3, 2)
    with pytest.raises(ValueError, match=r"obs must be \[B, 3\]"):
        pol.act(torch.zeros(4, 5), torch.zeros(4, 2), None)
    with pytest.raises(ValueError, match="prev_action must be"):
        pol.act(torch.zeros(4, 3), torch.zeros(3, 2), None)
    with pytest.raises(ValueError, match=r"obs must be \[N, T, 3\]"):
        pol.distribution(torch.zeros(4, 3), torch.zeros(4, 2))
    assert math.isclose(float(pol.log_std.detach().exp()[0]), 1.0)


def test_xavier_init_is_rllab_s_and_torch_init_is_torch_s():
    """policy_init="xavier" (the original code's): Glorot-uniform weights, zero biases; the
    LSTM's recurrent weights orthogonal x 1.1 per gate and a forget bias of 1. "torch": the
    layers exactly as torch initialises them (this package before the switch)."""
    mlp = make_policy("mlp", 5, 2, hidden=(32, 32))
    for layer in mlp.mean_net[::2]:
        bound = math.sqrt(6 / (layer.in_features + layer.out_features))
        largest = float(layer.weight.detach().abs().max())
        assert 0.9 * bound < largest <= bound
        assert not layer.bias.any()
    lstm = make_policy("lstm", 5, 2, hidden=32)
    h = 32
    for gate in range(4):
        w = lstm.lstm.weight_hh_l0[gate * h:(gate + 1) * h].detach()
        torch.testing.assert_close(w @ w.T, 1.21 * torch.eye(h), atol=1e-5, rtol=0)
        wx = lstm.lstm.weight_ih_l0[gate * h:(gate + 1) * h]
        assert float(wx.detach().abs().max()) <= math.sqrt(6 / (7 + h))
    bias = lstm.lstm.bias_ih_l0 + lstm.lstm.bias_hh_l0
    assert torch.equal(bias, torch.cat([torch.zeros(h), torch.ones(h), torch.zeros(2 * h)]))
    assert not lstm.head.bias.any()

    torch.manual_seed(4)
    old = make_policy("lstm", 5, 2, init="torch")
    torch.manual_seed(4)
    lstm_layer, head = nn.LSTM(7, 32, batch_first=True), nn.Linear(32, 2)
    for a, b in zip(old.lstm.parameters(), lstm_layer.parameters(), strict=True):
        assert torch.equal(a, b)
    assert torch.equal(old.head.weight, head.weight) and old.head.bias.any()
    with pytest.raises(ValueError, match="init"):
        make_policy("mlp", 5, 2, init="glorot")
