"""The model-free baselines train on the same task as they are evaluated on."""

from __future__ import annotations

import numpy as np

from rombrl_lite.baselines import PPOBaseline
from rombrl_lite.config import ExperimentConfig, resolve


def _episode_rewards(env, seed: int) -> list[float]:
    """Rewards of one episode of zero actions from ``reset(seed=seed)``."""
    env.reset(seed=seed)
    rewards, done = [], False
    while not done:
        _, reward, terminated, truncated, _ = env.step(np.zeros(env.action_space.shape))
        rewards.append(float(reward))
        done = terminated or truncated
    return rewards


def test_ppo_trains_on_the_env_options_it_is_evaluated_on():
    """``terminal_penalty`` (an env option) reaches PPO's training env, not only the evaluation
    env: the same actions from the same start earn the same rewards in both, the penalty at the
    last step included."""
    cfg = ExperimentConfig("diff_drive", "ppo", "smoke", seed=0,
                           options={"terminal_penalty": True})
    algo = PPOBaseline(cfg, resolve(cfg))
    train, evaluation = _episode_rewards(algo.train_env, 5), _episode_rewards(algo.env, 5)
    assert len(train) == cfg.budget.horizon
    assert train == evaluation
    assert train[-1] < train[-2] - 100  # the penalty −5000·‖p_T − goal‖² at step T
