"""SGHMC with ``noise="torch"`` moves a chain through bit-identical states to the first
implementation, so every run made before the counter noise keeps its chain.

The reference is that implementation, frozen in ``tests/reference_sghmc.py``. Both run
the BNN's loop: a minibatch drawn from the SAME generator as the sampler's noise, the cost,
backward, step. The network has a 300x256 layer (above torch's 32 768-element grain, so 2
threads split it) and odd sizes (vectorised loops end in scalar tails)."""

import pytest
import torch
from reference_sghmc import SGHMC as ReferenceSGHMC

from rombrl_lite.bnn import ModelConfig, ProbabilisticMLP
from rombrl_lite.sghmc import SGHMC

IN, OUT, HIDDEN, N = 13, 7, (300, 256), 300


def _chain(sampler_class, steps: int, burn_in: int, grad_clip=None):
    """Parameters after every step, the sampler state and the generator's final state."""
    gen = torch.Generator().manual_seed(11)
    x, y = torch.randn(N, IN, generator=gen), torch.randn(N, OUT, generator=gen)
    net = ProbabilisticMLP(1, IN, OUT, HIDDEN, "relu", gen)
    cfg = ModelConfig(hidden=HIDDEN)
    opt = sampler_class(net.parameters(), N, lr=3e-3, mdecay=0.05, scale=5.0, burn_in=burn_in,
                        grad_clip=grad_clip, generator=gen)
    path = []
    for _ in range(steps):
        opt.zero_grad(set_to_none=True)
        idx = torch.randint(N, (1, 32), generator=gen)  # the minibatch: same generator
        loss = net.cost(x[idx], y[idx], N, cfg).sum()
        loss.backward()
        opt.step()
        path.append(torch.cat([p.detach().flatten() for p in net.parameters()]))
    state = {k: torch.cat([opt.state[p][k].flatten() for p in net.parameters()])
             for k in ("tau", "g_bar", "v_hat", "m_inv", "v")}
    return torch.stack(path), state, gen.get_state()


@pytest.fixture(params=[1, 2], ids=["1-thread", "2-threads"])
def threads(request):
    before = torch.get_num_threads()
    torch.set_num_threads(request.param)
    yield request.param
    torch.set_num_threads(before)


@pytest.mark.parametrize("grad_clip", [None, 0.5])
def test_chain_is_bit_identical_in_burn_in_and_sampling(threads, grad_clip):
    burn_in, steps = 12, 30  # 12 adapting steps, then 18 with M⁻¹ frozen
    ref_path, ref_state, ref_gen = _chain(ReferenceSGHMC, steps, burn_in, grad_clip)
    path, state, gen = _chain(SGHMC, steps, burn_in, grad_clip)
    assert not torch.equal(ref_path[burn_in - 1], ref_path[-1]), "the chain must move"
    for t in range(steps):
        assert torch.equal(path[t], ref_path[t]), f"step {t + 1} differs"
    for key, value in ref_state.items():
        assert torch.equal(state[key], value), key
    assert torch.equal(gen, ref_gen), "the generator must end in the same state"


def test_bnn_fit_gives_the_same_samples_as_with_the_reference_sampler(monkeypatch, threads):
    """BNN.fit's loop (minibatches and noise from one generator) with ``sghmc_noise="torch"``."""
    from rombrl_lite import bnn

    g = torch.Generator().manual_seed(0)
    x = torch.randn(200, 5, generator=g)
    y = x[:, :3] + 0.1 * torch.randn(200, 3, generator=g)
    cfg = bnn.BNNConfig(hidden=(300, 256), adam_steps=5, burn_in=6, thinning=3, num_samples=3,
                        batch_size=20)
    new = bnn.BNN(5, 3, cfg, seed=1).fit(x, y)
    monkeypatch.setattr(bnn, "FusedSGHMC", lambda *args, noise, **kw: ReferenceSGHMC(*args, **kw))
    ref = bnn.BNN(5, 3, cfg, seed=1).fit(x, y)
    for a, b in zip([*new.weights, *new.biases, new.log_q], [*ref.weights, *ref.biases, ref.log_q],
                    strict=True):
        assert torch.equal(a, b)


def test_groups_of_equal_shapes_and_a_non_contiguous_parameter():
    """Two groups with equal shapes (one noise buffer each) and a transposed leaf."""
    def run(sampler_class):
        gen = torch.Generator().manual_seed(5)
        a = torch.randn(70000, generator=gen).requires_grad_()
        b = torch.randn(70000, generator=gen).requires_grad_()
        c = torch.randn(40, 30, generator=gen).t().requires_grad_()  # not contiguous
        opt = sampler_class([{"params": [a]}, {"params": [b, c], "lr": 0.02}], 50, lr=0.05,
                            mdecay=0.05, burn_in=4, generator=gen)
        for _ in range(9):
            opt.zero_grad()
            ((a - 1).pow(2).sum() + b.pow(4).sum() + c.sin().sum()).div(50).backward()
            opt.step()
        return [t.detach() for t in (a, b, c)], gen.get_state()

    (ref, ref_gen), (new, new_gen) = run(ReferenceSGHMC), run(SGHMC)
    assert all(torch.equal(x, y) for x, y in zip(ref, new, strict=True))
    assert torch.equal(ref_gen, new_gen)
