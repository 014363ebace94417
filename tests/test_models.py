"""SampledModels: the batched forward equals each model's own forward; metrics; errors."""

import math

import pytest
import torch

from rombrl_lite.models import MinMaxScaler, SampledModels


def _models(k=4, in_dim=5, out_dim=3, hidden=(8, 6), residual=True, seed=0):
    g = torch.Generator().manual_seed(seed)
    sizes = [in_dim, *hidden, out_dim]
    weights = [torch.randn(k, a, b, generator=g) / math.sqrt(a)
               for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
    biases = [torch.randn(k, 1, b, generator=g) for b in sizes[1:]]
    log_q = torch.randn(k, out_dim, generator=g) * 0.3
    data_x = torch.randn(50, in_dim, generator=g) * 3 + 1
    data_y = torch.randn(50, out_dim, generator=g) * 2
    xs = MinMaxScaler(in_dim).update(data_x)
    ys = MinMaxScaler(out_dim).update(data_y)
    return SampledModels(weights, biases, log_q, "tanh", xs, ys, residual)


def _one_model(models, i, x):
    """Model i on its own: plain matmuls, no stacking."""
    h = models.x_scaler.transform(x)
    for layer, (w, b) in enumerate(zip(models.weights, models.biases, strict=True)):
        h = h @ w[i] + b[i, 0]
        if layer < len(models.weights) - 1:
            h = torch.tanh(h)
    y = models.y_scaler.inverse_transform(h)
    return y + x[:, : models.out_dim] if models.residual else y


@pytest.mark.parametrize("residual", [True, False])
def test_all_model_forward_equals_each_model(residual):
    models = _models(residual=residual)
    x = torch.randn(17, 5)
    preds = models.predict_all(x)
    assert preds.shape == (4, 17, 3)
    for i in range(4):
        torch.testing.assert_close(preds[i], _one_model(models, i, x))


def test_per_row_index_equals_each_rows_model():
    models = _models()
    x = torch.randn(23, 5)
    index = torch.tensor([3, 0, 0, 2, 3, 3, 1] + [0] * 10 + [2] * 6)  # unbalanced, unsorted
    out = models.predict(x, index)
    expected = torch.stack([_one_model(models, int(j), x[i : i + 1])[0]
                            for i, j in enumerate(index)])
    torch.testing.assert_close(out, expected)
    # some models unused, and under no_grad (rollouts)
    with torch.no_grad():
        only_one = models.predict(x, torch.full((23,), 2))
    torch.testing.assert_close(only_one, _one_model(models, 2, x))


def test_mean_std_and_noise():
    models = _models()
    x = torch.randn(9, 5)
    preds = models.predict_all(x)
    mean, std = models.mean_std(x)
    torch.testing.assert_close(mean, preds.mean(0))
    torch.testing.assert_close(std, preds.std(0, unbiased=False))
    _, total = models.mean_std(x, include_noise=True)
    noise_var = models.noise_std().pow(2).mean(0)
    torch.testing.assert_close(total.pow(2), std.pow(2) + noise_var)
    # the learned Q in original units: sqrt(Q) / scaler factor
    factor = 20 / (models.y_scaler.high - models.y_scaler.low)
    torch.testing.assert_close(models.noise_std(), models.log_q.mul(0.5).exp() / factor)


def test_sampled_noise_has_the_learned_std_and_is_seeded():
    models = _models(k=2)
    x = torch.zeros(20000, 5)
    idx = torch.arange(20000) % 2
    clean = models.predict(x, idx)
    noisy = models.predict(x, idx, sample_noise=True, generator=torch.Generator().manual_seed(1))
    again = models.predict(x, idx, sample_noise=True, generator=torch.Generator().manual_seed(1))
    assert torch.equal(noisy, again)
    emp = torch.stack([(noisy - clean)[idx == j].std(0) for j in range(2)])
    torch.testing.assert_close(emp, models.noise_std(), rtol=0.05, atol=0.0)


def test_nll_is_the_mixture_density():
    models = _models(k=3)
    x, y = torch.randn(11, 5), torch.randn(11, 3)
    mu, std = models.predict_all(x), models.noise_std()[:, None, :]
    log_p = torch.distributions.Normal(mu, std).log_prob(y).sum(-1)  # [k, B]
    torch.testing.assert_close(models.log_likelihood(x, y), log_p)
    dens = log_p.exp().mean(0)  # [B]
    assert models.nll(x, y) == pytest.approx(float(-dens.log().mean()), rel=1e-5)
    assert models.mse(x, y) == pytest.approx(float((mu.mean(0) - y).pow(2).mean()), rel=1e-5)


def test_bfloat16_is_close_and_subset_keeps_models():
    models = _models()
    x = torch.randn(30, 5)
    full = models.predict_all(x)
    low = models.to(torch.bfloat16).predict_all(x)
    assert low.dtype == torch.float32
    torch.testing.assert_close(low, full, atol=0.1, rtol=0.05)
    sub = models.subset([2, 0])
    assert len(sub) == 2
    torch.testing.assert_close(sub.predict_all(x), full[[2, 0]])


def test_bad_inputs_are_named():
    models = _models()
    with pytest.raises(ValueError, match=r"x must be \[B, 5\]"):
        models.predict_all(torch.zeros(3, 4))
    with pytest.raises(TypeError, match="x must be a torch.Tensor"):
        models.predict_all([[0.0] * 5])
    with pytest.raises(ValueError, match="model_index must lie in"):
        models.predict(torch.zeros(2, 5), torch.tensor([0, 4]))
    with pytest.raises(ValueError, match="model_index must be an integer tensor"):
        models.predict(torch.zeros(2, 5), torch.tensor([0.0, 1.0]))
    with pytest.raises(ValueError, match="subset"):
        models.subset([9])
    with pytest.raises(ValueError, match="log_q"):
        SampledModels(models.weights, models.biases, torch.zeros(4, 2), "tanh",
                      models.x_scaler, models.y_scaler, True)
    with pytest.raises(ValueError, match="unknown activation 'gelu'"):
        SampledModels(models.weights, models.biases, models.log_q, "gelu",
                      models.x_scaler, models.y_scaler, True)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_out_major_layout_changes_the_memory_not_the_numbers(dtype):
    """``to(dtype, out_major=True)``: the same weights stored [k, out, in]; every prediction
    (a few rows per model, as a TRPO batch, and many, as the scoring) is the same up to the
    rounding of a product summed in another order."""
    models = _models(hidden=(300, 257))
    plain, fast = models.to(dtype), models.to(dtype, out_major=True)
    for w, f in zip(plain.weights, fast.weights, strict=True):
        assert torch.equal(w, f) and f.transpose(1, 2).is_contiguous()
    g = torch.Generator().manual_seed(1)
    for rows in (9, 400):
        x = torch.randn(rows, 5, generator=g)
        index = torch.randint(len(models), (rows,), generator=g)
        tol = dict(rtol=1e-2, atol=1e-2) if dtype == torch.bfloat16 else dict(rtol=1e-5, atol=1e-5)
        assert torch.allclose(plain.predict(x, index), fast.predict(x, index), **tol)
        assert torch.allclose(plain.predict_all(x), fast.predict_all(x), **tol)
