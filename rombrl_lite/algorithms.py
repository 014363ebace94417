"""RoMBRL and ME-TRPO: the model-based outer loop of the paper (docs/method.md §2-§5), its
settings (:class:`ModelBasedSettings`), and what every method's loop shares with the model-free
baselines (:class:`RealEnvMethod`: the real env, its fixed-seed evaluation, the step counters,
named random streams, phase timers).

One call of :meth:`ModelBased.iterate` is one outer iteration l of the paper's Algorithm 2
(RoMBRL: SGHMC posterior samples; ``bnn_lstm`` with the history-based LSTM policy, ``bnn_mlp``
with the MLP) or Algorithm 1 (ME-TRPO: an ensemble of 5 networks, ``me_trpo``); the ``online_*``
methods replace the refit of step 2 by the online posterior update (docs/method.md §5):

1. **collect** ``budget.transitions`` real training transitions, then ``budget.holdout`` held-out
   ones, as whole episodes with the original code's exploration a = clip(μ(h, s) + σ·ε),
   σ = 3·U(0, 1) (iteration 0: the untrained policy); D ← D ∪ new training transitions;
2. **fit** the dynamics posterior p(θ | D), warm-started (BNN: SGHMC, k = 20 samples tempered by
   ``scale``; ensemble: Adam); check it on the held-out episodes (NLL, explained variance,
   H-step error, spread/error: :mod:`rombrl_lite.models`);
3. **optimise the policy** on the models: up to ``budget.inner`` TRPO iterations, each on
   ``budget.sim_steps · samples_multiplier`` simulated steps from real initial states, a model
   drawn at the root of every trajectory (:func:`~rombrl_lite.rollout.simulate`); every
   ``score_every`` iterations the policy is scored by its mean model return over all k models
   from ``scoring_starts`` fixed real start states; early stopped; the best scored policy
   kept (the original code's rules, docs/method.md §4);
4. **evaluate** the deterministic policy on ``cfg.eval_episodes`` real episodes from fixed start
   states; after ``reset_non_increasing`` iterations without a better real return the policy is
   re-initialised (the original code's rule).

The loop over l lives in :func:`rombrl_lite.experiment.run`, not here, because a checkpoint is
written after every outer iteration: a run killed at any point resumes from its last checkpoint
and ends with exactly the same metrics as an uninterrupted run (CPU, same seed). Randomness:
torch/numpy generators whose states are in ``state_dict()``; the real env is re-seeded at every
episode reset from (seed, iteration), so it carries no state.
"""

from __future__ import annotations

import copy
import math
import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from tqdm.auto import tqdm

from .bnn import BNN, BNNConfig, StackedRegressor
from .checks import check_choice, check_int, is_number
from .ensemble import Ensemble, EnsembleConfig
from .envs import EnvOptions, get_task, make_env
from .models import SampledModels, calibration_metrics, out_of_range_fractions
from .online import COMPACT, data_log_likelihood, fit_online
from .policies import Policy, PolicyConfig, make_policy
from .precision import DEFAULT_DEVICE, ROLLOUT_DTYPES, check_device, torch_device, torch_dtype
from .rollout import (
    BALANCED,
    NOISE_SCALE,
    PAPER_ROOT_SAMPLING,
    ROOT_SAMPLING,
    collect,
    evaluate,
    model_returns,
    simulate_steps,
)
from .trajectories import Trajectories, split_steps
from .trpo import LinearFeatureBaseline, TRPOConfig, update

if TYPE_CHECKING:  # type names only: config.py imports this module
    from .config import ExperimentConfig

#: What the dynamics network reads (:attr:`ModelBasedSettings.dynamics_inputs`).
DYNAMICS_INPUTS = ("full", "no_position")


@dataclass(frozen=True)
class ModelBasedSettings:
    """Everything a model-based run (RoMBRL, ME-TRPO; offline or online) is configured by.

    The loop's own fields come first; the nested configs follow (docs/method.md §2-§5).
    """

    dynamics: BNNConfig | EnsembleConfig
    """The dynamics posterior: the BNN's SGHMC schedule or the ensemble's Adam training."""
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    trpo: TRPOConfig = field(default_factory=TRPOConfig)
    env: EnvOptions = field(default_factory=EnvOptions)
    online: bool = field(default=False, metadata={"derived": True})
    """Set by the method name (``online_*``): the online posterior update (docs/method.md §5)
    from the previous samples on 100 old + 100 new rows per minibatch, instead of a refit."""
    root_sampling: str = PAPER_ROOT_SAMPLING
    """Model choice in simulation: "per_trajectory" (paper, Algorithm 2), "per_batch" (the
    original code: one model per TRPO batch), "per_step" (no fixed MDP; for contrast)."""
    balanced: bool = BALANCED
    """Root sampling deals the n trajectories out evenly over the k models (each trajectory's
    model still uniform; keeps the batched forward dense) or, False, draws each i.i.d. (the
    literal Algorithm 2). See :func:`~rombrl_lite.rollout.draw_models`."""
    sample_noise: bool = False
    """Add the models' learned noise N(0, Q) in simulation. Paper code: no."""
    sim_refill: bool = True
    """Each TRPO batch holds at least Samples valid simulated steps: trajectories that the
    task's done rule (Ant) or a diverging model ends early are made up by more from fresh start
    states (the original code's sampler; :func:`~rombrl_lite.rollout.simulate_steps`). False:
    exactly Samples / T trajectories however early they end (this package before 2026-12-21).
    Only terminating tasks see a difference."""
    dynamics_inputs: str = "full"
    """What the dynamics network reads: "full" (all of [s, a], RoMBRL's code) or "no_position"
    (without the centre-of-mass position, as ME-TRPO's own code: x, y on Swimmer, Snake and Ant,
    x on Half Cheetah; TaskSpec.position_dims). The residual s' = s + Δ keeps the position."""
    scoring_stops_at_done: bool = False
    """Policy scoring on the models ends a trajectory at the task's done rule. The original
    code's scoring ignores it and scores all T steps (False, the default); True: this package
    before 2026-12-21. Only terminating tasks (Ant, Backward Ant) see a difference."""
    rollout_dtype: str = "float32"
    """Weights of the models in simulation and policy scoring: "float32", "bfloat16" (faster
    rollouts and scoring of 20 2x1024 models on a CPU with bf16 units, at bf16's ~3
    significant digits in Δ) or "auto" (bfloat16 where the CPU has bf16 units; the paper
    profile's default). "auto" and "bfloat16" also store the TRPO batches' weights in the
    layout their few rows per model run fastest in (SampledModels.to, out_major); "float32"
    keeps the layout of the runs made before 2026-12-21. rombrl_lite.precision. Not in the
    paper (a speed option)."""
    noise_scale: float = NOISE_SCALE
    """Real-env exploration σ = noise_scale·U(0, 1) around the policy mean, redrawn every step.
    Code: 3."""
    scoring_starts: int = 200
    """Size of the fixed set of real start states the policy is scored from on the models (the
    original code's policy "validation": 200 starts; Swimmer 100, Snake 500). Cost:
    k·scoring_starts·T simulated steps per scoring."""
    score_every: int = 5
    """TRPO iterations between scorings of the policy on the models. Code: 5."""
    patience: int = 25
    """Stop the policy search when the last improvement of the model score is more than
    ``patience`` TRPO iterations ago and the current score is more than ``patience_tolerance``
    below the best. Code: 25."""
    patience_tolerance: float = 1.0
    """See ``patience`` (the code's tolerance, in return units). Code: 1.0."""
    reset_non_increasing: int = 100
    """Re-initialise the policy (weights and std) when the real evaluation return has not
    improved on its best for this many outer iterations (the original code: 100; Swimmer 5)."""
    transfer_from: str | None = None
    """A finished run's folder: start from its real data and dynamics model with a fresh
    policy (the transfer protocol of docs/method.md §7, :mod:`rombrl_lite.transfer`)."""
    device: str = DEFAULT_DEVICE
    """Where the dynamics fit and the policy search's simulated rollouts and scoring run: "cpu"
    or "cuda" / "cuda:N" (MuJoCo, the real data, the TRPO step and the checkpoint stay on the
    CPU; the random draws are the CPU run's). rombrl_lite.precision. Not in the paper (a speed
    option); **not yet run on a GPU**."""

    def __post_init__(self) -> None:
        check_device(self.device)
        check_choice("root_sampling", self.root_sampling, ROOT_SAMPLING)
        check_choice("dynamics_inputs", self.dynamics_inputs, DYNAMICS_INPUTS)
        check_choice("rollout_dtype", self.rollout_dtype, ROLLOUT_DTYPES)
        for name in ("score_every", "patience", "scoring_starts", "reset_non_increasing"):
            check_int(name, getattr(self, name))
        for name in ("noise_scale", "patience_tolerance"):
            value = getattr(self, name)
            if not (is_number(value) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


# ---------------------------------------------------------------------------------------------
# what every method's outer loop shares (the model-free baselines too)
# ---------------------------------------------------------------------------------------------
# Named random streams: every seed is derived from (cfg.seed, stream, iteration).
COLLECT, EVAL, SCORING_STARTS, POLICY, MODEL, SIM = range(6)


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


def new_policy(kind: str, task, seed: int, **kwargs) -> Policy:
    """A policy initialised from its own seed, leaving torch's global RNG untouched."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        return make_policy(kind, task.obs_dim, task.act_dim, **kwargs)


class RealEnvMethod:
    """The real environment, the fixed-seed evaluation and the step counters of a method.

    ``settings`` is the run's resolved settings tree (:func:`rombrl_lite.config.resolve`: the
    driver resolves it once); ``progress`` shows inner progress bars (model fits, policy
    searches)."""

    def __init__(self, cfg: ExperimentConfig, settings: Any, progress: bool = False) -> None:
        self.cfg, self.settings = cfg, settings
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
        """Step 4: :func:`~rombrl_lite.rollout.evaluate` on ``eval_episodes`` real episodes,
        the same start states at every iteration (a fixed seed); counts the steps in
        ``real_steps``."""
        stats = evaluate(self.env, policy, self.cfg.budget.horizon, self.cfg.eval_episodes,
                         seed=self.seed_for(EVAL))
        self.real_steps += stats.pop("steps")
        return stats

    def counters(self) -> dict[str, int]:
        return {"iteration": self.iteration, "real_steps": self.real_steps,
                "train_transitions": self.train_transitions}

    def load_counters(self, state: dict[str, Any]) -> None:
        self.iteration, self.real_steps = int(state["iteration"]), int(state["real_steps"])
        self.train_transitions = int(state["train_transitions"])


# ---------------------------------------------------------------------------------------------
# RoMBRL and ME-TRPO
# ---------------------------------------------------------------------------------------------
class ModelBased(RealEnvMethod):
    """The outer loop for ``bnn_lstm``, ``bnn_mlp``, ``me_trpo`` and their ``online_*`` variants.

    ``self.models`` holds the latest posterior samples (or ensemble members); the online update
    starts from them, so they are checkpointed for the online methods (offline, the next fit
    depends only on the chain's position, i.e. the network, and they are not). Of the samples
    the next online fit needs only their log-likelihoods of the data: a compacted checkpoint
    (``rombrl-lite compact``) keeps those instead (``self.models_loglik``), and resumes the same.
    ``source``: a transfer source's data and model (:meth:`transfer_state` of its checkpoint,
    loaded by the driver, :func:`rombrl_lite.experiment.make_algorithm`), kept instead of a
    fresh start; the policy is this run's own.
    """

    settings: ModelBasedSettings

    def __init__(self, cfg: ExperimentConfig, settings: ModelBasedSettings,
                 progress: bool = False, source: dict[str, Any] | None = None) -> None:
        super().__init__(cfg, settings, progress)
        if not isinstance(settings, ModelBasedSettings):
            raise ValueError(f"method {cfg.method!r} is not model-based")
        s, task = self.settings, self.task
        self.device = torch_device(s.device)  # a GPU that is not there: refused here
        self.policy = self._fresh_policy(0)
        in_dim, seed = task.obs_dim + task.act_dim, self.seed_for(MODEL)
        kind = Ensemble if cfg.spec.dynamics == "ensemble" else BNN
        hidden = task.position_dims if s.dynamics_inputs == "no_position" else ()
        self.dynamics: StackedRegressor = kind(in_dim, task.obs_dim, s.dynamics, seed=seed,
                                               progress=progress, ignore_inputs=hidden,
                                               device=self.device)
        self.generator = torch.Generator().manual_seed(self.seed_for(SIM))
        self.baseline = LinearFeatureBaseline.for_run(s.trpo)  # None: one per batch
        # The fixed start states the policy is scored from: real initial states of seeded
        # resets (no steps taken).
        rng = np.random.default_rng(self.seed_for(SCORING_STARTS))
        self.scoring_starts = torch.as_tensor(np.stack([
            self.env.reset(seed=int(x))[0]
            for x in rng.integers(0, 2**31 - 1, size=s.scoring_starts)]), dtype=torch.float32)
        # Real data D: training transitions x = [s, a] -> y = s', and the initial states.
        self.x = torch.zeros(0, in_dim)
        self.y = torch.zeros(0, task.obs_dim)
        self.starts = torch.zeros(0, task.obs_dim)
        self.n_old = 0  # training rows collected before this iteration (the online update's D_l)
        self.models: SampledModels | None = None
        # what a compacted checkpoint keeps of self.models: their log-likelihoods of the data
        self.models_loglik: torch.Tensor | None = None
        # The re-initialisation rule: best real return so far, iterations since it improved.
        self.best_real, self.non_increasing, self.policy_resets = -math.inf, 0, 0
        if source is not None:  # a transfer: keep the source's data and model, not its policy
            self.take_data_and_model(source)

    def _fresh_policy(self, resets: int):
        s = self.settings
        return new_policy(s.policy.kind, self.task, self.seed_for(POLICY, resets),
                          **s.policy.kwargs())

    # ---- one outer iteration (Algorithm 2) ------------------------------------------------------
    def iterate(self) -> dict[str, Any]:
        timer = Timer()
        # 1. collect real transitions with the current policy; D <- D ∪ new
        with timer("collect"):
            holdout_episodes, explore_return = self.collect_real_data()
        # 2. fit the dynamics posterior p(θ | D) (or update it online), then check it
        with timer("fit"):
            self.models = self.fit_dynamics()
        with timer("check"):
            model_metrics = self.check_models(holdout_episodes)
        # 3. the policy search on root-sampled fictitious rollouts of k sampled models
        # "float32" keeps the layout its runs were made with; "auto"/"bfloat16" the faster one
        # (on the ``device``: copies of the models, which stay on the CPU for the checkpoint)
        dtype = torch_dtype(self.settings.rollout_dtype, device=self.device)
        fast = self.settings.rollout_dtype != "float32"
        search = self.optimise_policy(
            self.models.to(dtype, device=self.device), timer,
            batch_models=self.models.to(dtype, out_major=fast, device=self.device))
        # 4. evaluate on the real environment (and count the steps)
        with timer("eval"):
            evaluation = self.evaluate(self.policy)
        self.track_real_return(evaluation["eval_return_mean"])
        self.iteration += 1
        return dict(train_transitions=self.train_transitions, real_steps=self.real_steps,
                    train_return_mean=explore_return, policy_resets=self.policy_resets,
                    **model_metrics, **search, **evaluation, **timer.seconds)

    def collect_real_data(self) -> tuple[Trajectories | None, float]:
        """Step 1: whole episodes with the original code's exploration noise until
        ``transitions + holdout`` transitions are in; in time order the first ``transitions`` are
        training data, the next ``holdout`` held out, the rest of the last episode dropped (as
        the original code does; every step counts in ``real_steps``). Returns the held-out
        episodes (None when ``holdout`` is 0) and the mean return of the new episodes."""
        b = self.cfg.budget
        batch = collect(self.env, self.policy, b.horizon, min_steps=b.transitions + b.holdout,
                        exploration="random_std", seed=self.seed_for(COLLECT, self.iteration),
                        noise_scale=self.settings.noise_scale)
        self.real_steps += batch.n_steps
        train, holdout_episodes = split_steps(batch, b.transitions, b.holdout)
        self.train_transitions += train.n_steps
        x, y = transitions(train)
        self.n_old = self.x.shape[0]
        self.x, self.y = torch.cat([self.x, x]), torch.cat([self.y, y])
        self.starts = torch.cat([self.starts, train.obs[:, 0]])
        return holdout_episodes, float(batch.episode_returns().mean())

    def fit_dynamics(self) -> SampledModels:
        """Step 2: the posterior on all training data, warm-started from the current chain (or
        members); the online methods (after the first iteration) from the previous samples, the
        data of earlier iterations and this iteration's new data (docs/method.md §5)."""
        previous = self.models if self.models is not None else self.models_loglik
        self.models_loglik = None
        if self.settings.online and previous is not None and self.n_old > 0:
            n = self.n_old
            return fit_online(self.dynamics, self.x[:n], self.y[:n], self.x[n:], self.y[n:],
                              previous)
        return self.dynamics.fit(self.x, self.y)

    def check_models(self, holdout_episodes: Trajectories | None) -> dict[str, float]:
        """The fitted models on this iteration's held-out episodes: the mixture's negative log
        predictive density, the mean prediction's squared error and the calibration columns
        (:func:`~rombrl_lite.models.calibration_metrics`). Empty without held-out data."""
        if holdout_episodes is None:
            return {}
        x, y = transitions(holdout_episodes)
        return {"model_nll": self.models.nll(x, y), "model_mse": self.models.mse(x, y),
                **calibration_metrics(self.models, holdout_episodes,
                                                  self.task.reward_dims)}

    def optimise_policy(self, models: SampledModels, timer: Timer,
                        batch_models: SampledModels | None = None) -> dict[str, Any]:
        """Step 3: TRPO on root-sampled simulated batches, scored on the models after every
        ``score_every`` updates (and the last), early stopped, the best scored policy kept
        (docs/method.md §4). As in the original code the policy it starts from is not a
        candidate (the search always moves) and its std is reset to ``init_std`` first.
        ``batch_models``: the same models in the layout the TRPO batches run faster in
        (:meth:`~rombrl_lite.models.SampledModels.to`); default ``models``."""
        batch_models = models if batch_models is None else batch_models
        s, b = self.settings, self.cfg.budget
        if self.non_increasing >= s.reset_non_increasing:
            self.reset_policy()
        steps = b.sim_steps * self.cfg.samples_multiplier
        self.policy.reset_std()
        # the simulation's policy: the policy itself on the CPU, else its copy on the device,
        # refreshed after every TRPO step (which runs on the CPU, on the batch copied back)
        sim_policy = self.policy if self.device.type == "cpu" else \
            copy.deepcopy(self.policy).to(self.device)
        starts = self.starts.to(self.device)
        best, best_at, best_policy, it = -math.inf, 0, None, 0
        outside, per_dim, ended, episodes = [], [], [], []
        for it in tqdm(range(1, b.inner + 1), disable=not self.progress, desc="policy",
                       leave=False):
            with timer("sim"):
                sim = simulate_steps(batch_models, sim_policy, self.task, starts,
                                     b.horizon, steps, s.sim_refill, s.root_sampling,
                                     generator=self.generator, balanced=s.balanced,
                                     sample_noise=s.sample_noise)
                batch = sim.batch.cpu()
                any_dim, each_dim = out_of_range_fractions(self.models,
                                                           batch.next_obs[batch.mask])
                outside.append(any_dim)
                per_dim.append(each_dim)
                ended.append(float(sim.ended.float().mean()))
                episodes.append(batch.n_episodes)
            with timer("trpo"):
                update(self.policy, batch, s.trpo, self.baseline)
                if sim_policy is not self.policy:
                    sim_policy.load_state_dict(self.policy.state_dict())
            if it % s.score_every == 0 or it == b.inner:
                with timer("score"):
                    score = self.score_on_models(models, sim_policy)
                if score > best or best_policy is None:
                    best, best_at = score, it
                    best_policy = copy.deepcopy(self.policy.state_dict())
                elif it - best_at > s.patience and score < best - s.patience_tolerance:
                    break
        self.policy.load_state_dict(best_policy)
        dims = np.mean(per_dim, 0)
        return {"policy_iters": it, "best_model_return": best,
                "sim_out_of_range": float(np.mean(outside)), "sim_done_frac": float(np.mean(ended)),
                "sim_episodes": float(np.mean(episodes)),
                **{f"sim_oor_d{i}": float(v) for i, v in enumerate(dims)}}

    def score_on_models(self, models: SampledModels, policy: Policy | None = None) -> float:
        """Mean model return of the deterministic policy over all k models and the fixed start
        states, over all T steps (the original code's policy validation; with
        ``scoring_stops_at_done`` a trajectory ends at the task's done rule). ``policy``: the
        policy on the models' device (default: the policy)."""
        policy = self.policy if policy is None else policy
        return float(model_returns(models, policy, self.task,
                                   self.scoring_starts.to(models.device),
                                   self.cfg.budget.horizon,
                                   self.settings.scoring_stops_at_done).nanmean())

    def track_real_return(self, real_return: float) -> None:
        """Step 4's bookkeeping for the re-initialisation rule: a new best real return resets
        the count of iterations without improvement."""
        if real_return > self.best_real:
            self.best_real, self.non_increasing = real_return, 0
        else:
            self.non_increasing += 1

    def reset_policy(self) -> None:
        """Re-initialise the policy (weights and std) from a fresh seed, as the original code
        does after ``reset_non_increasing`` outer iterations without a better real return; the
        best real return is forgotten."""
        self.policy_resets += 1
        self.policy = self._fresh_policy(self.policy_resets)
        self.best_real, self.non_increasing = -math.inf, 0

    # ---- checkpoint -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {**self.counters(),
                "policy": {k: v.clone() for k, v in self.policy.state_dict().items()},
                "generator": self.generator.get_state(),
                "dynamics": self.dynamics.state_dict(),
                "data": {"x": self.x.clone(), "y": self.y.clone(), "starts": self.starts.clone(),
                         "n_old": self.n_old},
                "reset_rule": {"best_real": self.best_real, "non_increasing": self.non_increasing,
                               "policy_resets": self.policy_resets},
                "models": self._models_state(),
                **({} if self.baseline is None else {"baseline": self.baseline.state_dict()})}

    def _models_state(self) -> dict[str, Any] | None:
        """What the next online fit needs of the last one: the samples (or members); resumed
        from a compacted checkpoint and not refitted yet, their log-likelihoods of the data."""
        if self.models is not None and self.settings.online:
            return self.models.state_dict()
        return {COMPACT: self.models_loglik} if self.models_loglik is not None else None

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.load_counters(state)
        rule = state["reset_rule"]
        self.best_real, self.non_increasing = float(rule["best_real"]), int(rule["non_increasing"])
        self.policy_resets = int(rule["policy_resets"])
        self.policy.load_state_dict(state["policy"])
        self.generator.set_state(state["generator"])
        if self.baseline is not None:
            self.baseline.load_state_dict(state["baseline"])
        self.take_data_and_model(state)

    @staticmethod
    def compact_state(state: dict[str, Any]) -> dict[str, Any] | None:
        """A :meth:`state_dict` with its posterior samples (or members) replaced by their
        log-likelihoods of the data, all the next online fit reads of them
        (:func:`~rombrl_lite.online.data_log_likelihood`; a paper-size BNN's 20 samples: 91-94 MB
        -> 6-7 MB); None when it holds no samples (offline runs) or is compact already."""
        models = state.get("models")
        if models is None or (isinstance(models, dict) and COMPACT in models):
            return None
        data = state["data"]
        loglik = data_log_likelihood(SampledModels.from_state_dict(models), data["x"], data["y"])
        return {**state, "models": {COMPACT: loglik}}

    @staticmethod
    def transfer_state(state: dict[str, Any]) -> dict[str, Any]:
        """What a transfer target takes of a source run's :meth:`state_dict`: the dynamics chain
        (or members), the real data, the posterior samples. KeyError naming a missing entry."""
        missing = [k for k in ("x", "y", "starts") if k not in state["data"]]
        if missing:
            raise KeyError(f"data.{missing[0]}")
        return {"dynamics": state["dynamics"], "data": state["data"],
                "models": state.get("models")}

    def take_data_and_model(self, state: dict[str, Any]) -> None:
        """Take the dynamics chain (or members), the real data and (if present) the posterior
        samples of a :meth:`state_dict` (or, from a compacted checkpoint, their
        log-likelihoods of the data): a resume, or a transfer source."""
        self.dynamics.load_state_dict(state["dynamics"])
        data = state["data"]
        self.x, self.y, self.starts = data["x"].clone(), data["y"].clone(), data["starts"].clone()
        self.n_old = data.get("n_old", self.x.shape[0])
        models = state.get("models")
        self.models, self.models_loglik = None, None
        if isinstance(models, dict) and COMPACT in models:
            self.models_loglik = models[COMPACT].clone()
        elif models is not None:
            self.models = SampledModels.from_state_dict(models)


def transitions(batch: Trajectories) -> tuple[torch.Tensor, torch.Tensor]:
    """Valid steps as dynamics data: x = [s, a] (the executed, clipped action), y = s'."""
    flat = batch.flatten()
    return torch.cat([flat["obs"], flat["actions"]], 1), flat["next_obs"]
