"""fit_dtype: bf16 autocast of the training passes, float32 master state, clean fallback."""

import warnings

import pytest
import torch

from rombrl_lite import precision
from rombrl_lite.bnn import BNN, BNNConfig
from rombrl_lite.ensemble import Ensemble, EnsembleConfig


def _data(n=200, seed=0):
    g = torch.Generator().manual_seed(seed)
    s = torch.randn(n, 2, generator=g)
    a = torch.rand(n, 1, generator=g) * 2 - 1
    return torch.cat([s, a], 1), s + 0.3 * torch.tanh(a) + 0.01 * torch.randn(n, 2, generator=g)


def _cfg(**kw):
    return BNNConfig(**dict(hidden=(64, 64), activation="relu", adam_steps=150, burn_in=50,
                            thinning=10, num_samples=3, batch_size=32, scale=1.0) | kw)


needs_bf16 = pytest.mark.skipif(not precision.cpu_has_bf16(), reason="no native bf16 on this CPU")


def test_fit_dtype_is_validated():
    with pytest.raises(ValueError, match="fit_dtype"):
        _cfg(fit_dtype="float16")


@needs_bf16
def test_bf16_fit_keeps_float32_state_and_learns_like_float32():
    x, y = _data()
    xt, yt = _data(100, seed=1)
    full = BNN(3, 2, _cfg(), seed=0)
    half = BNN(3, 2, _cfg(fit_dtype="bfloat16"), seed=0)
    m32, m16 = full.fit(x, y), half.fit(x, y)
    assert all(p.dtype == torch.float32 for p in half.net.parameters())
    assert m16.dtype == torch.float32
    assert not torch.equal(m16.weights[1], m32.weights[1]), "bf16 passes must change the chain"
    assert abs(m16.nll(xt, yt) - m32.nll(xt, yt)) < 0.5
    ens = Ensemble(3, 2, EnsembleConfig(hidden=(64, 64), adam_steps=100, batch_size=32,
                                        fit_dtype="bfloat16"), seed=0)
    assert len(ens.fit(x, y)) == 5


def test_without_native_bf16_the_fit_is_float32_with_one_warning(monkeypatch):
    monkeypatch.setattr(precision, "cpu_has_bf16", lambda: False)
    precision._warn_float32.cache_clear()
    x, y = _data(60)
    cfg = dict(adam_steps=5, burn_in=3, thinning=2, num_samples=2)
    with pytest.warns(UserWarning, match="float32 is used") as caught:
        fallback = BNN(3, 2, _cfg(fit_dtype="bfloat16", **cfg), seed=3).fit(x, y)
        BNN(3, 2, _cfg(fit_dtype="bfloat16", **cfg), seed=3).fit(x, y)
    assert len([w for w in caught if "float32" in str(w.message)]) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        reference = BNN(3, 2, _cfg(**cfg), seed=3).fit(x, y)
    for a, b in zip(fallback.weights, reference.weights, strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize("has_bf16", [True, False])
def test_auto_is_bf16_exactly_where_the_cpu_has_bf16_units(monkeypatch, has_bf16):
    monkeypatch.setattr(precision, "cpu_has_bf16", lambda: has_bf16)
    precision._warn_float32.cache_clear()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "auto" falls back silently: it asked for nothing
        assert precision.effective("auto") == ("bfloat16" if has_bf16 else "float32")
        assert precision.torch_dtype("auto") == (torch.bfloat16 if has_bf16 else torch.float32)
        assert precision.effective("float32") == "float32"
        on = isinstance(precision.fit_autocast("auto"), torch.autocast)
    assert on is has_bf16
    if not has_bf16:
        with pytest.warns(UserWarning, match="rollout_dtype='bfloat16'"):
            assert precision.torch_dtype("bfloat16") == torch.float32


def test_the_paper_profile_takes_the_fast_defaults_and_quick_keeps_its_own():
    from rombrl_lite.config import ExperimentConfig, resolve

    paper = resolve(ExperimentConfig("hopper", "online_bnn_mlp", "paper"))
    quick = resolve(ExperimentConfig("hopper", "online_bnn_mlp", "quick"))
    assert (paper.dynamics.sghmc_noise, paper.dynamics.fit_dtype, paper.rollout_dtype) == (
        "counter", "auto", "auto")
    assert (quick.dynamics.sghmc_noise, quick.dynamics.fit_dtype, quick.rollout_dtype) == (
        "torch", "float32", "float32")
    assert paper.dynamics.flush_denormal and not quick.dynamics.flush_denormal
    ensemble = resolve(ExperimentConfig("hopper", "me_trpo", "paper"))
    assert ensemble.dynamics.fit_dtype == "auto" and not hasattr(ensemble.dynamics, "sghmc_noise")


def test_flush_denormals_zeroes_denormals_inside_the_block_only():
    tiny = torch.tensor([1e-30], dtype=torch.float32)
    assert float(tiny * 1e-10) > 0  # a denormal (~1e-40) by default
    with precision.flush_denormals(True):
        assert float(tiny * 1e-10) == 0.0
    assert float(tiny * 1e-10) > 0
    with precision.flush_denormals(False):
        assert float(tiny * 1e-10) > 0
