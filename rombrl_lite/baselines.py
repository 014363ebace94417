"""Model-free baselines on the real environment (PAPER.md section 2: "TRPO" in the figures).

``train_trpo`` is on-policy TRPO with this package's own pieces: ``rollout.collect`` (sampling
the policy's Gaussian) and ``trpo.update``. Every real step it uses is counted on the x-axis.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from .checks import check_int
from .policies import Policy
from .rollout import collect
from .trpo import TRPOConfig, update


def evaluate(envs: gym.Env | list[gym.Env], policy: Policy, horizon: int, n_episodes: int,
             seed: int = 0) -> tuple[np.ndarray, int]:
    """Returns of ``n_episodes`` deterministic (mean-action) episodes, and the steps they took."""
    batch = collect(envs, policy, horizon, n_episodes=n_episodes,
                    exploration="deterministic", seed=seed)
    return batch.episode_returns().numpy(), batch.n_steps


def train_trpo(env_fn: Callable[[], gym.Env], policy: Policy, iterations: int,
               steps_per_iter: int, horizon: int, cfg: TRPOConfig | None = None, seed: int = 0,
               progress: bool = True, n_envs: int = 8, eval_episodes: int = 5) -> list[dict]:
    """Model-free TRPO: per iteration collect >= ``steps_per_iter`` real steps of whole episodes
    (``n_envs`` environments in lockstep), take one TRPO step, then evaluate the mean policy on
    ``eval_episodes`` fresh episodes (0: skip; evaluation steps are not training data and are
    counted apart in ``eval_steps``).

    Returns one row per iteration: ``iteration``, ``real_steps`` (cumulative training steps),
    ``eval_steps`` (cumulative evaluation steps), ``train_return_mean/std`` (the sampled batch,
    rllab's AverageReturn), ``eval_return_mean/std``, the :func:`~rombrl_lite.trpo.update`
    diagnostics and ``wall_s``. (``rombrl-lite run --method trpo`` is the same loop with one
    environment, counting evaluation steps in ``real_steps`` like every method of the sweeps.)
    """
    for name, value in (("iterations", iterations), ("steps_per_iter", steps_per_iter),
                        ("horizon", horizon), ("n_envs", n_envs)):
        check_int(name, value, where="train_trpo: ")
    check_int("eval_episodes", eval_episodes, low=0, where="train_trpo: ")
    cfg = TRPOConfig() if cfg is None else cfg
    envs = [env_fn() for _ in range(n_envs)]
    seeds = np.random.default_rng(seed).integers(0, 2**31 - 1, size=(iterations, 2)).tolist()
    rows, real_steps, eval_steps, start = [], 0, 0, time.perf_counter()
    for it in tqdm(range(iterations), disable=not progress, desc="TRPO"):
        batch = collect(envs, policy, horizon, min_steps=steps_per_iter, exploration="policy",
                        seed=seeds[it][0])
        real_steps += batch.n_steps
        diag = update(policy, batch, cfg)
        returns = batch.episode_returns().numpy()
        row = {"iteration": it, "real_steps": real_steps,
               "train_return_mean": float(returns.mean()), "train_return_std": float(returns.std())}
        if eval_episodes:
            ev, steps = evaluate(envs, policy, horizon, eval_episodes, seed=seeds[it][1])
            eval_steps += steps
            row |= {"eval_return_mean": float(ev.mean()), "eval_return_std": float(ev.std())}
        row["eval_steps"] = eval_steps
        rows.append(row | diag | {"wall_s": time.perf_counter() - start})
    for env in envs:
        env.close()
    return rows
