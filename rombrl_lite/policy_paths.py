"""One policy's path, as it really goes and as each sampled dynamics model predicts it.

After the reward changes (docs/method.md §7, transfer) the question is whether the models are
right where the new policy drives the robot, a region the source task's data may never have
reached. :func:`policy_paths` runs the deterministic policy once on the real environment and
once in each of the k sampled models (root sampling: one model per trajectory, each model
once), from the same start state, so the two can be drawn over each other (notebook 05's
goal-switching picture). :func:`saturation` measures, on the same real episode, how far the
policy's Gaussian lies beyond the action bounds, where every sample is clipped alike and the
policy gradient has nothing to follow.
"""

from __future__ import annotations

from typing import NamedTuple

import gymnasium as gym
import torch
from torch import Tensor

from .envs.tasks import TaskSpec
from .models import SampledModels
from .policies import Policy
from .rollout import collect, simulate
from .trajectories import Trajectories


class Paths(NamedTuple):
    """``real [T + 1, obs_dim]``: the start state, then every next state of the real episode;
    ``predicted [k, T + 1, obs_dim]``: the same in model ``i`` (row i), NaN after a predicted
    termination or divergence; and the episode returns, real and predicted ``[k]``."""

    real: Tensor
    predicted: Tensor
    real_return: float
    predicted_returns: Tensor


def _states(batch: Trajectories) -> Tensor:
    """[N, T + 1, obs_dim]: each episode's start and next states, NaN on padded steps."""
    nxt = batch.next_obs.clone()
    nxt[~batch.mask] = float("nan")
    return torch.cat([batch.obs[:, :1], nxt], 1)


@torch.no_grad()
def real_path(env: gym.Env, policy: Policy, horizon: int, seed: int = 0) -> tuple[Tensor, float]:
    """The deterministic ``policy``'s episode on ``env`` (reset with ``seed``): its states
    ``[T + 1, obs_dim]`` (start, then every next state; NaN after the episode ends) and return."""
    real = collect(env, policy, horizon, n_episodes=1, exploration="deterministic", seed=seed)
    states = _states(real)[0]
    if states.shape[0] < horizon + 1:
        states = torch.cat([states, states.new_full((horizon + 1 - states.shape[0],
                                                     states.shape[1]), float("nan"))])
    return states, float(real.episode_returns()[0])


@torch.no_grad()
def policy_paths(env: gym.Env, models: SampledModels, policy: Policy, task: TaskSpec,
                 horizon: int, seed: int = 0) -> Paths:
    """The deterministic ``policy``'s real episode on ``env`` (:func:`real_path`) and its
    predicted episode in each of the k ``models`` from the same start state, ``horizon`` steps.
    """
    real, real_return = real_path(env, policy, horizon, seed)
    k = len(models)
    starts = real[:1].expand(k, -1).clone()
    # one row per model, row i driven by model i all the way (Algorithm 2's root sampling)
    sim = simulate(models, policy, task, starts, horizon, "per_trajectory",
                   exploration="deterministic", balanced=True)
    order = sim.model_index[:, 0]
    predicted = torch.full((k, horizon + 1, task.obs_dim), float("nan"))
    predicted_returns = torch.full((k,), float("nan"))
    predicted[order] = _states(sim.batch)  # simulate pads every row to the horizon
    predicted_returns[order] = sim.batch.episode_returns()
    return Paths(real=real, predicted=predicted, real_return=real_return,
                 predicted_returns=predicted_returns)


@torch.no_grad()
def saturation(env: gym.Env, policy: Policy, horizon: int, seed: int = 0,
               margin: float = 2.0) -> tuple[float, float]:
    """The deterministic ``policy``'s real episode on ``env`` (reset with ``seed``): the
    fraction of its steps at which some action's mean lies more than ``margin`` standard
    deviations beyond the env's action bounds, and the largest |mean| of the episode.

    At such a step (margin 2) more than 97.7 % of the policy's samples of that action are
    clipped to the same bound, so the sampled returns hardly depend on it and the likelihood-
    ratio gradient of TRPO carries almost no signal for it: a policy whose mean has run far
    beyond a bound stays there (a bang-bang controller that no longer learns)."""
    batch = collect(env, policy, horizon, n_episodes=1, exploration="deterministic", seed=seed)
    mean, log_std = policy.distribution(batch.obs, batch.prev_actions)
    mean = mean[batch.mask]  # [steps, act]: what the policy asked for, before the clip
    low = torch.as_tensor(env.action_space.low, dtype=mean.dtype)
    high = torch.as_tensor(env.action_space.high, dtype=mean.dtype)
    room = margin * log_std.exp()
    beyond = (mean < low - room) | (mean > high + room)
    return float(beyond.any(-1).float().mean()), float(mean.abs().max())
