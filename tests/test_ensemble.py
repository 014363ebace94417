"""ME baseline: k probabilistic networks trained side by side, independent, seeded."""

import pytest
import torch

from rombrl_lite.ensemble import Ensemble, EnsembleConfig


def _config(**kw):
    base = dict(hidden=(16, 16), activation="tanh", residual=False, members=3, adam_steps=200,
                batch_size=32)
    return EnsembleConfig(**(base | kw))


def _data(n=200, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, 1, generator=g) * 4 - 2
    return x, torch.sin(2 * x) + 0.05 * torch.randn(n, 1, generator=g)


def test_members_differ_and_fit_lowers_nll():
    x, y = _data()
    x_test, y_test = _data(seed=1)
    ens = Ensemble(1, 1, _config(), seed=0)
    ens.widen_and_scale(x, y)
    untrained = ens.net.to_sampled([ens.net.snapshot()], ens.x_scaler, ens.y_scaler, False)
    models = ens.fit(x, y)
    assert len(models) == 3
    preds = models.predict_all(x_test)
    assert (preds[0] - preds[1]).abs().max() > 1e-3, "members must differ"
    assert models.nll(x_test, y_test) < untrained.nll(x_test, y_test) - 1.0


def test_members_train_independently():
    """Changing member 1's initial weights leaves member 0's training exactly unchanged."""
    x, y = _data()
    a, b = Ensemble(1, 1, _config(), seed=2), Ensemble(1, 1, _config(), seed=2)
    with torch.no_grad():
        b.net.weights[0][1].mul_(3.0)
    ma, mb = a.fit(x, y), b.fit(x, y)
    for wa, wb in zip(ma.weights, mb.weights, strict=True):
        torch.testing.assert_close(wa[0], wb[0])
        assert not torch.allclose(wa[1], wb[1])


def test_same_seed_same_members():
    x, y = _data(n=50)
    cfg = _config(adam_steps=20)
    a, b = Ensemble(1, 1, cfg, seed=1).fit(x, y), Ensemble(1, 1, cfg, seed=1).fit(x, y)
    c = Ensemble(1, 1, cfg, seed=2).fit(x, y)
    assert all(torch.equal(p, q) for p, q in zip(a.weights, b.weights, strict=True))
    assert not torch.equal(a.weights[0], c.weights[0])


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="members must be a positive int, got 0"):
        _config(members=0)
    with pytest.raises(ValueError, match="adam_steps"):
        _config(adam_steps=-5)
    with pytest.raises(ValueError, match=r"y must have shape \[N, 1\]"):
        Ensemble(1, 1, _config()).fit(torch.zeros(4, 1), torch.zeros(4, 2))


def test_ignored_inputs_are_invisible_to_the_members_but_the_residual_keeps_them():
    """ME-TRPO's dynamics without x, y: the scaled inputs of the ignored columns are 0, so
    shifting them changes a prediction only by the shift itself (s' = s + Δ, Δ blind to them)."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(200, 6, generator=g)
    y = x[:, :4] + 0.1 * torch.sin(x[:, :4] + x[:, 4:5])
    members = Ensemble(6, 4, EnsembleConfig(hidden=(16, 16), adam_steps=30, members=2),
                       ignore_inputs=(0, 1)).fit(x, y)
    assert members.x_scaler.ignore == (0, 1)
    assert not members.x_scaler.transform(x)[:, :2].any()
    shift = torch.zeros_like(x)
    shift[:, :2] = 3.0
    moved = members.predict_all(x + shift) - members.predict_all(x)
    torch.testing.assert_close(moved, shift[:, :4].expand(2, -1, -1), atol=1e-5, rtol=0)
    again = type(members.x_scaler).from_state_dict(members.x_scaler.state_dict())
    assert again.ignore == (0, 1)
    full = Ensemble(6, 4, EnsembleConfig(hidden=(16, 16), adam_steps=30, members=2)).fit(x, y)
    assert not torch.allclose(full.predict_all(x + shift) - full.predict_all(x),
                              shift[:, :4].expand(2, -1, -1), atol=1e-3)
