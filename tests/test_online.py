"""The online posterior update (docs/method.md §5): the KL form equals old/new replay."""

import pytest
import torch

from rombrl_lite.bnn import BNN, BNNConfig
from rombrl_lite.online import (
    OnlinePotential,
    data_log_likelihood,
    fit_online,
    online_potential,
)


def _config(**kw):
    base = dict(hidden=(16, 16), activation="tanh", adam_steps=300, burn_in=100, thinning=10,
                num_samples=4, batch_size=32, scale=1.0, sghmc_lr=2e-3, residual=False)
    return BNNConfig(**(base | kw))


def _data(lo, hi, n, seed):
    """y = sin(2x) + 0.05 noise on x ~ U(lo, hi)."""
    g = torch.Generator().manual_seed(seed)
    x = lo + (hi - lo) * torch.rand(n, 1, generator=g)
    return x, torch.sin(2 * x) + 0.05 * torch.randn(n, 1, generator=g)


def _grads(bnn, loss):
    params = list(bnn.net.parameters())
    return torch.autograd.grad(loss, params, allow_unused=True, retain_graph=True)


def _setup(seed=0):
    """A chain fitted on old data (its samples = the previous posterior) and a potential."""
    x_old, y_old = _data(-2, 2, 200, seed)
    x_new, y_new = _data(-2, 2, 100, seed + 1)  # same range: the scalers do not move
    bnn = BNN(1, 1, _config(), seed=seed)
    previous = bnn.fit(x_old, y_old)
    xs, ys = bnn.widen_and_scale(torch.cat([x_old, x_new]), torch.cat([y_old, y_new]))
    with torch.no_grad():
        old_ll = previous.log_likelihood(x_old, y_old)
    pot = OnlinePotential(bnn, xs[:200], ys[:200], xs[200:], ys[200:], old_ll)
    return bnn, pot, previous, (x_old, y_old, x_new, y_new)


def test_weights_are_a_softmax_over_samples_per_old_point():
    _, pot, previous, _ = _setup()
    assert pot.weights.shape == (len(previous), 200)
    torch.testing.assert_close(pot.weights.sum(0), torch.ones(200))
    assert (pot.weights > 0).all()


def test_kl_term_gradient_is_the_replay_gradient():
    bnn, pot, _, _ = _setup()
    rows = torch.arange(0, 200, 3)
    kl = pot.terms(rows, torch.arange(5))["kl"].sum()
    replay = -pot.loglik(bnn.net, pot.xs_old[rows], pot.ys_old[rows]).mean(-1).sum()
    for g_kl, g_replay in zip(_grads(bnn, kl), _grads(bnn, replay), strict=True):
        if g_replay is None:
            assert g_kl is None or torch.count_nonzero(g_kl) == 0
        else:
            torch.testing.assert_close(g_kl, g_replay, rtol=1e-5, atol=1e-7)
    # ... while the values differ by a constant in θ: Σ_i w_i log p(x | θ_i) per point
    diff = float((kl - replay).detach())
    assert diff == pytest.approx(float(pot.reference[rows].mean()), rel=1e-4, abs=1e-4)


def test_whole_potential_equals_balanced_replay_up_to_a_constant():
    bnn, pot, _, _ = _setup()
    old_rows, new_rows = torch.arange(0, 200, 2), torch.arange(0, 100)
    t = pot.terms(old_rows, new_rows)
    n_old, n_new, n = 200, 100, 300
    online = ((n_new * t["new"] + n_old * t["kl"] + t["prior"]) / n).sum()
    nll_old = -pot.loglik(bnn.net, pot.xs_old[old_rows], pot.ys_old[old_rows]).mean(-1)
    replay = ((n_new * t["new"] + n_old * nll_old + t["prior"]) / n).sum()
    for g_online, g_replay in zip(_grads(bnn, online), _grads(bnn, replay), strict=True):
        torch.testing.assert_close(g_online, g_replay, rtol=1e-5, atol=1e-7)


def test_kl_term_is_zero_at_the_only_previous_sample():
    # k = 1 and θ = θ_1: w = 1 and log p(x | θ_1) − log p(x | θ) = 0 for every old point, which
    # checks that both densities are in the same (original) units
    x_old, y_old = _data(-2, 2, 200, 0)
    bnn = BNN(1, 1, _config(num_samples=1), seed=0)
    previous = bnn.fit(x_old, y_old)
    with torch.no_grad():  # put the chain exactly at its (only) sample
        for p, sample in zip((*bnn.net.weights, *bnn.net.biases, bnn.net.log_q),
                             (*previous.weights, *previous.biases, previous.log_q), strict=True):
            p.copy_(sample)
    xs, ys = bnn.widen_and_scale(x_old, y_old)
    pot = OnlinePotential(bnn, xs, ys, xs[:10], ys[:10], previous.log_likelihood(x_old, y_old))
    kl = pot.terms(torch.arange(200), torch.arange(10))["kl"]
    assert abs(float(kl.detach())) < 1e-4


def test_fit_online_learns_the_new_region_as_well_as_a_refit():
    # old data on [-2, 0], new data on [0, 2]: the online samples fit the new region far better
    # than the previous ones, and (being balanced replay) as well as an offline refit on all the
    # data from the same chain with the same schedule
    x_old, y_old = _data(-2, 0, 200, 0)
    x_new, y_new = _data(0, 2, 200, 1)
    chains = [BNN(1, 1, _config(), seed=0) for _ in range(2)]
    previous = [c.fit(x_old, y_old) for c in chains][0]
    online = fit_online(chains[0], x_old, y_old, x_new, y_new, previous)
    refit = chains[1].fit(torch.cat([x_old, x_new]), torch.cat([y_old, y_new]))
    assert len(online) == 4
    test_new, test_old = _data(0, 2, 300, 5), _data(-2, 0, 300, 6)
    assert online.mse(*test_new) < 0.25 * previous.mse(*test_new)
    for test in (test_new, test_old):
        assert online.mse(*test) < 1.25 * refit.mse(*test)


def test_fit_online_bad_input_names_the_problem():
    bnn, _, previous, (x_old, y_old, x_new, y_new) = _setup()
    with pytest.raises(ValueError, match="x_new is empty"):
        fit_online(bnn, x_old, y_old, x_new[:0], y_new[:0], previous)
    with pytest.raises(ValueError, match=r"y_old must have shape \[N, 1\]"):
        fit_online(bnn, x_old, y_old[:, None], x_new, y_new, previous)
    with pytest.raises(TypeError, match="previous must be the last fit's SampledModels"):
        fit_online(bnn, x_old, y_old, x_new, y_new, None)


def test_online_potential_is_the_hand_built_one():
    """online_potential() builds the same potential as the explicit construction of _setup()
    (same scaled rows, same KL weights), and refuses a previous fit that is not samples."""
    bnn, pot, previous, (x_old, y_old, x_new, y_new) = _setup()
    built = online_potential(bnn, x_old, y_old, x_new, y_new, previous)
    assert built.num_data == pot.num_data == 300
    for name in ("xs_old", "ys_old", "xs_new", "ys_new", "weights"):
        torch.testing.assert_close(getattr(built, name), getattr(pot, name))
    with pytest.raises(TypeError, match="previous must be the last fit's SampledModels"):
        online_potential(bnn, x_old, y_old, x_new, y_new, previous=None)


def test_online_potential_from_the_samples_log_likelihoods_is_the_same():
    """What a compacted checkpoint keeps (data_log_likelihood of the old data) builds exactly
    the potential that the samples themselves build; a tensor of the wrong width is named."""
    bnn, _, previous, (x_old, y_old, x_new, y_new) = _setup()
    built = online_potential(bnn, x_old, y_old, x_new, y_new, previous)
    loglik = data_log_likelihood(previous, x_old, y_old)
    assert loglik.shape == (len(previous), x_old.shape[0])
    again = online_potential(bnn, x_old, y_old, x_new, y_new, loglik)
    assert torch.equal(again.weights, built.weights)
    assert torch.equal(again.reference, built.reference)
    with pytest.raises(ValueError, match=rf"old_loglik must be \[k, {x_old.shape[0]}\]"):
        online_potential(bnn, x_old, y_old, x_new, y_new, loglik[:, 1:])
