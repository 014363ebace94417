"""TRPO pieces against known answers: CG vs a direct solve, the Fisher-vector product vs the
explicit Fisher matrix, the baseline and GAE, the trust region after an update, padding."""

import copy

import pytest
import torch

from rombrl_lite.policies import GaussianLSTMPolicy, GaussianMLPPolicy, gaussian_log_prob
from rombrl_lite.trajectories import Trajectories
from rombrl_lite.trpo import (
    LinearFeatureBaseline,
    TRPOConfig,
    advantages,
    conjugate_gradient,
    fisher_vector_product,
    flat_grad,
    flat_params,
    gae,
    reward_to_go,
    surrogate,
    update,
)


def _batch(policy, N=6, T=8, seed=0, dtype=torch.float32, target=0.5):
    """Actions sampled from ``policy``, ragged lengths, reward −(a − target)² (a signal)."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(N, T, policy.obs_dim, generator=g, dtype=dtype)
    lengths = torch.randint(T // 2, T + 1, (N,), generator=g)
    lengths[0] = T
    mask = torch.arange(T)[None] < lengths[:, None]
    actions = torch.randn(N, T, policy.act_dim, generator=g, dtype=dtype)
    with torch.no_grad():  # a ~ π(·|h): sample sequentially so a_{t-1} is the policy's own
        state, prev, acts = policy.initial_state(N), torch.zeros(N, policy.act_dim, dtype=dtype), []
        for t in range(T):
            mean, state = policy.act(obs[:, t], prev, state, deterministic=True)
            prev = mean + policy.log_std.exp() * actions[:, t]
            acts.append(prev)
        actions = torch.stack(acts, 1)
    rewards = -((actions - target) ** 2).sum(-1)
    return Trajectories(obs, actions, rewards, mask)


def _policy(kind, dtype=torch.float32, seed=0, obs_dim=3, act_dim=2, hidden=None):
    torch.manual_seed(seed)
    if kind == "mlp":
        pol = GaussianMLPPolicy(obs_dim, act_dim, hidden=hidden or (32, 32))
    else:
        pol = GaussianLSTMPolicy(obs_dim, act_dim, hidden=hidden or 32)
    return pol.to(dtype)


def test_conjugate_gradient_matches_direct_solve():
    g = torch.Generator().manual_seed(0)
    M = torch.randn(8, 8, generator=g, dtype=torch.float64)
    A = M @ M.T + 0.5 * torch.eye(8, dtype=torch.float64)
    b = torch.randn(8, generator=g, dtype=torch.float64)
    x = conjugate_gradient(lambda v: A @ v, b, iters=8, residual_tol=0.0)  # exact in n steps
    assert torch.allclose(x, torch.linalg.solve(A, b), rtol=1e-6, atol=1e-8)
    x10 = conjugate_gradient(lambda v: A @ v, b, iters=10)  # the paper's 10 iterations
    assert torch.allclose(x10, torch.linalg.solve(A, b), rtol=1e-6, atol=1e-8)
    assert torch.equal(conjugate_gradient(lambda v: A @ v, torch.zeros(8, dtype=A.dtype)),
                       torch.zeros(8, dtype=A.dtype))
    with pytest.raises(ValueError, match="iters must be >= 1"):
        conjugate_gradient(lambda v: v, b, iters=0)


def _explicit_fisher(policy, batch):
    """F = mean over valid steps of J_tᵀ diag(1/σ²) J_t (mean block) + 2 on each log σ_i: the
    Fisher information of the Gaussian, computed from per-output gradients, no KL involved."""
    params = [p for p in policy.parameters()]
    mean, log_std = policy.distribution(batch.obs, batch.prev_actions)
    means = mean[batch.mask]  # [n, A]
    n, A = means.shape
    inv_var = torch.exp(-2 * log_std.detach())
    F = 0
    for i in range(n):
        for j in range(A):
            J = flat_grad(means[i, j], params, retain_graph=True)
            F = F + inv_var[j] * torch.outer(J, J) / n
    start = 0
    for p in params:
        if p is policy.log_std:
            idx = torch.arange(start, start + p.numel())
            F[idx, idx] += 2.0
        start += p.numel()
    return F


@pytest.mark.parametrize("kind", ["mlp", "lstm"])
@pytest.mark.parametrize("mode", ["exact", "finite_difference"])
def test_fisher_vector_product_matches_explicit_fisher(kind, mode):
    pol = _policy(kind, torch.float64, hidden=(5, 4) if kind == "mlp" else 4)
    batch = _batch(pol, N=3, T=4, dtype=torch.float64)
    F = _explicit_fisher(pol, batch)
    cfg = TRPOConfig(fvp=mode, damping=1e-3)
    with torch.no_grad():
        old = tuple(t.detach().clone() for t in pol.distribution(batch.obs, batch.prev_actions))
    fvp = fisher_vector_product(pol, batch, old, cfg)
    v = torch.randn(F.shape[0], generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    tol = 1e-9 if mode == "exact" else 1e-4  # central differences: O(h²) error
    assert torch.allclose(fvp(v), F @ v + 1e-3 * v, rtol=tol, atol=tol)
    theta = flat_params(pol)
    fvp(v)
    assert torch.equal(flat_params(pol), theta), "the FVP must leave the parameters in place"


@pytest.mark.parametrize("kind", ["mlp", "lstm"])
def test_finite_difference_fvp_is_accurate_in_float32(kind):
    pol = _policy(kind)
    batch = _batch(pol, N=20, T=10)
    with torch.no_grad():
        old = tuple(t.detach().clone() for t in pol.distribution(batch.obs, batch.prev_actions))
    v = torch.randn(flat_params(pol).numel(), generator=torch.Generator().manual_seed(2)) * 1e-2
    exact = fisher_vector_product(pol, batch, old, TRPOConfig())(v)
    fd = fisher_vector_product(pol, batch, old, TRPOConfig(fvp="finite_difference"))(v)
    assert float((fd - exact).norm() / exact.norm()) < 1e-2


def test_linear_baseline_fits_linear_data_exactly():
    g = torch.Generator().manual_seed(0)
    obs = torch.rand(4, 10, 3, generator=g, dtype=torch.float64) * 4 - 2
    mask = torch.ones(4, 10, dtype=torch.bool)
    mask[1, 6:] = False
    phi = LinearFeatureBaseline.features(obs)
    assert phi.shape == (4, 10, 2 * 3 + 4)
    w = torch.randn(phi.shape[-1], generator=g, dtype=torch.float64)
    y = phi @ w
    base = LinearFeatureBaseline(ridge=1e-5)
    base.fit(obs, y, mask)
    assert torch.allclose(base.predict(obs, mask)[mask], y[mask], atol=1e-3)
    assert (base.predict(obs, mask)[~mask] == 0).all()
    # clipping at ±10: features of a huge observation equal those of ±10
    assert torch.equal(LinearFeatureBaseline.features(torch.full((1, 1, 1), 1e6))[..., 0],
                       torch.full((1, 1), 10.0))


def test_reward_to_go_and_gae_known_answers():
    rewards = torch.tensor([[1.0, 2.0, 3.0], [4.0, 5.0, 9.0]])
    mask = torch.tensor([[True, True, True], [True, True, False]])
    assert torch.equal(reward_to_go(rewards, mask, 1.0),
                       torch.tensor([[6.0, 5.0, 3.0], [9.0, 5.0, 0]]))
    assert torch.allclose(reward_to_go(rewards, mask, 0.5), torch.tensor([[2.75, 3.5, 3.0],
                                                                          [6.5, 5.0, 0.0]]))
    values = torch.tensor([[0.5, -1.0, 2.0], [3.0, 1.0, 7.0]])
    # γ = λ = 1: the advantage is reward-to-go minus baseline
    assert torch.allclose(gae(rewards, values, mask, 1.0, 1.0),
                          (reward_to_go(rewards, mask, 1.0) - values) * mask)
    # λ = 0: the one-step TD error r_t + γ V_{t+1} − V_t, with V = 0 after the end
    td = torch.tensor([[1.0 - 1.0 - 0.5, 2.0 + 2.0 + 1.0, 3.0 - 2.0], [4 + 1.0 - 3, 5 - 1.0, 0]])
    assert torch.allclose(gae(rewards, values, mask, 1.0, 0.0), td)


def test_advantages_standardised_over_valid_steps():
    pol = _policy("mlp")
    batch = _batch(pol)
    adv, _, _ = advantages(batch, TRPOConfig())
    valid = adv[batch.mask]
    assert abs(float(valid.mean())) < 1e-5 and abs(float(valid.std(unbiased=False)) - 1) < 1e-4
    assert (adv[~batch.mask] == 0).all()


@pytest.mark.parametrize("kind", ["mlp", "lstm"])
def test_update_respects_trust_region_and_improves_surrogate(kind):
    pol = _policy(kind)
    batch = _batch(pol, N=8, T=10)
    cfg = TRPOConfig()
    before = copy.deepcopy(pol)
    diag = update(pol, batch, cfg)
    assert diag["accepted"], diag
    assert 0 < diag["mean_kl"] <= cfg.max_kl
    assert diag["surr_after"] > diag["surr_before"] and diag["surr_gain"] > 0
    assert 1 <= diag["ls_tries"] <= cfg.max_backtracks
    assert diag["step_fraction"] == cfg.backtrack_ratio ** (diag["ls_tries"] - 1)
    # the reported numbers are what they claim: recompute KL and surrogate independently
    from rombrl_lite.policies import mean_kl
    with torch.no_grad():
        old = before.distribution(batch.obs, batch.prev_actions)
        new = pol.distribution(batch.obs, batch.prev_actions)
        assert abs(float(mean_kl(old, new, batch.mask)) - diag["mean_kl"]) < 1e-6
        adv, _, _ = advantages(batch, cfg)
        old_logp = gaussian_log_prob(batch.actions, *old)
        assert abs(float(surrogate(new, batch, adv, old_logp)) - diag["surr_after"]) < 1e-5


def test_rejected_step_leaves_parameters_exactly_unchanged():
    pol = _policy("lstm")
    b = _batch(pol)
    flat = Trajectories(b.obs, b.actions, torch.zeros_like(b.rewards), b.mask)  # no signal
    theta = flat_params(pol)
    diag = update(pol, flat, TRPOConfig())
    assert not diag["accepted"] and diag["step_fraction"] == 0.0 and diag["mean_kl"] == 0.0
    assert diag["ls_tries"] == 0  # zero gradient: sᵀFs = 0, no trust-region step to search
    assert torch.equal(flat_params(pol), theta)


@pytest.mark.parametrize("kind", ["mlp", "lstm"])
def test_padding_never_changes_the_loss(kind):
    pol = _policy(kind, torch.float64)
    batch = _batch(pol, N=5, T=7, dtype=torch.float64)
    extra = 4  # append garbage steps (even NaN) marked invalid

    def pad(x, fill):
        return torch.cat([x, torch.full((x.shape[0], extra, *x.shape[2:]), fill, dtype=x.dtype)], 1)

    mask = torch.cat([batch.mask, torch.zeros(5, extra, dtype=torch.bool)], 1)
    long = Trajectories(pad(batch.obs, float("nan")), pad(batch.actions, 1e3),
                        pad(batch.rewards, -7.0), mask)
    # damping 0.1 for the comparison of whole updates: with 1e-5, this tiny batch's Fisher
    # (rank <= 60, thousands of parameters) lets CG amplify 1e-17 rounding differences
    cfg = TRPOConfig(damping=0.1)
    results = []
    for b in (batch, long):
        p = copy.deepcopy(pol)
        adv, _, _ = advantages(b, cfg)
        with torch.no_grad():
            old = tuple(t.detach() for t in p.distribution(b.obs, b.prev_actions))
        surr = surrogate(p.distribution(b.obs, b.prev_actions), b, adv,
                         gaussian_log_prob(b.actions, *old))
        grad = flat_grad(surr, list(p.parameters()))
        fv = fisher_vector_product(p, b, old, cfg)(torch.ones_like(grad))
        diag = update(p, b, cfg)
        results.append((float(surr.detach()), grad, fv, diag, flat_params(p)))
    (s1, g1, f1, d1, t1), (s2, g2, f2, d2, t2) = results
    assert abs(s1 - s2) < 1e-12 and torch.allclose(g1, g2, rtol=0, atol=1e-12)
    assert torch.allclose(f1, f2, rtol=0, atol=1e-12)
    assert d1["accepted"] and d1["ls_tries"] == d2["ls_tries"]
    assert abs(d1["mean_kl"] - d2["mean_kl"]) < 1e-10 and torch.allclose(t1, t2, atol=1e-9)


def test_same_batch_same_update():
    thetas = []
    for _ in range(2):
        pol = _policy("lstm", seed=4)
        update(pol, _batch(pol, seed=3), TRPOConfig())
        thetas.append(flat_params(pol))
    assert torch.equal(thetas[0], thetas[1])


def test_persistent_baseline_follows_rllab_order():
    pol = _policy("mlp")
    batch = _batch(pol)
    base = LinearFeatureBaseline()
    _, returns, values = advantages(batch, TRPOConfig(), baseline=base)
    assert (values == 0).all(), "first batch: predicted before any fit"
    assert base.coeffs is not None
    _, _, values2 = advantages(batch, TRPOConfig(), baseline=base)
    _, _, fresh = advantages(batch, TRPOConfig())
    assert torch.allclose(values2, fresh)


def test_bad_input_raises_clearly():
    with pytest.raises(ValueError, match="bad max_kl=-0.1"):
        TRPOConfig(max_kl=-0.1)
    with pytest.raises(ValueError, match="bad backtrack_ratio=1.5"):
        TRPOConfig(backtrack_ratio=1.5)
    with pytest.raises(ValueError, match="unknown fvp 'lbfgs'"):
        TRPOConfig(fvp="lbfgs")
    pol = _policy("mlp")
    with pytest.raises(TypeError, match="batch must be a Trajectories"):
        update(pol, {"obs": 1}, TRPOConfig())
    with pytest.raises(TypeError, match="cfg must be a TRPOConfig"):
        update(pol, _batch(pol), {"max_kl": 0.01})
    with pytest.raises(ValueError, match=r"\(obs_dim, act_dim\) = \(4, 2\)"):
        update(pol, _batch(_policy("mlp", obs_dim=4)), TRPOConfig())
    with pytest.raises(ValueError, match="ridge must be > 0"):
        LinearFeatureBaseline(ridge=0.0)
