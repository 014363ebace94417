"""The counter-based Gaussian and the compiled SGHMC step (rombrl_lite.sghmc_fused).

The counter noise must be a standard normal sample (moments, tails, no correlation between
neighbours or keys) that depends on nothing but its key; the compiled step must move a chain
through the readable step's states up to float rounding, in burn-in and in sampling."""

import math

import pytest
import torch

from rombrl_lite import sghmc_fused
from rombrl_lite.bnn import ModelConfig, ProbabilisticMLP
from rombrl_lite.sghmc import SGHMC, counter_normal, tensor_keys
from rombrl_lite.sghmc_fused import FusedSGHMC

N = 1_000_001  # odd: the last element has no partner in the Box-Muller pairs


def _key(k):
    return torch.tensor(k, dtype=torch.int32)


def test_counter_normal_is_a_standard_normal_sample():
    z = counter_normal(N, _key(12345)).double()
    se = 1 / math.sqrt(N)
    assert z.shape == (N,) and torch.isfinite(z).all()
    assert abs(z.mean()) < 5 * se
    assert abs(z.var() - 1) < 5 * math.sqrt(2) * se
    assert abs((z**3).mean()) < 5 * math.sqrt(15) * se  # skewness 0
    assert abs((z**4).mean() - 3) < 5 * math.sqrt(96) * se  # kurtosis 3
    # tails: P(|z| > 3) = 0.0027 (binomial standard error ~5e-5); 24-bit uniforms reach 5.8
    assert abs((z.abs() > 3).double().mean() - 0.0026998) < 5 * math.sqrt(0.0027 / N)
    assert z.abs().max() > 4.5
    # neighbours, the two halves of the pairs, and two keys are uncorrelated
    half = (N + 1) // 2
    other = counter_normal(N, _key(12346)).double()
    for a, b in ((z[:-1], z[1:]), (z[: N - half], z[half:]), (z, other)):
        assert abs(torch.corrcoef(torch.stack([a, b]))[0, 1]) < 5 * se * math.sqrt(2)


def test_counter_normal_depends_only_on_its_key_and_length():
    a = counter_normal(1000, _key(7))
    assert torch.equal(a, counter_normal(1000, _key(7)))
    assert not torch.equal(a, counter_normal(1000, _key(8)))
    # the first pairs do not depend on how many follow: cosines are the first half
    assert torch.equal(counter_normal(1000, _key(7))[:300], counter_normal(2000, _key(7))[:300])
    keys = tensor_keys(2**31 - 2, 3)
    assert all(-(2**31) <= k < 2**31 for k in keys) and len(set(keys)) == 3


def _chain(cls, steps, burn_in, **kw):
    """A BNN-like loop: minibatch, cost, backward, step; the parameters after every step."""
    gen = torch.Generator().manual_seed(11)
    n = 300
    x, y = torch.randn(n, 13, generator=gen), torch.randn(n, 7, generator=gen)
    net = ProbabilisticMLP(1, 13, 7, (300, 256), "relu", gen)
    cfg = ModelConfig(hidden=(300, 256))
    opt = cls(net.parameters(), n, lr=3e-3, mdecay=0.05, scale=5.0, burn_in=burn_in,
              generator=gen, noise="counter", **kw)
    path = []
    for _ in range(steps):
        opt.zero_grad(set_to_none=True)
        idx = torch.randint(n, (1, 32), generator=gen)
        net.cost(x[idx], y[idx], n, cfg).sum().backward()
        opt.step()
        path.append(torch.cat([p.detach().flatten() for p in net.parameters()]))
    state = {k: torch.cat([opt.state[p][k].flatten() for p in net.parameters()])
             for k in ("tau", "g_bar", "v_hat", "m_inv", "sigma", "v")}
    return torch.stack(path), state, gen.get_state()


@pytest.mark.parametrize("grad_clip", [None, 0.5])
def test_compiled_step_follows_the_readable_chain(monkeypatch, grad_clip):
    monkeypatch.setattr(sghmc_fused, "FUSE_MIN", 0)  # this 0.15M-parameter net is compiled too
    if sghmc_fused._compiled() is None:
        pytest.skip("torch.compile does not work on this machine (no C++ compiler)")
    burn_in, steps = 12, 30
    ref, ref_state, ref_gen = _chain(SGHMC, steps, burn_in, grad_clip=grad_clip)
    new, state, gen = _chain(FusedSGHMC, steps, burn_in, grad_clip=grad_clip)
    moved = (ref[-1] - ref[0]).abs().max()
    assert moved > 1e-3, "the chain must move"
    # float rounding only (fused multiply-adds): far below one step's move
    assert (new - ref).abs().max() < 1e-5 * max(1.0, float(moved)), (new - ref).abs().max()
    for key, value in ref_state.items():
        assert torch.allclose(state[key], value, rtol=1e-4, atol=1e-9), key
    assert torch.equal(gen, ref_gen), "both draw the same keys from the generator"


def test_small_groups_and_torch_noise_take_the_readable_step(monkeypatch):
    """Below FUSE_MIN, or with torch's noise, FusedSGHMC is SGHMC bit for bit."""
    def run(cls, noise):
        gen = torch.Generator().manual_seed(2)
        p = torch.randn(5000, generator=gen).requires_grad_()
        opt = cls([p], 50, lr=0.05, mdecay=0.05, burn_in=4, generator=gen, noise=noise)
        for _ in range(8):
            opt.zero_grad()
            (p - 1).pow(2).sum().div(50).backward()
            opt.step()
        return p.detach()

    monkeypatch.setattr(sghmc_fused, "_compiled", lambda: pytest.fail("must not compile"))
    for noise in ("torch", "counter"):
        assert torch.equal(run(FusedSGHMC, noise), run(SGHMC, noise))


def test_a_failing_compile_falls_back_to_the_readable_step_with_one_warning(monkeypatch):
    """A compiler that fails at the first real call (not at the warm-up): the step warns once
    and the chain goes on exactly as the readable sampler's (the same keys)."""
    def broken(*args):
        raise RuntimeError("no compiler")

    monkeypatch.setattr(sghmc_fused, "FUSE_MIN", 0)
    monkeypatch.setattr(sghmc_fused, "_compiled", lambda: (broken, broken))

    def run(cls):
        gen = torch.Generator().manual_seed(4)
        p = torch.randn(3000, generator=gen).requires_grad_()
        opt = cls([p], 50, lr=0.05, mdecay=0.05, burn_in=3, generator=gen, noise="counter")
        for _ in range(6):
            opt.zero_grad()
            (p - 1).pow(2).sum().div(50).backward()
            opt.step()
        return p.detach()

    with pytest.warns(UserWarning, match="compiled step failed") as caught:
        fused = run(FusedSGHMC)
    assert len(caught) == 1
    assert torch.equal(fused, run(SGHMC))
