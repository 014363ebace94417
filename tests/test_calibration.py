"""Calibration of a dynamics posterior: known answers on exactly linear dynamics."""

import math

import pytest
import torch

from rombrl_lite.models import (
    MinMaxScaler,
    SampledModels,
    calibration_metrics,
    explained_variance,
    h_step,
    out_of_range,
)
from rombrl_lite.trajectories import Trajectories

S, A = 2, 1  # state and action sizes
R = 50.0  # the scalers' bounds are [-R, R]: with range R they are the identity map


def identity_scaler(dim: int) -> MinMaxScaler:
    return MinMaxScaler(dim, R).update(torch.stack([-R * torch.ones(dim), R * torch.ones(dim)]))


def linear_models(mats: list[torch.Tensor], clip: float | None = None) -> SampledModels:
    """Real SampledModels whose model i predicts Δ = mats[i] @ [s, a] exactly:
    relu(z) - relu(-z) = z through a hidden layer of 2·(S + A) units."""
    d = S + A
    eye = torch.eye(d)
    w1 = torch.cat([eye, -eye], 1)  # [d, 2d]
    w1s = torch.stack([w1] * len(mats))
    w2s = torch.stack([torch.cat([m.T, -m.T], 0) for m in mats])  # [k, 2d, S]
    b1s, b2s = torch.zeros(len(mats), 1, 2 * d), torch.zeros(len(mats), 1, S)
    return SampledModels([w1s, w2s], [b1s, b2s], torch.zeros(len(mats), S), "relu",
                         identity_scaler(d), identity_scaler(S), residual=True, output_clip=clip)


TRUE = torch.tensor([[-0.1, 0.2, 0.5], [0.05, -0.2, -0.3]])  # Δ = TRUE @ [s, a]


def episodes(n: int = 6, T: int = 40, seed: int = 0) -> Trajectories:
    g = torch.Generator().manual_seed(seed)
    obs, acts, nxt = [], [], []
    s = torch.randn(n, S, generator=g)
    for _ in range(T):
        a = torch.rand(n, A, generator=g) * 2 - 1
        s2 = s + torch.cat([s, a], 1) @ TRUE.T
        obs.append(s), acts.append(a), nxt.append(s2)
        s = s2
    stack = lambda xs: torch.stack(xs, 1)  # noqa: E731
    return Trajectories(stack(obs), stack(acts), torch.zeros(n, T), torch.ones(n, T, dtype=bool),
                        stack(nxt))


def test_the_true_model_explains_everything():
    batch = episodes()
    models = linear_models([TRUE, TRUE])
    torch.testing.assert_close(explained_variance(models, batch), torch.ones(S))
    for horizon in (1, 10, 30):
        err, ratio = h_step(models, batch, horizon)
        assert err == pytest.approx(0.0, abs=1e-9)
        assert math.isnan(ratio) or ratio == 0.0  # two equal models: no spread


def test_predicting_no_change_explains_nothing():
    ev = explained_variance(linear_models([torch.zeros(S, S + A)]), episodes())
    torch.testing.assert_close(ev, torch.zeros(S))


def test_spread_over_error_is_one_half_for_offsets_one_and_three():
    # models TRUE + E and TRUE + 3E: one-step mean off by 2Eu, spread |Eu| -> ratio 1/2 exactly
    e = torch.tensor([[0.02, 0.0, 0.01], [0.0, -0.03, 0.02]])
    batch = episodes()
    err, ratio = h_step(linear_models([TRUE + e, TRUE + 3 * e]), batch, 1)
    assert ratio == pytest.approx(0.5, rel=1e-5) and err > 0
    # one-step error of the mean = mean_d (1 - EV_d) when there is no bias of the mean change
    ev = explained_variance(linear_models([TRUE + 2 * e]), batch)
    err_mean, _ = h_step(linear_models([TRUE + 2 * e]), batch, 1)
    rows = torch.arange(0, 40, 10)  # h_step starts every stride = 10 steps
    s, a, s2 = batch.obs[:, rows].flatten(0, 1), batch.actions[:, rows].flatten(0, 1), \
        batch.next_obs[:, rows].flatten(0, 1)
    resid = torch.cat([s, a], 1) @ (2 * e).T
    direct = (resid.pow(2).mean(0) / (s2 - s).var(0, unbiased=False)).mean()
    assert err_mean == pytest.approx(float(direct), rel=1e-5)
    assert float((1 - ev).mean()) <= err_mean + 1e-9  # variance <= mean square
    # identical wrong models: no spread at all
    assert h_step(linear_models([TRUE + e, TRUE + e]), batch, 10)[1] == pytest.approx(0.0)


def test_metrics_row_columns_and_short_episodes():
    batch = episodes(T=12)
    out = calibration_metrics(linear_models([TRUE, TRUE + 0.01]), batch, reward_dims=(1,))
    assert out["ev1_reward"] == out["ev1_d1"] and out["ev1_min"] <= out["ev1_mean"]
    assert math.isnan(out["err_h30"]) and math.isfinite(out["err_h10"])  # no 30-step window


def test_output_clip_and_out_of_range():
    models = linear_models([100.0 * torch.ones(S, S + A)], clip=20.0)
    x = torch.tensor([[1.0, 1.0, 1.0]])
    low, high = models.state_bounds(20.0)
    torch.testing.assert_close(high, torch.full((S,), 20.0))  # identity scalers: bounds ±20
    torch.testing.assert_close(models.predict_all(x)[0], high[None])
    states = torch.tensor([[0.0, 0.0], [25.0, 0.0], [0.0, -30.0], [19.0, 19.0]])
    assert out_of_range(models, states, scaled=20.0) == 0.5
    with pytest.raises(ValueError, match="residual dynamics only"):
        SampledModels(models.weights, models.biases, models.log_q, "relu", identity_scaler(3),
                      identity_scaler(S), residual=False, output_clip=5.0)
