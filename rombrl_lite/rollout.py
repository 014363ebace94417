"""Rollouts that fill a :class:`~rombrl_lite.trajectories.Trajectories` batch.

``collect`` runs a policy on real gymnasium environments (this module's real-environment half);
the simulated, root-sampled rollouts on learned models (``simulate``) sit beside it and return the
same container, so TRPO never knows where its data came from.

Real collection runs episodes in lockstep waves, one episode per environment: the policy is
called once per time step for the whole wave (batched), each environment is reset at the start of
its episode and the LSTM state starts from zero there (docs/method.md §4). An episode ends when
the environment says terminated or truncated, or at the horizon T.

Exploration modes:

* ``"policy"``: sample the policy's Gaussian (on-policy TRPO). The stored action is the raw
  sample, since TRPO's likelihood ratio needs it; the environment receives it clipped to bounds.
* ``"random_std"``: a = clip(μ(h, s) + σ·ε, low, high), ε ~ N(0, I), σ = noise_scale·U(0, 1)
  redrawn every step and environment (noise_scale = 3 in the original code, :data:`NOISE_SCALE`;
  docs/method.md §4). This is
  how the model-based loop gathers real data; the stored action is the clipped one.
* ``"deterministic"``: the mean μ(h, s), clipped (evaluation).
"""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch
from tqdm.auto import tqdm

from .checks import check_choice, check_int
from .policies import Policy
from .trajectories import Trajectories

EXPLORATION = ("policy", "random_std", "deterministic")
#: σ's scale of the "random_std" exploration: the original code's 3 (the model-based loop's
#: ``noise_scale`` setting defaults to it).
NOISE_SCALE = 3.0


def _check(envs: Sequence[gym.Env], policy: Policy, horizon: int, n_episodes: int | None,
           min_steps: int | None, exploration: str, noise_scale: float) -> None:
    if len(envs) == 0:
        raise ValueError("collect: envs is empty")
    check_choice("exploration", exploration, EXPLORATION, where="collect: ")
    check_int("horizon", horizon, where="collect: ")
    if (n_episodes is None) == (min_steps is None):
        raise ValueError("collect: give exactly one of n_episodes and min_steps")
    for name, value in (("n_episodes", n_episodes), ("min_steps", min_steps)):
        if value is not None:
            check_int(name, value, where="collect: ")
    if not noise_scale >= 0:
        raise ValueError(f"collect: noise_scale must be >= 0, got {noise_scale!r}")
    for env in envs:
        space, obs_space = env.action_space, env.observation_space
        if not isinstance(space, gym.spaces.Box) or space.shape != (policy.act_dim,):
            raise ValueError(f"collect: env action space {space} does not match the policy's "
                             f"act_dim={policy.act_dim}")
        if obs_space.shape != (policy.obs_dim,):
            raise ValueError(f"collect: env observation shape {obs_space.shape} does not match "
                             f"the policy's obs_dim={policy.obs_dim}")


def _wave(envs: Sequence[gym.Env], policy: Policy, horizon: int, exploration: str,
          noise_scale: float, reset_seeds: Sequence[int],
          gen: torch.Generator) -> list[dict[str, torch.Tensor]]:
    """One episode on each of ``envs[:len(reset_seeds)]``, in lockstep."""
    B = len(reset_seeds)
    envs = envs[:B]
    low = torch.as_tensor(envs[0].action_space.low, dtype=torch.float32)
    high = torch.as_tensor(envs[0].action_space.high, dtype=torch.float32)
    obs = torch.as_tensor(np.stack([env.reset(seed=int(s))[0] for env, s in
                                    zip(envs, reset_seeds, strict=True)]), dtype=torch.float32)
    prev = torch.zeros(B, policy.act_dim)
    state = policy.initial_state(B)
    alive = torch.ones(B, dtype=torch.bool)
    keys = ("obs", "actions", "rewards", "next_obs")
    steps: dict[str, list[torch.Tensor]] = {k: [] for k in keys}
    alive_at: list[torch.Tensor] = []
    for _ in range(horizon):
        if exploration == "policy":
            action, state = policy.act(obs, prev, state, generator=gen)
            executed = torch.clamp(action, low, high)
        else:
            mean, state = policy.act(obs, prev, state, deterministic=True)
            if exploration == "random_std":
                sigma = noise_scale * torch.rand(B, 1, generator=gen)
                mean = mean + sigma * torch.randn(mean.shape, generator=gen)
            action = executed = torch.clamp(mean, low, high)
        next_obs, rewards = obs.clone(), torch.zeros(B)
        for i in torch.nonzero(alive).flatten().tolist():
            o, r, terminated, truncated, _ = envs[i].step(executed[i].numpy())
            next_obs[i] = torch.as_tensor(o, dtype=torch.float32)
            rewards[i] = float(r)
            if terminated or truncated:
                alive[i] = False  # this step is still valid; the episode ends after it
        for k, v in zip(keys, (obs, action, rewards, next_obs), strict=True):
            steps[k].append(v)
        alive_at.append(alive.clone())
        if not alive.any():
            break
        obs, prev = next_obs, action
    # step t is valid if the episode was alive before it: alive after step t-1 (all alive at t=0)
    valid = torch.stack([torch.ones(B, dtype=torch.bool)] + alive_at[:-1], 1)
    stacked = {k: torch.stack(v, 1) for k, v in steps.items()}
    return [{k: v[i, : int(valid[i].sum())] for k, v in stacked.items()} for i in range(B)]


def collect(envs: gym.Env | Sequence[gym.Env], policy: Policy, horizon: int,
            n_episodes: int | None = None, min_steps: int | None = None,
            exploration: str = "policy", seed: int = 0, noise_scale: float = NOISE_SCALE,
            progress: bool = False) -> Trajectories:
    """Collect whole episodes of at most ``horizon`` steps on real environments.

    Give ``n_episodes`` (exactly that many) or ``min_steps`` (waves of ``len(envs)`` episodes
    until at least that many valid steps). Same ``seed``, same data: episode resets and all
    exploration noise come from generators seeded by it. The number of real steps used is
    ``batch.n_steps``.
    """
    envs = [envs] if isinstance(envs, gym.Env) else list(envs)
    _check(envs, policy, horizon, n_episodes, min_steps, exploration, noise_scale)
    rng = np.random.default_rng(seed)
    gen = torch.Generator().manual_seed(seed)
    episodes: list[dict[str, torch.Tensor]] = []
    total = n_episodes if n_episodes is not None else min_steps
    bar = tqdm(total=total, disable=not progress, desc=f"collect ({exploration})", leave=False)
    n_steps = 0
    while (len(episodes) < n_episodes) if n_episodes is not None else (n_steps < min_steps):
        B = len(envs) if n_episodes is None else min(len(envs), n_episodes - len(episodes))
        wave = _wave(envs, policy, horizon, exploration, noise_scale,
                     rng.integers(0, 2**31 - 1, size=B).tolist(), gen)
        episodes += wave
        new_steps = sum(int(ep["rewards"].shape[0]) for ep in wave)
        n_steps += new_steps
        bar.update(B if n_episodes is not None else new_steps)
    bar.close()
    return Trajectories.from_episodes(episodes)  # padded to the longest episode


def evaluate(envs: gym.Env | Sequence[gym.Env], policy: Policy, horizon: int, n_episodes: int,
             seed: int = 0) -> dict[str, float]:
    """The deterministic policy (its mean action, clipped) on ``n_episodes`` real episodes from
    the start states ``seed`` gives: the returns' mean and (population) std, the mean episode
    length, the fraction of episodes the env's termination ended before T (of these tasks only
    Ant's and Backward Ant's torso height does), and the real ``steps`` they took."""
    batch = collect(envs, policy, horizon, n_episodes=n_episodes, exploration="deterministic",
                    seed=seed)
    returns, lengths = batch.episode_returns(), batch.mask.sum(1)
    return {"eval_return_mean": float(returns.mean()),
            "eval_return_std": float(returns.std(unbiased=False)),
            "eval_len_mean": float(lengths.float().mean()),
            "eval_done_frac": float((lengths < horizon).float().mean()),
            "steps": batch.n_steps}
