"""How well a dynamics posterior knows what it does not know, measured on held-out real data.

Root sampling only adds robustness if the k sampled models disagree where they are wrong. These
functions compare, on held-out real episodes the models never trained on:

* **one-step explained variance** per output dimension of the k-model mean prediction of the
  state change Δ = s' − s:  EV_d = 1 − Var(Δ_d − Δ̂_d) / Var(Δ_d)  (1: perfect, 0: no better
  than predicting the mean change);
* **H-step error** from true states with the recorded actions: every model is propagated H
  steps on its own (root sampling's fixed model) and the mean of the k predicted states is
  compared with the true state, as the unexplained fraction of the H-step change's variance,
  averaged over dimensions (``err_h1`` = mean_d (1 − EV_d));
* **spread / error**: the RMS spread of the k predictions (their std across models) divided by
  the RMS error of their mean, both per dimension in units of the H-step change's std. About 1:
  the spread is as large as the error (calibrated); far below 1: the posterior is
  over-confident and the samples agree on their mistakes.

:func:`out_of_range` measures how far simulation wanders from the data: the fraction of states
more than twice the data range's half-width from its centre in some dimension.
"""

from __future__ import annotations

import math

import torch

from .models import SampledModels
from .trajectories import Trajectories

HORIZONS = (1, 10, 30)


def _check(models: SampledModels, batch: Trajectories) -> None:
    if not isinstance(models, SampledModels) or not models.residual:
        raise TypeError("calibration: models must be residual dynamics SampledModels")
    if batch.next_obs is None:
        raise ValueError("calibration: the held-out batch needs next_obs")
    d, a = batch.obs.shape[-1], batch.actions.shape[-1]
    if (models.in_dim, models.out_dim) != (d + a, d):
        raise ValueError(f"calibration: models map [{models.in_dim}] -> [{models.out_dim}], the "
                         f"batch has obs {d} and actions {a}")


@torch.no_grad()
def explained_variance(models: SampledModels, batch: Trajectories) -> torch.Tensor:
    """[out]: one-step explained variance of Δ per output dimension (NaN where Δ is constant)."""
    _check(models, batch)
    flat = batch.flatten()
    x = torch.cat([flat["obs"], flat["actions"]], 1)
    delta = flat["next_obs"] - flat["obs"]
    pred = models.mean_std(x)[0] - flat["obs"]
    var = delta.var(0, unbiased=False)
    ev = 1 - (delta - pred).var(0, unbiased=False) / var
    return torch.where(var > 0, ev, torch.full_like(ev, math.nan))


@torch.no_grad()
def h_step(models: SampledModels, batch: Trajectories, horizon: int, stride: int = 10
           ) -> tuple[float, float]:
    """(error, spread / error) of ``horizon``-step predictions from true states with the
    recorded actions, every ``stride`` steps of every held-out episode (see the module text).
    NaN when no episode is ``horizon`` steps long."""
    _check(models, batch)
    k = len(models)
    starts = [(i, t) for i, length in enumerate(batch.lengths.tolist())
              for t in range(0, length - horizon + 1, stride)]
    if not starts:
        return math.nan, math.nan
    ep = torch.tensor([i for i, _ in starts])
    t0 = torch.tensor([t for _, t in starts])
    s = batch.obs[ep, t0].repeat_interleave(k, 0)  # row j·k + i: start j under model i
    index = torch.arange(k).repeat(len(starts))
    for h in range(horizon):
        a = batch.actions[ep, t0 + h].repeat_interleave(k, 0)
        s = models.predict(torch.cat([s, a], 1), index)
    pred = s.view(len(starts), k, -1)
    truth = batch.next_obs[ep, t0 + horizon - 1]
    change = truth - batch.obs[ep, t0]
    scale = change.var(0, unbiased=False)
    ok = scale > 0
    if not bool(ok.any()):
        return math.nan, math.nan
    mean = pred.mean(1)
    err2 = ((mean - truth).pow(2).mean(0) / scale)[ok]
    spread2 = (pred.var(1, unbiased=False).mean(0) / scale)[ok]
    error = float(err2.mean())
    ratio = math.sqrt(float(spread2.mean()) / error) if error > 0 else math.nan
    return error, ratio


def calibration_metrics(models: SampledModels, batch: Trajectories,
                        reward_dims: tuple[int, ...] = ()) -> dict[str, float]:
    """The metrics-row columns: ``ev1_mean``, ``ev1_min``, ``ev1_reward`` (the mean over the
    observation dimensions the reward reads), ``ev1_d<i>``, and ``err_h<H>``, ``spread_ratio_h<H>``
    for H in :data:`HORIZONS`."""
    ev = explained_variance(models, batch)
    out = {"ev1_mean": float(ev.nanmean()), "ev1_min": float(ev[~ev.isnan()].min())
           if bool((~ev.isnan()).any()) else math.nan,
           "ev1_reward": float(ev[list(reward_dims)].nanmean()) if reward_dims else math.nan}
    out |= {f"ev1_d{i}": float(v) for i, v in enumerate(ev.tolist())}
    for horizon in HORIZONS:
        out[f"err_h{horizon}"], out[f"spread_ratio_h{horizon}"] = h_step(models, batch, horizon)
    return out


@torch.no_grad()
def out_of_range(models: SampledModels, states: torch.Tensor, scaled: float = 20.0) -> float:
    """Fraction of ``states`` [n, obs] outside [−scaled, scaled] in some dimension, in the input
    scaler's units (the data seen so far span [−10, 10]): 20 = farther than twice the data
    range's half-width from its centre."""
    return out_of_range_fractions(models, states, scaled)[0]


@torch.no_grad()
def out_of_range_fractions(models: SampledModels, states: torch.Tensor, scaled: float = 20.0
                           ) -> tuple[float, torch.Tensor]:
    """:func:`out_of_range` and, [obs], the same fraction per state coordinate (which
    coordinate the policy search leaves the data in), from one comparison; NaN when there are
    no states."""
    if states.numel() == 0:
        return math.nan, torch.full((states.shape[-1],), math.nan)
    low, high = models.state_bounds(scaled)
    outside = (states < low) | (states > high)
    return float(outside.any(-1).float().mean()), outside.float().mean(0)
