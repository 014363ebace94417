"""Scale-adapted SGHMC (docs/method.md §3): analytic posterior, the update equations, adaptation."""

import copy
import math

import pytest
import torch

from rombrl_lite.bnn import BNNConfig
from rombrl_lite.sghmc import SGHMC


def _linear_regression(n=40, d=2, noise=0.5, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, d, generator=g)
    x[:, 1] = 1.0  # an intercept column
    y = x @ torch.tensor([1.5, -0.5]) + noise * torch.randn(n, generator=g)
    # flat prior + Gaussian likelihood: posterior N((XᵀX)⁻¹Xᵀy, σ²(XᵀX)⁻¹)
    cov = noise**2 * torch.linalg.inv(x.T @ x)
    mean = torch.linalg.solve(x.T @ x, x.T @ y)
    return x, y, noise, mean, cov


def _run_chains(scale, chains=500, steps=2500, burn_in=500, keep_from=800, lr=0.05, seed=1,
                xi="torch"):
    """Independent chains as rows of one parameter: U = Σ_chains U_c, so they do not interact."""
    x, y, noise, mean, cov = _linear_regression()
    n = x.shape[0]
    w = torch.zeros(chains, 2, requires_grad=True)
    opt = SGHMC([w], num_data=n, mdecay=0.05, lr=lr, scale=scale, burn_in=burn_in,
                generator=torch.Generator().manual_seed(seed), noise=xi)
    kept = []
    for t in range(steps):
        opt.zero_grad()
        cost = (0.5 * (y - w @ x.T).pow(2) / noise**2).sum() / n  # c = U/N per chain
        cost.backward()
        opt.step()
        if t >= keep_from and t % 10 == 0:
            kept.append(w.detach().clone())
    return torch.cat(kept), mean, cov


@pytest.mark.parametrize("noise", ["torch", "counter"])
@pytest.mark.parametrize("scale", [1.0, 3.0])
def test_matches_analytic_blr_posterior(scale, noise):
    """Samples of exp(−scale·U) have the analytic mean and covariance/scale, with either noise.

    Tolerance: mean within 0.1 posterior std; covariance entries within 12 % of the largest
    variance (Monte Carlo error with 500 chains x 170 kept draws is ~3 %, discretisation ~3 %)."""
    samples, mean, cov = _run_chains(scale, xi=noise)
    target_cov = cov / scale
    std = target_cov.diag().sqrt()
    assert torch.all((samples.mean(0) - mean).abs() < 0.1 * std), (samples.mean(0), mean)
    err = (torch.cov(samples.T) - target_cov).abs().max()
    assert err < 0.12 * target_cov.diag().max(), (torch.cov(samples.T), target_cov)


def test_steps_follow_the_equations():
    """Two burn-in steps and one sampling step against docs/method.md §3 written out by hand."""
    theta = torch.tensor([0.3, -1.2, 2.0])
    grads = [torch.tensor([0.5, -2.0, 0.1]), torch.tensor([-1.0, 0.7, 4.0]),
             torch.tensor([0.2, 0.2, -3.0])]
    lr, m, scale, n = 0.01, 0.05, 2.0, 10
    p = theta.clone().requires_grad_(True)
    opt = SGHMC([p], num_data=n, lr=lr, mdecay=m, scale=scale, burn_in=2,
                generator=torch.Generator().manual_seed(7))
    ref_gen = torch.Generator().manual_seed(7)
    tau, g_bar, v_hat, v = torch.ones(3), torch.ones(3), torch.ones(3), torch.zeros(3)
    eps_s = lr / math.sqrt(scale * n)
    for t, g in enumerate(grads):
        p.grad = g.clone()
        opt.step()
        if t < 2:  # burn-in: adapt
            r = 1 / (tau + 1)
            tau = tau - g_bar**2 * tau / v_hat + 1
            g_bar = (1 - r) * g_bar + r * g
            v_hat = (1 - r) * v_hat + r * g**2
        m_inv = 1 / v_hat.sqrt()
        sigma = (2 * eps_s**2 * m * m_inv - eps_s**4).clamp_min(1e-16).sqrt()
        v = v - lr**2 * m_inv * g - m * v + sigma * torch.empty(3).normal_(generator=ref_gen)
        theta = theta + v
        torch.testing.assert_close(p.detach(), theta)
    state = opt.state[p]
    torch.testing.assert_close(state["tau"], tau)
    torch.testing.assert_close(state["g_bar"], g_bar)
    torch.testing.assert_close(state["v_hat"], v_hat)
    torch.testing.assert_close(state["m_inv"], 1 / v_hat.sqrt())


def test_preconditioner_frozen_after_burn_in():
    p = torch.zeros(50, requires_grad=True)
    opt = SGHMC([p], num_data=10, mdecay=0.05, lr=0.01, burn_in=20,
                generator=torch.Generator().manual_seed(0))
    history = []
    for t in range(60):
        assert opt.adapting == (t < 20)
        p.grad = torch.randn(50) * (1 + t)  # gradients keep changing scale
        opt.step()
        history.append(opt.state[p]["m_inv"].clone())
    assert not torch.equal(history[0], history[19]), "M⁻¹ must adapt during burn-in"
    for later in history[20:]:
        assert torch.equal(later, history[19]), "M⁻¹ changed after burn-in"
    opt.start_burn_in(5)
    p.grad = torch.randn(50)
    opt.step()
    assert not torch.equal(opt.state[p]["m_inv"], history[19])


@pytest.mark.parametrize("noise", ["torch", "counter"])
def test_same_seed_same_chain_and_different_seed_differs(noise):
    def chain(seed):
        p = torch.ones(20, requires_grad=True)
        opt = SGHMC([p], num_data=5, mdecay=0.05, lr=0.05, burn_in=10,
                    generator=torch.Generator().manual_seed(seed), noise=noise)
        for _ in range(30):
            opt.zero_grad()
            (p.pow(2).sum() / 5).backward()
            opt.step()
        return p.detach()

    assert torch.equal(chain(3), chain(3))
    assert not torch.equal(chain(3), chain(4))


def test_state_dict_resumes_the_same_chain():
    def make(p, gen):
        return SGHMC([p], num_data=5, mdecay=0.05, lr=0.05, burn_in=8, generator=gen)

    def steps(p, opt, n):
        for _ in range(n):
            opt.zero_grad()
            (p.pow(2).sum() / 5).backward()
            opt.step()

    p, gen = torch.ones(6, requires_grad=True), torch.Generator().manual_seed(0)
    opt = make(p, gen)
    steps(p, opt, 5)
    saved = copy.deepcopy(opt.state_dict())  # as torch.save would freeze it
    rng, theta = gen.get_state(), p.detach().clone()
    steps(p, opt, 10)
    q, gen2 = theta.clone().requires_grad_(True), torch.Generator()
    gen2.set_state(rng)
    resumed = make(q, gen2)
    resumed.start_burn_in(0)
    resumed.load_state_dict(saved)
    assert resumed.adapting
    steps(q, resumed, 10)
    assert torch.equal(p.detach(), q.detach())


def test_grad_clip_clips_elementwise():
    def one_step(grad, clip):
        p = torch.zeros(3, requires_grad=True)
        opt = SGHMC([p], num_data=4, mdecay=0.05, lr=0.1, burn_in=2, grad_clip=clip,
                    generator=torch.Generator().manual_seed(0))
        for _ in range(2):
            p.grad = grad.clone()
            opt.step()
        return p.detach()

    big = torch.tensor([1e6, -1e6, 3.0])
    clipped = torch.tensor([10.0, -10.0, 3.0])
    torch.testing.assert_close(one_step(big, 10.0), one_step(clipped, None))


@pytest.mark.parametrize(
    "kwargs, name",
    [(dict(lr=-1e-3), "lr"), (dict(lr=0.0), "lr"), (dict(mdecay=1.5), "mdecay"),
     (dict(scale=0.0), "scale"), (dict(num_data=0), "num_data"), (dict(burn_in=-1), "burn_in"),
     (dict(grad_clip=-1.0), "grad_clip"), (dict(lr=float("nan")), "lr")],
)
def test_bad_hyper_parameters_are_named(kwargs, name):
    args = dict(num_data=10, lr=1e-3, mdecay=0.05) | kwargs
    with pytest.raises(ValueError, match=name):
        SGHMC([torch.zeros(2, requires_grad=True)], **args)


def test_config_validates():
    with pytest.raises(ValueError, match="sghmc_lr"):
        BNNConfig(sghmc_lr=-0.1)
    with pytest.raises(ValueError, match="mdecay"):
        BNNConfig(mdecay=1.0)
