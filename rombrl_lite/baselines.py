"""Model-free baselines on the real environment (docs/method.md §2: "TRPO" and "PPO").

* ``trpo``: on-policy TRPO with this package's own pieces, :class:`TRPOLearner` (collect
  whole episodes sampling the policy's Gaussian, then one :func:`~rombrl_lite.trpo.update`).
  The same iteration serves ``rombrl-lite run --method trpo`` (:class:`ModelFreeTRPO`) and
  notebook 03 (:func:`train_trpo`).
* ``ppo``: stable-baselines3 PPO, one ``learn(budget.transitions)`` per iteration.

Both log the two returns the literature mixes up: ``train_return_mean``, the mean return of the
stochastic training episodes (rllab's ``AverageReturn``, which the authors' model-free curves
show), and ``eval_return_mean``, the deterministic policy on fixed start states (what every
method here is judged by).
"""

from __future__ import annotations

import copy
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch
from tqdm.auto import tqdm

from .algorithms import COLLECT, EVAL, POLICY, RealEnvMethod, Timer, new_policy
from .checks import check_int, is_number
from .envs import EnvOptions, make_env
from .policies import Policy, PolicyConfig
from .rollout import collect, evaluate
from .trpo import LinearFeatureBaseline, TRPOConfig, update

if TYPE_CHECKING:  # type names only: config.py imports this module
    from .config import ExperimentConfig


# ---------------------------------------------------------------------------------------------
# settings
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PPOConfig:
    """stable-baselines3 PPO, its defaults except where a field says otherwise."""

    ppo_batch_size: int | None = None
    """Minibatch size; None: the largest divisor of the rollout not above sb3's default 64 (sb3
    wants minibatches that tile the rollout)."""
    ppo_epochs: int = 10
    """Epochs over each rollout (sb3 default 10)."""
    ppo_lr: float = 3e-4
    """Adam learning rate (sb3 default 3e-4)."""

    def __post_init__(self) -> None:
        if self.ppo_batch_size is not None:
            check_int("ppo_batch_size", self.ppo_batch_size)
        check_int("ppo_epochs", self.ppo_epochs)
        if not (is_number(self.ppo_lr) and self.ppo_lr > 0):
            raise ValueError(f"ppo_lr must be a number > 0, got {self.ppo_lr!r}")


@dataclass(frozen=True)
class ModelFreeSettings:
    """A model-free baseline on the real env: TRPO (this package's) or PPO (sb3)."""

    policy: PolicyConfig = field(default_factory=PolicyConfig)
    trpo: TRPOConfig | None = None
    """``trpo`` only: the TRPO step (docs/method.md §4)."""
    ppo: PPOConfig | None = None
    """``ppo`` only: sb3 PPO's settings."""
    env: EnvOptions = field(default_factory=EnvOptions)


class TRPOLearner:
    """Model-free TRPO between iterations: the policy, the run's value baseline (one kept across
    batches when ``cfg.baseline_fit`` is "previous_batch", see
    :meth:`~rombrl_lite.trpo.LinearFeatureBaseline.for_run`); its drivers count the steps.

    :meth:`iterate` is one iteration, the loop body of both model-free TRPO drivers (the run
    driver's checkpointed loop through :class:`ModelFreeTRPO`, and notebook 03's through
    :func:`train_trpo`): >= ``min_steps`` real steps of whole episodes sampling the policy's
    Gaussian (the stored actions are the raw samples TRPO's ratio needs), one
    :func:`~rombrl_lite.trpo.update` on them, then the mean policy on ``eval_episodes`` real
    episodes (0: none)."""

    def __init__(self, envs: gym.Env | Sequence[gym.Env], policy: Policy, horizon: int,
                 min_steps: int, cfg: TRPOConfig, eval_episodes: int) -> None:
        self.envs, self.policy, self.horizon, self.min_steps = envs, policy, horizon, min_steps
        self.cfg, self.eval_episodes = cfg, eval_episodes
        self.baseline = LinearFeatureBaseline.for_run(cfg)

    def iterate(self, collect_seed: int, eval_seed: int, timer: Timer | None = None
                ) -> dict[str, Any]:
        """One iteration; returns the training batch's return mean and (population) std, the
        update's diagnostics (``n_steps``: the batch's real steps) and the evaluation's statistics
        (:func:`~rombrl_lite.rollout.evaluate`; ``eval_steps``: its real steps)."""
        timer = Timer() if timer is None else timer
        with timer("trpo"):
            batch = collect(self.envs, self.policy, self.horizon, min_steps=self.min_steps,
                            exploration="policy", seed=collect_seed)
            diagnostics = update(self.policy, batch, self.cfg, self.baseline)
        returns = batch.episode_returns()
        row = {"train_return_mean": float(returns.mean()),
               "train_return_std": float(returns.std(unbiased=False)), **diagnostics}
        if self.eval_episodes:
            with timer("eval"):
                stats = evaluate(self.envs, self.policy, self.horizon, self.eval_episodes,
                                 seed=eval_seed)
            row["eval_steps"] = stats.pop("steps")
            row |= stats
        return row


def train_trpo(env_fn: Callable[[], gym.Env], policy: Policy, iterations: int,
               steps_per_iter: int, horizon: int, cfg: TRPOConfig | None = None, seed: int = 0,
               progress: bool = True, n_envs: int = 8, eval_episodes: int = 5,
               count_eval_steps: bool = False) -> list[dict]:
    """Model-free TRPO for notebook 03: ``iterations`` times :meth:`TRPOLearner.iterate` on
    ``n_envs`` environments in lockstep (any gymnasium env, no run folder), the evaluation on
    ``eval_episodes`` fresh episodes (0: skip).

    Returns one row per iteration: ``iteration``, ``real_steps`` (cumulative training steps, plus
    the evaluation steps when ``count_eval_steps``), ``eval_steps`` (cumulative evaluation
    steps), ``train_return_mean/std`` (the sampled batch, rllab's AverageReturn),
    ``eval_return_mean/std``, the :func:`~rombrl_lite.trpo.update` diagnostics and ``wall_s``.
    (``rombrl-lite run --method trpo`` runs the same iteration on one environment and counts its
    evaluation steps, like every method of the sweeps.)
    """
    for name, value in (("iterations", iterations), ("steps_per_iter", steps_per_iter),
                        ("horizon", horizon), ("n_envs", n_envs)):
        check_int(name, value, where="train_trpo: ")
    check_int("eval_episodes", eval_episodes, low=0, where="train_trpo: ")
    envs = [env_fn() for _ in range(n_envs)]
    learner = TRPOLearner(envs, policy, horizon, steps_per_iter,
                          TRPOConfig() if cfg is None else cfg, eval_episodes)
    seeds = np.random.default_rng(seed).integers(0, 2**31 - 1, size=(iterations, 2)).tolist()
    rows, train_steps, eval_steps, start = [], 0, 0, time.perf_counter()
    for it in tqdm(range(iterations), disable=not progress, desc="TRPO"):
        stats = learner.iterate(*seeds[it])
        train_steps += stats["n_steps"]
        eval_steps += stats.pop("eval_steps", 0)
        row = {"iteration": it, "real_steps": train_steps + (eval_steps if count_eval_steps else 0)}
        row |= {k: stats.pop(k) for k in ("train_return_mean", "train_return_std")}
        if eval_episodes:
            row |= {k: stats.pop(k) for k in ("eval_return_mean", "eval_return_std")}
        row["eval_steps"] = eval_steps
        row |= {k: v for k, v in stats.items() if not k.startswith("eval_")}  # the update's
        rows.append(row | {"wall_s": time.perf_counter() - start})
    for env in envs:
        env.close()
    return rows


# ---------------------------------------------------------------------------------------------
# the sweeps' model-free methods
# ---------------------------------------------------------------------------------------------
#: What a model-free TRPO run's metrics keep of an iteration's statistics.
_METRICS_KEPT = ("train_return_mean", "eval_return_mean", "eval_return_std", "eval_len_mean",
                 "eval_done_frac")


class ModelFreeTRPO(RealEnvMethod):
    """On-policy TRPO on the real env: per iteration :meth:`TRPOLearner.iterate` on >=
    ``budget.transitions`` real steps, the evaluation from fixed start states (its steps counted
    in ``real_steps``)."""

    settings: ModelFreeSettings

    def __init__(self, cfg: ExperimentConfig, settings: ModelFreeSettings,
                 progress: bool = False) -> None:
        super().__init__(cfg, settings, progress)
        self.policy = new_policy("mlp", self.task, self.seed_for(POLICY),
                                 **self.settings.policy.kwargs())
        self.learner = TRPOLearner(self.env, self.policy, cfg.budget.horizon,
                                   cfg.budget.transitions, self.settings.trpo, cfg.eval_episodes)
        self.baseline = self.learner.baseline  # the run's (None: a fresh one per batch)

    def iterate(self) -> dict[str, Any]:
        timer = Timer()
        row = self.learner.iterate(self.seed_for(COLLECT, self.iteration), self.seed_for(EVAL),
                                   timer)
        self.train_transitions += row["n_steps"]
        self.real_steps += row["n_steps"] + row["eval_steps"]
        self.iteration += 1
        return dict(train_transitions=self.train_transitions, real_steps=self.real_steps,
                    policy_iters=1, **{k: v for k, v in row.items() if k in _METRICS_KEPT},
                    **timer.seconds)

    def state_dict(self) -> dict[str, Any]:
        return {**self.counters(),
                "policy": {k: v.clone() for k, v in self.policy.state_dict().items()},
                **({} if self.baseline is None else {"baseline": self.baseline.state_dict()})}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.load_counters(state)
        self.policy.load_state_dict(state["policy"])
        if self.baseline is not None:
            self.baseline.load_state_dict(state["baseline"])


class _SB3Actor:
    """An sb3 policy seen through this package's policy interface (for ``collect``)."""

    recurrent = False

    def __init__(self, sb3_policy, obs_dim: int, act_dim: int) -> None:
        self.sb3_policy, self.obs_dim, self.act_dim = sb3_policy, obs_dim, act_dim

    def initial_state(self, batch_size: int) -> None:
        return None

    def act(self, obs: torch.Tensor, prev_action: torch.Tensor, state: None = None,
            deterministic: bool = False, generator: torch.Generator | None = None):
        action, _ = self.sb3_policy.predict(obs.numpy(), deterministic=deterministic)
        return torch.as_tensor(action, dtype=torch.float32), None


class _EpisodeReturns(gym.Wrapper):
    """Records the return of every episode that ends (PPO's training-batch returns)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.finished: list[float] = []
        self._running = 0.0

    def reset(self, **kwargs):
        self._running = 0.0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._running += float(reward)
        if terminated or truncated:
            self.finished.append(self._running)
        return obs, reward, terminated, truncated, info


class _GlobalRNG:
    """sb3 draws from the process-global torch, numpy and Python generators. PPO gets a private
    copy of all three: swapped in around every PPO call, swapped out (and saved) after it."""

    def __init__(self, seed: int) -> None:
        with self:
            random.seed(seed)
            np.random.seed(seed)
            torch.manual_seed(seed)

    def __enter__(self) -> None:
        self._outer = (random.getstate(), np.random.get_state(), torch.get_rng_state())
        if hasattr(self, "_mine"):
            _set_global_rng(self._mine)

    def __exit__(self, *exc) -> None:
        self._mine = (random.getstate(), np.random.get_state(), torch.get_rng_state())
        _set_global_rng(self._outer)

    def state_dict(self) -> dict[str, Any]:
        py, (name, keys, pos, has_gauss, gauss), torch_state = self._mine
        return {"python": [py[0], list(py[1]), py[2]], "torch": torch_state.clone(),
                "numpy": {"name": name, "keys": torch.as_tensor(keys.astype(np.int64)),
                          "pos": int(pos), "has_gauss": int(has_gauss), "gauss": float(gauss)}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        py, n = state["python"], state["numpy"]
        self._mine = ((py[0], tuple(py[1]), py[2]),
                      (n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                       n["gauss"]),
                      state["torch"].clone())


def _set_global_rng(states) -> None:
    py, np_state, torch_state = states
    random.setstate(py)
    np.random.set_state(np_state)
    torch.set_rng_state(torch_state)


class PPOBaseline(RealEnvMethod):
    """stable-baselines3 PPO (its defaults, but ``n_steps = budget.transitions`` and the settings of
    :class:`PPOConfig`): one iteration is one
    ``learn(budget.transitions, reset_num_timesteps=False)`` (one rollout, one update), then the
    evaluation.

    Exact resume: the checkpoint holds the policy and Adam states, the counters and PPO's private
    copy of the global RNGs (sb3 samples from them); the training env is reset with a seed from
    (seed, iteration) at the start of every ``learn``, so no env state crosses an iteration. The
    price: an episode still running at the end of an iteration is cut there (never for tasks
    without termination when ``budget.transitions`` is a multiple of T, as in every preset).
    """

    settings: ModelFreeSettings

    def __init__(self, cfg: ExperimentConfig, settings: ModelFreeSettings,
                 progress: bool = False) -> None:
        super().__init__(cfg, settings, progress)
        from stable_baselines3 import PPO

        rollout, ppo = cfg.budget.transitions, self.settings.ppo
        self.rng = _GlobalRNG(self.seed_for(POLICY))
        self.train_env = _EpisodeReturns(make_env(cfg.task, **self.task_kwargs))
        batch_size = ppo.ppo_batch_size or _divisor_at_most(rollout, 64)
        with self.rng:
            self.model = PPO("MlpPolicy", self.train_env, n_steps=rollout, batch_size=batch_size,
                             n_epochs=ppo.ppo_epochs, learning_rate=ppo.ppo_lr,
                             seed=self.seed_for(POLICY), device="cpu", verbose=0)
        self.actor = _SB3Actor(self.model.policy, self.task.obs_dim, self.task.act_dim)

    def iterate(self) -> dict[str, Any]:
        timer = Timer()
        start = self.model.num_timesteps
        self.train_env.finished.clear()
        with timer("trpo"), self.rng:
            self.model.env.seed(self.seed_for(COLLECT, self.iteration))
            self.model._last_obs = None  # learn() resets the env with that seed
            self.model.learn(self.cfg.budget.transitions, reset_num_timesteps=False)
        steps = self.model.num_timesteps - start
        self.real_steps += steps
        self.train_transitions += steps
        finished = self.train_env.finished
        with timer("eval"):
            evaluation = self.evaluate(self.actor)
        self.iteration += 1
        return dict(train_transitions=self.train_transitions, real_steps=self.real_steps,
                    policy_iters=self.model.n_epochs,
                    train_return_mean=float(np.mean(finished)) if finished else np.nan,
                    **evaluation, **timer.seconds)

    def state_dict(self) -> dict[str, Any]:
        return copy.deepcopy({
            **self.counters(), "policy": self.model.policy.state_dict(),
            "optimizer": self.model.policy.optimizer.state_dict(),
            "num_timesteps": int(self.model.num_timesteps),
            "n_updates": int(self.model._n_updates), "rng": self.rng.state_dict()})

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.load_counters(state)
        self.model.policy.load_state_dict(state["policy"])
        self.model.policy.optimizer.load_state_dict(state["optimizer"])
        self.model.num_timesteps = int(state["num_timesteps"])
        self.model._n_updates = int(state["n_updates"])
        self.rng.load_state_dict(state["rng"])


def _divisor_at_most(n: int, limit: int) -> int:
    """The largest divisor of ``n`` not above ``limit`` (sb3 wants minibatches that tile the
    rollout; 64 is its default size)."""
    return max(d for d in range(1, min(n, limit) + 1) if n % d == 0)


def build_baseline(cfg: ExperimentConfig, settings: ModelFreeSettings,
                   progress: bool = False) -> ModelFreeTRPO | PPOBaseline:
    """The model-free method of ``cfg`` (``trpo`` or ``ppo``)."""
    kinds = {"trpo": ModelFreeTRPO, "ppo": PPOBaseline}
    if cfg.method not in kinds:
        raise ValueError(f"method {cfg.method!r} is not model-free (choose trpo or ppo)")
    return kinds[cfg.method](cfg, settings, progress)
