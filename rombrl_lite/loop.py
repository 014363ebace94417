"""What every method's outer loop shares: the real env, its fixed-seed evaluation, the step
counters, named random streams, phase timers and the metrics row.

A method (model-based in :mod:`rombrl_lite.algorithms`, model-free in
:mod:`rombrl_lite.baselines`) is an object with ``iterate() -> metrics row``, ``state_dict()``
and ``load_state_dict()``; :func:`rombrl_lite.experiment.run` drives it, one outer iteration at a
time, with a checkpoint after each.

Two x-axes are counted (docs/results.md):

* ``train_transitions``: real transitions the method learns from (the model-based methods'
  training data; the model-free methods' training batches): the authors' x-axis, used for every
  comparison with their curves;
* ``real_steps``: every real environment step, training, held-out and evaluation alike.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch

from .config import ExperimentConfig, Settings, resolve
from .envs import get_task, make_env
from .policies import Policy, make_policy
from .rollout import collect

# Named random streams: every seed is derived from (cfg.seed, stream, iteration).
COLLECT, EVAL, VAL_STARTS, POLICY, MODEL, SIM = range(6)


def derive_seed(seed: int, stream: int, iteration: int = 0) -> int:
    """A 31-bit seed for one use, independent across (seed, stream, iteration)."""
    return int(np.random.SeedSequence([seed, stream, iteration]).generate_state(1)[0] >> 1)


class Timer:
    """Seconds per named phase: ``with timer("fit"): ...`` adds to ``timer.seconds["fit_s"]``."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    @contextmanager
    def __call__(self, phase: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[f"{phase}_s"] += time.perf_counter() - start


#: The columns of every metrics row (docs/results.md); NaN where a method has none. Per-state-
#: coordinate columns come on top: the models' explained variance (``ev1_d<i>``) and the
#: fraction of simulated states out of the data range (``sim_oor_d<i>``).
PER_DIM = ("ev1_d", "sim_oor_d")
COLUMNS = (
    "train_transitions", "real_steps", "eval_return_mean", "eval_return_std",
    "train_return_mean", "model_nll", "model_mse", "ev1_mean", "ev1_reward", "ev1_min",
    "err_h1", "err_h10", "err_h30", "spread_ratio_h1", "spread_ratio_h10", "spread_ratio_h30",
    "eval_len_mean", "eval_done_frac", "sim_out_of_range", "sim_done_frac", "sim_episodes",
    "policy_iters", "best_model_return", "policy_resets",
    "collect_s", "fit_s", "check_s", "sim_s", "score_s", "trpo_s", "eval_s",
)


def metrics_row(**values: Any) -> dict[str, Any]:
    """A metrics row with every column of :data:`COLUMNS` (NaN where a method has none), plus
    the per-coordinate columns (:data:`PER_DIM`)."""
    unknown = {k for k in values if k not in COLUMNS and not k.startswith(PER_DIM)}
    if unknown:
        raise KeyError(f"metrics_row: unknown metric columns {sorted(unknown)}")
    extra = {k: v for k, v in values.items() if k.startswith(PER_DIM)}
    return {c: values.get(c, math.nan) for c in COLUMNS} | extra


def new_policy(kind: str, task, seed: int, **kwargs) -> Policy:
    """A policy initialised from its own seed, leaving torch's global RNG untouched."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        return make_policy(kind, task.obs_dim, task.act_dim, **kwargs)


class RealEnvMethod:
    """The real environment, the fixed-seed evaluation and the step counters of a method.

    ``settings`` is the run's resolved settings tree (:func:`rombrl_lite.config.resolve`);
    ``progress`` shows inner progress bars (model fits, policy searches)."""

    def __init__(self, cfg: ExperimentConfig, settings: Settings | None = None,
                 progress: bool = False) -> None:
        self.cfg = cfg.validate()
        self.settings = resolve(cfg) if settings is None else settings
        self.progress = progress
        #: the task's options (horizon, env options): every env of the run is built with them
        self.task_kwargs = dict(horizon=cfg.budget.horizon,
                                **self.settings.env.task_kwargs())
        self.task = get_task(cfg.task, **self.task_kwargs)
        self.env = make_env(cfg.task, **self.task_kwargs)
        self.iteration = 0
        self.real_steps = 0
        self.train_transitions = 0

    def seed_for(self, stream: int, iteration: int = 0) -> int:
        return derive_seed(self.cfg.seed, stream, iteration)

    def evaluate(self, policy) -> dict[str, float]:
        """The deterministic policy on ``eval_episodes`` real episodes; the same start states at
        every iteration (fixed reset seeds). Counts the steps in ``real_steps``. Besides the
        return: the mean episode length and the fraction of episodes the env's termination
        ended before T (on these tasks only Ant's and Backward Ant's torso height does)."""
        batch = collect(self.env, policy, self.cfg.budget.horizon,
                        n_episodes=self.cfg.eval_episodes, exploration="deterministic",
                        seed=self.seed_for(EVAL))
        self.real_steps += batch.n_steps
        returns, lengths = batch.episode_returns(), batch.mask.sum(1)
        return {"eval_return_mean": float(returns.mean()),
                "eval_return_std": float(returns.std(unbiased=False)),
                "eval_len_mean": float(lengths.float().mean()),
                "eval_done_frac": float((lengths < self.cfg.budget.horizon).float().mean())}

    def counters(self) -> dict[str, int]:
        return {"iteration": self.iteration, "real_steps": self.real_steps,
                "train_transitions": self.train_transitions}

    def load_counters(self, state: dict[str, Any]) -> None:
        self.iteration, self.real_steps = int(state["iteration"]), int(state["real_steps"])
        self.train_transitions = int(state["train_transitions"])
